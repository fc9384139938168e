"""The streaming pipeline: one state per tracked body, frames in, corrected frames out, causally (frame
t is final as soon as it arrives). A body is calibrated from its first frames (bone lengths, height),
then every frame runs the compiled step of `online_step`."""
from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import numpy as np

from .frames import (CAUSE_ACCEL, CAUSE_MISSING, CAUSE_OFFSET, HELD, INFERRED, INFERRED_VALID, NOT_TRACKED, REPAIRED, TRACKED, VALID,
                     Body, CorrectedBody, CorrectedFrame, Frame, PackedLayout, Recording)

from . import gravity as grav
from . import kernels
from . import online_step as K
from . import stage_call
from .derivatives import MIN_STEP
from .detector import depth, subtree_mask
from .extremities import calibration_rejects, extremity_plan, initial_offsets, initial_spread
from .occlusion import limb_plan
from .ik import plan
from .jumps import CalibrationJumps, initial_state, jump_plan
from .layouts import Layout, get_layout
from .model import Data, body_model, measured_bone_lengths, offset_lengths
from .borrowed import Borrowing
from .online_state import BodyKernel, allocate, field_types
from .orientation import Orientation
from .calibration import DEFAULT_MASS, estimated_height
from .swaps import hip_pair, leg_pairs

log = logging.getLogger("physkel.pipeline")

WINDOW_CAPACITY = 512   # frames a rolling window can hold (2 s at 30 Hz needs 60)
# what a frame's arrays must be to go to the kernel as they are (else they are converted first): these
# dtypes and dimensions (checked here), of the body's joints in C order (checked by the kernel: MISFIT)
_NDARRAY, _F8, _U1 = np.ndarray, np.dtype(np.float64), np.dtype(np.uint8)
MISFIT_LOG_EVERY = 10.0    # s between the error lines about one body that is not of the layout
_MISFIT, _DUPLICATE, _packed, _new = K.MISFIT, K.DUPLICATE, CorrectedBody.packed, object.__new__


