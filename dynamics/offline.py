"""Offline correction of a whole recording, the paper's method end to end: per tracked body, calibrate the
body model from its own bone lengths, inverse kinematics, central derivatives, RNEA torques, the
whole-recording detector, Hermite repair of the flagged sub-trees, and forward kinematics back to
positions with fixed bone lengths. Before inverse kinematics, legs are un-swapped (dynamics.swaps) and
occluded limbs filled from both sides of each occlusion (dynamics.occlusion.fill_occlusions)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from physkel.dynamics.frames import (CAUSE_ACCEL, CAUSE_CARRIED, CAUSE_MISSING, CAUSE_OCCLUDED, CAUSE_STRETCH,
                                    CAUSE_SWAP, CAUSE_TORQUE, HELD, INFERRED, INFERRED_VALID, NOT_TRACKED, REPAIRED,
                                    VALID, CorrectedBody, CorrectedFrame, Recording)

from . import gravity as grav
from .api import forward_kinematics_batch, rnea_batch
from .calibration import DEFAULT_MASS, estimated_height
from .derivatives import estimate
from .extremities import extremities_recording, extremity_plan, initial_spread
from .jumps import jump_plan, jumps_recording
from .detector import Detection, detect_offline, stretched, torque_norms
from .ik import IK
from .layouts import Layout, get_layout
from .model import Data, Model, body_model, measured_bone_lengths
from .occlusion import fill_occlusions
from .orientation import Orientation
from .repair import direction_fill, hermite_fill, runs
from .swaps import hip_pair, leg_pairs, swap_recording


CALIBRATION_FRAMES = 8      # the first frames the extremities' tolerance starts from (as online)


@dataclass
class Settings:
    """What offline correction needs to know; None means estimate it from the data."""
    alpha: float = 3.0
    height: float | None = None
    mass: float | None = None
    gravity: tuple[float, float, float] | None = None
    sex: str = "male"
    inertia: str = "de_leva"
    repair: str = "direction"   # or "coordinates": Hermite on the joint angles, exactly as the paper
    jump_alpha: float = 6.0     # dynamics.jumps, as online (OnlineSettings)
    jump_floor: float = 0.03
    jump_frames: int = 3


@dataclass
class Track:
    """One body through the frames where it is seen: indices into the recording's frames, stacked data."""
    id: int
    frames: np.ndarray      # (T,) frame indices
    t: np.ndarray           # (T,) seconds
    positions: np.ndarray   # (T, J, 3) metres, NaN where missing
    state: np.ndarray       # (T, J) sensor tracking state


@dataclass
class TrackResult:
    track: Track
    model: Model
    q_raw: np.ndarray
    q: np.ndarray
    torque_raw: np.ndarray      # (T, J) norms before repair
    torque: np.ndarray          # (T, J) norms after repair
    detection: Detection
    joints: np.ndarray          # (T, J, 3) corrected positions
    out_state: np.ndarray       # (T, J) protocol state
    cause: np.ndarray           # (T, J) protocol cause bits
    intervals: list = field(default_factory=list)   # (joint, start, end) repaired runs, frame indices
    orient: np.ndarray | None = None                # (T, J, 4) bone orientations (dynamics.orientation)


def tracks(rec: Recording) -> list[Track]:
    """Split a recording into one track per body id, in order of first appearance."""
    J = get_layout(rec.layout).n_joints
    columns = rec.single_body_columns()
    if columns is not None:
        t, P, S, bid = columns
        return [Track(bid, np.arange(len(t)), t, P, S)]
    where: dict[int, list[tuple[int, object]]] = {}
    for i, frame in enumerate(rec.frames):
        for body in frame.bodies:
            where.setdefault(body.id, []).append((i, body))
    out = []
    for bid, items in where.items():
        idx = np.array([i for i, _ in items], dtype=np.int64)
        P = np.stack([b.positions for _, b in items]).astype(np.float64).reshape(len(items), J, 3)
        S = np.stack([b.state for _, b in items]).astype(np.uint8).reshape(len(items), J)
        t = np.array([rec.frames[i].t for i in idx], dtype=np.float64)
        out.append(Track(bid, idx, t, P, S))
    return out


def usable(track: Track) -> np.ndarray:
    return np.isfinite(track.positions).all(axis=2) & (track.state != NOT_TRACKED)


