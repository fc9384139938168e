"""Throughput of `physkel correct --mode offline` on a one-hour recording (108,000 frames, 1 body) made
by looping a real LabanotationSuite capture with its timestamps continued, run as users run it (a
subprocess, including reading and writing the files).

    python benchmarks/offline.py [--frames 108000] [--source PATH]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SOURCE = REPO / "tests/fixtures/labanotation/Ges03_drawlines_cut.csv"
SHARED_SOURCE = REPO.parent / "shared/data/kinect_v2/labanotation/Ges03_drawlines.csv"


def looped_capture(source: Path, frames: int, out: Path) -> None:
    """Repeat the capture's rows until `frames`, shifting the 100 ns timestamps so time keeps going."""
    rows = [line.split(",", 1) for line in source.read_text().splitlines() if line.strip()]
    ticks = [int(r[0]) for r in rows]
    period = ticks[-1] - ticks[0] + (ticks[-1] - ticks[0]) // max(len(ticks) - 1, 1)
    with out.open("w") as f:
        for i in range(frames):
            lap, k = divmod(i, len(rows))
            f.write(f"{ticks[k] + lap * period},{rows[k][1]}\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=108_000)
    ap.add_argument("--source", type=Path, default=SHARED_SOURCE if SHARED_SOURCE.exists() else DEFAULT_SOURCE)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        capture, output = Path(tmp) / "hour.csv", Path(tmp) / "hour.physkel"
        looped_capture(args.source, args.frames, capture)
        size = capture.stat().st_size
        cmd = [sys.executable, "-m", "physkel", "correct", str(capture), "-o", str(output), "--mode", "offline"]
        subprocess.run(cmd, cwd=REPO, check=True, capture_output=True)     # warm the kernel cache
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=REPO, check=True, capture_output=True, text=True)
        elapsed = time.perf_counter() - t0
        print(proc.stderr.strip())
        print(f"input {args.source.name} looped to {args.frames} frames ({size / 1e6:.1f} MB), output "
              f"{output.stat().st_size / 1e6:.1f} MB")
        print(f"physkel correct --mode offline: {elapsed:.2f} s wall, {args.frames / elapsed:,.0f} frames/s "
              f"including process start, reading and writing (target >= 20,000)")


if __name__ == "__main__":
    main()
