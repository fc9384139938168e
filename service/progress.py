"""What the first start's compile is doing and how far it is: on a terminal one line that updates in place
(and is cleared if everything came from the cache), otherwise a log line per group the compiler took
noticeable time on. Fed by physkel.dynamics.warm_up's progress callback."""
from __future__ import annotations

import logging
import sys
import time
from typing import TextIO

NOTICEABLE = 0.5    # s: a group taking longer than this was compiled, not loaded from the cache


class KernelProgress:
    """progress(i, n, group, seconds) for dynamics.warm_up: on a terminal `stream` (default stderr) the
    live line; otherwise lines to `log`, or printed to `stream` if there is no log."""

    def __init__(self, log: logging.Logger | None = None, stream: TextIO | None = None):
        self.log = log
        self.stream = stream if stream is not None else sys.stderr
        self.live = self.stream.isatty()
        self.t0 = time.perf_counter()

    def __call__(self, i: int, n: int, group: str, seconds: float | None) -> None:
        elapsed = time.perf_counter() - self.t0
        if self.live:
            if seconds is None:
                self.stream.write(f"\r\x1b[Kphyskel: preparing kernels [{i}/{n}] {group} ({elapsed:.0f} s)")
                self.stream.flush()
            elif i == n:
                self.stream.write("\r\x1b[K")
                if elapsed > NOTICEABLE:
                    self.stream.write(f"physkel: kernels compiled in {elapsed:.1f} s (first run; cached from now on)"
                                      "\n")
                self.stream.flush()
        elif seconds is not None and seconds > NOTICEABLE and self.log is None:
            print(f"physkel: compiled kernels {i}/{n}: {group} in {seconds:.1f} s", file=self.stream, flush=True)
        elif seconds is not None and seconds > NOTICEABLE:
            self.log.info("compiled kernels %d/%d: %s in %.1f s", i, n, group, seconds,
                          extra={"event": "kernels_compiling", "group": group, "step": i, "of": n,
                                 "seconds": round(seconds, 2)})
