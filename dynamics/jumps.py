"""Jumps: a joint that leaves the place its neighbours' motion puts it, judged one frame at a time from
positions alone, with a noise model conditioned on the joint's distance from the sensor.

Why: torque and bone stretch miss small spikes (5-15 cm) on short or heavily loaded bones (the spine, a
knee, an ankle): a spine joint that jumps bends two short bones the opposite ways, the chest it carries
stays put, so the torques hardly move; a 5 cm jump is under the stretch test's 5 cm and 25 %. What a spike
does show is kinematic: the joint's own motion departs from its neighbours' for a frame or three.

The cue, per modelled joint k with data and two frames of history, at frame t:
- rho_x = P_x(t) - (X_x + h1 V_x), the departure of every joint x from its predicted position: X_x, V_x
  its position and velocity at the last frame, filtered from its accepted positions A (the measurement
  except where a jump was repaired) by a fading memory of THETA per frame (a critically damped
  alpha-beta filter, gains 1 - THETA^2 and (1 - THETA)^2; Brookner, "Tracking and Kalman filtering made
  easy", 1998), started on the line through its first two frames. The line through the last two frames
  alone (constant velocity, THETA = 0) has the noise of three frames in its departure: 6 sigma^2 of
  variance for white noise, where the filter's is 3.7 sigma^2. The price is lag: a constant relative
  acceleration moves the departure by 1 / (1 - THETA)^2 = 1.56 times what it moves the line's (the
  motion allowance below is counted in those units). On real Kinect v2 recordings (KERAAL,
  LabanotationSuite, NTU: 8 takes) the median departure is least for THETA 0.3-0.4 (0.73-0.87 of the
  line's), at 0.2 0.86-0.94 with its 90th percentile within 1.04 of the line's but on one take; 0.3
  doubles the lag, and put a clean walk's foot 5 cm off at its toe-off (tests/test_corrections.py);
- e_k = rho_k - sum_n w_kn rho_n over k's modelled neighbours n in the tree (parent and children), with
  weights proportional to 1 / bone length (for a joint between two, the linear interpolation along the
  chain). A chain moving rigidly, straight or turning, moves each joint as the interpolation of its
  neighbours, so real motion leaves e_k at the chain's flexion; a jump puts its whole size into e_k,
  into a neighbour's only w times it.
- e_k is judged against a noise model: a depth sensor's error along its ray grows with the square of the
  distance and across it linearly (Khoshelham and Elberink 2012, "Accuracy and resolution of Kinect depth
  data"), so e_k is split into its axial component (along the ray from the sensor, at the origin of the
  sensor's coordinates) and its lateral part, scaled by (z / Z_REF)^2 and z / Z_REF. The per-axis scale s_k
  of the scaled residual at the reference depth comes from its running median (a quantile tracker: a
  step of STEP up or down in log scale per frame, starting at S_PRIOR from the first frame), fed only by
  frames judged clean: a median is moved by how often the residual is large, not by how large it is, so
  spikes that escape, a burst of them, or the landings of a jump cannot inflate it (a running mean of
  squares let each one raise it, and the next spikes escaped in turn). The threshold is `alpha` s_k
  times the depth factor per component, combined with MOTION times the joint's own speed relative to
  its neighbours' over the last frame (a chain flexing fast changes its flexion's speed within a frame:
  real motion, whose size does not depend on the depth), never below `floor` metres (what a spike must
  reach to matter).
- A joint coming back from a long glitch departs from its (glitched) recent motion too: a departure that
  brings its bones nearer their calibrated lengths (by RETURN) is not blamed.
- Evidence is combined over the neighbourhood: a joint over its threshold is blamed only if taking it
  out (its rho replaced by its neighbours' interpolation) removes more of the neighbourhood's normalised
  residual energy (its own and its neighbours', whose e it enters) than taking out any neighbour does:
  both adjacent bones speak for it, and a neighbour's jump is not blamed on it.
- Bones do not stretch, and a rigid segment turning keeps its length: a joint on one bone (the head, a
  hand, a foot: the freest segments) is judged across its bone at LEAF times the threshold (its turn,
  real motion's heavy tail) and along it, beyond what the prediction itself changes the bone's length by
  (a turn's centripetal pull, which a prediction along straight lines overshoots), at RADIAL times a running
  noise scale of its own (noise or a jump; no motion allowance); a joint between two bones adds the
  length changes since the last frame of its bones to other such joints, at RADIAL times their running
  noise scales (the energy of the bone it shares with a neighbour counts for whichever of the two is
  taken out).
A blamed joint's measurement is replaced by an estimate, not held: its own prediction P_k - rho_k plus the
share c_k of its neighbours' interpolated departure n_k = rho_k - e_k that its own departure follows on
clean frames (c_k = 1: P_k - e_k, the position its neighbours' motion gives it). c_k is the regression
coefficient of rho_k on n_k, cov / var(n) = (var(rho) + var(n) - var(e)) / (2 var(n)) in [0, 1], from
running per-axis scales of rho_k, n_k and e_k (medians, fed by the same clean frames as s_k): a joint
moving with its chain (a wrist, e small) goes where the chain takes it; one keeping its own course while
its neighbours move (a shoulder beside a waving elbow: rho small, e as large as n) is not moved by their
motion (P - e put such a shoulder 31 mm off where it was measured 2 mm off the frames either side). That
position is the accepted one the next frame is judged against, so a spike of several frames stays caught
and its return is not; a put-back by less than `floor` is not made (the joint's own course explains the
measurement as well). A jump holds its offset until it snaps back, and a repeated put-back publishes the
measurement less the last frame's shift s (the offset held), not a fresh estimate from a history the
first put-back entered. It ends when the evidence ends: blame whose departure changes by more than
PLATEAU of itself from one frame to the next, or goes on for more than `frames` frames in a row, is the
measurement moving on: it is taken again (and judged afresh from two frames of its own); and after a
put-back the measurement is asked which of three explains it: the offset held (its own departure rho is
s again: a spike goes on), it came back (rho toward 0: its accepted course) or it went on from where it
was measured (rho beyond s: the body's burst, which a sensor shows as a step that carries on, the
joint's own raw track). Held within HOLD own noise scales (the running scale of rho) or SHARE of s along
s, the put-back goes on; short of that it is taken and its accepted course goes on; beyond it it is
taken and its history starts again from its own raw track (the last blamed frame's measurement, then
this one). A held spike keeps rho . s / |s|^2 within 0.88-1.22 (1st-99th percentile on the sweep's tune
half); the clean real wave's bursts went on to 1.2-1.4 or came back to 0.3-0.6. Sensor tracking states
are not used. One frame at a time, causal (frame t is decided when it arrives); offline runs the same
step over a recording. Online, a body's calibration frames are judged too (CalibrationJumps), and the
kernel starts from their history and noise (initial_state), so a person who just stepped in is protected
from the first judged frame.
"""
import functools

