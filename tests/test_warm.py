"""The warm-up before the first frame: every group reported as it starts and ends, in order, and after it
a real recording goes through the pipeline without numba compiling anything; the progress display: a
live line on a terminal, a line per compiled group otherwise."""
import io
import os
from pathlib import Path

import pytest

from numba.core import event

from physkel.drivers.files import read_recording
from physkel.dynamics import warm_up
from physkel.dynamics.online import OnlineSettings, Pipeline
from physkel.service.progress import KernelProgress

FIXTURE = Path(__file__).resolve().parent / "fixtures/labanotation/Ges03_drawlines_cut.csv"


class Compiles(event.Listener):
    def __init__(self):
        self.names = []

    def on_start(self, ev):
        self.names.append(str(ev.data.get("dispatcher")))

    def on_end(self, ev):
        pass


def test_warm_up_reports_each_group_and_leaves_nothing_to_compile():
    calls = []
    took = warm_up(lambda *a: calls.append(a), library=False, jobs=1)
    n = calls[0][1]
    assert n == 7 and len(calls) == 2 * n and took > 0
    for i in range(n):
        start, end = calls[2 * i], calls[2 * i + 1]
        assert start[0] == end[0] == i + 1 and start[2] == end[2] and start[1] == end[1] == n
        assert start[3] is None and end[3] >= 0.0
    names = [c[2] for c in calls[::2]]
    assert names[0] == "body model" and names[-1] == "online step"
    assert {"inverse kinematics", "inverse dynamics", "forward dynamics"} <= set(names)

    rec = read_recording(FIXTURE)
    listener = Compiles()
    with event.install_listener("numba:compile", listener):
        out = Pipeline(OnlineSettings(), rec.layout).run(rec)
    assert len(out) == len(rec.frames)
    assert listener.names == []


class Terminal(io.StringIO):
    def isatty(self):
        return True


def feed(progress, seconds):
    n = len(seconds)
    for i, s in enumerate(seconds, 1):
        progress(i, n, f"group{i}", None)
        progress(i, n, f"group{i}", s)


def test_progress_prints_only_compiled_groups_when_not_on_a_terminal():
    out = io.StringIO()
    feed(KernelProgress(stream=out), [0.1, 2.0, 0.0])
    assert out.getvalue().splitlines() == ["physkel: compiled kernels 2/3: group2 in 2.0 s"]


def test_progress_on_a_terminal_updates_one_line_and_says_when_it_compiled():
    out = Terminal()
    progress = KernelProgress(stream=out)
    progress.t0 -= 12.0          # as if the groups had taken 12 s
    feed(progress, [4.0, 8.0])
    text = out.getvalue()
    assert "\r\x1b[Kphyskel: preparing kernels [1/2] group1" in text
    assert "\r\x1b[Kphyskel: preparing kernels [2/2] group2" in text
    assert text.endswith("physkel: kernels compiled in 12.0 s (first run; cached from now on)\n")
    assert text.count("\n") == 1

    quick = Terminal()
    feed(KernelProgress(stream=quick), [0.0, 0.0])     # from the cache: the line is cleared, nothing stays
    assert quick.getvalue().endswith("\r\x1b[K") and "\n" not in quick.getvalue()


def test_the_step_is_first_for_the_first_process_then_both_take_the_parts_in_order(tmp_path):
    """The step calls its stages through pointers (dynamics.stage_call), so it waits for nothing and the
    first process takes it at once while the second takes the longest part; then each takes the next part
    whose dependencies are done (a part waiting for one is passed over), the check waits for every part,
    and once the second is gone, the first takes what it left."""
    from physkel.dynamics import warm

    step = warm.UNITS[0]
    assert step.name == "step" and step.after == () and step.main
    calibration = next(u for u in warm.UNITS if u.name == "calibration")
    assert set(calibration.after) == {u.name for u in warm.UNITS if not u.main}
    board = warm._Board(tmp_path)
    pending = list(warm.UNITS)
    assert warm._next(board, pending, main=False, orphans=False).name == "aba_hybrid"
    assert warm._next(board, pending, main=True, orphans=False).name == "step"
    assert warm._next(board, pending, main=True, orphans=False).name == "jumps"
    board.claim("limb_step")
    assert warm._next(board, pending, main=False, orphans=False).name == "orient_frame"
    # publish waits for orient_frame: the next part that waits for nothing is taken
    assert warm._next(board, pending, main=True, orphans=False).name == "measure"
    board.finish("orient_frame")
    assert warm._next(board, pending, main=False, orphans=False).name == "publish"
    for u in warm.UNITS:        # every part but the last done
        if not u.main and u.name != "orient_measured":
            board.claim(u.name)
            board.finish(u.name)
    board.finish("step")
    last = [u for u in warm.UNITS if u.name in ("orient_measured", "calibration")]
    assert warm._next(board, last, main=True, orphans=False).name == "orient_measured"
    assert warm._next(board, last, main=True, orphans=False) is None        # the check waits for it
    assert warm._next(board, last, main=False, orphans=False) is None       # and is the first's
    assert warm._next(board, last, main=True, orphans=True).name == "orient_measured"    # claimed, not done


def test_a_second_process_started_early_is_stopped_or_exits_when_the_kernels_are_cached():
    """`physkel serve` starts the warm-up's second process before it imports numba (service.cli); with
    every kernel in the cache, begin stops it and clears its folder, and on its own it exits having
    claimed nothing."""
    from physkel.dynamics import warm
    from physkel.service.cli import _warm_helper

    if (os.cpu_count() or 1) < 2:
        pytest.skip("one core: serve starts no second process")
    warm_up(library=False, jobs=1)       # everything in the cache
    folder, proc = _warm_helper()
    warming = warm.begin(jobs=2, helper=(folder, proc))
    assert warming.cached and warming.helper is None and warming.folder is None
    assert proc.poll() is not None and not folder.exists()

    folder, proc = _warm_helper()
    assert proc.wait(120) == 0
    assert list(folder.iterdir()) == []
    folder.rmdir()
