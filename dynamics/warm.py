"""Every kernel compiled (the first run after an install) or loaded from numba's cache (every later run)
before real frames arrive, group by group, saying how far it is: a sensor thread must never stall on the
compiler mid-stream, and a first start that takes seconds must show what it is doing.

The work is a list of units, each compiling a few kernels for their exact argument types, which follow
from the body kernel's type (dynamics.online_state.kernel_type), so nothing waits for a body to exist.
The online step calls its stages, and they the heavy kernels of other modules (hybrid ABA, RNEA, the IK
frame, the jump and occlusion tests), through pointers (dynamics.stage_call), so none of them waits for
another and none is compiled twice: the step comes first, in this process, the rest longest first, what
only the calibration needs among them. With jobs > 1 a second process, started at once, takes units from
the same list: each process claims the first unit whose dependencies are done (an exclusive file per unit
in a scratch folder) and compiles it into the shared cache, from which this process loads what the other
did. Then this process calibrates a synthetic person and steps it through a Pipeline: the check that
nothing is left to compile.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, NamedTuple

import numba
import numpy as np

from . import kernels
from . import online_step as K
from . import online_state, stage_call
from .frames import TRACKED, Body, Frame
from .layouts import get_layout
from .model import Data, body_model
from .orientation import orient_frame

# progress(group number from 1, number of groups, group name, seconds it took or None when it starts)
Progress = Callable[[int, int, str, "float | None"], None]

_P, _TRK, _F8, _B1 = stage_call._P, stage_call._TRK, numba.float64, numba.boolean
GROUPS = ("body model", "inverse kinematics", "inverse dynamics", "detector", "forward dynamics", "publishing",
          "online step")
POLL = 0.01     # s between looks at the other process's progress


class Unit(NamedTuple):
    name: str
    group: str
    after: tuple[str, ...]              # units whose kernels this one's call (and so must find compiled)
    compile: Callable[[str], object]    # given the layout
    main: bool = False                  # only the process that called warm_up may do it


def _fields(*names):
    """Argument types of a call passing these fields of the body kernel (a numba type: itself)."""
    fields = dict(online_state.kernel_type().field_dict)
    return tuple(fields[n] if isinstance(n, str) else n for n in names)


def _stages(*stages):
    """A unit's compile: these online_step stages for their argument types after the kernel."""
    s = online_state.kernel_type()

    def run(layout):
        for stage, args in stages:
            getattr(K, stage).compile((s, *args))
    return run


def _callee(name):
    """A unit's compile: a kernel that stages call through a pointer (dynamics.stage_call.KERNELS), for the
    types of its table."""
    def run(layout):
        stage_call.dispatcher(name).compile(stage_call.signature(name))
    return run


def _kernel(fn, *names):
    def run(layout):
        fn.compile(_fields(*names))
    return run


def _body_kernel(layout):
    online_state._new_body_kernel.compile((numba.int64[::1], numba.int64[:, ::1]))     # addresses, shapes


def _orient_measured(layout):
    """Orientation.measured (the calibration frames' orientations; the publish stage computes them
    afterwards), for the body kernel's field types as Orientation.measured calls it: it finds orient_frame and
    the IK's root frame compiled."""
    from .orientation import _orient_measured

    measured = _orient_measured()
    measured.dispatcher.compile(measured.sig)


def _placements(layout):
    """kernels.placements for the body kernel's field types, as calibration calls it (online.placements)."""
    from .online import placements

    kernels.placements.compile(placements().sig)


_M2, _V = numba.float64[:, ::1], numba.float64[::1]     # a 3x3 matrix, a quaternion: rows of C arrays


def _ik_parts(layout):
    """The IK's root frame (which Orientation.measured calls too) and its quaternion."""
    from .ik import _quat_from_rot, _root_frame

    _root_frame.compile(_fields("P", "ok", "pelvis") + (_M2, _M2))
    _quat_from_rot.compile((_M2, _V, _V))


