"""One tracked body's state for the online step, declared once: a table of named fields (shape in the
body's sizes, dtype) from which the numba StructRef type, the allocation and the compiled step's access
(`s.<name>`) all follow. Nothing is passed by position, so no two buffers can be swapped by a miscount.

The sizes: J layout joints, nq/nv configuration/velocity dimensions, nb bodies of the model, `bones`
modelled bones (two bodies each), `pelvis` joints fixing the root's frame, `pairs` left/right leg joint
pairs, `ext` joints outside the dynamic model (hand tips, thumbs), `window` the capacity of a rolling
window, `cfg` the settings vector.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import numba
import numpy as np
from numba import njit
from llvmlite import ir
from numba.core import types
from numba.core.errors import TypingError
from numba.core.imputils import impl_ret_borrowed
from numba.experimental import structref
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array

from .borrowed import BorrowedArray
from .numba_cache import configure
from .occlusion import RING
from .stage_call import SLOT, addresses

configure()

F8, F4, I8, U1, B1 = np.float64, np.float32, np.int64, np.uint8, np.bool_

# roles: what the caller gives (the model, its plan, the settings) and what starts at zero unless an
# initial value is given (state kept between frames, scratch overwritten within one)
GIVEN, STATE, SCRATCH = "given", "state", "scratch"


class Field(NamedTuple):
    name: str
    shape: tuple        # each entry a size name (see the module docstring) or a number
    dtype: type
    role: str
    doc: str


FIELDS = (
    # the model (dynamics.model) and its IK plan (dynamics.ik)
    Field("parent", ("nb",), I8, GIVEN, "parent body of each body (-1: the world)"),
    Field("axis", ("nb", 3), F8, GIVEN, "revolute axis of each body's joint"),
    Field("axis_index", ("nb", 2), I8, GIVEN, "the coordinate axes a body turns about, its mass lies on (-1: none)"),
    Field("E_tree", ("nb", 3, 3), F8, GIVEN, "fixed rotation parent -> joint frame"),
    Field("r_tree", ("nb", 3), F8, GIVEN, "fixed offset of the joint in the parent"),
    Field("I", ("nb", 6, 6), F8, GIVEN, "spatial inertia of each body"),
    Field("joint_body", ("J",), I8, GIVEN, "body carrying each layout joint"),
    Field("joint_offset", ("J", 3), F8, GIVEN, "position of each joint in its body"),
    Field("bone_length", ("J",), F8, GIVEN, "calibrated length of the bone ending at each joint (|joint_offset|)"),
    Field("bone_joint", ("bones",), I8, GIVEN, "the joint each bone ends at, in model order"),
    Field("bone_parent", ("bones",), I8, GIVEN, "the joint each bone starts at"),
    Field("parent_frame", ("bones",), I8, GIVEN, "row of Rb holding the frame the bone hangs from"),
    Field("a1", ("bones", 3), F8, GIVEN, "first axis of each bone"),
    Field("a2", ("bones", 3), F8, GIVEN, "second axis of each bone"),
    Field("d0", ("bones", 3), F8, GIVEN, "rest direction of each bone"),
    Field("arc", ("bones", 8), F8, GIVEN, "constants of each bone's second angle, its z-axis flag (dynamics.ik._arcs)"),
    Field("pelvis", ("pelvis",), I8, GIVEN, "root, then the joints that fix its frame"),
    # the layout's tree, for detection and attribution (dynamics.detector)
    Field("lparent", ("J",), I8, GIVEN, "parent joint of each layout joint (-1: the root)"),
    Field("subtree", ("J", "J"), B1, GIVEN, "subtree[j, k]: k is j or below it"),
    Field("depth", ("J",), I8, GIVEN, "joints from the root"),
    Field("modelled", ("J",), B1, GIVEN, "the joint ends a modelled bone (or is the root)"),
    Field("swap_pairs", ("pairs", 2), I8, GIVEN, "left/right leg joint pairs, knees first"),
    Field("hips", (2,), I8, GIVEN, "left and right hip joints (dynamics.swaps)"),
    # joints outside the dynamic model, constrained to the hand (dynamics.extremities)
    Field("ext_joint", ("ext",), I8, GIVEN, "the joint"),
    Field("ext_anchor", ("ext",), I8, GIVEN, "its layout parent"),
    Field("ext_hand", ("ext",), I8, GIVEN, "the hand it belongs to"),
    Field("ext_length", ("ext",), F8, GIVEN, "its calibrated distance from the anchor (NaN: unknown)"),
    # the bone orientations' plan (dynamics.orientation)
    Field("orient_order", ("order",), I8, GIVEN, "joints in the order their orientations are computed"),
    Field("orient_ref", ("J", 3, 3), F8, GIVEN, "reference frame of each bone in its parent bone's frame"),
    # the limbs judged for occlusion (dynamics.occlusion)
    Field("limb_carrier", (4,), I8, GIVEN, "shoulder or hip carrying each limb"),
    Field("limb_joint", (4, 3), I8, GIVEN, "the modelled joints below it (-1: none)"),
    # settings
    Field("cfg", ("cfg",), F8, GIVEN, "settings vector, indices C_* of online_step"),
    Field("g", (3,), F8, GIVEN, "gravity in the sensor frame"),
    Field("floor", ("2J",), F8, GIVEN, "lowest thresholds: torque [:J], acceleration [J:]"),
    # how the step reaches its stages, and they their kernels (dynamics.stage_call), filled by allocate
    Field("stage_addr", (len(SLOT),), I8, GIVEN, "native entry of each stage and kernel, by stage_call.SLOT"),
    # the measurement: the last three IK solutions and their causal derivatives
    Field("hist_t", (3,), F8, STATE, "times of the frames in the history"),
    Field("hist_q", (3, "nq"), F8, STATE, "their IK solutions"),
    Field("S2", (2, "nv"), F8, STATE, "slopes between consecutive history frames"),
    Field("H2", (2,), F8, STATE, "their time steps"),
    Field("S2_t", (2,), F8, STATE, "the times of the frames S2[1] is the slope between"),
    Field("q_m", ("nq",), F8, STATE, "measured configuration"),
    Field("v_m", ("nv",), F8, STATE, "measured velocity"),
    Field("a_m", ("nv",), F8, STATE, "measured acceleration"),
    Field("held", ("J",), B1, SCRATCH, "IK held the joint's coordinates for lack of data"),
    Field("ok", ("J",), B1, SCRATCH, "the joint's input is usable"),
    Field("inferred", ("J",), B1, SCRATCH, "the sensor calls the joint inferred"),
    Field("P", ("J", 3), F8, SCRATCH, "the input, zero where unusable, legs un-swapped"),
    # the detector's rolling windows, per joint (ring buffers with running sums)
    Field("win_t", ("J", "window"), F8, STATE, "times"),
    Field("win_n", ("J", "window"), F8, STATE, "torque norms"),
    Field("win_a", ("J", "window"), F8, STATE, "acceleration norms"),
    Field("win_head", ("J",), I8, STATE, "next slot"),
    Field("win_count", ("J",), I8, STATE, "entries"),
    Field("win_sums", ("J", 4), F8, STATE, "sum n, sum n^2, sum a, sum a^2"),
    # leg swaps: the previous frame as measured and the two hypotheses' scores (dynamics.swaps)
    Field("swap_prev", ("J", 3), F8, STATE, "previous frame's input, as measured"),
    Field("swap_prev_ok", ("J",), B1, STATE, "its usable joints"),
    Field("swap_D", (2,), F8, STATE, "best sequence scores ending as measured / exchanged"),
    # the extremities' constraint state (dynamics.extremities)
    Field("ext_ref", ("ext", 3), F8, STATE, "expected offset from the anchor"),
    Field("ext_have", ("ext",), B1, STATE, "an expected offset exists"),
    Field("ext_spread", ("ext",), F8, STATE, "running mean residual, expressed at extremities.Z_REF"),
    Field("ext_stable", ("ext",), I8, STATE, "frames the rejected offset has stayed put"),
    Field("ext_last", ("ext", 3), F8, STATE, "the last rejected offset"),
    # jumps: the accepted positions of the last two frames, the running noise scales (dynamics.jumps)
    Field("jump_nbr", ("J", 4), I8, GIVEN, "modelled neighbours of each joint (-1 padded)"),
    Field("jump_w", ("J", 4), F8, GIVEN, "their interpolation weights"),
    Field("jump_len", ("J", 4), F8, GIVEN, "the calibrated bone lengths to them"),
    Field("jump_hist", (4, "J", 3), F8, STATE, "accepted positions of the last two frames, the filtered "
          "position and velocity at the one before"),
    Field("jump_t", (2,), F8, STATE, "their times"),
    Field("jump_have", ("J",), I8, STATE, "frames of history per joint (0-3)"),
    Field("jump_scale", ("J", 4), F8, STATE, "running per-axis noise scale squared at the reference depth, "
          "of its bones' length changes (along the bone of a joint on one bone), of its own departure and of "
          "its neighbours'"),
    Field("jump_swp", ("J",), B1, STATE, "the legs' un-swapping of the last frame"),
    Field("jump_run", ("J",), I8, STATE, "frames in a row the joint was blamed for a jump"),
    Field("jump_e_last", ("J", 6), F8, STATE, "departure and measurement at the joint's last blamed frame"),
    Field("jump_rho", ("J", 3), F8, SCRATCH, "departure from the predicted position"),
    Field("jump_e", ("J", 3), F8, SCRATCH, "departure from the neighbours' interpolation"),
    Field("jump_ray", ("J", 3), F8, SCRATCH, "unit ray from the sensor"),
    Field("jump_thr", ("J", 2), F8, SCRATCH, "thresholds along and across the ray, squared"),
    Field("jump_r2", ("J",), F8, SCRATCH, "normalised residual energy"),
    Field("jump_lr2", ("J", 5), F8, SCRATCH, "the part of it from its bones' lengthening: the sum, then per neighbour"),
    Field("jump_gain", ("J",), F8, SCRATCH, "what taking the joint out explains"),
    Field("jump_judged", ("J",), B1, SCRATCH, "judged for a jump this frame"),
    Field("jumped", ("J",), B1, SCRATCH, "put back where its neighbours' motion takes it this frame"),
    Field("len_ref", ("J",), F8, STATE, "running mean measured length of the bone ending at each joint"),
    Field("len_spread", ("J",), F8, STATE, "running mean square of its departures from that"),
    Field("point_run", ("J",), I8, STATE, "frames in a row the joint has been blamed while it had data"),
    Field("point_t0", ("J",), F8, STATE, "when that run began"),
    # occluded limbs: their evidence and the prediction of a hidden limb (dynamics.occlusion)
    Field("occ_prev", (4, 3, 3), F8, STATE, "last frame's offsets of each limb's joints from its carrier"),
    Field("occ_prev2", (4, 3, 3), F8, STATE, "the frame before's"),
    Field("occ_nprev", (4,), I8, STATE, "how many of those are set"),
    Field("occ_cprev", (4, 3), F8, STATE, "last frame's carrier position"),
    Field("occ_frozen_n", (4,), I8, STATE, "frames in a row the limb has stayed frozen on its carrier"),
    Field("occ_shrunk_n", (4,), I8, STATE, "frames in a row its distal bones have measured shrunk"),
    Field("occ_noise", (4,), F8, STATE, "running mean size of the offsets' second differences (m)"),
    Field("occ_speed", (4,), F8, STATE, "running mean relative motion per frame (m)"),
    Field("occ_sh_mean", (4, 3), F8, STATE, "running mean share each limb bone measures short (from zero)"),
    Field("occ_sh_var", (4, 3), F8, STATE, "running mean of its square (from zero)"),
    Field("occ_sh_w", (4,), F8, STATE, "the weight those running means hold (their correction for a start at zero)"),
    Field("occ_sh_fast", (4,), F8, STATE, "short running mean of each limb's combined shrink"),
    Field("occ_sh_fast_var", (4,), F8, STATE, "running mean of its square on trusted frames (from zero)"),
    Field("occ_on", (4,), B1, STATE, "the limb is occluded"),
    Field("occ_kind", (4,), I8, STATE, "1: frozen, 2: shrunk"),
    Field("occ_t0", (4,), F8, STATE, "when its occlusion began"),
    Field("occ_latched", (4,), B1, STATE, "past the horizon: followed until the evidence clears"),
    Field("occ_quiet_n", (4,), I8, STATE, "frames left in which its snap back is not held against"),
    Field("occ_tprev", (1,), F8, STATE, "time of the last frame judged"),
    Field("occ_was", (4,), B1, STATE, "the limb was occluded last frame (its published joints predicted)"),
    Field("occ_mean", (4, 3, 3), F8, STATE, "running mean of each limb joint's offset from its carrier"),
    Field("occ_vel", (4, 3, 3), F8, STATE, "its running velocity"),
    Field("occ_last", (4, 3, 3), F8, STATE, "its last trusted value"),
    Field("occ_tlast", (4,), F8, STATE, "when that was"),
    Field("occ_seen", (4,), B1, STATE, "a trusted offset was seen"),
    Field("occ_cov", (4, 3, 3), F8, STATE, "running covariance of each offset with the other limb's"),
    Field("occ_var_o", (4, 3, 3), F8, STATE, "running variance of the other limb's offset"),
    Field("occ_var_s", (4, 3, 3), F8, STATE, "running variance of its own"),
    Field("occ_mean_o", (4, 3, 3), F8, STATE, "running mean of the other limb's offset"),
    Field("occ_ring", (RING, 4, 9), F8, STATE, "each limb's published offsets from its carrier in the body's axes, "
          "the last occlusion.RING frames (joint m's coordinate j at 3 m + j)"),
    Field("occ_ring_n", (2,), I8, STATE, "the ring's next slot, and how many frames it holds"),
    Field("occ_twin", (4, 2, 9), F8, STATE, "the other limb's mirror image fitted at an occlusion's onset: its "
          "constant, its residual at the last trusted frame"),
    Field("occ_twin_fit", (4, 2), F8, STATE, "that fit's lag (frames) and share of the limb's variance explained"),
    Field("occl", ("J",), U1, SCRATCH, "in an occluded limb this frame: 1 predicted, 2 pushed back out"),
    Field("occl_quiet", ("J",), B1, SCRATCH, "in a limb just released"),
    # the repair state machine and its simulation
    Field("mode", ("J",), I8, STATE, "FOLLOW / SIM / BLEND per joint"),
    Field("sim_t0", ("J",), F8, STATE, "when the joint's simulation started"),
    Field("blend_t0", ("J",), F8, STATE, "when its blend started"),
    Field("ok_streak", ("J",), I8, STATE, "valid frames in a row while simulated"),
    Field("q_sim", ("nq",), F8, STATE, "simulated configuration"),
    Field("v_sim", ("nv",), F8, STATE, "simulated velocity"),
    Field("tau_start", ("nv",), F8, STATE, "torques when the simulation started"),
    Field("tau_last", ("nv",), F8, STATE, "last valid torques"),
    Field("qmin", ("nq",), F8, STATE, "lowest valid coordinate seen"),
    Field("qmax", ("nq",), F8, STATE, "highest valid coordinate seen"),
    Field("qseen", ("nq",), B1, STATE, "a valid coordinate was seen"),
    # what is published
    Field("q_out", ("nq",), F8, STATE, "published configuration"),
    Field("joints_out", ("J", 3), F8, STATE, "published joint positions"),
    Field("prev_joints", ("J", 3), F8, STATE, "the previous frame's model joints (forward kinematics of q_out)"),
    Field("residual", ("J", 3), F8, STATE, "last trusted measurement minus the model's joint, in its body's frame"),
    Field("res_have", ("J",), B1, STATE, "a residual was measured"),
    Field("state_out", ("J",), U1, STATE, "published joint states (dynamics.frames VALID ... HELD)"),
    Field("torque_out", ("J",), F8, STATE, "published torque norms (extremities: constraint residuals, m)"),
    Field("threshold_out", ("J",), F8, STATE, "torque threshold each joint was judged against (0: not judged)"),
    Field("cause_out", ("J",), U1, STATE, "published cause bits (dynamics.frames CAUSE_*)"),
    Field("why", ("J",), U1, STATE, "cause bits of each joint's current repair"),
    Field("joints32", ("J", 3), F4, STATE, "joints_out as published (float32)"),
    Field("raw32", ("J", 3), F4, STATE, "the frame's input as published (float32, NaN and all)"),
    Field("torque32", ("J",), F4, STATE, "torque_out as published (float32)"),
    Field("threshold32", ("J",), F4, STATE, "threshold_out as published (float32)"),
    Field("orient", ("J", 4), F8, STATE, "published bone orientations (unit quaternions xyzw)"),
    Field("orient32", ("J", 4), F4, STATE, "orient as published (float32)"),
    Field("q32", ("nq",), F4, STATE, "q_out as published (float32)"),
    Field("orient_R", (3, 3), F8, STATE, "the published root rotation"),
    Field("counters", (2,), I8, STATE, "frames in the history, frames processed"),
    # kernel scratch (dynamics.kernels, dynamics.ik)
    Field("E", ("nb", 3, 3), F8, SCRATCH, "Xup rotations"),
    Field("r", ("nb", 3), F8, SCRATCH, "Xup translations"),
    Field("vb", ("nb", 6), F8, SCRATCH, "body velocities"),
    Field("ab", ("nb", 6), F8, SCRATCH, "body accelerations"),
    Field("fb", ("nb", 6), F8, SCRATCH, "body forces"),
    Field("c", ("nb", 6), F8, SCRATCH, "velocity-product accelerations"),
    Field("IA", ("nb", 6, 6), F8, SCRATCH, "articulated inertias"),
    Field("pA", ("nb", 6), F8, SCRATCH, "articulated bias forces"),
    Field("U", ("nb", 6), F8, SCRATCH, "IA S"),
    Field("dd", ("nb",), F8, SCRATCH, "S^T IA S"),
    Field("u", ("nb",), F8, SCRATCH, "tau - S^T pA"),
    Field("T", (6, 6), F8, SCRATCH, "congruence transform"),
    Field("h6", (6,), F8, SCRATCH, "spatial vector"),
    Field("tau", ("nv",), F8, SCRATCH, "torques of the measurement"),
    Field("tau2", ("nv",), F8, SCRATCH, "torques driving the simulation"),
    Field("qdd", ("nv",), F8, SCRATCH, "accelerations of the simulation"),
    Field("q_E", ("nq",), F8, SCRATCH, "the configuration E and r were last computed at"),
    Field("oR", ("nb", 3, 3), F8, SCRATCH, "body orientations in the world"),
    Field("op", ("nb", 3), F8, SCRATCH, "body origins in the world"),
    Field("Rb", ("bones+1", 3, 3), F8, SCRATCH, "IK bone frames in the world (row 0: the root)"),
    Field("jp", ("J", 3), F8, SCRATCH, "joints reconstructed by IK"),
    Field("W3", (3, 3, 3), F8, SCRATCH, "IK rotations"),
    Field("orient_O", ("J", 3, 3), F8, SCRATCH, "bone orientation frames"),
    Field("simb", ("nb",), B1, SCRATCH, "bodies simulated (hybrid ABA)"),
    Field("flag", ("J",), B1, SCRATCH, "torque over its threshold"),
    Field("anom", ("J",), B1, SCRATCH, "acceleration over its threshold"),
    Field("cause", ("J",), B1, SCRATCH, "blamed for a flag"),
    Field("rep", ("J",), B1, SCRATCH, "to be repaired"),
    Field("stretched", ("J",), B1, SCRATCH, "measured off its bone's length"),
    Field("lengthened", ("J",), B1, SCRATCH, "stretched longer than its bone (else shorter)"),
    Field("subst", ("J",), B1, SCRATCH, "its measurement was put back where its neighbours' motion takes it"),
    Field("pointed", ("J",), B1, SCRATCH, "its measurement is dropped this frame (a point repair)"),
    Field("trusted", ("J",), B1, SCRATCH, "the published joint follows its measurement"),
    Field("swp", ("J",), B1, SCRATCH, "leg un-swapped this frame"),
    Field("no_use", ("J",), B1, SCRATCH, "all False: IK takes no directions"),
    Field("norms", ("4J",), F8, SCRATCH, "torque, acceleration norms; both as the window takes them"),
)
NAMES = tuple(f.name for f in FIELDS)


@structref.register
class BodyKernelType(types.StructRef):
    """numba type of one body's online state."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class BodyKernel(structref.StructRefProxy):
    """One body's online state in a single object: a frame's call crosses from Python into the kernel
    with a handful of arguments instead of one per array (each costs about 60 ns). Build it with
    `allocate`.

    The kernel's fields borrow the arrays (no reference counts of their own, dynamics.borrowed): this
    object holds them, and it is the only way to the kernel, so they live as long as anything can use
    them. `address` is the kernel's own address (its meminfo), which the online step takes instead of
    this object (online_step.step: an int is unboxed in a few nanoseconds, this object's meminfo in about
    100); it is valid while this object lives."""

    __slots__ = ("_arrays", "address")

    def __new__(cls, *arrays):
        if len(arrays) != len(FIELDS):
            raise ValueError(f"online state: {len(FIELDS)} arrays expected, got {len(arrays)}")
        shapes = np.zeros((len(FIELDS), 3), np.int64)
        addresses = np.zeros(len(FIELDS), np.int64)
        for k, (f, a) in enumerate(zip(FIELDS, arrays)):
            if not (isinstance(a, np.ndarray) and a.dtype == f.dtype and a.ndim == len(f.shape)
                    and a.flags.c_contiguous):
                raise ValueError(f"online state: field {f.name} must be a C-contiguous {len(f.shape)}-d "
                                 f"{f.dtype.__name__} array")
            shapes[k, :a.ndim] = a.shape
            addresses[k] = a.__array_interface__["data"][0]
        kernel, address = _new_body_kernel(addresses, shapes)
        kernel._arrays = arrays
        kernel.address = address
        return kernel