def calibrate(layout: Layout, track: Track, settings: Settings) -> Model:
    """The body model of one track: bone lengths measured over its tracked frames."""
    return _calibrate(layout, track, settings)[0]


def _calibrate(layout: Layout, track: Track, settings: Settings) -> tuple[Model, np.ndarray]:
    tracked = usable(track) & (track.state != INFERRED)
    lengths = measured_bone_lengths(layout, track.positions, tracked)
    height = settings.height or estimated_height(layout, lengths)
    return body_model(layout, height, settings.mass or DEFAULT_MASS, sex=settings.sex,
                      inertia=settings.inertia, bone_lengths=lengths), lengths


def correct_track(track: Track, layout: Layout, settings: Settings, g: np.ndarray) -> TrackResult:
    model, lengths = _calibrate(layout, track, settings)
    data = Data(model)
    ok = usable(track)
    positions = track.positions.copy()
    swapped = np.zeros(ok.shape, dtype=np.bool_)
    swap_recording(positions, ok, hip_pair(layout), leg_pairs(layout), swapped)
    # occluded limbs (frozen on their carrier, or shrunk) filled from both sides (dynamics.occlusion)
    occluded, pushed = fill_occlusions(layout, model.joint_offset, track.t, positions, ok, track.state == INFERRED)
    ik = IK(model)
    Q, held = ik.solve(positions, ok)
    V, A = estimate(track.t, Q)
    TAU = rnea_batch(model, data, Q, V, A, g)
    N_raw = torque_norms(model, TAU)
    stretch = stretched(model, positions, ok)
    # jumps (dynamics.jumps, the online step's rule run over the recording): a joint that departs from its
    # neighbours' motion is a cause by itself, and a torque flag is blamed only on a joint whose position
    # departs from its neighbours' motion too (the tail of a real motion's torques is no glitch)
    jumped = np.zeros(ok.shape, np.bool_)
    depart = np.zeros(ok.shape)
    nbr, nbw, nlen = jump_plan(layout, model.bone_length)
    jumps_recording(positions.copy(), ok, track.t, nbr, nbw, nlen, settings.jump_alpha, settings.jump_floor,
                    settings.jump_frames, jumped, depart)
    jumped = out_and_back(positions, ok, jumped, nbr, nbw)
    det = detect_offline(model, TAU, A, ~held, settings.alpha, stretch, depart > 1.0, jumped)
    modelled = np.array(layout.modelled)
    fill = det.repair | (held & modelled[None])
    joints = forward_kinematics_batch(model, data, Q)
    if settings.repair == "coordinates":
        Q2 = hermite_fill(model, track.t, Q, fill)
    else:
        dirs, root_pose = direction_fill(model, track.t, Q, joints, fill)
        Q2, _ = ik.solve(positions, ok, directions=dirs, root_pose=root_pose, use=fill, previous=(Q, held))
    # Only frames the repair changed (and, for the derivatives, their neighbours) need computing again.
    changed = np.flatnonzero((Q2 != Q).any(axis=1))
    near = np.unique(np.clip(np.concatenate([changed - 1, changed, changed + 1]), 0, len(Q) - 1))
    V2, A2 = estimate(track.t, Q2)
    TAU[near] = rnea_batch(model, data, Q2[near], V2[near], A2[near], g)
    N = torque_norms(model, TAU)
    joints[changed] = forward_kinematics_batch(model, data, Q2[changed])
    state = np.where(track.state == INFERRED, INFERRED_VALID, VALID).astype(np.uint8)
    state[fill | swapped | occluded] = REPAIRED
    held_left = held & ~_anchored(fill)
    state[held_left & modelled[None]] = HELD
    cause = np.zeros(state.shape, np.uint8)
    cause[det.repair] |= CAUSE_CARRIED
    blamed = det.cause & modelled[None]
    cause[blamed] = np.where(stretch[blamed], CAUSE_STRETCH, np.where(jumped[blamed] & ~det.flag[blamed],
                                                                     CAUSE_ACCEL, CAUSE_TORQUE | CAUSE_ACCEL))
    cause[swapped] |= CAUSE_SWAP
    cause[occluded] |= CAUSE_OCCLUDED
    cause[held & modelled[None]] |= CAUSE_MISSING
    # hand tips and thumbs: constraints on the corrected hand (dynamics.extremities)
    # (a limb pushed back out from the torso is the measurement put back: its tips and thumbs judged on it)
    trusted = ok & ~fill & ~swapped & (~occluded | pushed)
    plan = extremity_plan(model, lengths)
    first = np.where(ok[:CALIBRATION_FRAMES, :, None], positions[:CALIBRATION_FRAMES], np.nan)
    extremities_recording(*plan, positions, ok, track.state, trusted, joints, state, N, cause,
                          initial_spread(first, plan[0], plan[1]))
    tips = pushed & ~modelled[None]         # a hand tip or thumb pushed back out with its limb: repaired
    state[tips] = REPAIRED
    cause[tips] |= CAUSE_OCCLUDED
    intervals = [(int(k), int(s), int(e)) for k in np.flatnonzero(det.repair.any(axis=0))
                 for s, e in runs(det.repair[:, k])]
    return TrackResult(track, model, Q, Q2, N_raw, N, det, joints, state, cause, intervals,
                       Orientation(layout).batch(Q2, joints))