import numpy as np
from numba import njit

from .numba_cache import INLINED, configure

configure()

Z_REF = 2.5            # m: the depth the noise scale is expressed at
Z_MIN, Z_MAX = 0.5, 8.0     # m: depths beyond these are clamped (a frame whose origin is not the sensor)
S_PRIOR = 0.006        # m: per-axis noise scale at Z_REF before any frame is seen (a Kinect v2 joint's jitter)
S_MIN = 0.001          # m: the scale never learns below this
STEP = 0.05            # per frame: the running median's step (log scale): x1.6 or /1.6 in ten frames
MEDIAN = 0.888         # the median of a Gaussian residual's per-axis RMS over three axes, in scales
MEDIAN_1D = 0.6745     # ... and of its size along one axis
GROW2 = float(np.exp(2.0 * STEP))   # the running median's step, on a squared scale
MOTION = 1.0          # share of the joint's relative speed (per frame) its relative motion may change by in a frame
LEAF = 1.5            # a joint on one bone (head, hands, feet) must depart across it this many times its threshold
RADIAL = 4.0          # ... and along it this many noise scales (a Gaussian's two-sided tail there: 6e-5)
SHORT = 0.15          # m: shorter bones weigh as this in a joint's interpolation
RETURN = 0.02         # m: a departure that brings the joint's bones this much nearer their lengths came back
PLATEAU = 0.5         # a repeated blame must hold its departure within this share of the last one
HOLD = 4.0            # ... and its own departure within this many own noise scales of the last frame's shift
SHARE = 0.2           # ... or within this share of that shift (a put-back's own error leaks into it)
THETA = 0.2            # the prediction's fading memory per frame (module docstring)
GAIN_X, GAIN_V = 1.0 - THETA ** 2, (1.0 - THETA) ** 2    # its position and velocity gains
MAX_NEIGHBOURS = 4
MIN_CALIBRATION = 5    # calibration frames before one is judged: three departures behind it


def jump_plan(layout, lengths):
    """(nbr (J, MAX_NEIGHBOURS) int64, -1 padded; w (J, MAX_NEIGHBOURS); L (J, MAX_NEIGHBOURS) the bone
    lengths to them) of the modelled joints: each one's modelled parent and children, weighted by 1 /
    bone length (from `lengths` (J,), the bone ending at each joint; NaN: unknown, then equal weights;
    bones shorter than SHORT weigh as SHORT: a hand a few centimetres from its wrist is no steadier a
    guide to it than the elbow), normalised to sum 1."""
    J = layout.n_joints
    nbr = np.full((J, MAX_NEIGHBOURS), -1, np.int64)
    w = np.zeros((J, MAX_NEIGHBOURS))
    nlen = np.full((J, MAX_NEIGHBOURS), np.nan)
    lengths = np.asarray(lengths, dtype=np.float64)
    for k in range(J):
        if not layout.modelled[k]:
            continue
        p = layout.parents[k]
        near = ([(p, lengths[k])] if p >= 0 and layout.modelled[p] else []) + \
            [(c, lengths[c]) for c in layout.children(k) if layout.modelled[c]]
        if len(near) > MAX_NEIGHBOURS:
            raise ValueError(f"layout {layout.name}: joint {layout.names[k]} has more than {MAX_NEIGHBOURS} "
                             "modelled neighbours")
        inv = np.array([1.0 / max(L, SHORT) if np.isfinite(L) else np.nan for _, L in near])
        inv = np.where(np.isfinite(inv), inv, np.nanmean(inv) if np.isfinite(inv).any() else 1.0)
        for i, (n, L) in enumerate(near):
            nbr[k, i] = n
            w[k, i] = inv[i] / inv.sum()
            nlen[k, i] = L
    return nbr, w, nlen


