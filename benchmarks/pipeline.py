"""Microseconds per body-frame of the whole online step (IK, causal derivatives, RNEA, detector, repair,
FK, output) on a corrupted real clip, next to Pinocchio's RNEA on the same model in the same run; and the
time of a frame with 6 bodies.

    python benchmarks/pipeline.py [--frames 3000]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path[0] = str(Path(__file__).resolve().parents[1])   # the checkout, for the benchmarks.* helpers

import pinocchio as pin   # noqa: E402

from physkel.drivers.files import read_recording   # noqa: E402
from physkel.dynamics.frames import REPAIRED, Body, Frame   # noqa: E402
from physkel.dynamics.online import OnlineSettings, Pipeline   # noqa: E402
from physkel.dynamics.urdf import to_urdf   # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO.parent / "shared/data/mocap/cmu/cmu_daz_jaanga/13_14.bvh"
SAMPLE = REPO / "service/samples/Ges01_wavehand.csv"


def corrupted_frames(n: int, bodies: int, seed: int = 0, spikes: float = 0.05) -> list[Frame]:
    """A real clip looped to n frames, with jitter and a spike in a share `spikes` of the body-frames."""
    rec = read_recording(CLIP if CLIP.exists() else SAMPLE)
    rng = np.random.default_rng(seed)
    base = np.stack([f.bodies[0].positions for f in rec.frames])
    state = np.stack([f.bodies[0].state for f in rec.frames])
    frames = []
    for i in range(n):
        out = []
        for b in range(bodies):
            P = base[i % len(base)] + [0.8 * b, 0.0, 0.0] + rng.normal(0, 0.004, base.shape[1:])
            if rng.random() < spikes:
                P[rng.integers(len(P))] += rng.normal(0, 0.2, 3)
            out.append(Body(b, P, state[i % len(base)].copy()))
        frames.append(Frame(i / 30.0, tuple(out)))
    return frames


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    one = corrupted_frames(args.frames, 1)
    calm = corrupted_frames(args.frames, 1, spikes=0.0)
    six = corrupted_frames(args.frames // 3, 6)

    def run(frames):
        pipe = Pipeline(OnlineSettings())
        for f in frames[:60]:           # calibration and window warm-up are not the steady state
            pipe.step(f)
        t0 = time.perf_counter()
        out = [pipe.step(f) for f in frames[60:]]
        elapsed = (time.perf_counter() - t0) / (len(frames) - 60)
        return elapsed, float(np.mean([(b.state == REPAIRED).mean() for f in out for b in f.bodies]))

    run(one[:200])                      # compile / load kernels
    per_frame_1, repaired = min((run(one) for _ in range(args.repeat)), key=lambda x: x[0])
    per_frame_6, _ = min((run(six) for _ in range(args.repeat)), key=lambda x: x[0])
    per_frame_calm, calm_repaired = min((run(calm) for _ in range(args.repeat)), key=lambda x: x[0])

    pipe = Pipeline(OnlineSettings())
    for f in one[:60]:
        pipe.step(f)
    model = next(iter(pipe.bodies.values())).model
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "body.urdf")
        Path(path).write_text(to_urdf(model))
        pm = pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer())
    pd = pm.createData()
    q = pin.neutral(pm)
    v, a = np.random.default_rng(1).normal(size=(2, pm.nv))
    n = 20000

    def rnea_loop():
        for _ in range(n):
            pin.rnea(pm, pd, q, v, a)
    rnea_us = best(rnea_loop, args.repeat) / n * 1e6
    print(f"online step, 1 body: {per_frame_1 * 1e6:.1f} us per body-frame ({repaired:.1%} of joints repaired "
          f"in the clip); pin.rnea on the same model: {rnea_us:.2f} us; ratio {per_frame_1 * 1e6 / rnea_us:.2f} "
          f"(target <= 2)")
    print(f"online step, 1 body, jitter only: {per_frame_calm * 1e6:.1f} us per body-frame ({calm_repaired:.1%} "
          f"repaired); ratio {per_frame_calm * 1e6 / rnea_us:.2f}")
    print(f"online step, 6 bodies: {per_frame_6 * 1e3:.3f} ms per frame (target <= 0.3 ms)")


if __name__ == "__main__":
    main()
