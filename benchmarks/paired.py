"""Real Kinect v2 against optical ground truth: a KERAAL Kinect recording and the Vicon recording of the
same exercise (no timestamps, no sync, no calibration), aligned in time and space, then raw, physkel
online and physkel offline scored against the Vicon-derived joints.

    python benchmarks/paired.py --kinect K.txt --vicon V.txt [--json OUT] [--setting name=value ...]

What is compared (Vicon target -> Kinect joints, and why): each ART target is a rigid body strapped to a
segment, so every joint that is fixed in that segment's frame sits at a constant offset from the target
*in the target's own frame*: the joint at the segment's distal end (upper arm -> elbow, forearm -> wrist,
thigh -> knee, tibia -> ankle), or on the segment itself (hand -> hand, foot -> foot, head -> head,
shoulder -> shoulder, chest -> spine mid, spine shoulder and neck (the thorax), hips -> spine base and both
hips (the pelvis)). PAIRS lists them: 21 of the 25 joints; hand tips and thumbs are not compared (the
fingers move on the hand, no target is on them).

Time: the files have no timestamps; their nominal rates (30 Hz, 60 Hz) are trusted (fitting a clock-rate
ratio as well was tried: on a 6.5 s take the residual does not determine it). The speed of a point does
not depend on the frame it is measured in, so the summed speeds of the compared joints (Kinect) and of
their targets (Vicon) are cross-correlated over lags up to half the shorter recording (both on a 120 Hz
grid); the lag is then refined to the least registration residual in steps down to 2 ms.
`lag_s`: a Vicon sample at time tv shows the Kinect's moment tv + lag_s.
Space: with the Vicon resampled at the Kinect frames, a rigid transform (Kabsch, no scale: both are
metres) and each joint's offset in its target's frame are fitted together by alternating least squares
on the raw Kinect joints, ignoring frame-joints off by more than TRIM times the median residual and more
than OUTLIER_M (so that tracking glitches do not pull the fit); the lag refinement minimises the mean
residual with each frame-joint's capped at OUTLIER_M. The same alignment then scores all three methods: raw, online
(`physkel correct --mode online`, in-process) and offline. Because the offsets are fitted to raw, the
errors are those of each method relative to where raw sits on average: a constant Kinect bias (its joint
centres are not Vicon's) is taken out for all three alike. Quaternions are taken as target-to-world
rotations (x y z w); the inverse reading is tried too and kept if it fits better (it is reported).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path[0] = str(Path(__file__).resolve().parents[1])   # the checkout, for the benchmarks.* helpers

from benchmarks.accuracy import corrected, parse_setting, strict_json   # noqa: E402
from benchmarks.sweep import correct_settings, run_offline, run_online   # noqa: E402
from physkel.drivers.files import RecordingError, read_keraal_vicon, read_recording   # noqa: E402
from physkel.drivers.files.keraal import VICON_TARGETS   # noqa: E402
from physkel.dynamics.frames import NOT_TRACKED   # noqa: E402
from physkel.dynamics.layouts import KINECT_V2   # noqa: E402

PAIRS = (("Hips", ("SpineBase", "HipLeft", "HipRight")), ("Chest", ("SpineMid", "SpineShoulder", "Neck")),
         ("Head", ("Head",)), ("LeftShoulder", ("ShoulderLeft",)), ("RightShoulder", ("ShoulderRight",)),
         ("LeftArm", ("ElbowLeft",)), ("RightArm", ("ElbowRight",)), ("LeftForearm", ("WristLeft",)),
         ("RightForearm", ("WristRight",)), ("LeftHand", ("HandLeft",)), ("RightHand", ("HandRight",)),
         ("LeftThigh", ("KneeLeft",)), ("RightThigh", ("KneeRight",)), ("LeftTibia", ("AnkleLeft",)),
         ("RightTibia", ("AnkleRight",)), ("LeftFoot", ("FootLeft",)), ("RightFoot", ("FootRight",)))
JOINTS = np.array([KINECT_V2.index(j) for _, js in PAIRS for j in js])
TARGET_OF = np.array([VICON_TARGETS.index(t) for t, js in PAIRS for _ in js])
GRID_HZ = 120.0
SMOOTH_S = 0.1            # moving average of the speed signals (Kinect jitter differentiates badly)
TRIM = 3.0                # frame-joints off by more than TRIM x the median residual ...
OUTLIER_M = 0.10          # ... and more than this (m; Kinect joints are commonly 50-100 mm off) are ignored
ITERATIONS = 15


def _speed(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(F, N) speed of each point, central differences, NaN where a neighbour is missing."""
    v = np.gradient(p, t, axis=0)
    return np.linalg.norm(v, axis=2)


