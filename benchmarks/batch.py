"""`physkel correct` on a folder of every shared recording physkel reads (plus one bad file, which must be
reported and skipped): wall time with --jobs 1 and --jobs N, and the speed-up, measured in the same run.
The folder holds symlinks: research-only files are read in place, never copied.

    python benchmarks/batch.py [--jobs 2] [--mode offline|online] [--copies 1]

The shared recordings are short (5,822 frames in all: seconds of work), so process start-up weighs on the
ratio; `--copies N` puts each recording in the folder N times, for a batch long enough to show the
throughput of N workers.
"""
from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from physkel.drivers.files import detect_format

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared/data"


def recordings() -> list[Path]:
    """Every file under shared/data whose format physkel detects (sensor recordings and BVH mocap)."""
    found = []
    for path in sorted(DATA.rglob("*")):
        try:
            if path.is_file():
                detect_format(path)
                found.append(path)
        except ValueError:
            pass
    return found


def run(folder: Path, out: Path, jobs: int, mode: str) -> tuple[float, float, str, int]:
    """Wall seconds, CPU seconds of the command and its workers, its last line, its exit status."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "physkel", "correct", str(folder), "-o", str(out), "--jobs",
                           str(jobs), "--mode", mode], cwd=REPO, capture_output=True, text=True)
    took = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return took, cpu, proc.stderr.strip().splitlines()[-1], proc.returncode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--mode", choices=["offline", "online"], default="offline")
    ap.add_argument("--copies", type=int, default=1, help="each recording this many times in the folder")
    args = ap.parse_args()
    files = recordings()
    if not files:
        sys.exit(f"no shared recordings under {DATA}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "in"
        folder.mkdir()
        for copy in range(args.copies):
            for i, path in enumerate(files):
                (folder / f"{copy:02d}_{i:02d}_{path.name}").symlink_to(path)
        (folder / "zz_broken.csv").write_text(files[0].read_text()[:3000] + "garbage,1,2\n"
                                              if files[0].suffix == ".csv" else "not a recording\n")
        print(f"{len(files)} shared recordings x {args.copies} + 1 bad file, mode {args.mode}")
        results = {}
        for jobs in (1, args.jobs):
            load = os.getloadavg()[0]
            took, cpu, summary, code = run(folder, Path(tmp) / f"out{jobs}", jobs, args.mode)
            results[jobs] = took
            print(f"--jobs {jobs}: {took:6.1f} s wall, {cpu:6.1f} s CPU ({cpu / took:.2f} cores busy; load "
                  f"average {load:.1f} on {os.cpu_count()} cores before), exit {code}; {summary}")
            if not re.search(r"1 skipped", summary) or code != 1:
                print("  (expected exactly the bad file skipped and exit status 1)")
        print(f"speed-up of --jobs {args.jobs} over --jobs 1: {results[1] / results[args.jobs]:.2f}x")


if __name__ == "__main__":
    main()
