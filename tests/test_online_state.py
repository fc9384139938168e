"""The body kernel's construction: its fields borrow the arrays `allocate` made (no reference counts of
their own), so the BodyKernel object must keep them alive, and an array of the wrong kind is refused
before any compiled code sees its address."""
import gc
import weakref

import numpy as np
import pytest

from physkel.dynamics.online_state import FIELDS, BodyKernel
from physkel.dynamics.warm import _calibrated


def test_the_kernel_keeps_its_arrays_alive_and_steps_as_before():
    pipe, frames = _calibrated("kinect_v2")
    twin, _ = _calibrated("kinect_v2")
    state = next(iter(pipe.bodies.values()))
    joints_out = weakref.ref(state.arrays["joints_out"])
    state.arrays = None     # the kernel is now the only holder of its arrays (but q_out)
    gc.collect()
    assert joints_out() is not None
    for f in frames:
        a, b = pipe.step(f).bodies[0], twin.step(f).bodies[0]
        assert np.array_equal(a.joints, b.joints)
        assert np.array_equal(a.state, b.state)
        assert np.isfinite(a.joints).all()
    twin_state = next(iter(twin.bodies.values()))
    assert np.array_equal(joints_out(), twin_state.arrays["joints_out"])
    assert np.abs(joints_out()).sum() > 0       # the kernel wrote into the very array allocate made


def test_a_field_of_the_wrong_kind_is_refused_by_name():
    pipe, _ = _calibrated("kinect_v2")
    arrays = dict(next(iter(pipe.bodies.values())).arrays)
    good = [arrays[f.name] for f in FIELDS]
    k = next(i for i, f in enumerate(FIELDS) if f.name == "q_out")
    for bad in (good[k].astype(np.float32), good[k][::2], good[k][None]):
        with pytest.raises(ValueError, match="field q_out"):
            BodyKernel(*good[:k], bad, *good[k + 1:])
    with pytest.raises(ValueError, match=f"{len(FIELDS)} arrays"):
        BodyKernel(*good[:-1])


def test_the_step_takes_the_kernel_by_its_address_and_borrows_it():
    """online_step.step takes a body kernel by its address (BodyKernel.address, its meminfo's, an int the
    step's entry unboxes in nanoseconds): it finds that kernel's state there (the outputs of the step the
    Pipeline runs), and it borrows it: the kernel's reference count is the same after every frame."""
    pipe, frames = _calibrated("kinect_v2")
    twin, _ = _calibrated("kinect_v2")
    state, other = next(iter(pipe.bodies.values())), next(iter(twin.bodies.values()))
    pipe.step(frames[0])
    twin.step(frames[0])
    assert state._address == state.kernel.address != other.kernel.address
    count = state.kernel._meminfo.refcount
    for f in frames[1:]:
        b = f.bodies[0]
        state._run(state.kernel.address, b.positions, b.state, f.t)        # the step alone, by address
        want = twin.step(f).bodies[0]
        assert np.array_equal(state.out[0], want.joints) and np.array_equal(state.out[2], want.state)
        assert state.kernel._meminfo.refcount == count
