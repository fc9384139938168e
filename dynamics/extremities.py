"""Joints a layout publishes but the dynamic model leaves out (Kinect v2 hand tips and thumbs: too light and
too noisy for torques to mean anything), checked and repaired as constraints on the hand.

Each such joint sits at an offset from its layout parent (the anchor: the hand for a tip, the wrist for a
thumb) that changes by a few centimetres a frame at most: fingers curl, the thumb swings, the hand turns. So,
per joint:
- its expected offset is a running average of its accepted measured offsets (in the world: the hand's own
  frame, from a bone a few centimetres long measured to a centimetre, is noisier than the offset itself);
- a measurement is accepted when its offset lies within the tolerance of the expected one and its length
  within the tolerance of the calibrated length. A depth sensor's error grows with the distance, along its
  ray with the square of it and across it linearly (Khoshelham and Elberink 2012, "Accuracy and resolution
  of Kinect depth data"): the residual's parts along and across the ray through the joint are judged each
  against its own tolerance, max(DEVIATION_MIN, DEVIATION_SHARE x the joint's length, SPREAD x the running
  mean residual x the depth factor: (z / Z_REF)^2 along, z / Z_REF across; the length against the larger).
  The running mean residual is expressed at Z_REF (each part divided by its depth factor), so a hand tip
  moved sideways 4 m from the sensor is judged by the noise across the ray there, not by the larger noise
  along it. A person who turns the hands fast widens it, a burst of glitches cannot (residuals enter the
  mean clipped at the tolerance). The 6 cm floor is the hand's shape, not the sensor's depth noise: a real
  Kinect v2 tip or thumb departs from its running offset by 3-14 cm at its 99th percentile at 2.5-3.9 m
  (docs/accuracy.md, branch recall4). The *constraint residual*, the distance to the expected offset, is
  published in place of a torque;
- otherwise the joint is repaired: the corrected anchor plus the expected offset. So it is while the hand
  or the anchor is itself repaired (their measurement is what failed, so an offset from it means nothing)
  and while the joint is missing (then held);
- repairs end with the evidence: a rejected offset that stays put for HOLD_FRAMES frames (the hand did
  change its shape) becomes the expected one.
One frame at a time, causal: the online step calls it after forward kinematics, offline runs it over the
corrected frames. Online, a body's calibration frames (before its model and kernel exist) are judged the
same way by calibration_rejects, against the median of the accepted calibration offsets before them, with
a spread that a spike among them cannot inflate (the median change of the offset); the kernel then starts
from the last accepted calibration offset (initial_offsets), so a person who just stepped in is protected
from the sixth frame on (MIN_CALIBRATION), not from the first frame after calibration plus one (issue 10: a
hand tip spiking on one of those frames reached the game).
"""
import numpy as np
from numba import njit

# the depth the running residual is expressed at, the depths clamped to, the calibration frames before one
# is judged: the jump test's own
from .jumps import MIN_CALIBRATION, Z_MAX, Z_MIN, Z_REF
from .numba_cache import CALLEE_ONLY, configure

configure()

DEVIATION_MIN = 0.06    # m: the Kinect's hand-tip noise (8 mm per axis on each end) stays below this
DEVIATION_SHARE = 0.5   # of the joint's length
SPREAD = 3.5            # times the running mean residual
SPREAD_WEIGHT = 1.0 / 30.0   # per frame: the running mean residual forgets over about a second
HOLD_FRAMES = 6         # a rejected offset this steady is the hand's new shape
AVERAGE = 0.7           # weight of an accepted offset in the running expected one
# Output states (dynamics.frames) and cause bits (dynamics.frames.CAUSE_*), repeated for the compiled code.
VALID, INFERRED_VALID, REPAIRED, HELD = 0, 1, 2, 3
CAUSE_OFFSET, CAUSE_CARRIED, CAUSE_MISSING = 64, 32, 16


def extremity_plan(model, lengths):
    """(joint, anchor, hand, length) arrays of the layout's unmodelled joints: the anchor is the layout
    parent, the hand the anchor itself or, for a thumb on the wrist, its modelled child; length the
    measured offset length from `lengths` (J,), as `model.measured_bone_lengths` gives them (NaN:
    unknown)."""
    lay, lengths_in = model.layout, np.asarray(lengths, dtype=np.float64)
    joints, anchors, hands = [], [], []
    for k in range(lay.n_joints):
        if lay.modelled[k] or lay.parents[k] < 0:
            continue
        p = lay.parents[k]
        joints.append(k)
        anchors.append(p)
        hands.append(next((c for c in lay.children(p) if lay.modelled[c]), p))
    return (np.array(joints, np.int64), np.array(anchors, np.int64), np.array(hands, np.int64),
            np.array([lengths_in[k] for k in joints], np.float64))