def out_and_back(positions: np.ndarray, ok: np.ndarray, jumped: np.ndarray, nbr: np.ndarray, nbw: np.ndarray
                 ) -> np.ndarray:
    """The jumps (T, J) that came back: offline the frames after a jump are known, and a spike goes out
    and comes back (relative to the joint's neighbours, the step after it undoes at least half of the step
    into it), where a real motion that departed from its neighbours' (a foot striking the ground) goes on
    or stops. Runs that do not come back are dropped."""
    out = np.zeros_like(jumped)
    T = len(jumped)
    for k in np.flatnonzero(jumped.any(axis=0)):
        near = [(n, w) for n, w in zip(nbr[k], nbw[k]) if n >= 0]
        rel = positions[:, k] - sum(w * positions[:, n] for n, w in near) / sum(w for _, w in near)
        for a, b in runs(jumped[:, k]):
            span = slice(a - 1, b + 2)
            if a < 1 or b + 1 >= T or not (ok[span, k].all() and all(ok[span, n].all() for n, _ in near)):
                continue
            step_in, step_back = rel[a] - rel[a - 1], rel[b + 1] - rel[b]
            if step_back @ step_in < -0.5 * (step_in @ step_in):
                out[a:b + 1, k] = True
    return out


def _anchored(fill: np.ndarray) -> np.ndarray:
    """Filled frames that had a valid frame on both sides (the Hermite fill really interpolated)."""
    out = np.zeros_like(fill)
    for k in np.flatnonzero(fill.any(axis=0)):
        for s, e in runs(fill[:, k]):
            if s > 0 and e < len(fill) - 1:
                out[s:e + 1, k] = True
    return out


def correct_recording(rec: Recording, settings: Settings) -> tuple[list[CorrectedFrame], list[TrackResult], str]:
    """Correct every body of a recording. Returns the corrected frames (one per input frame), the
    per-track results, and how gravity was found."""
    layout = get_layout(rec.layout)
    all_tracks = tracks(rec)
    if settings.gravity is not None:
        g, how = np.asarray(settings.gravity, dtype=float), "configured"
    else:
        longest = max(all_tracks, key=lambda tr: len(tr.frames), default=None)
        g, how = (grav.DEFAULT, "configured default") if longest is None else grav.estimate(
            layout, longest.positions)
    results = [correct_track(tr, layout, settings, g) for tr in all_tracks]
    per_frame: list[list[CorrectedBody]] = [[] for _ in rec.frames]
    for res in results:
        tr = res.track
        raw32 = tr.positions.astype(np.float32)
        j32 = res.joints.astype(np.float32)
        tq32 = res.torque.astype(np.float32)
        o32 = res.orient.astype(np.float32)
        if not (np.isfinite(j32).all() and np.isfinite(tq32).all() and np.isfinite(o32).all()):   # checked once
            raise RuntimeError(f"body {tr.id}: non-finite corrected output (a bug: please report it)")
        for n, i in enumerate(tr.frames):
            per_frame[i].append(CorrectedBody(tr.id, j32[n], raw32[n], res.out_state[n], tq32[n], tr.state[n],
                                              orient=o32[n], cause=res.cause[n]))
    frames = [CorrectedFrame(seq=i, t=f.t, layout=rec.layout, sensor=rec.sensor, bodies=tuple(b))
              for i, (f, b) in enumerate(zip(rec.frames, per_frame))]
    return frames, results, how
