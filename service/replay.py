"""Replay of a recording as a live source: frames at the recording's own timing (scaled by `speed`),
optionally looped with time (and a physkel recording's seq) running on, so neither ever goes back on the
wire. A physkel recording replays its corrected messages unchanged; any other format replays its raw
frames for the pipeline to correct. The readers refuse time jumps of more than an hour between frames and
a physkel recording whose time goes back, so a replay never waits for ever; waits are taken in slices so
that `stop()` is prompt whatever the timing."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs

from physkel.dynamics.frames import CorrectedFrame, Frame
from physkel.service.recording import is_physkel_recording, read_physkel_recording


@dataclass(frozen=True)
class ReplaySpec:
    path: Path
    speed: float = 1.0
    loop: bool = False
    delay: float = 0.0    # s before the first frame (lets subscribers join first)


def parse(source: str) -> ReplaySpec:
    """`replay:PATH[?speed=S&loop=1&delay=D]` -> ReplaySpec; a clear ValueError for anything else."""
    if not source.startswith("replay:"):
        raise ValueError(f"source {source!r}: expected replay:PATH[?speed=S&loop=1]")
    path, _, query = source[len("replay:"):].partition("?")
    options = {k: v[-1] for k, v in parse_qs(query, keep_blank_values=True).items()}
    unknown = set(options) - {"speed", "loop", "delay"}
    if unknown:
        raise ValueError(f"source {source!r}: unknown option(s) {sorted(unknown)}; expected speed=, loop=, "
                         f"delay=")
    try:
        speed, delay = float(options.get("speed", 1.0)), float(options.get("delay", 0.0))
    except ValueError:
        raise ValueError(f"source {source!r}: speed and delay must be numbers") from None
    if not 0 <= delay <= 3600:
        raise ValueError(f"source {source!r}: delay must be within 0-3600 s, got {delay}")
    if not 0.01 <= speed <= 1000:
        raise ValueError(f"source {source!r}: speed must be within 0.01-1000, got {speed}")
    loop = options.get("loop", "0").lower() in ("1", "true", "yes", "")
    if Path(path).is_dir():
        raise ValueError(f"source {source!r}: {path!r} is a directory, not a recording")
    if not Path(path).is_file():
        raise ValueError(f"source {source!r}: no such file {path!r}")
    return ReplaySpec(Path(path), speed, loop, delay)


class Replay:
    """Frames of a recording, paced: `frames()` yields Frame (to correct) or CorrectedFrame (recorded
    output, to publish as it is), sleeping until each is due; `stop()` ends it from another thread."""

    def __init__(self, spec: ReplaySpec):
        self.spec = spec
        self.passthrough = is_physkel_recording(spec.path)
        if self.passthrough:
            header, self._frames = read_physkel_recording(spec.path, increasing=True)
            self.layout, self.sensor = header["layout"], header["sensor"]
        else:
            from physkel.drivers.files import read_recording

            rec = read_recording(spec.path)
            self.layout, self.sensor, self._frames = rec.layout, rec.sensor, rec.frames
        if not self._frames:
            raise ValueError(f"{spec.path}: the recording has no frames")
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()

    def frames(self):
        first, last = self._frames[0].t, self._frames[-1].t
        period = (last - first) + ((last - first) / max(len(self._frames) - 1, 1) or 1 / 30)
        seqs = period_seq(self._frames)
        if self._stop.wait(self.spec.delay):
            return
        start = time.monotonic()
        lap = 0
        while not self._stop.is_set():
            for f in self._frames:
                offset = lap * period
                if not self._wait_until(start + (f.t + offset - first) / self.spec.speed):
                    return
                yield _shifted(f, offset, lap * seqs) if lap else f
            if not self.spec.loop:
                return
            lap += 1

    def _wait_until(self, due: float) -> bool:
        """Sleep until `due` (monotonic s) in slices of at most a second; False if stopped meanwhile."""
        while (left := due - time.monotonic()) > 0:
            if self._stop.wait(min(left, 1.0)):
                return False
        return not self._stop.is_set()


def period_seq(frames) -> int:
    """How far seq moves on per lap of a looped physkel recording (0 for other recordings)."""
    if not isinstance(frames[0], CorrectedFrame):
        return 0
    return max(frames[-1].seq - frames[0].seq + 1, len(frames))


def _shifted(f, offset: float, seq_offset: int):
    if isinstance(f, CorrectedFrame):
        return CorrectedFrame(f.seq + seq_offset, f.t + offset, f.layout, f.sensor, f.bodies)
    return Frame(f.t + offset, f.bodies)
