"""The online step's calls to its stages, and the stages' calls to the large kernels of other modules (the
jump test, the occlusion test, the IK, RNEA, hybrid ABA), through native function pointers held by the
body kernel, so that compiling a caller does not compile its callees again.

numba links the code of every compiled function a kernel calls into the caller's module and optimises and
generates machine code for the whole module again: the step (which calls every stage, and through them the
IK, jump_step, the occlusion stage, hybrid ABA, RNEA ...) took 2.1 s of LLVM over code compiled already, on
the first start's critical path, and could only begin once every stage was done (measure, 0.7 s, most of
it the occlusion stage, jump_step and the IK again). Called through a pointer,
the step's own module holds just its own code (0.1 s), and it can be compiled before, or beside, its
stages, since the tables below give their types without compiling them. The same held for the stages
and the kernels they call (each linked and generated again where it was called: the IK in measure and in
point_repair, RNEA in measured_torques and in simulate, ... 1 s of LLVM in all): they are called through
pointers too, and a stage's compile no longer waits for them.

The pointer is the stage's native entry (numba's own calling convention, the one a direct call uses: a
status code, a return slot, an exception slot, the arguments), taken at run time from the stage compiled
or loaded from numba's cache in this process (`addresses`, which `online_state.allocate` stores in the
kernel's `stage_addr`): nothing process-specific is compiled into the step, so its cached code works in
every process. A call through a pointer per stage or kernel per frame costs a few nanoseconds (the
arguments are passed as a direct call passes them); a call per joint would not be cheap.
"""
from __future__ import annotations

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.core.errors import TypingError
from numba.extending import intrinsic

from .borrowed import borrowed

# the frame's positions and tracking states, borrowed from BodyState.step's arrays (dynamics.borrowed)
_P, _TRK = borrowed(numba.float64[:, ::1]), borrowed(numba.uint8[::1])
_F8, _B1, _I8 = numba.float64, numba.boolean, numba.int64
# online_step.step's argument types: the body kernel's address (online_state.BodyKernel.address), the
# frame's arrays, its time
STEP = (_I8, _P, _TRK, _F8)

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
# the kernels of other modules that stages call through a pointer: name -> (its module in dynamics, its
# argument types: a name is the type of that field of the body kernel, as the stages pass them; its
# return type). Another call of them (the offline code, the calibration) links them as usual
_VIEW = numba.float64[::1]      # a view of a field (a plain, counted array: dynamics.borrowed)
_VEC = borrowed(_VIEW)          # the configuration, velocity or torque vector they return (their argument)
_MODEL = ("parent", "axis", "E_tree", "r_tree", "I")
KERNELS = {
    "jump_step": ("jumps", (
        "P", "ok", _F8, "jump_nbr", "jump_w", "jump_len", "jump_hist", "jump_t", "jump_have", "jump_scale",
        "jump_run", "jump_e_last", "jump_rho", "jump_e", "jump_ray", "jump_thr", "jump_r2", "jump_lr2", "jump_gain",
        "jump_judged", "jumped", _F8, _F8, _F8), _B1),
    "limb_step": ("occlusion", (
        "limb_carrier", "limb_joint", "lparent", "bone_length", "P", "ok", "inferred", "joints_out", _F8, _F8, _F8,
        _F8, _F8, _F8, "occ_prev", "occ_prev2", "occ_nprev", "occ_cprev", "occ_frozen_n", "occ_shrunk_n",
        "occ_noise", "occ_speed", "occ_sh_mean", "occ_sh_var", "occ_sh_w", "occ_sh_fast", "occ_sh_fast_var",
        "occ_on", "occ_kind", "occ_t0",
        "occ_latched", "occ_quiet_n", "occ_was", "occ_mean", "occ_vel", "occ_last", "occ_tlast", "occ_seen",
        "occ_cov", "occ_var_o", "occ_var_s", "occ_mean_o", "occ_ring", "occ_ring_n", "occ_twin", "occ_twin_fit", "occl",
        "occl_quiet"), types.none),
    # q0 (q_out[:7]) and q_prev (a row of hist_q, or q_out) are views (plain arrays), q is q_m, dirs P,
    # use_dir no_use
    "ik_frame": ("ik", (
        "bone_joint", "bone_parent", "parent_frame", "a1", "a2", "d0", "arc", "pelvis", "joint_offset", "P", "ok",
        "P", "no_use", _VIEW, _VIEW, "q_m", "held", "Rb", "jp", "W3"), _VEC),
    "rnea": ("kernels", (*_MODEL[:2], "axis_index", *_MODEL[2:], "q_m", "v_m", "a_m", "g", "E", "r", "vb", "ab", "fb",
                         "h6", "tau"), _VEC),
    "aba_hybrid": ("kernels", (
        *_MODEL, "q_sim", "v_sim", "a_m", "tau2", "simb", "g", "E", "r", "vb", "c", "IA", "pA", "U", "dd", "u",
        "ab", "T", "h6", "qdd"), _VEC),
}
# each callee's row of the kernel's stage_addr: the stages, then the kernels
SLOT = {name: k for k, name in enumerate((*STAGES, *KERNELS))}


