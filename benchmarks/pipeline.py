"""Microseconds per body-frame of the whole online step (IK, causal derivatives, RNEA, detector, repair,
FK, bone orientations, output) on a corrupted real clip, next to Pinocchio's RNEA on the same model in the same run; and the
time of a frame with 6 bodies. With --stages, the microseconds of each compiled stage of the step
(called one by one from Python, less the cost of an empty call), and of the Python around the kernel, and
of the daemon's publish path (Pipeline.step, then encode_frame's message).

    python benchmarks/pipeline.py [--frames 3000] [--stages]

Times are this thread's CPU time (time.thread_time), for Pinocchio as for physkel: on a machine shared
with other work, time spent waiting for a core counts for neither.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import numba
from numba import njit

sys.path[0] = str(Path(__file__).resolve().parents[1])   # the checkout, for the benchmarks.* helpers

import pinocchio as pin   # noqa: E402

from physkel.drivers.files import read_recording   # noqa: E402
from physkel.dynamics import online_step as K   # noqa: E402
from physkel.dynamics import stage_call   # noqa: E402
from physkel.dynamics.frames import REPAIRED, Body, Frame   # noqa: E402
from physkel.dynamics.online import OnlineSettings, Pipeline   # noqa: E402
from physkel.dynamics.urdf import to_urdf   # noqa: E402
from physkel.service.protocol import encode_frame   # noqa: E402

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
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return min(times)


STAGES = ("sanitise", "restart", "measure", "measured_torques", "detect", "attribute", "learn", "advance_modes",
          "simulate", "blend", "publish")


@njit
def _empty(s, P, trk, t):
    return 0


def stage_profile(frames: list[Frame]) -> None:
    """Each stage's mean time per body-frame, by running `step`'s stages one by one (checked against the
    compiled step: the same outputs), and the whole step with and without Pipeline.step around it."""
    def calibrated():
        pipe = Pipeline(OnlineSettings())
        for f in frames[:60]:
            pipe.step(f)
        return pipe, pipe.bodies[0]
    inputs = [(f.bodies[0].positions, f.bodies[0].state, f.t) for f in frames[60:]]
    # the stages one by one as the step calls them on a frame later than the last (the step returns a
    # repeated time's frame before its first stage)
    assert all(b[2] - a[2] >= K.MIN_STEP for a, b in zip(inputs, inputs[1:])), "a frame repeats a time"
    pipe, body = calibrated()
    s = body.kernel

    def entry(fn, sig):     # the overload the step calls, called as the step is (BodyState.step)
        fn.compile(sig)
        return fn.overloads[sig].entry_point
    call = {name: entry(getattr(K, name), stage_call.signature(name)) for name in STAGES}
    point_repair = entry(K.point_repair, stage_call.signature("point_repair"))
    empty = entry(_empty, (numba.typeof(s), stage_call._P, stage_call._TRK, numba.float64))
    step = entry(K.step, stage_call.STEP)
    spent = {name: [] for name in STAGES}
    clock = time.perf_counter_ns     # per call: thread_time's system call would cost more than some stages
    empty_ns = []
    staged = []
    for P, trk, t in inputs:
        c0 = clock()
        empty(s, P, trk, t)
        empty_ns.append(clock() - c0)
        c0 = clock()
        call["sanitise"](s, P, trk)
        c1 = clock()
        call["restart"](s, t)
        c2 = clock()
        spent["sanitise"].append(c1 - c0)
        spent["restart"].append(c2 - c1)
        c0 = clock()
        judged = call["measure"](s, t)
        c1 = clock()
        call["measured_torques"](s, judged)
        c2 = clock()
        flagged = call["detect"](s, judged)
        c3 = clock()
        if flagged:
            call["attribute"](s, t)
            if point_repair(s):                # counted with attribute
                call["measured_torques"](s, judged)
        c4 = clock()
        call["learn"](s, t, judged)
        c5 = clock()
        call["advance_modes"](s, t)
        c6 = clock()
        call["simulate"](s, t, judged)
        c7 = clock()
        call["blend"](s, t)
        c8 = clock()
        call["publish"](s, trk)
        c9 = clock()
        marks = (c0, c1, c2, c3, c4, c5, c6, c7, c8, c9)
        for name, a, b in zip(STAGES[2:], marks[:-1], marks[1:]):
            spent[name].append(b - a)
        staged.append(body.out[0].copy())
    pipe, body = calibrated()
    for (P, trk, t), want in zip(inputs, staged):
        step(body.kernel.address, P, trk, t)
        assert np.array_equal(body.out[0], want), "the stages run here are not the compiled step's"
    n = len(inputs)

    def mean(ns):       # of the calls, less the slowest 2% (preempted by the machine's other work)
        ns = np.sort(ns)[:max(1, int(len(ns) * 0.98))]
        return float(ns.mean()) * 1e-3
    overhead = float(np.median(empty_ns)) * 1e-3
    print(f"stages of the online step, us per body-frame, the slowest 2% of calls left out (an empty call, "
          f"{overhead:.2f} us, taken off each):")
    total = 0.0
    for name in STAGES:
        us = max(mean(spent[name]) - overhead, 0.0) * len(spent[name]) / n   # attribute runs on some frames
        total += us
        print(f"  {name:17s} {us:6.2f}")
    print(f"  {'sum':17s} {total:6.2f}")

    def timed(kind):
        pipe, b = calibrated()
        t0 = time.thread_time()
        if kind == "compiled step alone":
            for P, trk, t in inputs:
                b._run(b._address, P, trk, t)
        elif kind == "BodyState.step":
            for f in frames[60:]:
                b.step(f.t, f.bodies[0])
        elif kind == "Pipeline.step":
            for f in frames[60:]:
                pipe.step(f)
        else:                       # what the daemon does with each frame before Zenoh's put
            for f in frames[60:]:
                encode_frame(pipe.step(f))
        return (time.thread_time() - t0) / n
    for kind in ("compiled step alone", "BodyState.step", "Pipeline.step", "+ encode_frame"):
        print(f"  {kind:17s} {min(timed(kind) for _ in range(3)) * 1e6:6.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--stages", action="store_true", help="also time each stage of the step")
    args = ap.parse_args()
    one = corrupted_frames(args.frames, 1)
    if args.stages:
        stage_profile(one)
    calm = corrupted_frames(args.frames, 1, spikes=0.0)
    six = corrupted_frames(args.frames // 3, 6)

    def run(frames):
        pipe = Pipeline(OnlineSettings())
        for f in frames[:60]:           # calibration and window warm-up are not the steady state
            pipe.step(f)
        t0 = time.thread_time()
        out = [pipe.step(f) for f in frames[60:]]
        elapsed = (time.thread_time() - t0) / (len(frames) - 60)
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