# the parts of the online step and what only the calibration needs (the body kernel's constructor,
# Orientation.measured, kernels.placements), longest first (two processes take them in this order, so
# that both end together): the stages and the kernels they call through pointers (dynamics.stage_call)
# wait for nothing; what one links (the IK's root frame, the orientations' frame) comes before it. numba
# saves a function's cache index without a lock: two processes saving two overloads of one function at
# once could lose one. kernels._I_times has two, both compiled by the aba_hybrid unit, and the rnea unit
# needs the first of them (through _I_times_axes' general branch), so it comes after aba_hybrid and loads
# it; kernels.rnea's second (plain arrays, for rnea_checked) comes from dynamics.api's warm-up, in this
# process once the other is gone, so no two saves of one function overlap: keep it so
_PARTS = (
    Unit("aba_hybrid", "forward dynamics", (), _callee("aba_hybrid")),
    Unit("jumps", "inverse kinematics", (), _callee("jump_step")),
    Unit("limb_step", "inverse kinematics", (), _callee("limb_step")),
    # the bone orientations' frame, for publish's arrays (Orientation.measured's are of the same types)
    Unit("orient_frame", "publishing", (), _kernel(
        orient_frame, "orient_order", "lparent", "orient_ref", "orient_R", "joints_out", "orient_O", "orient",
        "orient")),
    Unit("publish", "publishing", ("orient_frame",), _stages(("publish", (_TRK,)))),
    Unit("measure", "inverse kinematics", (),
         _stages(("sanitise", (_P, _TRK)), ("restart", (_F8,)), ("measure", (_F8,)), ("occlusion", (_F8,)))),
    Unit("ik parts", "inverse kinematics", (), _ik_parts),
    Unit("ik_frame", "inverse kinematics", ("ik parts",), _callee("ik_frame")),
    Unit("detect", "detector", (), _stages(("detect", (_B1,)), ("attribute", (_F8,)))),
    Unit("measured_torques", "inverse dynamics", (), _stages(("measured_torques", (_B1,)))),
    Unit("learn", "detector", (), _stages(("learn", (_F8, _B1)), ("advance_modes", (_F8,)))),
    Unit("simulate", "forward dynamics", (), _stages(("simulate", (_F8, _B1)))),
    Unit("point_repair", "detector", (), _stages(("point_repair", ()))),
    Unit("rnea", "inverse dynamics", ("aba_hybrid",), _callee("rnea")),
    Unit("body kernel", "body model", (), _body_kernel),
    Unit("blend", "publishing", (), _stages(("blend", (_F8,)))),
    Unit("placements", "body model", (), _placements),
    Unit("orient_measured", "body model", ("ik parts", "orient_frame"), _orient_measured),
)
UNITS = (
    # the step first, here, where the check runs: it calls its stages through pointers
    # (dynamics.stage_call), so its compile needs none of them and compiles none again
    Unit("step", "online step", (), lambda layout: K.step.compile(stage_call.STEP),
         main=True),
) + _PARTS + (
    # the check's person calibrated (a few hundredths of a second once every kernel is there)
    Unit("calibration", "online step", tuple(u.name for u in _PARTS), lambda layout: _calibrated(layout), main=True),
)


def _person(layout: str, frames: int = 40) -> list[Frame]:
    """A synthetic person waving every joint a little, 2.5 m in front of the sensor, at 30 Hz."""
    from .online import placements

    lay = get_layout(layout)
    model = body_model(lay, 1.75, 70.0)
    data = Data(model)
    modelled = np.array(lay.modelled)
    out = []
    for i in range(frames):
        q = model.neutral()
        q[7:] += 0.2 * np.sin(i / 5.0)
        placements()(model.parent, model.axis, model.E_tree, model.r_tree, q, data.E, data.r, data.oR,
                           data.op)
        P = np.zeros((lay.n_joints, 3))
        for k in range(lay.n_joints):
            if modelled[k]:
                b = model.joint_body[k]
                P[k] = data.op[b] + data.oR[b] @ model.joint_offset[k]
        for k in np.flatnonzero(~modelled):
            P[k] = P[lay.parents[k]]
        out.append(Frame(i / 30.0, (Body(0, P + [0.0, 0.0, 2.5], np.full(lay.n_joints, TRACKED, np.uint8)),)))
    return out


def _calibrated(layout: str):
    """A Pipeline whose one body (a synthetic person) has just been calibrated, and the frames left."""
    from .online import OnlineSettings, Pipeline

    frames = _person(layout)
    settings = OnlineSettings()
    pipe = Pipeline(settings, layout)
    for f in frames[:settings.calibration]:
        pipe.step(f)
    return pipe, frames[settings.calibration:]