def signature(name: str) -> tuple:
    """The argument types a stage or kernel of the tables is compiled for (a stage's begin with the body
    kernel's type)."""
    from .online_state import kernel_type

    kernel = kernel_type()
    if name in STAGES:
        return (kernel, *STAGES[name][0])
    fields = kernel.field_dict
    return tuple(fields[a] if isinstance(a, str) else a for a in KERNELS[name][1])


def dispatcher(name: str):
    """The compiled function a name of the tables stands for."""
    import importlib

    return getattr(importlib.import_module(f"{__package__}.{_module(name)}"), name)


def _module(name: str) -> str:
    """The module of dynamics a name of the tables is defined in."""
    return "online_step" if name in STAGES else KERNELS[name][0]


def _return_type(name: str):
    return STAGES[name][1] if name in STAGES else KERNELS[name][2]


def addresses() -> np.ndarray:
    """The native entry of every stage and kernel of the tables, compiled (or loaded from numba's cache)
    for its types in this process, by slot: what a kernel's stage_addr holds."""
    out = np.zeros(len(SLOT), np.int64)
    for name, k in SLOT.items():
        fn, sig = dispatcher(name), signature(name)
        fn.compile(sig)
        cres = fn.overloads[sig]
        if cres.signature.return_type != _return_type(name):
            raise TypeError(f"stage_call: {fn.py_func.__module__}.{name} returns {cres.signature.return_type}, "
                            f"the table says {_return_type(name)}")
        out[k] = cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name)
    return out


def _named(fn) -> str | None:
    """The name in the tables of a dispatcher's type (None: not one of theirs)."""
    if not isinstance(fn, types.Dispatcher):
        return None
    py = fn.dispatcher.py_func
    name = py.__name__
    if name not in STAGES and name not in KERNELS:
        return None
    return name if py.__module__ == f"{__package__}.{_module(name)}" else None


@intrinsic
def call(typingctx, fn, s, args):
    """fn(s, *args) for a stage of STAGES, fn(*args) for a kernel of KERNELS, through the native pointer in
    s.stage_addr (args a tuple), raising what fn raises."""
    name = _named(fn)
    if name is None:
        raise TypingError(f"stage_call.call: {fn} is not a stage of STAGES nor a kernel of KERNELS")
    stage = name in STAGES
    argtys, restype = signature(name)[1:] if stage else signature(name), _return_type(name)
    if not isinstance(args, types.BaseTuple) or tuple(args) != argtys:
        raise TypingError(f"stage_call.call: {name} takes {argtys}{' after the kernel' if stage else ''}, "
                          f"given {args}")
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
        params = (stype, *argtys) if stage else argtys
        fnty = context.call_conv.get_function_type(restype, params)
        callee = builder.inttoptr(address, fnty.as_pointer())
        values = ([skern] if stage else []) + [builder.extract_value(tup, i) for i in range(len(argtys))]
        status, res = context.call_conv.call_function(builder, callee, restype, params, values)
        with cgutils.if_unlikely(builder, status.is_error):
            context.call_conv.return_status_propagate(builder, status)
        return res
    return restype(fn, s, args), codegen