structref.define_boxing(BodyKernelType, BodyKernel)


@intrinsic
def _borrowing_kernel(typingctx, addresses, shapes):
    """A kernel_type() struct whose field k is the C-contiguous array at addresses[k] of shape
    shapes[k, :ndim], built in straight-line LLVM code. numba's own constructor (structref.define_proxy)
    types and lowers one attribute store per field and takes the arrays as arguments, whose unboxing
    alone is seconds of compiling for 174 fields; this compiles in a fraction of a second. The fields
    hold no reference (a null meminfo) and are of a type numba never counts (dynamics.borrowed): their
    owner keeps them alive (BodyKernel)."""
    inst = kernel_type()

    def codegen(context, builder, sig, args):
        # allocated as structref.new does, but with no destructor: the fields hold nothing to release
        data_type = inst.get_data_type()
        alloc_type = context.data_model_manager[data_type].get_value_type()
        meminfo = context.nrt.meminfo_alloc(
            builder, context.get_constant(types.uintp, context.get_abi_sizeof(alloc_type)))
        data_pointer = builder.bitcast(context.nrt.meminfo_data(builder, meminfo), alloc_type.as_pointer())
        data = context.make_helper(builder, data_type, ref=data_pointer)
        address = context.make_array(sig.args[0])(context, builder, args[0]).data
        shape = context.make_array(sig.args[1])(context, builder, args[1]).data
        for k, (name, typ) in enumerate(inst.field_dict.items()):
            dims = [builder.load(builder.gep(shape, [context.get_constant(types.intp, 3 * k + d)]))
                    for d in range(typ.ndim)]
            itemsize = context.get_abi_sizeof(context.get_data_type(typ.dtype))
            strides = [context.get_constant(types.intp, itemsize)]
            for d in range(typ.ndim - 1, 0, -1):
                strides.insert(0, builder.mul(strides[0], dims[d]))
            pointer = builder.inttoptr(builder.load(builder.gep(address, [context.get_constant(types.intp, k)])),
                                       context.get_data_type(typ.dtype).as_pointer())
            array = context.make_array(typ)(context, builder)
            populate_array(array, data=pointer, shape=dims, strides=strides,
                           itemsize=context.get_constant(types.intp, itemsize), meminfo=None)
            setattr(data, name, array._getvalue())
        struct = context.make_helper(builder, inst)
        struct.meminfo = meminfo
        return struct._getvalue()
    return inst(addresses, shapes), codegen