def predicted(P, T):
    """jump_step's prediction over frames P (n, J, 3; NaN where missing) at times T (n,), as the kernel
    runs it: (hist (4, J, 3), hist_t (2,), have (J,)) after them, and rho (n, J, 3) each frame's departure
    from the prediction (NaN where a joint had no two frames in a row behind it)."""
    n, J = P.shape[0], P.shape[1]
    ok = np.isfinite(P).all(axis=2)
    hist = np.zeros((4, J, 3))
    hist_t = np.zeros(2)
    have = np.zeros(J, np.int64)
    rho = np.full(P.shape, np.nan)
    for i in range(n):
        h0, h1 = hist_t[1] - hist_t[0], T[i] - hist_t[1]
        on = ok[i] & (have >= 2)
        if h0 > 0:
            x, v = hist[2] + h0 * hist[3], hist[3]
            r = hist[1] - x
            x, v = x + GAIN_X * r, v + GAIN_V / h0 * r
            line_v = (hist[1] - hist[0]) / h0
        else:
            x, v, line_v = hist[2], hist[3], np.zeros((J, 3))
        old = (have >= 3)[:, None] & (h0 > 0)
        hist[2] = np.where(on[:, None], np.where(old, x, hist[1]), hist[2])
        hist[3] = np.where(on[:, None], np.where(old, v, line_v), hist[3])
        rho[i][on] = (P[i] - (hist[2] + h1 * hist[3]))[on]
        hist[0][ok[i]] = hist[1][ok[i]]
        hist[1][ok[i]] = P[i][ok[i]]
        have = np.where(ok[i], np.minimum(have + 1, 3), 0)
        hist_t[0], hist_t[1] = hist_t[1], T[i]
    return hist, hist_t, have, rho


def initial_state(P, T, nbr, nbw):
    """The jump test's state after a body's calibration frames P (n, J, 3; NaN where missing) at times T
    (n,), so that the first frame after them is judged (a person who just stepped in is protected from
    the first judged frame, not two frames later) by the body's own noise (a far or noisy body's feet
    depart from their neighbours' motion by centimetres every frame: a near body's scale would flag
    them): (hist (4, J, 3), hist_t (2,), have (J,), scale2 (J, 4)) as jump_step keeps them. Each joint's
    scale is the median of its departures' per-axis size over the calibration frames (as jump_step
    learns it, from the measurement: a median is not moved by a spike among them), and a joint on one
    bone's the median of its departures along the bone; the per-axis one never below S_PRIOR (the prior
    where fewer than three were measured)."""
    P = np.asarray(P, dtype=np.float64)
    n, J = P.shape[0], P.shape[1]
    hist, hist_t, have, rho = predicted(P, T)
    scale2 = np.full((J, 4), S_PRIOR * S_PRIOR)
    if n < 3:
        return hist, hist_t, have, scale2
    rho = rho[2:]                                  # (n-2, J, 3), NaN where not predicted
    for k in range(J):
        if nbr[k, 0] < 0:
            continue
        e = rho[:, k].copy()
        for i in range(nbr.shape[1]):
            if nbr[k, i] >= 0:
                e -= nbw[k, i] * rho[:, nbr[k, i]]
        seen = np.isfinite(e).all(axis=1)
        if seen.sum() < 3:
            continue
        e, Pk = e[seen], P[2:, k][seen]
        depth = np.linalg.norm(Pk, axis=1)
        ray = Pk / np.maximum(depth, 1e-9)[:, None]
        z = np.clip(depth, Z_MIN, Z_MAX) / Z_REF
        # never below the prior: a few first frames of a person standing still are no measure of the
        # motion to come (they only raise it, for a far or noisy body); the same of its own departure
        # and of its neighbours' (the put-back's weights)
        scale2[k, 0] = max(_axis_scale(e, ray, z), S_PRIOR) ** 2
        scale2[k, 2] = max(_axis_scale(rho[:, k][seen], ray, z), S_PRIOR) ** 2
        scale2[k, 3] = max(_axis_scale(rho[:, k][seen] - e, ray, z), S_PRIOR) ** 2
        if nbr[k, 1] < 0:
            # along the bone at the frame before (as _radial), beyond the prediction's own change of its length
            p = nbr[k, 0]
            b = (P[1:-1, k] - P[1:-1, p])[seen]
            length = np.maximum(np.linalg.norm(b, axis=1), 1e-6)
            bh = b / length[:, None]
            c = ((P[2:, k] - rho[:, k]) - (P[2:, p] - rho[:, p]))[seen]       # the predicted bone
            cos2 = (bh * ray).sum(axis=1) ** 2
            radial = (e * bh).sum(axis=1) + np.linalg.norm(c, axis=1) - length
            u = np.abs(radial) / np.sqrt(cos2 * z ** 4 + (1.0 - cos2) * z ** 2)
            good = np.isfinite(u)
            if good.sum() >= 3:
                scale2[k, 1] = max(float(np.median(u[good])) / MEDIAN_1D, S_MIN) ** 2
        else:
            # its bones' length changes from frame to frame (as _length_change), to the joints between two
            changes = []
            for n in nbr[k]:
                if n < 0 or nbr[n, 1] < 0:
                    continue
                a = P[1:, k] - P[1:, n]
                now = np.linalg.norm(a, axis=1)
                mid = 0.5 * (P[1:, k] + P[1:, n])
                depth = np.linalg.norm(mid, axis=1)
                cos2 = ((a * mid).sum(axis=1) / np.maximum(now * depth, 1e-9)) ** 2
                zm = np.clip(depth, Z_MIN, Z_MAX) / Z_REF
                change = now - np.linalg.norm(P[:-1, k] - P[:-1, n], axis=1)
                changes.append(np.abs(change) / np.sqrt(cos2 * zm ** 4 + (1.0 - cos2) * zm ** 2))
            u = np.concatenate(changes) if changes else np.zeros(0)
            u = u[np.isfinite(u)]
            if len(u) >= 3:
                scale2[k, 1] = max(float(np.median(u)) / MEDIAN_1D, S_MIN) ** 2
    return hist, hist_t, have, scale2


