"""What `freenect.Camera.read` costs per frame beyond waiting for it, against the copy-per-frame way it
used to work (measured alternately in the same run, same arrays, one core).

1. The frame hand-over alone: now, the colour and raw depth copied into preallocated ring slots and the
   raw depth registered into the slot; the reference, fresh copies of both, a fresh depth image and the
   intrinsics turned into arrays on every call (what read() did before).
2. Bytes allocated per read() of a real Camera on fakenect replaying a dump (tracemalloc, in a child
   process: the linker picks fakenect by LD_LIBRARY_PATH).

    python benchmarks/freenect_read.py [--frames 300]

Needs Debian's libfreenect0.5 (fakenect) for part 2."""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from fakenect_dump import fakenect_env, make_dump, raw_from_mm   # noqa: E402

from physkel.drivers import freenect   # noqa: E402

CHILD = """
import json, tracemalloc
from physkel.drivers import freenect
cam = freenect.Camera(0)
for _ in range(5):
    cam.read(5.0)
tracemalloc.start()
base = tracemalloc.get_traced_memory()[0]
n = 30
for _ in range(n):
    cam.read(5.0)
current, peak = tracemalloc.get_traced_memory()
tracemalloc.stop()
cam.close()
print(json.dumps({"n": n, "peak": peak - base, "registered": cam.registered}))
"""


def handover(frames: int) -> tuple[float, float]:
    """Median seconds of the ring hand-over and of the copy-per-frame reference, run alternately."""
    rng = np.random.default_rng(0)
    src_rgb = rng.integers(0, 256, (freenect.HEIGHT, freenect.WIDTH, 3), dtype=np.uint8)
    src_depth = raw_from_mm(np.full((freenect.HEIGHT, freenect.WIDTH), 2500, np.uint16))
    ring_rgb = np.zeros((freenect.RING,) + src_rgb.shape, np.uint8)
    ring_depth = np.zeros((freenect.RING,) + src_depth.shape, np.uint16)
    raw = np.zeros_like(src_depth)

    def now(k):
        np.copyto(ring_rgb[k], src_rgb)
        np.copyto(raw, src_depth)
        freenect.register_raw(raw, ring_depth[k])

    def before(_k):
        src_rgb.copy()
        depth = src_depth.copy()
        out = np.empty_like(depth)
        freenect._register(depth, out, np.array(freenect.KINECT_V1_RGB), np.array(freenect.KINECT_V1_DEPTH),
                           freenect.DEPTH_TO_RGB_R, freenect.DEPTH_TO_RGB_T, freenect.DISPARITY_A,
                           freenect.DISPARITY_B)

    now(0), before(0)                       # numba load
    times = {now: [], before: []}
    for i in range(frames):
        for f in (now, before) if i % 2 else (before, now):
            t0 = time.perf_counter()
            f(i % freenect.RING)
            times[f].append(time.perf_counter() - t0)
    return float(np.median(times[now])), float(np.median(times[before]))


def allocated_per_read() -> dict | None:
    if not (Path("/usr/lib/x86_64-linux-gnu/fakenect") / freenect.SONAME).exists():
        return None
    with tempfile.TemporaryDirectory() as tmp:
        rgb = np.random.default_rng(1).integers(0, 256, (freenect.HEIGHT, freenect.WIDTH, 3), dtype=np.uint8)
        make_dump(Path(tmp) / "dump", rgb, seconds=10)
        out = subprocess.run([sys.executable, "-c", CHILD], cwd=REPO, capture_output=True, text=True, timeout=120,
                             env={**os.environ, **fakenect_env(Path(tmp) / "dump")})
        if out.returncode != 0:
            raise SystemExit(out.stderr[-2000:])
        return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    os.sched_setaffinity(0, {0})
    print(f"frame hand-over, 640x480 colour + raw depth registered, {args.frames} frames each on CPU 0; "
          f"load average {os.getloadavg()[0]:.1f}")
    ring, copies = handover(args.frames)
    print(f"  ring slots (now)          median {ring * 1e3:6.3f} ms")
    print(f"  copies per frame (before) median {copies * 1e3:6.3f} ms  -> now / before {ring / copies:.2f}")
    got = allocated_per_read()
    if got is None:
        print("allocations per read: fakenect not installed (apt-get install libfreenect0.5)")
    else:
        print(f"Camera.read on fakenect ({'registered' if got['registered'] else 'raw'} depth): peak "
              f"{got['peak'] / 1e3:.1f} kB traced over {got['n']} reads (copies per frame would be "
              f"{(freenect.HEIGHT * freenect.WIDTH * 3 + 2 * freenect.HEIGHT * freenect.WIDTH * 2) / 1e6:.2f} MB "
              f"per read)")


if __name__ == "__main__":
    main()