# unoptimised: it runs once per body, and LLVM's scheduler at full optimisation takes a second over its
# one long block of stores
@njit(cache=True, _dbg_optnone=True)
def _new_body_kernel(addresses, shapes):
    kernel = _borrowing_kernel(addresses, shapes)
    return kernel, _address(kernel)


@intrinsic
def _address(typingctx, kernel):
    """The address of a body kernel's meminfo, as an integer (what kernel_at takes)."""
    if kernel != kernel_type():
        raise TypingError(f"online_state._address: {kernel} is not the body kernel")

    def codegen(context, builder, sig, args):
        return builder.ptrtoint(context.make_helper(builder, kernel, args[0]).meminfo, ir.IntType(64))
    return types.int64(kernel), codegen


@intrinsic
def kernel_at(typingctx, address):
    """The body kernel at `address` (BodyKernel.address), borrowed: the step's way in from Python. The
    caller keeps the BodyKernel, and so the kernel, alive for the call."""
    if address != types.int64:
        raise TypingError(f"online_state.kernel_at: the address is an int64, not {address}")
    inst = kernel_type()

    def codegen(context, builder, sig, args):
        struct = context.make_helper(builder, inst)
        struct.meminfo = builder.inttoptr(args[0], ir.IntType(8).as_pointer())
        return impl_ret_borrowed(context, builder, inst, struct._getvalue())
    return inst(address), codegen