def _axis_scale(v, ray, z):
    """The per-axis scale at Z_REF of departures v (n, 3) at unit rays ray (n, 3) and depth factors z (n,):
    the median of their depth-scaled per-axis RMS, in scales (as jump_step's running median learns it)."""
    ax = (v * ray).sum(axis=1)
    lat = np.maximum((v * v).sum(axis=1) - ax * ax, 0.0)
    return float(np.median(np.sqrt((ax * ax / z ** 4 + lat / z ** 2) / 3.0))) / MEDIAN


class CalibrationJumps:
    """The jump test over a body's calibration frames, before its model exists (online, frame by frame):
    each frame with at least three judged-before departures behind it (MIN_CALIBRATION frames) is judged
    by `jump_step` itself, the plan from the bone lengths measured so far (median) and the state from the
    accepted frames so far (initial_state: the noise scale is theirs). A joint that jumped is put back
    where its neighbours' motion takes it, in the frame published and in the frame calibration measures
    the bones on (a spike in the first frames neither reaches the game nor the body's lengths)."""

    def __init__(self, layout, alpha, floor, frames):
        J = layout.n_joints
        self.layout, self.alpha, self.floor, self.frames = layout, float(alpha), float(floor), float(frames)
        self.run = np.zeros(J, np.int64)         # kept between frames and handed to the kernel (jump_step)
        self.e_last = np.zeros((J, 6))
        self._scratch = (np.zeros((J, 3)), np.zeros((J, 3)), np.zeros((J, 3)), np.zeros((J, 2)), np.zeros(J),
                         np.zeros((J, MAX_NEIGHBOURS + 1)), np.zeros(J), np.zeros(J, np.bool_))
        self.jumped = np.zeros(J, np.bool_)

    def judge(self, P_before, T_before, P, ok, t):
        """Whether any joint of P (J, 3; NaN where not ok) at time t jumped against the accepted frames
        P_before (n, J, 3) at T_before (n,); P is rewritten there, self.jumped marks them."""
        from .model import measured_bone_lengths
        self.jumped[:] = False
        if len(P_before) < MIN_CALIBRATION:
            self.run[:] = 0
            return False
        nbr, w, nlen = (_read_only(a) for a in jump_plan(self.layout, measured_bone_lengths(
            self.layout, P_before, min_frames=3)))
        hist, hist_t, have, scale2 = initial_state(P_before, T_before, nbr, w)
        X = np.where(ok[:, None], P, 0.0)
        rho, e, ray, thr, r2, lr2, gain, judged = self._scratch
        any_jump = _calibration_jump_step()(
            X, np.ascontiguousarray(ok), float(t), nbr, w, nlen, hist, hist_t, have, scale2, self.run, self.e_last, rho,
            e, ray, thr, r2, lr2, gain, judged, self.jumped, self.alpha, self.floor, self.frames)
        P[ok] = X[ok]
        return any_jump


@functools.cache
def _calibration_jump_step():
    """jump_step's overload for the online step's argument types (borrowed arrays: dynamics.borrowed), so
    that it is compiled once for both callers."""
    from .borrowed import Borrowing
    from .stage_call import signature

    return Borrowing(jump_step, signature("jump_step"))


def _read_only(a):
    """A read-only view: the online kernel's plan arrays are read-only, so jump_step is called with the
    one type it is compiled for (dynamics.warm)."""
    v = np.ascontiguousarray(a).view()
    v.flags.writeable = False
    return v


@njit(cache=True, **INLINED)
def _r2(v0, v1, v2, a0, a1, a2, t_ax2, t_lat2):
    """Squared size of v against the squared thresholds along the unit ray a and across it."""
    ax = v0 * a0 + v1 * a1 + v2 * a2
    lat = max(v0 * v0 + v1 * v1 + v2 * v2 - ax * ax, 0.0)
    return ax * ax / t_ax2 + lat / t_lat2


