"""Borrowed arrays (dynamics.borrowed): compiled code that reads the body kernel's fields emits no reference
counts for them; a counted array can never become a borrowed one; a body's arrays live exactly as long
as its kernel object (none freed while a step can run, none leaked after), with other bodies created,
stepped and collected around it; Python callers of the step's overloads (Borrowing) are checked and leak
no references."""
import gc
import re
import sys
import weakref

import numba
import numpy as np
import pytest
from numba.core.errors import NumbaError, TypingError
from numba.core.runtime import _nrt_python as _nrt
from numba.core.runtime import rtsys

from physkel.dynamics.borrowed import BorrowedArray, Borrowing, borrowed, plain
from physkel.dynamics import online_step as K
from physkel.dynamics.online_state import BodyKernelType, kernel_type
from physkel.dynamics.warm import _calibrated


@pytest.fixture
def nrt_stats():
    """numba's allocation counters (meminfos made and freed), on for the test."""
    numba.njit(lambda: 0)()        # the runtime set up first (its set-up resets the counters' switch)
    was = _nrt.memsys_stats_enabled()
    _nrt.memsys_enable_stats()
    yield
    if not was:
        _nrt.memsys_disable_stats()


def _call_sites(fn, sig) -> int:
    """NRT_incref / NRT_decref calls in a compiled function's code (with the helpers it links)."""
    fn.compile(sig)
    module = str(fn.overloads[sig].library._get_module_for_linking())
    return len(re.findall(r"call void @NRT_(?:incref|decref)\(", module))


def test_a_stage_over_borrowed_fields_emits_a_tenth_of_the_counts_of_plain_ones():
    kernel = kernel_type()
    P = kernel.field_dict["P"]
    assert isinstance(P, BorrowedArray) and P.plain == numba.float64[:, ::1] and P != P.plain
    # the same kernel type with plain (counted) fields: another type (a struct's key holds its fields)
    counted = BodyKernelType([(name, t.plain) for name, t in kernel.field_dict.items()])
    assert counted != kernel
    borrowed_sites = _call_sites(K.detect, (kernel, numba.boolean))
    plain_sites = _call_sites(K.detect, (counted, numba.boolean))
    assert plain_sites >= 20 and borrowed_sites * 5 <= plain_sites     # (21 + 23 against 1 + 3 here)


@numba.njit
def _store(s, a):
    s.P = a


@numba.njit
def _as_plain(a):
    return plain(a)


def test_a_counted_array_never_becomes_a_borrowed_one():
    with pytest.raises((NumbaError, TypingError), match="never borrowed"):
        _store.compile((kernel_type(), numba.float64[:, ::1]))
    # the other way is allowed: a borrowed array as a plain one
    _as_plain.compile((borrowed(numba.float64[::1]),))
    assert _as_plain.overloads[(borrowed(numba.float64[::1]),)].signature.return_type == numba.float64[::1]


@numba.njit
def _scale(a, b, k):
    for i in range(a.shape[0]):
        b[i] = k * a[i]
    return b


def test_borrowing_checks_its_arguments_and_leaks_nothing(nrt_stats):
    sig = (borrowed(numba.float64[::1]), borrowed(numba.float64[::1]), numba.float64)
    scale = Borrowing(_scale, sig)
    a, b = np.arange(4.0), np.zeros(4)
    before = sys.getrefcount(a), sys.getrefcount(b)
    stats = rtsys.get_allocation_stats()
    for _ in range(1000):
        out = scale(a, b, 2.0)
    del out
    gc.collect()
    after = rtsys.get_allocation_stats()
    assert (sys.getrefcount(a), sys.getrefcount(b)) == before
    assert after.mi_alloc - stats.mi_alloc == after.mi_free - stats.mi_free     # every meminfo released
    assert np.array_equal(b, 2.0 * a)
    assert scale(a, b, 3.0) is b            # a borrowed argument returned is the caller's own array
    assert list(_scale.overloads) == [sig]  # the one overload: no plain one compiled
    for bad in ((a.astype(np.float32), b, 1.0), (a[::2], b, 1.0), (a, b.view().reshape(2, 2), 1.0), (a, b, 1)):
        with pytest.raises(TypeError, match="_scale: argument"):
            scale(*bad)
    ro = b.view()
    ro.flags.writeable = False
    with pytest.raises(TypeError, match="argument 1"):
        scale(a, ro, 1.0)


def test_a_body_dropped_and_collected_while_another_steps(nrt_stats):
    pipe, frames = _calibrated("kinect_v2")
    twin, _ = _calibrated("kinect_v2")
    state = next(iter(pipe.bodies.values()))
    fields = [weakref.ref(a) for a in state.arrays.values()]
    state.arrays = None     # the kernel object is now what holds its arrays
    stats = rtsys.get_allocation_stats()
    for i, f in enumerate(frames):
        if i % 8 == 0:
            other, _ = _calibrated("kinect_v2")     # another body made, stepped, then dropped and collected
            other.step(f)
            del other
        gc.collect()
        assert all(r() is not None for r in fields)
        a, b = pipe.step(f).bodies[0], twin.step(f).bodies[0]
        assert np.array_equal(a.joints, b.joints) and np.array_equal(a.state, b.state)
        assert np.array_equal(a.orient, b.orient) and np.isfinite(a.joints).all()
    after = rtsys.get_allocation_stats()
    assert after.mi_alloc - stats.mi_alloc == after.mi_free - stats.mi_free     # the dropped kernels released
    del pipe, state
    gc.collect()
    assert all(r() is None for r in fields)     # and they go with it: none leaked


def test_a_borrowed_argument_is_never_returned_as_an_unowned_view():
    @numba.njit
    def tail(a):
        return a[1:]

    with pytest.raises(TypeError, match="may view a borrowed argument"):
        Borrowing(tail, (borrowed(numba.float64[::1]),))(np.arange(4.0))


def test_read_only_frames_run_through_calibration_and_the_step():
    from physkel.dynamics.frames import Body, Frame
    from physkel.dynamics.online import OnlineSettings, Pipeline
    from physkel.dynamics.warm import _person

    frames = _person("kinect_v2")
    pipe, twin = Pipeline(OnlineSettings(), "kinect_v2"), Pipeline(OnlineSettings(), "kinect_v2")
    for f in frames:
        b = f.bodies[0]
        P = np.frombuffer(np.ascontiguousarray(b.positions).tobytes(), np.float64).reshape(b.positions.shape)
        assert not P.flags.writeable
        got = pipe.step(Frame(f.t, (Body(b.id, P, b.state),))).bodies[0]
        want = twin.step(Frame(f.t, (Body(b.id, P.copy(), b.state),))).bodies[0]
        np.testing.assert_array_equal(got.joints, want.joints)
        np.testing.assert_array_equal(got.orient, want.orient)