@dataclass(frozen=True)
class OnlineSettings:
    """Every knob of the online pipeline; defaults chosen with benchmarks/accuracy.py (docs/accuracy.md)."""
    alpha: float = 5.0            # valid while |tau| < mean + alpha * std of the rolling window
    window: float = 2.0           # s of recent valid frames in the window
    min_window: int = 15          # valid frames in the window before a joint is judged
    calibration: int = 8          # frames of a new body used to measure its bone lengths
    damping: float = 0.05         # s: velocity decay time of a simulated limb
    torque_decay: float = 0.01    # s: the last valid torques' excess over holding decays this fast
    torque_floor: float = 2.0     # thresholds never below this many times the joint's static load ...
    accel_floor: float = 60.0     # ... nor, for attribution, below this angular acceleration (rad/s^2)
    horizon: float = 1.0          # s: longest forward simulation; the limb then holds still
    blend: float = 0.05           # s: blend from the simulation back to the measurement
    accept: float = 5.0           # m: the measurement is trusted again within this of the simulation ...
    accept_rate: float = 0.5      # m/s: ... plus this much per second simulated
    ok_frames: int = 1            # valid frames in a row before the measurement is trusted again
    v_max: float = 10.0           # rad/s: velocity bound of a simulated joint
    max_gap: float = 0.5          # s: a longer gap restarts a body's motion state
    teleport: float = 1.0         # m: so does a root jump this large in one frame
    range_margin: float = 0.2     # rad: a simulated joint stays within the range seen so far, plus this
    young: float = 12.0           # a joint whose window is younger than min_window: floors times this
    stretch: float = 0.25         # a joint measured this far (share of its bone) off its bone's length jumped
    jump_alpha: float = 6.0       # a joint departing from its neighbours' motion by this many noise scales jumped
    jump_floor: float = 0.03      # m: ... and by at least this much (dynamics.jumps)
    jump_frames: int = 3          # a jump is repaired for at most this many frames in a row
    occlusion_horizon: float = 2.5  # s: longest prediction of an occluded limb (dynamics.occlusion)
    occlusion_revert: float = 0.25  # s: a hidden limb's last seen pose hands over to its recent mean and the
                                    # other limb's regression this fast (dynamics.occlusion: the time a limb's pose
                                    # stays like the last one seen; 0.5 before branch occl4)
    occlusion_carry: float = 0.1    # s: its last velocity carries it on for about this long
    occlusion_mean: float = 0.5     # s: the recent mean pose it returns to forgets over this
    forget: float = 2.0           # s: a body unseen this long is forgotten
    height: float | None = None
    mass: float | None = None
    sex: str = "male"
    inertia: str = "de_leva"
    gravity: tuple[float, float, float] | None = None

    def vector(self) -> np.ndarray:
        v = np.zeros(K.N_CFG)
        v[K.C_ALPHA], v[K.C_WINDOW], v[K.C_MIN_WINDOW] = self.alpha, self.window, self.min_window
        v[K.C_DAMPING], v[K.C_TORQUE_DECAY], v[K.C_HORIZON] = self.damping, self.torque_decay, self.horizon
        v[K.C_BLEND], v[K.C_ACCEPT], v[K.C_ACCEPT_RATE] = self.blend, self.accept, self.accept_rate
        v[K.C_OK_FRAMES], v[K.C_V_MAX] = self.ok_frames, self.v_max
        v[K.C_MAX_GAP], v[K.C_TELEPORT], v[K.C_RANGE_MARGIN] = self.max_gap, self.teleport, self.range_margin
        v[K.C_STRETCH], v[K.C_YOUNG] = self.stretch, self.young
        v[K.C_JUMP_ALPHA], v[K.C_JUMP_FLOOR], v[K.C_JUMP_FRAMES] = self.jump_alpha, self.jump_floor, self.jump_frames
        v[K.C_OCC_HORIZON], v[K.C_OCC_REVERT] = self.occlusion_horizon, self.occlusion_revert
        v[K.C_OCC_CARRY], v[K.C_OCC_MEAN] = self.occlusion_carry, self.occlusion_mean
        return v


def _entry_point():
    """online_step.step compiled (or loaded from the cache) for a kernel's address and the frame arrays
    BodyState passes, as its bare entry point: calling it skips the dispatcher's resolution of the
    argument types (about 0.7 us of a step), which is safe because those types are checked here (the
    arrays' dtypes and dimensions: their unboxing fills a struct of that many dimensions) and by the step
    (their shapes and strides)."""
    if stage_call.STEP not in K.step.overloads:
        K.step.compile(stage_call.STEP)
    return K.step.overloads[stage_call.STEP].entry_point


@functools.cache
def placements() -> Borrowing:
    """kernels.placements for the online kernel's field types (borrowed arrays, dynamics.borrowed): the
    world placements it computes are then the publish stage's, compiled once for both."""
    return Borrowing(kernels.placements, field_types("parent", "axis", "E_tree", "r_tree", "q_out", "E", "r", "oR",
                                                     "op"))


