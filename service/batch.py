"""`physkel correct` on many recordings: files and folders in, one physkel recording per input out, in
parallel worker processes (numba's compiled kernels hold the GIL for a whole recording, so threads would
not help). A file that cannot be read or corrected is reported on one line and skipped; the batch goes on.
A progress bar is drawn only when stderr is a terminal, so logs and CI output stay one line per event.
"""
from __future__ import annotations

import multiprocessing
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO


@dataclass(frozen=True)
class FileResult:
    """What correcting one file gave: frames written, repaired joint-frames (state REPAIRED), repaired
    intervals (offline only, else None), how gravity was found (offline), seconds per phase."""
    frames: int
    repaired: int
    intervals: int | None
    gravity: str | None
    read_s: float
    correct_s: float
    write_s: float


def read_input(path: str):
    """Any recording we read: the project's own (re-processed from `raw`) or a sensor/mocap format."""
    from physkel.drivers.files import read_recording
    from physkel.service.recording import is_physkel_recording, to_input_recording

    return to_input_recording(path) if is_physkel_recording(path) else read_recording(path)


def correct_frames(rec, mode: str, settings) -> tuple[list, int, int | None, str | None]:
    """Correct a read recording as `physkel correct --mode MODE` does (online: what the service publishes,
    `settings` an OnlineSettings; offline: the paper's method, `settings` a Settings). Returns the frames,
    the repaired joint-frames, the repaired intervals (offline, else None) and how gravity was found
    (offline, else None). benchmarks/sweep.py measures exactly this."""
    from physkel.dynamics.frames import REPAIRED

    if mode == "online":
        from physkel.dynamics.online import Pipeline

        frames = Pipeline(settings, rec.layout, rec.sensor).run(rec)
        return frames, sum(int((b.state == REPAIRED).sum()) for f in frames for b in f.bodies), None, None
    from physkel.dynamics.offline import correct_recording

    frames, results, how = correct_recording(rec, settings)
    return (frames, sum(int((r.out_state == REPAIRED).sum()) for r in results),
            sum(len(r.intervals) for r in results), how)


