"""The online step's calls to its stages through native function pointers held by the body kernel, so that
compiling the step does not compile its stages again.

numba links the code of every compiled function a kernel calls into the caller's module and optimises and
generates machine code for the whole module again: the step (which calls every stage, and through them the
IK, jump_step, the occlusion stage, hybrid ABA, RNEA ...) took 2.1 s of LLVM over code compiled already, on
the first start's critical path, and could only begin once every stage was done (measure, 0.7 s, most of
it the occlusion stage, jump_step and the IK again). Called through a pointer,
the step's own module holds just its own code (0.1 s), and it can be compiled before, or beside, its
stages, since the table below gives their types without compiling them.

The pointer is the stage's native entry (numba's own calling convention, the one a direct call uses: a
status code, a return slot, an exception slot, the arguments), taken at run time from the stage compiled
or loaded from numba's cache in this process (`addresses`, which `online_state.allocate` stores in the
kernel's `stage_addr`): nothing process-specific is compiled into the step, so its cached code works in
every process. A call through a pointer per stage per frame costs a few nanoseconds.
"""
from __future__ import annotations

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic

_P, _TRK, _F8, _B1, _I8 = numba.float64[:, ::1], numba.uint8[::1], numba.float64, numba.boolean, numba.int64

# the stages of online_step called through a pointer (by the step; the occlusion stage by measure):
# name -> (argument types after the kernel, return type).
# A stage whose compiled return type differs is refused when its address is taken (`addresses`)
STAGES = {
    "sanitise": ((_P, _TRK), types.none),
    "restart": ((_F8,), _I8),
    "measure": ((_F8,), _B1),
    "occlusion": ((_F8,), types.none),      # called by measure
    "measured_torques": ((_B1,), types.none),
    "detect": ((_B1,), _B1),
    "attribute": ((_F8,), types.none),
    "point_repair": ((), _B1),
    "learn": ((_F8, _B1), types.none),
    "advance_modes": ((_F8,), types.none),
    "simulate": ((_F8, _B1), types.none),
    "blend": ((_F8,), types.none),
    "publish": ((_TRK,), types.none),
}
SLOT = {name: k for k, name in enumerate(STAGES)}      # the stage's row of the kernel's stage_addr


def _signature(name: str):
    from .online_state import kernel_type

    return (kernel_type(), *STAGES[name][0])


def addresses() -> np.ndarray:
    """The native entry of every stage in STAGES, compiled (or loaded from numba's cache) for its types in
    this process, by slot: what a kernel's stage_addr holds."""
    from . import online_step

    out = np.zeros(len(STAGES), np.int64)
    for name, k in SLOT.items():
        dispatcher = getattr(online_step, name)
        sig = _signature(name)
        dispatcher.compile(sig)
        cres = dispatcher.overloads[sig]
        if cres.signature.return_type != STAGES[name][1]:
            raise TypeError(f"stage_call: online_step.{name} returns {cres.signature.return_type}, "
                            f"STAGES says {STAGES[name][1]}")
        out[k] = cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name)
    return out


@intrinsic
def call(typingctx, stage, s, args):
    """stage(s, *args) through the native pointer in s.stage_addr (args a tuple; stage one of STAGES),
    raising what the stage raises."""
    if not isinstance(stage, types.Dispatcher) or stage.dispatcher.py_func.__name__ not in STAGES:
        raise TypingError(f"stage_call.call: {stage} is not a stage of STAGES")
    name = stage.dispatcher.py_func.__name__
    argtys, restype = STAGES[name]
    if not isinstance(args, types.BaseTuple) or tuple(args) != argtys:
        raise TypingError(f"stage_call.call: {name} takes {argtys} after the kernel, given {args}")
    slot = SLOT[name]

    def codegen(context, builder, sig, llargs):
        _, skern, tup = llargs
        stype = sig.args[1]
        # s.stage_addr[slot], read as structref's attribute access does
        struct = context.make_helper(builder, stype, skern)
        data_type = stype.get_data_type()
        data_pointer = builder.bitcast(context.nrt.meminfo_data(builder, struct.meminfo),
                                       context.get_value_type(data_type).as_pointer())
        data = context.make_helper(builder, data_type, ref=data_pointer)
        table = context.make_array(stype.field_dict["stage_addr"])(context, builder, data.stage_addr)
        address = builder.load(builder.gep(table.data, [context.get_constant(types.intp, slot)]))
        fnty = context.call_conv.get_function_type(restype, (stype, *argtys))
        fn = builder.inttoptr(address, fnty.as_pointer())
        values = [skern] + [builder.extract_value(tup, i) for i in range(len(argtys))]
        status, res = context.call_conv.call_function(builder, fn, restype, (stype, *argtys), values)
        with cgutils.if_unlikely(builder, status.is_error):
            context.call_conv.return_status_propagate(builder, status)
        return res
    return restype(stage, s, args), codegen
