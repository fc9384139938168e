"""Microseconds per call of our RNEA / ABA (checked and unchecked, called from Python) next to Pinocchio's
on the same model loaded from our URDF, measured in the same run; and batch RNEA throughput.

    python benchmarks/dynamics.py [--layout kinect_v2] [--repeat 300] [--calls 200]

Machines here are noisy: read the ratios. Each repeat times every function in turn over a short window
(200 calls, 1-3 ms: shorter than a time slice, so some windows run undisturbed even on a loaded machine),
and the best window counts.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np
import pinocchio as pin

from physkel import dynamics
from physkel.dynamics.urdf import to_urdf


def per_call_us(fns: dict, n: int, repeat: int) -> dict:
    """Best microseconds per call of each function; every repeat times all of them in turn, so on a shared
    machine each ratio compares calls made within the same fraction of a second."""
    for fn in fns.values():
        fn()
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeat):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best[name] = min(best[name], (time.perf_counter() - t0) / n)
    return {name: t * 1e6 for name, t in best.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layout", default="kinect_v2")
    ap.add_argument("--repeat", type=int, default=300)
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--frames", type=int, default=200)
    args = ap.parse_args()

    model = dynamics.body_model(args.layout, 1.75, 70.0)
    data = dynamics.Data(model)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "body.urdf")
        with open(path, "w") as f:
            f.write(to_urdf(model))
        pm = pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer())
    pd = pm.createData()
    g = np.array([0.0, -9.81, 0.0])
    pm.gravity.linear = g
    rng = np.random.default_rng(0)
    q = model.neutral()
    q[7:] = rng.uniform(-1, 1, model.nq - 7)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    v, a = rng.normal(size=model.nv), rng.normal(size=model.nv)
    tau = pin.rnea(pm, pd, q, v, a).copy()
    assert np.allclose(dynamics.rnea(model, data, q, v, a, g), tau, rtol=1e-9, atol=1e-9)
    assert np.allclose(dynamics.aba(model, data, q, v, tau, g), a, rtol=1e-8, atol=1e-8)

    n, r = args.calls, args.repeat
    us = per_call_us({
        "rnea": lambda: dynamics.rnea(model, data, q, v, a, g),
        "rnea_unchecked": lambda: dynamics.rnea_unchecked(model, data, q, v, a, g),
        "pin.rnea": lambda: pin.rnea(pm, pd, q, v, a),
        "aba": lambda: dynamics.aba(model, data, q, v, tau, g),
        "aba_unchecked": lambda: dynamics.aba_unchecked(model, data, q, v, tau, g),
        "pin.aba": lambda: pin.aba(pm, pd, q, v, tau),
    }, n, r)
    rows = [(name, us[name], us[f"{name}_unchecked"], us[f"pin.{name}"]) for name in ("rnea", "aba")]
    print(f"model {args.layout}: {model.nb} bodies, nq={model.nq}, nv={model.nv}; best of {r} x {n} calls")
    print(f"{'':6s} {'physkel':>10s} {'unchecked':>10s} {'pinocchio':>10s} {'ratio':>7s} {'ratio(unchecked)':>17s}")
    for name, ours, raw, ref in rows:
        print(f"{name:6s} {ours:9.2f}us {raw:9.2f}us {ref:9.2f}us {ours / ref:7.2f} {raw / ref:17.2f}")

    T = args.frames
    Q = np.tile(q, (T, 1))
    Q[:, 7:] += rng.normal(0, 0.1, (T, model.nq - 7))
    V, A = rng.normal(size=(T, model.nv)), rng.normal(size=(T, model.nv))
    out = np.empty((T, model.nv))
    def pin_loop():
        for t in range(T):
            pin.rnea(pm, pd, Q[t], V[t], A[t])

    batch = per_call_us({"ours": lambda: dynamics.rnea_batch(model, data, Q, V, A, g, out), "pin": pin_loop},
                        1, max(1, r // 3))
    best, ref = batch["ours"] * 1e-6, batch["pin"] * 1e-6
    print(f"batch rnea, {T} frames: {T / best:,.0f} frames/s (pinocchio per-frame loop from Python: "
          f"{T / ref:,.0f} frames/s; ratio {ref / best:.2f}x)")


if __name__ == "__main__":
    main()