def correct_file(src: str | Path, dst: str | Path, config: dict, mode: str,
                 note: Callable[[str], None] | None = None) -> FileResult:
    """Read any recording we read, correct it (offline: the paper's method; online: what the service
    publishes) and write the physkel recording `dst`. Bad input raises ValueError (one line)."""
    from physkel.service.config import online_settings, settings
    from physkel.service.recording import RecordingWriter

    t0 = time.perf_counter()
    rec = read_input(str(src))
    t1 = time.perf_counter()
    if note:
        note(f"read {len(rec.frames)} frames ({rec.layout}) from {src} in {t1 - t0:.2f} s")
    frames, repaired, intervals, how = correct_frames(
        rec, mode, online_settings(config) if mode == "online" else settings(config))
    t2 = time.perf_counter()
    if note:
        note(f"corrected in {t2 - t1:.2f} s: " + (
            f"{repaired} repaired joint-frames (online, causal: what the service publishes)" if mode == "online"
            else f"{intervals} repaired intervals; gravity: {how}"))
    step = max(len(frames) // 10, 1)
    with RecordingWriter(dst, rec.layout, rec.sensor, str(src), config) as out:
        for i, frame in enumerate(frames):
            out.write(frame, validated=mode == "offline")   # offline checked every frame at once
            if note and len(frames) > 50_000 and i % step == step - 1:
                note(f"writing {100 * (i + 1) // len(frames)}%")
    t3 = time.perf_counter()
    return FileResult(len(frames), repaired, intervals, how, t1 - t0, t2 - t1, t3 - t2)


def expand(inputs: list[str]) -> list[Path]:
    """The files to correct: each file as given, each folder's files (recursively, sorted, hidden ones
    left out). A path that does not exist stays in the list, to be reported as a bad file."""
    files: list[Path] = []
    for name in inputs:
        path = Path(name)
        if path.is_dir():
            files += sorted(p for p in path.rglob("*") if p.is_file()
                            and not any(part.startswith(".") for part in p.relative_to(path).parts))
        else:
            files.append(path)
    return files


def outputs(files: list[Path], outdir: Path) -> list[Path]:
    """`<outdir>/<stem>.physkel` per input; a stem seen before gets `-2`, `-3`, ... (in input order)."""
    taken: set[str] = set()
    out = []
    for f in files:
        name, n = f.stem, 1
        while name in taken:
            n += 1
            name = f"{f.stem}-{n}"
        taken.add(name)
        out.append(outdir / f"{name}.physkel")
    return out


@dataclass
class Summary:
    files: int = 0
    written: int = 0
    frames: int = 0
    repaired: int = 0
    intervals: int = 0
    failed: list[tuple[Path, str]] = field(default_factory=list)
    seconds: float = 0.0


def _job(src: Path, dst: Path, config: dict, mode: str) -> FileResult | str:
    """One file in a worker: its result, or the one-line reason it was skipped (exceptions of any kind:
    one bad file, or a bug it triggers, must not stop the others)."""
    try:
        return correct_file(src, dst, config, mode)
    except Exception as e:   # noqa: BLE001 - reported per file by the parent
        dst.unlink(missing_ok=True)
        text = " ".join(str(e).split()) or type(e).__name__
        if isinstance(e, OSError) and e.strerror:
            text = f"{e.strerror}"
        elif not isinstance(e, ValueError):
            text = f"{type(e).__name__}: {text}"
        return text if str(src) in text else f"{src}: {text}"


class Progress:
    """One self-rewriting line on a terminal: a bar of files done, frames, failures, elapsed time."""

    WIDTH = 30

    def __init__(self, total: int, stream: TextIO):
        self.total, self.stream, self.t0 = total, stream, time.monotonic()
        self.active = stream.isatty()

    def draw(self, s: Summary) -> None:
        if not self.active:
            return
        done = s.written + len(s.failed)
        fill = self.WIDTH * done // max(self.total, 1)
        line = (f"[{'#' * fill}{'.' * (self.WIDTH - fill)}] {done}/{self.total} files, {s.frames:,} frames, "
                f"{len(s.failed)} skipped, {time.monotonic() - self.t0:.0f} s")
        self.stream.write("\r\x1b[K" + line)
        self.stream.flush()

    def say(self, text: str) -> None:
        """A line that stays (a skipped file): above the bar on a terminal."""
        self.stream.write(("\r\x1b[K" if self.active else "") + text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.active:
            self.stream.write("\r\x1b[K")
            self.stream.flush()


def run(files: list[Path], outdir: Path, config: dict, mode: str, jobs: int | None = None,
        stream: TextIO = sys.stderr) -> Summary:
    """Correct `files` into `outdir` with `jobs` worker processes (default: one per core; 1 runs here,
    in this process). Returns the summary; the per-file lines and the bar went to `stream`."""
    outdir.mkdir(parents=True, exist_ok=True)
    targets = outputs(files, outdir)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(files) or 1))
    summary, progress, t0 = Summary(files=len(files)), Progress(len(files), stream), time.monotonic()

    def account(src: Path, result: FileResult | str) -> None:
        if isinstance(result, str):
            summary.failed.append((src, result))
            progress.say(f"physkel correct: skipped {result}")
        else:
            summary.written += 1
            summary.frames += result.frames
            summary.repaired += result.repaired
            summary.intervals += result.intervals or 0
        progress.draw(summary)

    progress.draw(summary)
    if jobs == 1:
        for src, dst in zip(files, targets):
            account(src, _job(src, dst, config, mode))
    else:
        with ProcessPoolExecutor(jobs, mp_context=_context()) as pool:
            # the largest first, so that no worker is left with a long file at the end
            order = sorted(zip(files, targets), key=lambda ft: -_size(ft[0]))
            pending = {}
            for src, dst in order:
                try:
                    pending[pool.submit(_job, src, dst, config, mode)] = (src, dst)
                except BrokenProcessPool:   # a worker died before every file was handed out
                    account(src, _died(src))
            while pending:
                done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for future in done:
                    src, dst = pending.pop(future)
                    try:
                        result = future.result()
                    except BrokenProcessPool:   # a worker died (killed, out of memory): the pool is gone
                        dst.unlink(missing_ok=True)
                        result = _died(src)
                    account(src, result)
                progress.draw(summary)
    progress.close()
    summary.seconds = time.monotonic() - t0
    return summary


def _died(src: Path) -> str:
    return f"{src}: not corrected, a worker process died (killed, or out of memory)"


def _context():
    """fork where there is one, with the readers and kernels imported here first, so that workers start
    at once instead of importing numba and loading the kernels each (2-3 s per worker on a busy 2-core
    machine); this process runs no threads of its own that fork could break. Else spawn."""
    if "fork" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    import physkel.drivers.files  # noqa: F401 - imported for the workers
    import physkel.dynamics.offline  # noqa: F401
    import physkel.dynamics.online  # noqa: F401
    import physkel.service.recording  # noqa: F401
    return multiprocessing.get_context("fork")


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def describe(s: Summary, mode: str, jobs: int) -> str:
    """The end line: files, frames and repairs, and how long it took."""
    repairs = (f"{s.intervals} repaired intervals ({s.repaired:,} joint-frames)" if mode == "offline"
               else f"{s.repaired:,} repaired joint-frames")
    skipped = f", {len(s.failed)} skipped (above)" if s.failed else ""
    return (f"corrected {s.written} of {s.files} files: {s.frames:,} frames, {repairs}{skipped}; "
            f"{s.seconds:.1f} s with {jobs} job{'s' if jobs != 1 else ''}")