@njit(cache=True, **INLINED)
def _radial(P, rho, hist, k, p, e0, e1, e2, a0, a1, a2):
    """(along, proj, depth factor, b0, b1, b2) of joint k on one bone from its parent p: the part of its
    departure e along the bone (b, at the last frame) beyond what the prediction itself changes the bone's
    length by (the predicted bone, P - rho at both ends, against the last one: a turn's centripetal pull,
    which a prediction along straight lines overshoots), e's projection on b, and the noise's depth factor
    along b (the ray a: axial (z/Z_REF)^2, lateral z/Z_REF, without z). A zero bone: b = 0."""
    b0, b1, b2 = hist[1, k, 0] - hist[1, p, 0], hist[1, k, 1] - hist[1, p, 1], hist[1, k, 2] - hist[1, p, 2]
    length = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    if length <= 1e-6:
        return 0.0, 0.0, 1.0, 0.0, 0.0, 0.0
    b0, b1, b2 = b0 / length, b1 / length, b2 / length
    c0 = P[k, 0] - rho[k, 0] - P[p, 0] + rho[p, 0]
    c1 = P[k, 1] - rho[k, 1] - P[p, 1] + rho[p, 1]
    c2 = P[k, 2] - rho[k, 2] - P[p, 2] + rho[p, 2]
    proj = e0 * b0 + e1 * b1 + e2 * b2
    cos2 = (b0 * a0 + b1 * a1 + b2 * a2) ** 2
    return proj + np.sqrt(c0 * c0 + c1 * c1 + c2 * c2) - length, proj, cos2, b0, b1, b2


@njit(cache=True, **INLINED)
def _length_change(P, hist, k, n):
    """(change, f2) of the bone between joints k and n: its length now less its accepted length at the
    last frame (a rigid bone turning keeps it), and the square of the noise's depth factor along it at its
    middle (axial (z/Z_REF)^2, lateral z/Z_REF). Two square roots, no more: it runs for every bone."""
    a0, a1, a2 = P[k, 0] - P[n, 0], P[k, 1] - P[n, 1], P[k, 2] - P[n, 2]
    now2 = a0 * a0 + a1 * a1 + a2 * a2
    b0, b1, b2 = hist[1, k, 0] - hist[1, n, 0], hist[1, k, 1] - hist[1, n, 1], hist[1, k, 2] - hist[1, n, 2]
    m0, m1, m2 = P[k, 0] + P[n, 0], P[k, 1] + P[n, 1], P[k, 2] + P[n, 2]     # twice the middle
    depth2 = m0 * m0 + m1 * m1 + m2 * m2
    cos2 = (a0 * m0 + a1 * m1 + a2 * m2) ** 2 / (now2 * depth2) if now2 > 1e-18 and depth2 > 1e-18 else 0.0
    z2 = min(4.0 * Z_MAX * Z_MAX, max(4.0 * Z_MIN * Z_MIN, depth2)) / (4.0 * Z_REF * Z_REF)
    return np.sqrt(now2) - np.sqrt(b0 * b0 + b1 * b1 + b2 * b2), cos2 * z2 * z2 + (1.0 - cos2) * z2


@njit(cache=True, **INLINED)
def _chained(nbr, ok, have, k, n):
    """Whether the bone between k and n is judged by its length change: both ends between two bones (a
    joint on one bone is judged along its bone by _leaf_r2), measured now and at the last frame."""
    return n >= 0 and nbr[n, 1] >= 0 and nbr[k, 1] >= 0 and ok[n] and have[n] >= 1 and ok[k] and have[k] >= 1


@njit(cache=True, **INLINED)
def _leaf_r2(P, rho, hist, k, p, e0, e1, e2, a0, a1, a2, t_ax2, t_lat2, rscale2, z, floor):
    """The departure e of a joint on one bone (head, hand, foot; p its parent) against its thresholds
    (squared) t_ax2, t_lat2 along and across the ray a. A rigid segment turning about its parent changes its bone's
    direction, not its length: the departure across the bone is the segment's angular acceleration
    (real motion's heavy tail: judged at LEAF times the thresholds); the part along it, beyond the
    centripetal pull of the turn, is the sensor's noise along the bone or a jump: judged at RADIAL times
    its own running noise scale rscale2 (no motion allowance)."""
    radial, proj, cos2, b0, b1, b2 = _radial(P, rho, hist, k, p, e0, e1, e2, a0, a1, a2)
    across = _r2(e0 - proj * b0, e1 - proj * b1, e2 - proj * b2, a0, a1, a2, t_ax2, t_lat2) / (LEAF * LEAF)
    t_r2 = max(RADIAL * RADIAL * rscale2 * (cos2 * z ** 4 + (1.0 - cos2) * z * z), floor * floor)
    return across + radial * radial / t_r2


@njit(cache=True)
def bone_fit(P, ok, k, e, nbr, nlen):
    """(measured, repaired): the summed departures from their calibrated lengths of joint k's bones to its
    measured neighbours, with k as measured and with k put back by e[k] (P[k] - e[k])."""
    meas, sub = 0.0, 0.0
    for i in range(nbr.shape[1]):
        n = nbr[k, i]
        if n >= 0 and ok[n] and np.isfinite(nlen[k, i]):
            a, b = 0.0, 0.0
            for j in range(3):
                a += (P[k, j] - P[n, j]) ** 2
                b += (P[k, j] - e[k, j] - P[n, j]) ** 2
            meas += abs(np.sqrt(a) - nlen[k, i])
            sub += abs(np.sqrt(b) - nlen[k, i])
    return meas, sub