@functools.cache
def kernel_type() -> BodyKernelType:
    """The numba type of every body's kernel, from the table alone (GIVEN fields read-only, all arrays
    C-contiguous, as `allocate` makes them, and borrowed: dynamics.borrowed, so that reading a field or
    passing it on emits no reference counts): what the online step is compiled for, before any body exists.
    Built once (2 ms of building 150 field types: stage_call.addresses asks for it per stage, per body)."""
    return BodyKernelType([(f.name, BorrowedArray(numba.from_dtype(f.dtype), len(f.shape), "C",
                                                  readonly=f.role == GIVEN)) for f in FIELDS])


def field_types(*names: str) -> tuple:
    """The numba types of these fields of the body kernel (borrowed arrays, dynamics.borrowed): the argument
    types of a compiled function the step calls with them, for its other callers to call the same overload
    (borrowed.Borrowing)."""
    fields = kernel_type().field_dict
    return tuple(fields[n] for n in names)


def field_shape(field: Field, sizes: dict[str, int]) -> tuple[int, ...]:
    return tuple(d if isinstance(d, int) else sizes[d] for d in field.shape)


def allocate(sizes: dict[str, int], **given: np.ndarray) -> tuple[BodyKernel, dict[str, np.ndarray]]:
    """The kernel state of one body and its arrays by name: every GIVEN field from `given`, every other
    one zero unless `given` sets its initial value. Shapes and dtypes are checked against the table (an
    array of another type would silently compile a second kernel)."""
    sizes = dict(sizes)
    sizes.update({"2J": 2 * sizes["J"], "4J": 4 * sizes["J"], "bones+1": sizes["bones"] + 1})
    given.setdefault("stage_addr", addresses())
    unknown = set(given) - set(NAMES)
    if unknown:
        raise ValueError(f"online state: no field named {sorted(unknown)}")
    arrays = {}
    for f in FIELDS:
        shape = field_shape(f, sizes)
        if f.name in given:
            a = np.ascontiguousarray(given[f.name])
            if a.shape != shape or a.dtype != f.dtype:
                raise ValueError(f"online state: field {f.name} must be {f.dtype.__name__} {shape}, got "
                                 f"{a.dtype} {a.shape}")
        elif f.role == GIVEN:
            raise ValueError(f"online state: field {f.name} ({f.doc}) must be given")
        else:
            a = np.zeros(shape, f.dtype)
        if f.role == GIVEN:     # the kernel never writes them; read-only, so the type is kernel_type()
            a = a.view()
            a.flags.writeable = False
        arrays[f.name] = a
    kernel = BodyKernel(*(arrays[name] for name in NAMES))
    return kernel, arrays
