"""The image skeleton tracker's cost and the live path's latency.

1. Tracker time per 640x480 frame on one core (this process pinned to CPU 0): PoseTracker in tracking mode
   (what cameras and videos run), split into MediaPipe's own processing and our lifting + mapping, next to
   the same tracker in static mode (the person detector on every frame) as the reference of this run.
2. Capture -> published latency: a real daemon (`serve --source freenect:0`) on fakenect replaying a dump
   of a photograph with synthetic depth; the subscriber takes time.monotonic() - t of every frame (t is
   the monotonic time the colour frame reached the driver; both processes share CLOCK_MONOTONIC).

    python benchmarks/tracker.py [--frames 60] [--seconds 15]

Needs ../shared/data/images/coco (the photograph) and Debian's libfreenect0.5 (fakenect); the bare network's
reference needs the bench extra (`pip install -e '.[bench]'`: ai-edge-litert).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from service_helpers import Collector, endpoint, free_port, physkel, session, terminate, wait_alive   # noqa: E402
from fakenect_dump import colour_image, fakenect_env, make_dump                                      # noqa: E402

SHARED = REPO.parent / "shared" / "data"


def tracker_times(rgb: np.ndarray, frames: int, static: bool, bare=None) -> tuple[np.ndarray, float, np.ndarray]:
    """Per-frame seconds of PoseTracker.track (with a registered depth image); the median seconds of our
    part alone (the depth lifting and the kinect_v2 mapping on the last frame's landmarks); and, if `bare`
    (a callable) is given, its seconds measured alternately with the tracker's frames, so that the
    machine's load weighs on both alike."""
    from physkel.drivers import freenect
    from physkel.drivers.vision import skeleton
    from physkel.drivers.vision.tracker import PoseTracker

    tracker = PoseTracker(static=static)
    intr = np.array(freenect.KINECT_V1_RGB)
    depth = np.full(rgb.shape[:2], 3000, np.uint16)
    tracker.track(rgb, intr, depth)                     # graph start, numba load
    total, alternate = [], []
    for _ in range(frames):
        t0 = time.perf_counter()
        tracker.track(rgb, intr, depth)
        total.append(time.perf_counter() - t0)
        if bare is not None:
            t0 = time.perf_counter()
            bare()
            alternate.append(time.perf_counter() - t0)
    ours, out = [], np.zeros((25, 3))
    for _ in range(200):
        t0 = time.perf_counter()
        skeleton.lift_depth(tracker._px, tracker._world, depth, intr, tracker._cam, tracker._measured, tracker._buf)
        skeleton.to_kinect(tracker._cam, skeleton.MP_TO_KINECT, out)
        ours.append(time.perf_counter() - t0)
    tracker.close()
    return np.array(total), float(np.median(ours)), np.array(alternate)


def bare_network():
    """A callable running one pass of the bundled landmark network alone (256x256 input) through
    ai-edge-litert on one thread, if that is installed (else None): the floor an own pre- and
    post-processing around the same model could reach."""
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError:
        return None
    import mediapipe

    model = Path(mediapipe.__file__).parent / "modules/pose_landmark/pose_landmark_full.tflite"
    net = Interpreter(model_path=str(model), num_threads=1)
    net.allocate_tensors()
    entry = net.get_input_details()[0]
    x = np.random.default_rng(0).random(entry["shape"], dtype=np.float32)

    def run():
        net.set_tensor(entry["index"], x)
        net.invoke()

    run()
    return run


def latency(rgb: np.ndarray, seconds: float) -> np.ndarray:
    with tempfile.TemporaryDirectory() as tmp:
        make_dump(Path(tmp) / "dump", rgb, seconds=seconds + 60)
        port = free_port()
        delays = []

        class Stamp(Collector):
            def __call__(self, sample):
                now = time.monotonic()
                super().__call__(sample)
                delays.append(now - self.messages[-1]["t"])

        with physkel("serve", "--source", "freenect:0", "--listen", endpoint(port), "--sensor-id", "bench",
                     env=fakenect_env(Path(tmp) / "dump")) as proc:
            s = session(connect=[endpoint(port)])
            try:
                if not wait_alive(s, "bench", timeout=90):
                    raise SystemExit("the daemon did not come up")
                frames = Stamp()
                sub = s.declare_subscriber("physkel/bench/frames", frames)
                time.sleep(seconds)
                sub.undeclare()
            finally:
                s.close()
            terminate(proc)
        return np.array(delays[5:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--seconds", type=float, default=15.0)
    args = ap.parse_args()
    rgb = colour_image(SHARED)
    if rgb is None:
        raise SystemExit(f"{SHARED / 'images' / 'coco'}: the photograph is not there")
    os.sched_setaffinity(0, {0})
    print(f"tracker on one core (CPU 0), 640x480, {args.frames} frames; load average {os.getloadavg()[0]:.1f}")
    bare = bare_network()
    for static in (False, True):
        total, ours, alternate = tracker_times(rgb, args.frames, static, None if static else bare)
        print(f"  {'static (detector every frame), reference' if static else 'tracking mode':42s} "
              f"median {np.median(total) * 1e3:6.1f} ms  p90 {np.percentile(total, 90) * 1e3:6.1f} ms  "
              f"-> {1 / np.median(total):5.1f} fps; of which depth lifting + mapping {ours * 1e6:.0f} us")
        if not static:
            tracking = np.median(total)
            print("  the landmark network alone (ai-edge-litert, 1 thread, alternating with the tracker): " +
                  (f"median {np.median(alternate) * 1e3:.1f} ms -> tracking mode is "
                   f"{tracking / np.median(alternate):.2f} x that" if bare else
                   "ai-edge-litert not installed (pip install -e '.[bench]' to measure it)"))
        else:
            print(f"  tracking / static: {tracking / np.median(total):.2f}")
    os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    d = latency(rgb, args.seconds)
    print(f"capture -> subscriber (daemon on fakenect, 30 Hz colour + depth, {len(d)} frames): "
          f"p50 {np.median(d) * 1e3:.1f} ms  p90 {np.percentile(d, 90) * 1e3:.1f} ms  "
          f"p99 {np.percentile(d, 99) * 1e3:.1f} ms; published {len(d) / args.seconds:.1f} frames/s")


if __name__ == "__main__":
    main()