def _step_cached() -> bool:
    """Whether numba's cache holds the online step and every stage and kernel it calls through pointers
    (dynamics.stage_call), fresh, for the body kernel's type (from numba's own cache index: dispatchers
    offer no public question for it; any doubt answers False). What only the calibration needs (the body
    kernel's constructor, placements, Orientation.measured) is not asked: were it alone missing, the check's
    calibration would compile it, without progress shown."""
    try:
        wanted = [(K.step, stage_call.STEP)] + [
            (stage_call.dispatcher(name), stage_call.signature(name)) for name in stage_call.SLOT]
        for dispatcher, sig in wanted:
            cache = dispatcher._cache
            if cache._index_key(sig, dispatcher.targetctx.codegen()) not in cache._cache_file._load_index():
                return False
        return True
    except Exception:       # noqa: BLE001 - another numba version: just compile
        return False


class _Board:
    """Which units are claimed and done, shared by the processes as files in one folder (a claim is an
    exclusive create: exactly one process wins it)."""

    def __init__(self, folder: Path):
        self.folder = folder

    def claim(self, unit: str) -> bool:
        try:
            fd = os.open(self.folder / f"{unit}.claim", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return False
        os.write(fd, str(os.getpid()).encode())     # who compiles it
        os.close(fd)
        return True

    def claimed(self, unit: str) -> bool:
        return (self.folder / f"{unit}.claim").exists()

    def claimed_at(self, unit: str) -> float:
        """When (time.time()) the unit was claimed."""
        return (self.folder / f"{unit}.claim").stat().st_mtime

    def finish(self, unit: str) -> None:
        (self.folder / f"{unit}.done").touch()

    def done(self, unit: str) -> bool:
        return (self.folder / f"{unit}.done").exists()


def _next(board: _Board, pending: list[Unit], main: bool, orphans: bool) -> Unit | None:
    """The first pending unit whose dependencies are done that this process (`main`: the one that called
    warm_up) wins (or, with `orphans`, the other process being gone: one it claimed without finishing)."""
    for u in pending:
        if (main or not u.main) and all(board.done(a) for a in u.after) and \
                (board.claim(u.name) or (orphans and not board.done(u.name))):
            return u
    return None


def _work(layout: str, board: _Board, main: bool, on_start: Callable[[Unit], None] | None = None,
          on_done: Callable[[Unit], None] | None = None, alive: Callable[[], bool] = lambda: True) -> dict:
    """Compile units until every one is done, by this process or the other, while `alive()` says the
    other still runs (once it does not, `main` takes over the units it left, the second process stops);
    on_start(unit) before this process compiles one, on_done(unit) as each is seen done. `main` loads each
    unit the other did from the cache as it sees it done, between its own: the check needs them all here,
    and loaded at the end they were a third of a second with the other process idle. Returns what this
    process's units returned, by name."""
    pending = [u for u in UNITS if main or not u.main]
    results = {}
    while pending:
        other = alive()
        if not (main or other):
            break
        finished = [u for u in pending if board.done(u.name)]
        for u in finished:
            pending.remove(u)
            if main:
                u.compile(layout)       # found in the cache
            if on_done:
                on_done(u)
        unit = _next(board, pending, main, orphans=not other)
        if unit is not None:
            if on_start:
                on_start(unit)
            results[unit.name] = unit.compile(layout)
            board.finish(unit.name)
            pending.remove(unit)
            if on_done:
                on_done(unit)
        elif not finished:
            time.sleep(POLL)
    return results


def _start_helper(folder: Path) -> subprocess.Popen | None:
    try:
        return subprocess.Popen([sys.executable, "-m", "physkel.dynamics.warm", str(folder), str(os.getpid())],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return None          # then this process compiles everything, as with jobs=1


class WarmUp:
    """A warm-up begun (`begin`): on a first run with jobs > 1 the second process is already compiling,
    so a caller can open its sensor meanwhile and then `finish` it."""

    def __init__(self, jobs: int | None = None, online: bool = True,
                 helper: tuple[Path, subprocess.Popen] | None = None):
        self.t0 = time.perf_counter()
        jobs = jobs if jobs is not None else min(2, os.cpu_count() or 1)
        self.cached = not online or _step_cached()
        self.folder, self.helper = helper if helper is not None else (None, None)
        if self.cached or jobs < 2:
            self.cancel()       # a second process started already (see begin): nothing to do, or one core
            self.folder = self.helper = None
        if not self.cached and self.folder is None:
            self.folder = Path(tempfile.mkdtemp(prefix="physkel-warm-"))
            self.helper = _start_helper(self.folder) if jobs > 1 else None

    def cancel(self) -> None:
        """Stop the second process (if it still runs) and clear the board."""
        if self.helper is not None and self.helper.poll() is None:
            self.helper.kill()
            self.helper.wait()
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)

    def finish(self, progress: Progress | None = None, *, layout: str = "kinect_v2", online: bool = True,
               library: bool = True) -> float:
        """Compile or load the online pipeline's kernels (`online`) and those of dynamics.api (`library`),
        calling `progress` as each group starts and ends. Returns the seconds since `begin`."""
        n = (len(GROUPS) if online else 0) + (1 if library else 0)
        done = 0
        left = {g: sum(u.group == g for u in UNITS) for g in GROUPS}
        started: dict[str, list] = {}       # group -> [its number, when its first unit was claimed]
        board = _Board(self.folder) if self.folder is not None else None

        def start(group: str) -> None:
            nonlocal done
            if group not in started:
                done += 1
                started[group] = [done, time.time()]
                if progress:
                    progress(done, n, group, None)

        def end(group: str) -> None:
            i, t = started[group]
            if progress:
                progress(i, n, group, time.time() - t)

        def unit_done(unit: Unit) -> None:
            start(unit.group)       # said now if the other process did the group's first unit
            started[unit.group][1] = min(started[unit.group][1], board.claimed_at(unit.name))
            left[unit.group] -= 1
            if left[unit.group] == 0 and unit.group != GROUPS[-1]:      # the last one ends with the check
                end(unit.group)

        try:
            if online and self.cached:      # loaded: only the check is left
                for group in GROUPS[:-1]:
                    start(group)
                    end(group)
                start(GROUPS[-1])
                pipe, frames = _calibrated(layout)
            elif online:
                if self.helper is None:     # one process: group by group, each group's start said first
                    results = {}
                    for group in GROUPS:
                        start(group)
                        for u in UNITS:
                            if u.group == group and board.claim(u.name):
                                results[u.name] = u.compile(layout)
                                board.finish(u.name)
                                unit_done(u)
                else:
                    helper = self.helper
                    results = _work(layout, board, True, lambda u: start(u.group), unit_done,
                                    lambda: helper.poll() is None)
                pipe, frames = results["calibration"]
        finally:        # also when interrupted (a stop signal during start-up): the helper goes too. Once
            # every unit is done it is only exiting (a third of a second, numba's and the interpreter's
            # shutdown), which nobody needs to wait for
            self.cancel()
        if online:
            for f in frames:        # the check: the online step loaded whole, nothing compiled
                pipe.step(f)
            end(GROUPS[-1])
        if library:
            from .api import warm_up as warm_api

            start("dynamics API")
            warm_api()
            end("dynamics API")
        return time.perf_counter() - self.t0


def begin(jobs: int | None = None, online: bool = True,
          helper: tuple[Path, subprocess.Popen] | None = None) -> WarmUp:
    """Start a warm-up: with `jobs` > 1 (default: 2 where there are two cores or more) on a first run,
    the second process starts compiling the online kernels now (their types need no layout); `finish`
    it once the layout is known. `helper`: that second process started already on its board folder
    (`python -m physkel.dynamics.warm FOLDER PID`, as `physkel serve` does before it imports numba), taken
    over here, or stopped when nothing needs compiling."""
    return WarmUp(jobs, online, helper)


def warm_up(progress: Progress | None = None, *, layout: str = "kinect_v2", online: bool = True,
            library: bool = True, jobs: int | None = None) -> float:
    """begin(jobs, online).finish(progress, layout=..., online=..., library=...): compile or load every
    kernel, saying how far it is; returns the seconds it took."""
    return begin(jobs, online).finish(progress, layout=layout, online=online, library=library)


if __name__ == "__main__":      # the second process of a warm-up: take units until all are done
    # (or the process that started it is gone: a daemon stopped during its start-up exits at once), unless
    # the cache holds them (started before its parent could tell). Its units' types are the same for every
    # layout: it compiles them for kinect_v2's arrays.
    _folder, _parent = Path(sys.argv[1]), int(sys.argv[2])
    if not _step_cached():
        _work("kinect_v2", _Board(_folder), False, alive=lambda: os.getppid() == _parent)
    if os.getppid() != _parent:     # nobody else will clear the board
        shutil.rmtree(_folder, ignore_errors=True)
