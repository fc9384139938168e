"""The online step reaches its stages, and they the kernels of KERNELS, through the native pointers in the
kernel's stage_addr (dynamics.stage_call): no caller's compiled code holds its callees' (which is what
makes its first compile short), the pointers are this process's own entries, and a call of the wrong
types is refused when the caller is compiled, not run with a mismatched native signature."""
import numba
import numpy as np
import pytest
from numba.core.errors import TypingError

from physkel.dynamics import online_step as K
from physkel.dynamics import stage_call
from physkel.dynamics.online_state import kernel_type
from physkel.dynamics.stage_call import STEP
from physkel.dynamics.warm import _calibrated


def _defined(dispatcher, sig):
    """The functions defined in a compiled kernel's code: the module numba keeps to link it into callers
    (the same whether compiled here or loaded from the cache, where the library's own module is empty)."""
    module = dispatcher.overloads[sig].library._get_module_for_linking()
    return {f.name for f in module.functions if not f.is_declaration}


def test_the_step_holds_no_code_of_its_stages_nor_they_of_their_kernels_and_all_call_this_process_entries():
    pipe, frames = _calibrated("kinect_v2")
    published = [pipe.step(f).bodies[0].joints for f in frames]
    assert np.isfinite(published).all() and np.abs(np.diff(published, axis=0)).sum() > 0
    state = next(iter(pipe.bodies.values()))
    in_step = _defined(K.step, STEP)
    addresses = stage_call.addresses()
    assert np.array_equal(state.arrays["stage_addr"], addresses)
    assert len(set(addresses)) == len(stage_call.SLOT) == len(stage_call.STAGES) + len(stage_call.KERNELS)
    assert (addresses != 0).all()
    entries = {}
    for name in stage_call.SLOT:
        fn, fn_sig = stage_call.dispatcher(name), stage_call.signature(name)
        entries[name] = fn.overloads[fn_sig].fndesc.llvm_func_name
        assert entries[name] in _defined(fn, fn_sig)
    for name in stage_call.STAGES:
        assert entries[name] not in in_step, name
    assert len(in_step) < 10        # the step itself and its wrappers
    for name in stage_call.STAGES:      # no stage holds another's code, nor any kernel's of KERNELS
        held = _defined(getattr(K, name), stage_call.signature(name))
        assert not held & {e for other, e in entries.items() if other != name}, name


def test_a_stage_called_with_other_types_is_refused_when_compiling():
    @numba.njit
    def wrong(s):
        return stage_call.call(K.measure, s, (1,))      # measure takes a float time

    with pytest.raises(TypingError, match="measure takes"):
        wrong.compile((kernel_type(),))


def test_a_kernel_called_with_other_types_is_refused_when_compiling():
    from physkel.dynamics.kernels import rnea

    @numba.njit
    def wrong(s):
        return stage_call.call(rnea, s, (s.parent,))

    with pytest.raises(TypingError, match="rnea takes"):
        wrong.compile((kernel_type(),))
