"""Reading speed of the NTU .skeleton reader on an hour at 30 fps (10,800 frames made by repeating a real
frame), against the least any text reader must do in the same run: Python splitting the file into tokens
and converting every one to a float.

    python benchmarks/readers.py [--frames 10800] [--repeat 5]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from physkel.drivers.files import read_recording

REPO = Path(__file__).resolve().parents[1]
NTU = REPO.parent / "shared/data/kinect_v2/ntu/S001C001P001R001A001.skeleton"


def best_of(repeat: int, fn) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def tokens_to_floats(path: Path) -> int:
    n = 0
    for token in path.read_text().split():
        float(token)
        n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_800)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    lines = NTU.read_text().split("\n")
    frame = lines[1:1 + 2 + 1 + 25]          # body count, body line, joint count, 25 joints
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "long.skeleton"
        path.write_text("\n".join([str(args.frames)] + frame * args.frames + [""]))
        assert len(read_recording(path).frames) == args.frames   # also warms the compiled scanner
        ours = best_of(args.repeat, lambda: read_recording(path))
        ref = best_of(args.repeat, lambda: tokens_to_floats(path))
    print(f"NTU reader: {args.frames / ours:,.0f} frames/s ({ours * 1e3:.1f} ms for {args.frames} frames)")
    print(f"reference (split + float() of every token): {args.frames / ref:,.0f} frames/s")
    print(f"ratio reader / reference time: {ours / ref:.2f}")


if __name__ == "__main__":
    main()