@njit(cache=True)          # with its Python wrapper: CalibrationJumps calls it from Python
def jump_step(P, ok, t, nbr, nbw, nlen, hist, hist_t, have, scale2, run, e_last, rho, e, ray, thr, r2, lr2, gain,
              judged, jumped, alpha, floor, frames):
    """One frame. P (J, 3) the measurement (legs un-swapped), ok (J,) its usable joints; P is rewritten
    where a joint jumped (jumped (J,) set there; e[k] is then the shift it was put back by). State kept
    between frames: hist (4, J, 3) the accepted positions of the last two frames at hist_t (2,), then each
    joint's filtered position and velocity (per second) at the first of them (the last frame's accepted
    position is taken in when the next frame comes: the online step may still rewrite it); have (J,)
    frames of history per joint (0-3: three, the filter has one), scale2
    (J, 4) the running per-axis noise scale squared at Z_REF of e, that of its bones' length changes (of a
    joint on one bone: along its bone), the per-axis ones of rho (its own departure) and of rho - e (its
    neighbours' interpolated departure), run (J,) frames
    in a row blamed, e_last (J, 6) the departure and the measurement at the last blamed frame. Scratch: rho, e (J, 3), ray
    (J, 3), thr (J, 2) (the thresholds, squared), r2, gain (J,), lr2 (J, 5), judged (J,). Returns whether
    any joint jumped."""
    J = P.shape[0]
    h0 = hist_t[1] - hist_t[0]
    h1 = t - hist_t[1]
    ratio = h1 / h0 if h0 > 0 else 0.0
    for k in range(J):
        jumped[k] = False
        judged[k] = False
        if ok[k] and have[k] >= 2:
            # the joint's filtered state (hist[2], hist[3]) takes in its last accepted position now, when
            # that position is final (the online step may still rewrite it after the frame), then predicts
            for j in range(3):
                if have[k] >= 3 and h0 > 0:
                    p = hist[2, k, j] + h0 * hist[3, k, j]
                    r = hist[1, k, j] - p
                    hist[2, k, j] = p + GAIN_X * r
                    hist[3, k, j] += GAIN_V / h0 * r
                else:           # two frames: the line through them (the constant velocity)
                    hist[2, k, j] = hist[1, k, j]
                    hist[3, k, j] = (hist[1, k, j] - hist[0, k, j]) / h0 if h0 > 0 else 0.0
                rho[k, j] = P[k, j] - (hist[2, k, j] + h1 * hist[3, k, j])
    for k in range(J):
        if not (ok[k] and have[k] >= 2) or nbr[k, 0] < 0:
            continue
        wsum = 0.0
        for i in range(nbr.shape[1]):
            n = nbr[k, i]
            if n >= 0 and ok[n] and have[n] >= 2:
                wsum += nbw[k, i]
        if wsum <= 0.0:
            continue
        # and the joint's own motion relative to its neighbours over the last frame (u): a chain flexing
        # fast changes its flexion's speed by a share of that speed within a frame
        u0, u1, u2 = hist[1, k, 0] - hist[0, k, 0], hist[1, k, 1] - hist[0, k, 1], hist[1, k, 2] - hist[0, k, 2]
        for j in range(3):
            e[k, j] = rho[k, j]
        for i in range(nbr.shape[1]):
            n = nbr[k, i]
            if n >= 0 and ok[n] and have[n] >= 2:
                w = nbw[k, i] / wsum
                for j in range(3):
                    e[k, j] -= w * rho[n, j]
                u0 -= w * (hist[1, n, 0] - hist[0, n, 0])
                u1 -= w * (hist[1, n, 1] - hist[0, n, 1])
                u2 -= w * (hist[1, n, 2] - hist[0, n, 2])
        # (in the filter's departure a steady change of that speed shows 1 / GAIN_V times, as in the line's)
        m2 = (MOTION * ratio * (1.0 / GAIN_V if have[k] >= 3 else 1.0)) ** 2 * (u0 * u0 + u1 * u1 + u2 * u2)
        z = np.sqrt(P[k, 0] ** 2 + P[k, 1] ** 2 + P[k, 2] ** 2)
        for j in range(3):
            ray[k, j] = P[k, j] / z if z > 0 else (1.0 if j == 2 else 0.0)
        z = min(Z_MAX, max(Z_MIN, z)) / Z_REF
        s2 = alpha * alpha * scale2[k, 0]
        thr[k, 0] = max(s2 * z ** 4 + m2, floor * floor)     # squared, as _r2 takes them
        thr[k, 1] = max(s2 * z * z + m2, floor * floor)
        r2[k] = _r2(e[k, 0], e[k, 1], e[k, 2], ray[k, 0], ray[k, 1], ray[k, 2], thr[k, 0], thr[k, 1])
        if nbr[k, 1] < 0:
            r2[k] = _leaf_r2(P, rho, hist, k, nbr[k, 0], e[k, 0], e[k, 1], e[k, 2], ray[k, 0], ray[k, 1],
                             ray[k, 2], thr[k, 0], thr[k, 1], scale2[k, 1], z, floor)
        judged[k] = True
    # a joint between two bones: the lengthening of its bones to other such joints is evidence too (bones
    # do not grow; a turn keeps a bone's length); a bone measured shorter may be a limb folding out of
    # the sensor's view (an occlusion's collapse, dynamics.occlusion's to judge: putting its joints back
    # would hide the fold from it), so shortening is not counted. Each bone once (from its lower index
    # end), against RADIAL times its ends' running noise scales of length changes, which it feeds (a
    # median tracker fed every frame: a jump moves it one step as any frame does); lr2[k, 0] the sum over
    # k's bones, lr2[k, 1 + i] the bone to nbr[k, i]
    for k in range(J):
        for i in range(lr2.shape[1]):
            lr2[k, i] = 0.0
    for k in range(J):
        for i in range(nbr.shape[1]):
            n = nbr[k, i]
            if n > k and _chained(nbr, ok, have, k, n):
                change, f2 = _length_change(P, hist, k, n)
                t2 = max(RADIAL * RADIAL * 0.5 * (scale2[k, 1] + scale2[n, 1]) * f2, floor * floor)
                term = max(change, 0.0) ** 2 / t2
                lr2[k, 0] += term
                lr2[k, 1 + i] = term
                lr2[n, 0] += term
                for m in range(nbr.shape[1]):
                    if nbr[n, m] == k:
                        lr2[n, 1 + m] = term
                c2 = change * change
                for x in (k, n):
                    grow = c2 > MEDIAN_1D * MEDIAN_1D * scale2[x, 1] * f2
                    scale2[x, 1] = max(scale2[x, 1] * (GROW2 if grow else 1.0 / GROW2), S_MIN * S_MIN)
    for k in range(J):
        if judged[k]:
            r2[k] += lr2[k, 0]
    # evidence over the neighbourhood: what taking k out explains (its own residual, and its share of its
    # judged neighbours' residuals, which it enters with their weight for it, and the length change of
    # the bone it shares with them)
    for k in range(J):
        gain[k] = -1.0
        if not judged[k] or r2[k] <= 1.0:
            continue
        g = r2[k]
        for i in range(nbr.shape[1]):
            n = nbr[k, i]
            if n < 0 or not judged[n]:
                continue
            wn, wsum = 0.0, 0.0
            for m in range(nbr.shape[1]):
                x = nbr[n, m]
                if x >= 0 and ok[x] and have[x] >= 2:
                    wsum += nbw[n, m]
                    if x == k:
                        wn = nbw[n, m]
            wn /= wsum
            g += r2[n] - lr2[n, 0] - _r2(e[n, 0] + wn * e[k, 0], e[n, 1] + wn * e[k, 1], e[n, 2] + wn * e[k, 2],
                                         ray[n, 0], ray[n, 1], ray[n, 2], thr[n, 0], thr[n, 1]) + lr2[k, 1 + i]
        gain[k] = g
    for k in range(J):
        best = gain[k] > 0.0
        for i in range(nbr.shape[1]):
            n = nbr[k, i]
            if best and n >= 0 and gain[n] >= gain[k] and (gain[n] > gain[k] or n < k):
                best = False
        if best:
            # a joint that comes back from a long glitch departs from its (glitched) recent motion too, but
            # toward its bones' lengths: not a jump
            meas, sub = bone_fit(P, ok, k, e, nbr, nlen)
            if meas < sub - RETURN:
                best = False
        if best and run[k] > 0:
            # a jump holds its offset (a plateau) until it snaps back; a departure that grows from frame
            # to frame is the measurement moving on from where the repair put it
            d2, l2 = 0.0, 0.0
            for j in range(3):
                d2 += (e[k, j] - e_last[k, j]) ** 2
                l2 += e_last[k, j] ** 2
            if d2 > PLATEAU * PLATEAU * l2:
                best = False
                run[k] = frames
        if best and run[k] > 0:
            # which explains the measurement: the offset held (a spike goes on: its own departure rho is
            # the last frame's shift s again) or not, along s beyond HOLD of its own noise scales: short of
            # it, the measurement came back (taken, its accepted course goes on); beyond it, the measurement
            # went on from where it was measured, as the body does after a burst (taken, and its history
            # starts again from its measured track: the last frame's measurement, then this one)
            s0, s1, s2 = e_last[k, 3] - hist[1, k, 0], e_last[k, 4] - hist[1, k, 1], e_last[k, 5] - hist[1, k, 2]
            n2 = s0 * s0 + s1 * s1 + s2 * s2
            if n2 > 0.0:
                x = (rho[k, 0] * s0 + rho[k, 1] * s1 + rho[k, 2] * s2) / n2 - 1.0
                z = min(Z_MAX, max(Z_MIN, P[k, 0] * ray[k, 0] + P[k, 1] * ray[k, 1] + P[k, 2] * ray[k, 2])) / Z_REF
                z2 = z * z * scale2[k, 2]
                if x * x > SHARE * SHARE and \
                        _r2(x * s0, x * s1, x * s2, ray[k, 0], ray[k, 1], ray[k, 2], z2 * z * z, z2) > HOLD * HOLD:
                    best = False
                    if x > 0.0:
                        run[k] = -1
        if best:
            run[k] += 1
            jumped[k] = run[k] <= frames
            for j in range(3):
                e_last[k, j] = e[k, j]
        elif run[k] > 0:
            run[k] = frames + 1 if run[k] >= frames else 0
    # learn the noise scale from the joints judged clean whose neighbourhood is clean too
    for k in range(J):
        if not judged[k] or jumped[k]:
            continue
        clean = True
        for i in range(nbr.shape[1]):
            n = nbr[k, i]
            if n >= 0 and jumped[n]:
                clean = False
        if not clean:
            continue
        # (squared throughout, the step a constant factor: no root or exponential per joint)
        z = min(Z_MAX, max(Z_MIN, P[k, 0] * ray[k, 0] + P[k, 1] * ray[k, 1] + P[k, 2] * ray[k, 2])) / Z_REF
        z2 = z * z
        grow = _r2(e[k, 0], e[k, 1], e[k, 2], ray[k, 0], ray[k, 1], ray[k, 2], z2 * z2, z2) / 3.0 > \
            MEDIAN * MEDIAN * scale2[k, 0]
        scale2[k, 0] = max(scale2[k, 0] * (GROW2 if grow else 1.0 / GROW2), S_MIN * S_MIN)
        grow = _r2(rho[k, 0], rho[k, 1], rho[k, 2], ray[k, 0], ray[k, 1], ray[k, 2], z2 * z2, z2) / 3.0 > \
            MEDIAN * MEDIAN * scale2[k, 2]
        scale2[k, 2] = max(scale2[k, 2] * (GROW2 if grow else 1.0 / GROW2), S_MIN * S_MIN)
        grow = _r2(rho[k, 0] - e[k, 0], rho[k, 1] - e[k, 1], rho[k, 2] - e[k, 2], ray[k, 0], ray[k, 1], ray[k, 2],
                   z2 * z2, z2) / 3.0 > MEDIAN * MEDIAN * scale2[k, 3]
        scale2[k, 3] = max(scale2[k, 3] * (GROW2 if grow else 1.0 / GROW2), S_MIN * S_MIN)
        if nbr[k, 1] < 0:       # a joint on one bone: the noise along its bone
            radial, proj, cos2, b0, b1, b2 = _radial(P, rho, hist, k, nbr[k, 0], e[k, 0], e[k, 1], e[k, 2],
                                                     ray[k, 0], ray[k, 1], ray[k, 2])
            grow = radial * radial > MEDIAN_1D * MEDIAN_1D * scale2[k, 1] * (cos2 * z2 * z2 + (1.0 - cos2) * z2)
            scale2[k, 1] = max(scale2[k, 1] * (GROW2 if grow else 1.0 / GROW2), S_MIN * S_MIN)
    # a jumped joint is put back at its own prediction (P - rho) plus the share of its neighbours'
    # departure n = rho - e that its own departure follows on clean frames: the regression coefficient
    # of rho on n, cov / var(n) = (var(rho) + var(n) - var(e)) / (2 var(n)), from the running scales, in
    # [0, 1] (1: P - e, where its neighbours' motion takes it). A joint that keeps its own course while
    # its neighbours move (a shoulder beside a waving elbow: rho small, e as large as n) is put where
    # its course takes it, not moved by their motion; one that moves with its chain (e small) where the
    # chain takes it
    any_jump = False
    for k in range(J):
        if jumped[k]:
            beta = min(1.0, max(0.0, 0.5 * (scale2[k, 2] + scale2[k, 3] - scale2[k, 0]) / scale2[k, 3]))
            for j in range(3):
                e[k, j] = e_last[k, 3 + j] - hist[1, k, j] if run[k] > 1 else rho[k, j] + beta * (e[k, j] - rho[k, j])
            # ... unless that moves it by less than a jump must reach to matter (`floor`): its own course
            # (beta near 0) explains the measurement as well, within its noise
            if e[k, 0] * e[k, 0] + e[k, 1] * e[k, 1] + e[k, 2] * e[k, 2] < floor * floor:
                jumped[k] = False
                run[k] = 0
                continue
            any_jump = True
            for j in range(3):
                e_last[k, 3 + j] = P[k, j]
                P[k, j] -= e[k, j]
    # the accepted positions become the history; a joint taken again after a run of blame starts afresh
    # (its accepted velocity was the repair's, not the measurement's)
    hist_t[0], hist_t[1] = hist_t[1], t
    for k in range(J):
        if ok[k]:
            for j in range(3):
                hist[0, k, j] = e_last[k, 3 + j] if run[k] < 0 else hist[1, k, j]
                hist[1, k, j] = P[k, j]
            have[k] = 1 if run[k] > frames else (2 if run[k] < 0 else min(have[k] + 1, 3))
        else:
            have[k] = 0
        if run[k] > frames or run[k] < 0:
            run[k] = 0
    return any_jump