def _split(r, X):
    """(axial, lateral, z) of offsets' residuals r (n, 3) of joints at X (n, 3): the parts along and across
    the ray from the sensor, and the depth factor (z / Z_REF, clamped) as extremity_step takes them."""
    d = np.linalg.norm(X, axis=1)
    ax = (r * X).sum(axis=1) / np.maximum(d, 1e-9)
    lat = np.sqrt(np.maximum((r * r).sum(axis=1) - ax * ax, 0.0))
    return ax, lat, np.clip(d, Z_MIN, Z_MAX) / Z_REF


def calibration_rejects(layout, P_before, P, ok, carried):
    """The constraint over a body's calibration frames, before its model exists (online, frame by frame):
    whether each joint of P (J, 3; NaN where not ok) is an unmodelled one whose offset from its anchor
    leaves the offset expected from the accepted calibration frames P_before (n, J, 3) before it (their
    median: the first MIN_CALIBRATION frames are not judged, and a spike among them would lead a running
    average and reject the true offsets after it) by more than the tolerance extremity_step would give it
    there (the spread: the median change of the offset from frame to frame, which a spike among them does
    not move; the length: the median one). Judged from MIN_CALIBRATION frames on; not where the anchor or
    the hand is `carried` (J,) (put back by the jump test: an offset from it means nothing). A rejected
    joint is put back in P at its anchor plus the expected offset (a spike in the first frames neither
    reaches the game nor the body's lengths)."""
    out = np.zeros(layout.n_joints, np.bool_)
    if len(P_before) < MIN_CALIBRATION:
        return out
    for k in range(layout.n_joints):
        p = layout.parents[k]
        if layout.modelled[k] or p < 0 or not (ok[k] and ok[p]) or carried[p] or \
                any(carried[c] for c in layout.children(p) if layout.modelled[c]):
            continue
        seen = np.isfinite(P_before[:, k] - P_before[:, p]).all(axis=1)
        m, X = P_before[seen, k] - P_before[seen, p], P_before[seen, k]
        if len(m) < 3:
            continue
        ref = np.median(m, axis=0)      # not their running average: a spike on an unjudged frame would lead it
        length = float(np.median(np.linalg.norm(m, axis=1)))
        ax, lat, z = _split(np.diff(m, axis=0), X[1:])
        spread = float(np.median(np.sqrt(ax * ax / z ** 4 + lat * lat / z ** 2)))
        now = P[k] - P[p]
        ax, lat, z = (float(v[0]) for v in _split((now - ref)[None], P[k][None]))
        base = max(DEVIATION_MIN, DEVIATION_SHARE * length)
        tol, t_lat = max(base, SPREAD * spread * z * z), max(base, SPREAD * spread * z)
        if ax * ax / (tol * tol) + lat * lat / (t_lat * t_lat) > 1.0 or abs(np.linalg.norm(now) - length) > tol:
            out[k] = True
            P[k] = P[p] + ref
    return out


def initial_offsets(P, ext_joint, ext_anchor):
    """((E, 3), (E,)) the expected offset each extremity starts at, and whether it has one: its offset from
    its anchor on the last frame of P (n, J, 3; NaN where missing), a body's accepted calibration frames
    (the running average extremity_step keeps weighs the last accepted offset most)."""
    ref = np.zeros((len(ext_joint), 3))
    have = np.zeros(len(ext_joint), np.bool_)
    for e, (k, a) in enumerate(zip(ext_joint, ext_anchor)):
        m = P[:, k] - P[:, a]
        seen = np.flatnonzero(np.isfinite(m).all(axis=1))
        if len(seen):
            ref[e], have[e] = m[seen[-1]], True
    return ref, have


def initial_spread(P, ext_joint, ext_anchor):
    """(E,) the running mean residual each extremity starts at: the mean change of its offset from its
    anchor between consecutive frames of P (n, J, 3; NaN where missing), a body's first frames, expressed
    at Z_REF as extremity_step keeps it. A far or noisy hand is given the tolerance its own noise needs from
    the first frame, not a near one's."""
    out = np.zeros(len(ext_joint))
    for e, (k, a) in enumerate(zip(ext_joint, ext_anchor)):
        ax, lat, z = _split(np.diff(P[:, k] - P[:, a], axis=0), P[1:, k])
        step = np.sqrt(ax * ax / z ** 4 + lat * lat / z ** 2)
        step = step[np.isfinite(step)]
        if len(step) >= 2:
            out[e] = float(step.mean())
    return out