def _signal(t: np.ndarray, p: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Summed speed of the points `p` (F, N, 3) on `grid`, smoothed, NaN outside t."""
    s = np.nansum(_speed(t, p), axis=1)
    g = np.interp(grid, t, s, left=np.nan, right=np.nan)
    width = max(1, int(round(SMOOTH_S * GRID_HZ)))
    kernel = np.ones(width) / width
    ok = np.isfinite(g)
    g[ok] = np.convolve(g[ok], kernel, mode="same")
    return g


def coarse_lag(tk: np.ndarray, pk: np.ndarray, tv: np.ndarray, pv: np.ndarray) -> float:
    """The lag (s) maximising the normalised cross-correlation of the speed signals, |lag| up to half
    the shorter recording: Kinect time = Vicon time + lag."""
    half = 0.5 * min(tk[-1] - tk[0], tv[-1] - tv[0])
    grid_k = np.arange(tk[0], tk[-1], 1.0 / GRID_HZ)
    sk = _signal(tk, pk, grid_k)
    best, best_r = 0.0, -np.inf
    for lag in np.arange(-half, half, 1.0 / GRID_HZ):
        sv = _signal(tv, pv, grid_k - lag)
        ok = np.isfinite(sk) & np.isfinite(sv)
        if ok.sum() < GRID_HZ * half:        # less than half the shorter recording overlaps
            continue
        a, b = sk[ok] - sk[ok].mean(), sv[ok] - sv[ok].mean()
        r = float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))
        if r > best_r:
            best, best_r = float(lag), r
    return best


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of unit quaternions (..., 4) as x y z w."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def resample_vicon(tv: np.ndarray, pv: np.ndarray, qv: np.ndarray, at: np.ndarray):
    """Vicon positions (N, T, 3) and rotations (N, T, 3, 3) at times `at` (N,) by linear interpolation
    (quaternions: normalised, sign-aligned lerp); NaN outside the recording."""
    i = np.clip(np.searchsorted(tv, at) - 1, 0, len(tv) - 2)
    w = ((at - tv[i]) / (tv[i + 1] - tv[i]))[:, None, None]
    p = (1 - w) * pv[i] + w * pv[i + 1]
    q0, q1 = qv[i], qv[i + 1]
    q1 = np.where((q0 * q1).sum(axis=2, keepdims=True) < 0, -q1, q1)
    q = (1 - w) * q0 + w * q1
    outside = (at < tv[0]) | (at > tv[-1])
    p[outside] = np.nan
    q[outside] = np.nan
    return p, _quat_matrix(q)


def kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, s) minimising sum |R a + s - b|^2 over point pairs a, b (N, 3)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return r, cb - r @ ca


def register(k: np.ndarray, p: np.ndarray, rot: np.ndarray) -> dict:
    """Fit R, s and per-joint offsets o (target frame) so that R (p + rot o) + s ~ k; `k` (F, J, 3) the
    compared Kinect joints, `p` (F, J, 3) and `rot` (F, J, 3, 3) their targets. Returns the fit and the
    Vicon-derived joints in Kinect space (F, J, 3)."""
    ok = np.isfinite(k).all(axis=2) & np.isfinite(p).all(axis=2) & np.isfinite(rot).all(axis=(2, 3))
    offsets = np.zeros((k.shape[1], 3))
    inlier = ok.copy()
    for _ in range(ITERATIONS):
        model = p + np.einsum("fjab,jb->fja", rot, offsets)
        r, s = kabsch(model[inlier], k[inlier])
        local = np.einsum("fjba,fjb->fja", rot, (k - s) @ r - p)       # R^T (k - s) - p, in target frames
        for j in range(k.shape[1]):
            if inlier[:, j].any():
                offsets[j] = local[inlier[:, j], j].mean(axis=0)
        model = p + np.einsum("fjab,jb->fja", rot, offsets)
        truth = model @ r.T + s
        res = np.linalg.norm(truth - k, axis=2)
        med = np.median(res[ok])
        inlier = ok & (res < max(TRIM * med, OUTLIER_M))
    return {"R": r, "s": s, "offsets": offsets, "truth": truth, "ok": ok, "median_residual": float(med),
            "robust_mean": float(np.minimum(res[ok], OUTLIER_M).mean()),
            "inliers": float(inlier.sum() / max(ok.sum(), 1))}


def align(tk: np.ndarray, kin: np.ndarray, tv: np.ndarray, pv: np.ndarray, qv: np.ndarray) -> dict:
    """Time and space alignment (module docstring) of the compared joints `kin` (F, J, 3) at `tk`."""
    targets = pv[:, TARGET_OF]
    lag0 = coarse_lag(tk, kin, tv, targets)
    fits = {}

    def fit(lag: float, inverse: bool) -> dict:
        key = (round(lag, 6), inverse)
        if key not in fits:
            p, rot = resample_vicon(tv, pv, qv, tk - lag)
            rot = np.swapaxes(rot, -1, -2) if inverse else rot
            fits[key] = {**register(kin, p[:, TARGET_OF], rot[:, TARGET_OF]), "lag": lag, "inverse": inverse}
        return fits[key]

    inverse = min((fit(lag0, inv) for inv in (False, True)), key=lambda f: f["robust_mean"])["inverse"]
    best = fit(lag0, inverse)
    for step in (4 / GRID_HZ, 1 / GRID_HZ, 0.25 / GRID_HZ):
        best = min((fit(best["lag"] + d * step, inverse) for d in (-3, -2, -1, 0, 1, 2, 3)),
                   key=lambda f: f["robust_mean"])
    best["other_reading_residual"] = fit(best["lag"], not inverse)["median_residual"]
    best["coarse_lag"] = lag0
    return best


def score(out: np.ndarray, truth: np.ndarray, ok: np.ndarray) -> dict:
    """mean and p99 error (mm) over the compared frame-joints, and the mean per joint."""
    err = 1000.0 * np.linalg.norm(out[:, JOINTS] - truth, axis=2)
    valid = ok & np.isfinite(err)
    names = [KINECT_V2.names[j] for j in JOINTS]
    return {"mean_mm": float(err[valid].mean()), "p99_mm": float(np.percentile(err[valid], 99)),
            "per_joint_mm": {n: float(err[valid[:, i], i].mean()) for i, n in enumerate(names)}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinect", required=True, type=Path, help="a KERAAL Kinect .txt (or any recording we read)")
    ap.add_argument("--vicon", required=True, type=Path, help="the KERAAL Vicon .txt of the same take")
    ap.add_argument("--json", type=Path, help="write the numbers here")
    ap.add_argument("--setting", type=parse_setting, action="append", default=[],
                    help="name=value: override an OnlineSettings field (repeatable)")
    ap.add_argument("--offline-setting", type=parse_setting, action="append", default=[],
                    help="name=value: override an offline Settings field (repeatable)")
    args = ap.parse_args()
    try:
        rec = read_recording(args.kinect)
        vicon = read_keraal_vicon(args.vicon)
    except (RecordingError, ValueError, OSError) as e:
        raise SystemExit(f"paired: {e}") from None
    if rec.layout != KINECT_V2.name:
        raise SystemExit(f"paired: {args.kinect}: layout {rec.layout}, expected kinect_v2")
    columns = rec.single_body_columns()
    if columns is None:
        raise SystemExit(f"paired: {args.kinect}: expected one body in every frame")
    tk, pk, state, _ = columns
    raw = np.where((state == NOT_TRACKED)[..., None], np.nan, pk)
    fit = align(tk, raw[:, JOINTS], vicon.t, vicon.positions, vicon.quaternions)
    online, offline = correct_settings(dict(args.setting), dict(args.offline_setting))
    outputs, flags = {"raw": raw}, {"raw": np.zeros(raw.shape[:2], bool)}
    outputs["online"], flags["online"] = corrected(run_online(rec, online), KINECT_V2.n_joints)
    outputs["offline"], flags["offline"] = corrected(run_offline(rec, offline), KINECT_V2.n_joints)
    ok = fit["ok"]
    result = {"kinect": str(args.kinect), "vicon": str(args.vicon), "frames": int(ok.any(axis=1).sum()),
              "lag_s": fit["lag"], "coarse_lag_s": fit["coarse_lag"],
              "registration": {"median_residual_mm": 1000.0 * fit["median_residual"],
                               "inlier_share": fit["inliers"], "quaternions": "world-to-target" if fit["inverse"]
                               else "target-to-world",
                               "other_reading_median_residual_mm": 1000.0 * fit["other_reading_residual"],
                               "offsets_mm": {KINECT_V2.names[j]: (1000.0 * fit["offsets"][i]).round(1).tolist()
                                              for i, j in enumerate(JOINTS)}},
              "pairs": {t: list(js) for t, js in PAIRS}}
    for name, out in outputs.items():
        result[name] = score(out, fit["truth"], ok)
        result.setdefault("repaired_share", {})[name] = float(flags[name][:, JOINTS][ok].mean())
    print(f"{args.kinect.name} vs {args.vicon.name}: {result['frames']} Kinect frames compared, lag "
          f"{fit['lag']:+.3f} s (cross-correlation {fit['coarse_lag']:+.3f} s); "
          f"registration median residual {1000 * fit['median_residual']:.1f} mm "
          f"({100 * fit['inliers']:.0f} % inliers; quaternions {result['registration']['quaternions']})")
    names = [KINECT_V2.names[j] for j in JOINTS]
    print(f"{'method':<8} {'mean':>6} {'p99':>6} {'rep%':>5}  " + " ".join(f"{n[:9]:>9}" for n in names))
    for name in outputs:
        r = result[name]
        print(f"{name:<8} {r['mean_mm']:6.1f} {r['p99_mm']:6.1f} {100 * result['repaired_share'][name]:5.1f}  "
              + " ".join(f"{r['per_joint_mm'][n]:9.1f}" for n in names))
    print(f"goals: online mean <= raw + 2 mm ({result['online']['mean_mm'] - result['raw']['mean_mm']:+.1f}), "
          f"online p99 <= raw's ({result['online']['p99_mm'] - result['raw']['p99_mm']:+.1f}); offline "
          f"{result['offline']['mean_mm'] - result['raw']['mean_mm']:+.1f} / "
          f"{result['offline']['p99_mm'] - result['raw']['p99_mm']:+.1f} mm")
    if args.json:
        args.json.write_text(json.dumps(strict_json(result), indent=1))


if __name__ == "__main__":
    main()