@njit(cache=True)
def jumps_recording(P, OK, T, nbr, nbw, nlen, alpha, floor, frames, JUMPED, DEPART):
    """`jump_step` over a whole recording, in order: P (F, J, 3) rewritten where a joint jumped, JUMPED
    (F, J) set there, DEPART (F, J) each judged joint's departure against its threshold (r2; 0 where not
    judged)."""
    F, J = P.shape[0], P.shape[1]
    hist = np.zeros((4, J, 3))
    hist_t = np.zeros(2)
    have = np.zeros(J, np.int64)
    scale2 = np.full((J, 4), S_PRIOR * S_PRIOR)
    run = np.zeros(J, np.int64)
    e_last = np.zeros((J, 6))
    rho, e, ray = np.zeros((J, 3)), np.zeros((J, 3)), np.zeros((J, 3))
    thr, r2, lr2, gain = np.zeros((J, 2)), np.zeros(J), np.zeros((J, MAX_NEIGHBOURS + 1)), np.zeros(J)
    judged = np.zeros(J, np.bool_)
    for f in range(F):
        jump_step(P[f], OK[f], T[f], nbr, nbw, nlen, hist, hist_t, have, scale2, run, e_last, rho, e, ray, thr, r2,
                  lr2, gain, judged, JUMPED[f], alpha, floor, frames)
        for k in range(J):
            DEPART[f, k] = r2[k] if judged[k] else 0.0
