"""Every kernel compiled (the first run after an install) or loaded from numba's cache (every later run)
before real frames arrive, group by group, saying how far it is: a sensor thread must never stall on the
compiler mid-stream, and a first start that takes seconds must show what it is doing.

The online step's stages are compiled one group at a time for their exact argument types (so that the
step, compiled last, finds each of them ready), on the kernel of a synthetic person calibrated like a
real one; then a few frames of that person go through a Pipeline as a check that nothing is left to
compile. With jobs > 1 the heaviest group (forward dynamics: hybrid ABA and RNEA) is compiled at the
same time by a second process into the same cache, which this process then loads.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time
from typing import Callable

import numba
import numpy as np

from . import online_step as K
from .frames import TRACKED, Body, Frame
from .layouts import get_layout
from .model import Data, body_model

# progress(group number from 1, number of groups, group name, seconds it took or None when it starts)
Progress = Callable[[int, int, str, "float | None"], None]

_P, _TRK, _F8, _B1 = numba.float64[:, ::1], numba.uint8[::1], numba.float64, numba.boolean
# group -> the online step's stages in it, with their argument types after the body kernel, in the
# pipeline's order
STAGE_GROUPS = {
    "inverse kinematics": (("sanitise", (_P, _TRK)), ("restart", (_F8,)), ("measure", (_F8,))),
    "inverse dynamics": (("measured_torques", (_B1,)),),
    "detector": (("detect", (_B1,)), ("attribute", (_F8,)), ("point_repair", ()), ("learn", (_F8, _B1)),
                 ("advance_modes", (_F8,))),
    "forward dynamics": (("simulate", (_F8, _B1)),),
    "publishing": (("blend", (_F8,)), ("publish", (_TRK,))),
}
PARALLEL_GROUP = "forward dynamics"    # what a second process compiles when jobs > 1


def _person(layout: str, frames: int = 40) -> list[Frame]:
    """A synthetic person waving every joint a little, 2.5 m in front of the sensor, at 30 Hz."""
    from .kernels import placements

    lay = get_layout(layout)
    model = body_model(lay, 1.75, 70.0)
    data = Data(model)
    modelled = np.array(lay.modelled)
    out = []
    for i in range(frames):
        q = model.neutral()
        q[7:] += 0.2 * np.sin(i / 5.0)
        placements(model.parent, model.axis, model.E_tree, model.r_tree, q, data.E, data.r, data.oR, data.op)
        P = np.zeros((lay.n_joints, 3))
        for k in range(lay.n_joints):
            if modelled[k]:
                b = model.joint_body[k]
                P[k] = data.op[b] + data.oR[b] @ model.joint_offset[k]
        for k in np.flatnonzero(~modelled):
            P[k] = P[lay.parents[k]]
        out.append(Frame(i / 30.0, (Body(0, P + [0.0, 0.0, 2.5], np.full(lay.n_joints, TRACKED, np.uint8)),)))
    return out


def _compile_group(group: str, kernel) -> None:
    s = numba.typeof(kernel)
    for stage, args in STAGE_GROUPS[group]:
        getattr(K, stage).compile((s, *args))


def _calibrated(layout: str):
    """A Pipeline whose one body has just been calibrated (its kernel built), and the frames left."""
    from .online import OnlineSettings, Pipeline

    frames = _person(layout)
    settings = OnlineSettings()
    pipe = Pipeline(settings, layout)
    for f in frames[:settings.calibration]:
        pipe.step(f)
    return pipe, frames[settings.calibration:]


def _start_parallel(layout: str) -> subprocess.Popen | None:
    try:
        return subprocess.Popen([sys.executable, "-m", "physkel.dynamics.warm", layout, PARALLEL_GROUP],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    except OSError:
        return None          # then this process compiles it, as with jobs=1


def _cached(kernel, stages) -> bool:
    """Whether numba's cache holds every one of (stage, argument types after the kernel), fresh, for
    this kernel (from numba's own cache index: dispatchers offer no public question for it; any doubt
    answers False)."""
    s = numba.typeof(kernel)
    try:
        for stage, args in stages:
            dispatcher = getattr(K, stage)
            cache = dispatcher._cache
            key = cache._index_key((s, *args), dispatcher.targetctx.codegen())
            if key not in cache._cache_file._load_index():
                return False
        return True
    except Exception:       # noqa: BLE001 - another numba version: just compile here
        return False


def warm_up(progress: Progress | None = None, *, layout: str = "kinect_v2", online: bool = True,
            library: bool = True, jobs: int | None = None) -> float:
    """Compile or load the online pipeline's kernels (`online`) and those of dynamics.api (`library`),
    calling `progress` as each group starts and ends. With `jobs` > 1 (default: 2 where there are two
    cores or more), a first run compiles the forward dynamics in a second process meanwhile. Returns the
    seconds it took."""
    t0 = time.perf_counter()
    jobs = jobs if jobs is not None else min(2, os.cpu_count() or 1)
    n = (len(STAGE_GROUPS) + 2 if online else 0) + (1 if library else 0)
    done = 0

    def run(name: str, fn: Callable[[], object]):
        nonlocal done
        done += 1
        if progress:
            progress(done, n, name, None)
        t = time.perf_counter()
        result = fn()
        if progress:
            progress(done, n, name, time.perf_counter() - t)
        return result

    if online:
        pipe, frames = run("body model", lambda: _calibrated(layout))
        kernel = next(iter(pipe.bodies.values())).kernel
        # the step in the cache: it is loaded whole with the first frame, its stages need no loading
        ready = _cached(kernel, [("step", (_P, _TRK, _F8))])
        helper = None
        if jobs > 1 and not ready and not _cached(kernel, STAGE_GROUPS[PARALLEL_GROUP]):
            helper = _start_parallel(layout)
        # with a helper, its group comes last (its inverse dynamics, then, are loaded, not compiled again)
        order = [g for g in STAGE_GROUPS if helper is None or g not in (PARALLEL_GROUP, "inverse dynamics")]
        if helper is not None:
            order += ["inverse dynamics", PARALLEL_GROUP]
        try:
            for group in order:
                if ready:
                    run(group, lambda: None)
                elif group == PARALLEL_GROUP and helper is not None:
                    run(group, lambda: (helper.wait(), _compile_group(group, kernel)))
                else:
                    run(group, lambda: _compile_group(group, kernel))
        finally:        # interrupted (a stop signal during start-up): the helper goes too
            if helper is not None and helper.poll() is None:
                helper.kill()
                helper.wait()
        run("online step", lambda: [pipe.step(f) for f in frames])
    if library:
        from .api import warm_up as warm_api

        run("dynamics API", warm_api)
    return time.perf_counter() - t0


if __name__ == "__main__":      # the second process of warm_up(jobs=2): compile one group into the cache
    _pipe, _ = _calibrated(sys.argv[1])
    _compile_group(sys.argv[2], next(iter(_pipe.bodies.values())).kernel)
