"""What the offline method does on the real recordings in ../shared/data, as numbers:
- torque peaks on clean CMU walking mocap (per kg), next to published gait values;
- on NTU RGB+D (Kinect v2), how much the flagged joints coincide with the sensor's own "inferred" flag;
- on NTU and LabanotationSuite, repaired intervals and torque peak reduction.

    python benchmarks/torques.py [--alpha 3]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path[0] = str(Path(__file__).resolve().parents[1])   # the checkout, for the benchmarks.* helpers

from physkel.drivers.files import read_recording   # noqa: E402
from physkel.dynamics.offline import Settings, correct_recording   # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
WALKS = ["cmu_daz_jaanga/05_01", "cmu_daz_jaanga/07_03", "cmu_daz_jaanga/07_06", "cmu_daz_jaanga/08_08",
         "cmu_daz_jaanga/16_15", "cmu_daz_jaanga/16_31", "cmu_cgspeed_3dsmax_bvh11/131_01"]
MASS = 70.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--alpha", type=float, default=3.0)
    args = ap.parse_args()
    settings = Settings(alpha=args.alpha, mass=MASS)

    print(f"Peak joint torques on clean CMU walks, N m/kg (model mass {MASS} kg; no ground contact in the "
          f"model, so leg values are those of the leg carried from the pelvis):")
    print(f"{'clip':34s} {'hip':>6s} {'knee':>6s} {'ankle':>6s} {'shoulder':>8s} {'elbow':>6s}")
    for clip in WALKS:
        rec = read_recording(DATA / "mocap/cmu" / f"{clip}.bvh")
        _, results, _ = correct_recording(rec, settings)
        r, lay = results[0], results[0].model.layout
        peak = lambda j: max(np.percentile(r.torque_raw[:, lay.index(j + s)], 99) for s in ("Left", "Right")) / MASS
        # the bone ending at Knee is the thigh: its torque acts at the hip; and so on
        print(f"{clip:34s} {peak('Knee'):6.2f} {peak('Ankle'):6.2f} {peak('Foot'):6.2f} {peak('Elbow'):8.3f} "
              f"{peak('Wrist'):6.3f}")
    print("published, level walking (Winter 2009, Biomechanics and Motor Control of Human Movement, ch. 5): "
          "hip about 0.6-1.0, knee 0.4-0.7, ankle about 1.4-1.6 N m/kg in stance (ground contact), and much "
          "less in swing (hip ~0.3-0.5, knee ~0.2)")

    print("\nNTU RGB+D (Kinect v2): do flags fall where the sensor itself says 'inferred'?")
    print(f"{'file':32s} {'body':>4s} {'P(inf)':>7s} {'P(inf|rep)':>10s} {'lift':>5s} {'intervals':>9s} "
          f"{'peak before':>11s} {'after':>7s}")
    lifts = []
    for path in sorted(DATA.glob("kinect_v2/ntu/*.skeleton")) + sorted(DATA.glob("kinect_v2/labanotation/*.csv")):
        rec = read_recording(path)
        _, results, _ = correct_recording(rec, settings)
        for n, r in enumerate(results):
            lay = r.model.layout
            modelled = np.array(lay.modelled) & (np.arange(lay.n_joints) != lay.root)
            inferred = r.track.state[:, modelled] == 1
            rep = r.detection.repair[:, modelled]
            base = inferred.mean()
            cond = inferred[rep].mean() if rep.any() else float("nan")
            lift = cond / base if base > 0 else float("nan")
            if np.isfinite(lift) and path.suffix == ".skeleton":
                lifts.append(lift)
            before = np.percentile(r.torque_raw[:, modelled].max(axis=1), 99)
            after = np.percentile(r.torque[:, modelled].max(axis=1), 99)
            print(f"{path.name[:32]:32s} {n:4d} {base:7.2f} {cond:10.2f} {lift:5.1f} {len(r.intervals):9d} "
                  f"{before:9.0f} N m {after:5.0f}")
    print(f"NTU mean lift (P(inferred | repaired) / P(inferred)): {np.mean(lifts):.2f}; peak = 99th "
          f"percentile over frames of the largest joint torque")


if __name__ == "__main__":
    main()