def usable(P: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Joints with data: finite, within SANE_RANGE of the sensor, and not NOT_TRACKED (as the kernel)."""
    with np.errstate(invalid="ignore"):
        return (np.abs(P) < K.SANE_RANGE).all(axis=1) & (S != NOT_TRACKED)


class BodyState:
    """Everything one tracked body needs between frames, preallocated once the body is calibrated."""

    def __init__(self, layout: Layout, body_id: int, settings: OnlineSettings):
        self.layout, self.id, self.settings = layout, body_id, settings
        self.calib_P: list[np.ndarray] = []
        self.calib_S: list[np.ndarray] = []
        self.calib_t: list[float] = []
        self.calib_jumps = CalibrationJumps(layout, settings.jump_alpha, settings.jump_floor, settings.jump_frames)
        self.last_seen = -np.inf
        self.t_stepped = -np.inf            # the last frame's time while calibrating (the kernel keeps its own)
        self.repeated = False               # the last step was a frame no later than the one before it
        self.last: CorrectedBody | None = None   # what corrected() last published
        self.last_good = np.zeros((layout.n_joints, 3))   # hold-last for joints missing while calibrating
        J = layout.n_joints
        # what is published (the kernel writes these once it runs): joints, raw input, states, torques, the
        # torque thresholds of the last frame (0: not judged), the cause bits and the bone orientations
        self.out = (np.zeros((J, 3), np.float32), np.zeros((J, 3), np.float32), np.zeros(J, np.uint8),
                    np.zeros(J, np.float32), np.zeros(J, np.float32), np.zeros(J, np.uint8),
                    np.zeros((J, 4), np.float32))
        # once calibrated: the uint8 block out's arrays are views of, and where they lie in it
        self.block: np.ndarray | None = None
        self.where: PackedLayout | None = None
        self.kernel: BodyKernel | None = None
        self._P_shape, self._S_shape = (J, 3), (J,)
        self._run = None    # the compiled step's entry point, once the kernel exists ...
        self._address = 0   # ... and the kernel's address, which it takes (BodyKernel.address)
        self.model = None
        self.orientation = Orientation(layout)

    def _build(self, sensor_gravity: np.ndarray | None) -> None:
        lay, s = self.layout, self.settings
        P = np.stack(self.calib_P)
        S = np.stack(self.calib_S)
        # gravity: configured, else measured by the sensor, else from this body's own calibration frames
        if s.gravity is not None:
            gravity = np.asarray(s.gravity, dtype=np.float64)
        elif sensor_gravity is not None:
            gravity = np.asarray(sensor_gravity, dtype=np.float64)
        else:
            gravity = grav.estimate(lay, P)[0]
        self.gravity = gravity
        lengths = measured_bone_lengths(lay, P, S == TRACKED, min_frames=3)
        height = s.height or estimated_height(lay, lengths)
        model = body_model(lay, height, s.mass or DEFAULT_MASS, sex=s.sex, inertia=s.inertia, bone_lengths=lengths)
        self.model = model
        J = lay.n_joints
        p = plan(model)
        modelled = np.array(lay.modelled)
        swap_pairs = leg_pairs(lay)
        ext_joint, ext_anchor, ext_hand, ext_length = extremity_plan(model, lengths)
        ext_ref, ext_have = initial_offsets(P, ext_joint, ext_anchor)
        orientation = self.orientation
        jump_nbr, jump_w, jump_len = jump_plan(lay, model.bone_length)
        jump_hist, jump_t, jump_have, jump_scale = initial_state(P, np.array(self.calib_t), jump_nbr, jump_w)
        limb_carrier, limb_joint = limb_plan(lay)
        sizes = dict(J=J, nq=model.nq, nv=model.nv, nb=model.nb, bones=len(p.bone_joint), pelvis=len(p.pelvis),
                     pairs=len(swap_pairs), ext=len(ext_joint), window=WINDOW_CAPACITY, cfg=K.N_CFG,
                     order=len(orientation.order))
        # from here on what is published lies in one block (CorrectedBody.packed), written by the kernel
        where = PackedLayout(J, model.nq)
        block = np.zeros(where.size, np.uint8)
        v = where.views(block)
        self.out = (v["joints"], v["raw"], v["state"], v["torque"], v["threshold"], v["cause"], v["orient"])
        self.block, self.where = block, where
        self.kernel, self.arrays = allocate(
            sizes, parent=model.parent, axis=model.axis, axis_index=model.axis_index, E_tree=model.E_tree,
            r_tree=model.r_tree, I=model.I,
            joint_body=model.joint_body, joint_offset=model.joint_offset,
            bone_length=offset_lengths(model.joint_offset), bone_joint=p.bone_joint, bone_parent=p.bone_parent,
            parent_frame=p.parent_frame, a1=p.a1, a2=p.a2, d0=p.d0, arc=p.arc, pelvis=p.pelvis,
            lparent=np.array(lay.parents, dtype=np.int64), subtree=subtree_mask(lay), depth=depth(lay),
            modelled=modelled, swap_pairs=swap_pairs, hips=hip_pair(lay), limb_carrier=limb_carrier,
            limb_joint=limb_joint, ext_joint=ext_joint,
            ext_anchor=ext_anchor, ext_hand=ext_hand, ext_length=ext_length, orient_order=orientation.order,
            orient_ref=orientation.ref, orient=orientation.out, orient32=self.out[6], jump_nbr=jump_nbr,
            jump_w=jump_w, jump_len=jump_len, jump_hist=jump_hist, jump_t=jump_t, jump_have=jump_have,
            jump_scale=jump_scale, jump_run=self.calib_jumps.run, jump_e_last=self.calib_jumps.e_last,
            len_ref=np.linalg.norm(model.joint_offset, axis=1),
            len_spread=self._length_spread(P), ext_spread=initial_spread(P, ext_joint, ext_anchor), ext_ref=ext_ref,
            ext_have=ext_have,
            cfg=s.vector(),
            g=np.asarray(gravity, dtype=np.float64), floor=self._floors(model, Data(model)), q_sim=model.neutral(),
            q_out=model.neutral(), S2_t=np.full(2, np.nan), joints32=self.out[0], raw32=self.out[1],
            state_out=self.out[2], torque32=self.out[3], threshold32=self.out[4], cause_out=self.out[5], q32=v["q"])
        self.q_out = self.arrays["q_out"]     # the published configuration (float64)
        self.q32 = self.arrays["q32"]         # ... as published (float32)

    def _length_spread(self, P: np.ndarray) -> np.ndarray:
        """(J,) the squared spread each bone's measured length starts at: its standard deviation over the
        calibration frames P (n, J, 3), never below LENGTH_PRIOR. A body far from a depth sensor, or a
        noisy one, is judged by its own noise from the first frame, not by a near one's."""
        lay = self.layout
        spread = np.full(lay.n_joints, K.LENGTH_PRIOR ** 2)
        for k, p in enumerate(lay.parents):
            if p >= 0:
                L = np.linalg.norm(P[:, k] - P[:, p], axis=1)
                L = L[np.isfinite(L)]
                if len(L) >= 3:
                    spread[k] = max(spread[k], float(L.std()) ** 2)
        return spread

    def _floors(self, model, data) -> np.ndarray:
        """Lowest thresholds (2J,): torque, torque_floor times the static load of each bone (g times the
        mass below it times its lever arm at rest; the root: the body's weight); angular acceleration,
        accel_floor. Real motion from rest must not trip a detector whose window has only seen rest; a
        glitch of 10 cm in one frame is tens of times beyond these."""
        lay, J = self.layout, self.layout.n_joints
        placements()(model.parent, model.axis, model.E_tree, model.r_tree, model.neutral(), data.E, data.r,
                           data.oR, data.op)
        com = data.op + np.einsum("bij,bj->bi", data.oR, model.body_com)
        floors = np.zeros(2 * J)
        floors[J:] = self.settings.accel_floor
        S = subtree_mask(lay)
        for k in lay.model_order()[1:]:
            pivot = data.op[model.joint_body[k] - 1]
            bodies = [b for b in range(1, model.nb) if S[k, model.body_joint[b]]]
            load = sum(model.body_mass[b] * np.linalg.norm(com[b] - pivot) for b in bodies)
            floors[k] = self.settings.torque_floor * grav.G * load
        floors[lay.root] = self.settings.torque_floor * grav.G * model.body_mass.sum()
        floors[J + lay.root] = self.settings.accel_floor / 3.0
        return floors

    def _passthrough(self, P: np.ndarray, S: np.ndarray, jumped: np.ndarray | None, X: np.ndarray,
                     offset: np.ndarray | None = None) -> np.ndarray:
        """While calibrating: the measurement P, with missing joints held where they were last seen and
        joints that jumped (`jumped`, None: none) put back where X has them (`offset`: those of them that
        are hand tips or thumbs off their hands). Returns the usable joints."""
        good = usable(P, S)
        joints, raw, state, torque, _, cause, _ = self.out
        raw[:] = P
        if jumped is not None:
            P = np.where(jumped[:, None], X, P)
        self.last_good[good] = P[good]
        joints[:] = self.last_good
        state[:] = np.where(good, np.where(S == INFERRED, INFERRED_VALID, VALID), HELD)
        torque[:] = 0.0
        cause[:] = np.where(good, 0, CAUSE_MISSING)
        if jumped is not None:
            state[jumped] = REPAIRED
            cause[jumped] = CAUSE_ACCEL
            if offset is not None:
                cause[offset] = CAUSE_OFFSET
        return good

    def step(self, t: float, body: Body, sensor_gravity: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Publishable joints (J, 3), raw input (J, 3) (both float32), states (J,), torques and torque
        thresholds (J,) float32, causes (J,) and bone orientations (J, 4) float32 of this frame, in
        buffers the next step overwrites (copy them to keep them)."""
        P, S = body.positions, body.state
        self.last_seen = t
        run = self._run
        if run is not None:
            status = _MISFIT
            if (P.__class__ is _NDARRAY and P.dtype is _F8 and P.ndim == 2 and S.__class__ is _NDARRAY
                    and S.dtype is _U1 and S.ndim == 1):
                status = run(self._address, P, S, t)
            if status == _MISFIT:
                status = run(self._address, *self._converted(P, S), t)
            self.repeated = status == _DUPLICATE
            return self.out
        P, S = self._converted(P, S)
        # a frame no later than the last one stepped: that frame's output again, as the kernel does
        self.repeated = t - self.t_stepped < MIN_STEP
        if self.repeated:
            return self.out
        self.t_stepped = t
        if self.kernel is None:
            good = usable(P, S)
            jumped, X = None, None
            offset = None
            if good.any():
                X = np.where(good[:, None], P, np.nan)
                if self.calib_P:
                    before = np.stack(self.calib_P)
                    if self.calib_jumps.judge(before, np.array(self.calib_t), X, good, t):
                        jumped = self.calib_jumps.jumped     # put back where its neighbours' motion takes it
                    # hand tips and thumbs: put back on their hands' expected offsets
                    offset = calibration_rejects(self.layout, before, X, good, self.calib_jumps.jumped)
                    if offset.any():
                        jumped = offset if jumped is None else jumped | offset
                self.calib_P.append(X)
                self.calib_S.append(np.where(good, S, NOT_TRACKED).astype(np.uint8))
                self.calib_t.append(float(t))
            if len(self.calib_P) >= self.settings.calibration:
                self._build(sensor_gravity)
            self.out[6][:] = self.orientation.measured(P, self._passthrough(P, S, jumped, X, offset),
                                                     self.last_good)
        else:
            self._run, self._address = _entry_point(), self.kernel.address
            self.out[2][:] = 0       # the kernel's own states and causes start at zero, not at what
            self.out[5][:] = 0       # the last calibration frame published through the same buffers
            self._run(self._address, P, S, t)
        return self.out

    def _converted(self, P, S) -> tuple[np.ndarray, np.ndarray]:
        """A frame's positions and tracking states as the kernel takes them: float64 (J, 3) and uint8 (J,),
        C-contiguous (copies where they are not)."""
        return (np.ascontiguousarray(np.asarray(P, dtype=np.float64).reshape(self._P_shape)),
                np.ascontiguousarray(np.asarray(S, dtype=np.uint8).reshape(self._S_shape)))

    def corrected(self, t: float, body: Body, sensor_gravity: np.ndarray | None = None) -> CorrectedBody:
        """`step`, published: the CorrectedBody of this frame, with arrays of its own. Once the kernel runs,
        a frame whose arrays go to it as they are takes the shortest way (the kernel's call and one copy of
        its output block, as bytes: CorrectedBody.packed)."""
        run = self._run
        if run is not None:
            P, S = body.positions, body.state
            if (P.__class__ is _NDARRAY and P.dtype is _F8 and P.ndim == 2 and S.__class__ is _NDARRAY
                    and S.dtype is _U1 and S.ndim == 1):
                self.last_seen = t
                status = run(self._address, P, S, t)
                if status == _DUPLICATE and self.last is not None:
                    return self.last
                if status != _MISFIT:
                    last = self.last = _packed(self.id, self.block.tobytes(), S, self.where)
                    return last
        joints, raw, st, torque, threshold, cause, orient = self.step(t, body, sensor_gravity)
        if self.repeated and self.last is not None:
            return self.last                # the last frame's body whole, its tracking states too
        track = body.state
        if not (track.__class__ is np.ndarray and track.dtype is _U1):
            track = np.asarray(track, np.uint8)
        if self._run is not None:
            last = self.last = CorrectedBody.packed(self.id, self.block.tobytes(), track, self.where)
            return last
        last = self.last = CorrectedBody(self.id, joints.copy(), raw.copy(), st.copy(), torque.copy(), track,
                                         threshold.copy(), orient.copy(), cause.copy())
        return last


class Pipeline:
    """Corrects a stream of frames of one sensor: `step(frame)` online, `run(recording)` for a whole one
    (the same results as stepping through it)."""

    def __init__(self, settings: OnlineSettings | None = None, layout: str = "kinect_v2", sensor: str = "sensor"):
        self.settings = settings or OnlineSettings()
        self.layout = get_layout(layout)
        self.sensor = sensor
        self.bodies: dict[int, BodyState] = {}
        self.seq = 0
        self.sensor_gravity: np.ndarray | None = None   # set by a source that measures it (accelerometer, floor)
        self.misfit_logged: dict[int, float] = {}        # body id -> when a body not of the layout was last said

    def step(self, frame: Frame) -> CorrectedFrame:
        """The corrected frame; never raises on bad data (a body whose step fails is restarted)."""
        t, bodies = frame.t, self.bodies
        out = []
        for body in frame.bodies:
            state = bodies.get(body.id)
            if state is None:
                state = bodies[body.id] = BodyState(self.layout, body.id, self.settings)
            try:
                out.append(state.corrected(t, body, self.sensor_gravity))
            except Exception:     # noqa: BLE001 - the sensor loop must go on; the body starts over
                J = self.layout.n_joints
                if np.size(body.positions) != 3 * J or np.size(body.state) != J:
                    if not 0.0 <= t - self.misfit_logged.get(body.id, -np.inf) < MISFIT_LOG_EVERY:
                        self.misfit_logged[body.id] = t
                        log.error("body %s at t=%.3f not published: %s positions and %s states for the %d "
                                  "joints of %s", body.id, t, np.shape(body.positions), np.shape(body.state), J,
                                  self.layout.name)
                    del bodies[body.id]
                    continue
                log.exception("body %s: step failed at t=%.3f; restarting its state", body.id, t)
                state = bodies[body.id] = BodyState(self.layout, body.id, self.settings)
                try:
                    out.append(state.corrected(t, body, self.sensor_gravity))
                except Exception as e:  # noqa: BLE001 - failed from a fresh state too: this frame goes
                    log.error("body %s at t=%.3f not published: %s", body.id, t, e)
                    del bodies[body.id]
        # bodies unseen for `forget` s are dropped (none can be when the one known body was seen just now)
        if not (len(out) == len(bodies) <= 1 and self.settings.forget >= 0):
            for bid in [b for b, s in bodies.items() if t - s.last_seen > self.settings.forget]:
                del bodies[bid]
        result = _new(CorrectedFrame)     # its fields stored one by one: the dataclass's __init__ is a call more
        result.seq = self.seq
        result.t = t
        result.layout = self.layout.name
        result.sensor = self.sensor
        result.bodies = tuple(out)
        self.seq += 1
        return result

    def run(self, rec: Recording) -> list[CorrectedFrame]:
        """Every frame of a recording through `step`, in order."""
        if rec.layout != self.layout.name:
            self.layout = get_layout(rec.layout)
        return [self.step(f) for f in rec.frames]