@njit(cache=True, **CALLEE_ONLY)
def extremity_step(ext_joint, ext_anchor, ext_hand, ext_length, P, ok, trk, trusted, joints_out, ref, have_ref,
                   spread, stable, last, out_state, out_resid, out_cause):
    """One frame. P/ok/trk the measurement (J, 3)/(J,)/(J,); trusted (J,) whether the measurement of a
    modelled joint is what is published (it follows the sensor); joints_out (J, 3) the published joints
    (the extremities' rows are written here, with out_state/out_resid/out_cause). Per extremity e: ref
    (E, 3) the expected offset, have_ref (E,), spread (E,) the running mean residual, stable (E,) frames
    the last rejected offset has stayed put, last (E, 3) that offset."""
    for e in range(ext_joint.shape[0]):
        k, p = ext_joint[e], ext_anchor[e]
        length = ext_length[e]
        base = DEVIATION_MIN
        if np.isfinite(length):
            base = max(base, DEVIATION_SHARE * length)
        resid = 0.0
        accept = False
        measured = ok[k] and ok[p] and trusted[p] and trusted[ext_hand[e]]
        # the tolerances across and along the ray from the sensor (the running residual at Z_REF, grown with
        # the depth as the sensor's noise: laterally as z, axially as z^2); tol the larger, for the length
        d = np.sqrt(P[k, 0] ** 2 + P[k, 1] ** 2 + P[k, 2] ** 2) if ok[k] else Z_REF
        z = min(Z_MAX, max(Z_MIN, d)) / Z_REF
        t_lat = max(base, SPREAD * spread[e] * z)
        tol = max(base, SPREAD * spread[e] * z * z)
        if measured:
            m0, m1, m2 = P[k, 0] - P[p, 0], P[k, 1] - P[p, 1], P[k, 2] - P[p, 2]
            size = np.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
            fits_length = not np.isfinite(length) or abs(size - length) <= tol
            if have_ref[e]:
                r0, r1, r2 = m0 - ref[e, 0], m1 - ref[e, 1], m2 - ref[e, 2]
                resid = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                ax = (r0 * P[k, 0] + r1 * P[k, 1] + r2 * P[k, 2]) / d if d > 1e-9 else 0.0
                lat2 = max(resid * resid - ax * ax, 0.0)
                accept = ax * ax / (tol * tol) + lat2 / (t_lat * t_lat) <= 1.0 and fits_length
                # the residual at Z_REF (what the sensor's noise there would make of it), clipped at the
                # tolerance there: a burst of glitches cannot widen it
                at_ref = np.sqrt(ax * ax / (z * z * z * z) + lat2 / (z * z))
                spread[e] += SPREAD_WEIGHT * (min(at_ref, max(tol / (z * z), t_lat / z)) - spread[e])
            else:
                accept = fits_length
            if not accept:
                moved = np.sqrt((m0 - last[e, 0]) ** 2 + (m1 - last[e, 1]) ** 2 + (m2 - last[e, 2]) ** 2)
                stable[e] = stable[e] + 1 if moved <= tol else 0
                last[e, 0], last[e, 1], last[e, 2] = m0, m1, m2
                if stable[e] >= HOLD_FRAMES:        # the hand changed its shape: this is the new offset
                    accept = True
                    have_ref[e] = False
            if accept:
                stable[e] = 0
                if have_ref[e]:
                    ref[e, 0] += AVERAGE * (m0 - ref[e, 0])
                    ref[e, 1] += AVERAGE * (m1 - ref[e, 1])
                    ref[e, 2] += AVERAGE * (m2 - ref[e, 2])
                else:
                    ref[e, 0], ref[e, 1], ref[e, 2] = m0, m1, m2
                    have_ref[e] = True
                joints_out[k, 0] = joints_out[p, 0] + m0
                joints_out[k, 1] = joints_out[p, 1] + m1
                joints_out[k, 2] = joints_out[p, 2] + m2
                out_state[k] = INFERRED_VALID if trk[k] == 1 else VALID
                out_cause[k] = 0
        if not accept:
            for j in range(3):
                joints_out[k, j] = joints_out[p, j]
                if have_ref[e]:
                    joints_out[k, j] += ref[e, j]
                elif ok[k] and ok[p]:           # nothing expected yet: the measured offset is all there is
                    joints_out[k, j] += P[k, j] - P[p, j]
            if measured:
                out_state[k], out_cause[k] = REPAIRED, CAUSE_OFFSET
            elif ok[k]:                         # measured, but the hand it hangs from is being repaired
                out_state[k], out_cause[k] = REPAIRED, CAUSE_CARRIED
            else:
                out_state[k], out_cause[k] = HELD, CAUSE_MISSING
        out_resid[k] = resid


@njit(cache=True)
def extremities_recording(ext_joint, ext_anchor, ext_hand, ext_length, P, OK, TRK, TRUSTED, JOINTS, STATE, RESID,
                          CAUSE, spread):
    """`extremity_step` over a whole recording (T frames): JOINTS (T, J, 3) the corrected joints
    (extremity rows written), STATE/RESID/CAUSE (T, J) written for the extremities; spread (E,) the
    running mean residuals to start from (initial_spread), updated."""
    n = ext_joint.shape[0]
    ref = np.zeros((n, 3))
    last = np.zeros((n, 3))
    have_ref = np.zeros(n, np.bool_)
    stable = np.zeros(n, np.int64)
    for t in range(P.shape[0]):
        extremity_step(ext_joint, ext_anchor, ext_hand, ext_length, P[t], OK[t], TRK[t], TRUSTED[t], JOINTS[t], ref,
                       have_ref, spread, stable, last, STATE[t], RESID[t], CAUSE[t])
