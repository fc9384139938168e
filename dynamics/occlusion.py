"""Occluded limbs: a limb the sensor has lost while it still reports it, detected from what the limb does
relative to what carries it, and its pose predicted while it is hidden.

A Kinect that loses an arm or a leg behind the body keeps reporting it: frozen where it was last seen (it
moves with the shoulder or hip, rigidly), or pulled into the torso (its bones shrink). Neither is a jump the
torque detector sees: a frozen limb moves smoothly with its carrier, a collapse is over in a few frames and
then still. So each limb (an arm below its shoulder, a leg below its hip; the carrier is that joint) is
judged on its own evidence, one frame at a time, causally:
- frozen: every joint of the limb keeps its offset from the carrier, or its own position in the sensor's
  space, to within FREEZE_MAX and a quarter of the limb's own noise level (the running mean size of the
  offsets' second differences, which jitter always has) for FREEZE_FRAMES frames in a row, after the limb
  was moving and while the carrier moves. Zero motion is what a held measurement looks like, whether the
  tracker holds the limb's last pose on the body (as the sweep's freeze does) or its last positions in
  camera space while the body moves on; a real limb, even one held still, jitters (a frozen limb's first
  frames are still right as held, so waiting for them costs little);
- shrunk: the limb's bones below its first joint (forearm and hand; shin and foot) measure shorter than
  their recent lengths by one share, every bone's evidence combined (each bone's share against its own
  running mean, weighted by its inverse running variance, so that a noisy hand bone does not drown the
  forearm), by more than max(SHRINK_MIN, SHRINK_SPREAD standard deviations of that combination) for
  SHRINK_FRAMES frames in a row, or lastingly: its short running mean (PERSIST_TIME, each frame counted
  up to the one-frame bar) beyond max(SHRINK_MIN, SHRINK_SPREAD of that mean's own running standard
  deviations) with the frame itself beyond SHRINK_MIN (bones do not shorten, and their noise does not
  last, so a shortening within one frame's noise that lasts is evidence too); a shrink below
  SHRINK_ALONE counts only where pushing the limb back out (below) explains its first bone too. The
  running moments learn from trusted frames, winsorised at SHRINK_LEARN standard deviations, so that a slow drift below the bar cannot teach the limb that it is
  that short. Until those moments hold SHRINK_KNOWN of weight (0.45 s), a body that just entered is
  judged from its first trusted frame on (each bone's length known to LENGTH_FLOOR at best), and a
  shrink counts only beyond SHRINK_ALONE and where the push-out explains the first bone (a collapse in a
  body's first frames is caught as later ones are). The sensor calling every joint of the limb INFERRED is weak evidence only:
  it lowers the bar by INFERRED_EASE.
The evidence ends, and with it the repair, the frame the measurement is plausible again (the limb moves
relative to its carrier again; the shrink is back below SHRINK_RELEASE of the bar) or at the horizon,
after which the limb is followed as measured until its evidence has cleared once. For QUIET_FRAMES after a
release the limb's snap back is not held against it by the point repair.

While a limb is occluded, the offsets of its joints from the carrier are predicted from the last trusted
frame (what was published: spikes there are already repaired), per coordinate,
    x(d) = mu + (x0 - mu + v0 * carry * (1 - exp(-d / carry))) * exp(-d / revert)
           + (1 - exp(-d / revert)) * r2 * cov / var_o * (y(d) - mu_o)
with x0, v0 the last trusted offset and velocity, mu its running mean (forgetting over `mean_time`), d the
time since; the velocity carries the limb on for a moment, then the pull toward the middle of the recent
motion takes over (for a limb that swings, walks or waves, the best guess for a pose not seen for a
while). The last term is what the other limb of the pair (the other arm, the other leg), still measured,
tells: the running regression of this offset's deviation on the other limb's (y, its running mean mu_o;
cov, var_o, var_s running moments), weighted by the share of variance it explained (r2 = cov^2 / (var_o
var_s)) and bounded by PARTNER_BOUND of this limb's own standard deviations: anti-phase in gait gives a
negative gain, symmetric motion a positive one, unrelated limbs none. On the sweep's tune clips, with
perfect detection, the first line beat holding the limb by 14-22 % over occlusions of 0.2-2 s (a damped
coast and a full regression on the other limbs did worse than holding: noise, and over-fitting), the
partner term by 10 % more. That x(d) is then drawn toward the other limb's mirror image at a lag,
    x <- x + g * (R(t)^T (M z(t - lag) + b + r * exp(-d / revert)) - x)
with z the other limb's offsets in the body's axes (R: lateral from the right carrier to the left, up
from the hips to the shoulders, forward), M the mirror (the lateral axis negated), b a constant, r the
residual at the last trusted frame: many motions are symmetric (both arms raised, a jump) or
anti-phase (gait, arm swing: the other limb half a cycle ago). The lag, b and the weight g are fitted
and judged at the onset on the frames before it (_twin_fit): g is the share of the variance of the
frames just before the onset that the twin, fitted on the frames before those, predicted, so it is
zero where the motion is not of that kind. The limbs' published offsets in the body's axes are kept
for that in a ring of RING frames.

A shrunk limb is first pushed back out (_push_out): a sensor that loses a limb against the torso pulls its
joints along their lines to the torso (the middle of the spine for an arm, the pelvis for a leg), all
by one share, so its bones shrink by that share and keep their directions; dividing each joint's offset
from the torso joint by the measured share puts the limb back. That is taken only where it puts the
first bone (carrier to first joint, which the share was not measured on) back to its recent length
within RADIAL_FIT plus RADIAL_SIGMAS times the error the push amplifies: an independent check of the
model, which a shrink of another kind fails. Where it fails, the limb's bones below its first joint keep
their measured directions and only its first bone is predicted, blended with its measured direction
while the shrink is small (SHRINK_SOME .. SHRINK_FULL). The predicted positions replace the limb's input;
inverse kinematics then puts them on the body's fixed bone lengths. A pushed limb's joints that the
dynamic model leaves out (a hand tip, a thumb: pulled by the same share) are pushed back with it, so that
their constraint on the hand (dynamics.extremities) judges the sensor's hand shape, not a pulled offset.

Offline (`fill_occlusions`) the same evidence finds the occluded runs, and each is filled from both sides:
the prediction forward from the last trusted frame before it and backward from the first one after it
(the running moments as weighted sums over the trusted frames on that side), weighted linearly by
nearness; a shrunk frame is pushed back out where that fits, its bones' shares judged against their
medians over the recording's trusted frames.
"""
import numpy as np
from numba import njit

from .model import offset_lengths
from .numba_cache import CALLEE_ONLY, configure, python_twin

configure()

N_LIMBS = 4             # left arm, right arm, left leg, right leg
LIMB_JOINTS = 3         # modelled joints below the carrier at most (elbow, wrist, hand)
FREEZE_SHARE = 0.25     # of the limb's noise level: relative motion below this is held, not measured
FREEZE_MAX = 0.0005     # m per frame: ... and never above this
FREEZE_FRAMES = 3       # frames in a row a limb must stay so before it is taken for frozen (a held limb's
                        # first frames are still right: waiting costs little, a false freeze costs more)
MOVING = 0.002          # m per frame: the limb's running relative speed above which it was moving
CARRIER_MOVING = 0.0003  # m per frame: the carrier moved at least this much at the onset of a freeze
NOISE_TIME = 1.0        # s: the limb's noise level and speed forget over this
SHRINK_MIN = 0.10       # the lowest share of the distal bones' length a shrink must reach where pushing the
                        # limb back out from the torso explains its first bone (_push_out) ...
SHRINK_ALONE = 0.15     # ... and where it does not (a sensor refitting its skeleton changes bone lengths by
                        # a tenth: the forearms of the real KERAAL take vary by 3 cm of 23)
SHRINK_SPREAD = 4.0     # standard deviations of the combined shrink the bar is at least
SHRINK_LEARN = 2.0      # running standard deviations beyond which the shrink's moments learn no further
SHRINK_RELEASE = 0.5    # the shrink is over below this share of the bar
SHRINK_SOME = 0.2       # a shrink up to this leaves the first bone's measured direction trusted ...
SHRINK_FULL = 0.5       # ... and one this large nothing of it: the prediction instead (linear between)
SHRINK_FRAMES = 2       # frames in a row a limb must stay shrunk (one frame of it is a glitch: point repair's)
SHRINK_KNOWN = 0.2      # the shrink is judged once its running moments hold this weight (0.45 s of frames)
SHRINK_TIME = 2.0       # s: the shrink's running mean and deviation forget over this
PERSIST_TIME = 0.2      # s: the shrink's short running mean (a shortening that lasts: bones do not shorten)
LENGTH_FLOOR = 0.01     # m: a bone's length is never taken as known better than this (two joints' jitter)
INFERRED_EASE = 0.75    # the onset bar times this when the sensor calls every joint of the limb inferred
QUIET_FRAMES = 3        # frames after a release in which the limb's snap back is not held against
OCCL_PREDICTED, OCCL_PUSHED = 1, 2     # what limb_step marks an occluded joint with (occl)
VEL_WEIGHT = 0.5        # weight of the newest slope in the running velocity
PARTNER_BOUND = 3.0     # the other limb's say is bounded by this many of this limb's standard deviations
RADIAL_FIT = 0.1        # share of the first bone's length within which pushing a shrunk limb back out fits it,
RADIAL_SIGMAS = 3.0     # ... plus this many standard deviations of the error the push amplifies
RADIAL_LEAST = 0.1      # the least measured share of the distal bones' length that is pushed back out
TWIN_WINDOW = 30        # frames (1 s at 30 fps) on which the other limb's lagged mirror image is fitted ...
TWIN_CHECK = 15         # ... before the newest this many, on which it is judged (0.5 s)
TWIN_LAG = 30           # ... at lags of 0 up to this many frames (1 s: half a slow gait cycle, a full arm swing)
RING = TWIN_WINDOW + TWIN_CHECK + TWIN_LAG + 8  # frames of every limb's published offsets kept (8: a held onset)


def limb_plan(layout):
    """(carrier (4,), joints (4, LIMB_JOINTS)) layout indices of each limb: its shoulder or hip, and the
    modelled joints below it (-1 where a layout has fewer, as NiTE's arm: elbow and hand)."""
    carriers = np.full(N_LIMBS, -1, np.int64)
    joints = np.full((N_LIMBS, LIMB_JOINTS), -1, np.int64)
    for i, (part, side) in enumerate((("Shoulder", "Left"), ("Shoulder", "Right"), ("Hip", "Left"),
                                      ("Hip", "Right"))):
        c = next(k for k, n in enumerate(layout.names) if part in n and side in n)
        carriers[i] = c
        below = [k for k in layout.subtree(c)[1:] if layout.modelled[k]]
        joints[i, :len(below)] = below[:LIMB_JOINTS]
    return carriers, joints


@njit(cache=True, **CALLEE_ONLY)
def _ema(old, new, w):
    return old + w * (new - old)


@njit(cache=True, **CALLEE_ONLY)
def _share(k, lparent, bone_length, P):
    """The share by which the bone ending at joint k measures short of its calibrated length."""
    p = lparent[k]
    length = bone_length[k]
    measured = np.sqrt((P[k, 0] - P[p, 0]) ** 2 + (P[k, 1] - P[p, 1]) ** 2 + (P[k, 2] - P[p, 2]) ** 2)
    return 1.0 - measured / length if length > 0 else 0.0


@njit(cache=True, **CALLEE_ONLY)
def _shrink(i, carrier, limb_joint, lparent, bone_length, P, ok, sh_mean, sh_var, sh_w):
    """(shrink, bar, sigma) of limb i: by how much its distal bones (those whose parent is in the limb)
    measure shorter than their recent lengths, as one share (0 without data), every bone's evidence
    combined: each bone's share short of its calibrated length (_share) against its running mean,
    weighted by its inverse running variance (a hand bone at 4 m is far noisier than a forearm); sigma
    the standard deviation of that combination, the onset bar max(SHRINK_MIN, SHRINK_SPREAD sigma). The
    running moments are corrected for having started at zero (sh_w: the weight they hold); a bone's
    length is never taken as known better than LENGTH_FLOOR."""
    c = carrier[i]
    acc = 0.0
    weight = 0.0
    w = sh_w[i]
    for m in range(limb_joint.shape[1]):
        k = limb_joint[i, m]
        if k < 0:
            continue
        if not (ok[k] and ok[lparent[k]]):
            return 0.0, SHRINK_MIN, 1.0
        if lparent[k] == c or w <= 0:
            continue
        mu = sh_mean[i, m] / w
        length = bone_length[k]
        var = max(sh_var[i, m] / w - mu * mu, (LENGTH_FLOOR / length) ** 2)
        acc += (_share(k, lparent, bone_length, P) - mu) / var
        weight += 1.0 / var
    if weight <= 0:
        return 0.0, SHRINK_MIN, 1.0
    sigma = 1.0 / np.sqrt(weight)
    return acc / weight, max(SHRINK_MIN, SHRINK_SPREAD * sigma), sigma


@njit(cache=True)
def _push_out(i, carrier, limb_joint, lparent, bone_length, P, ok, scale, sigma, first, n, occl, apply):
    """Limb i's input pushed back out from its torso joint (the middle of the spine for an arm: its
    carrier's grandparent; the pelvis for a leg: its carrier's parent) by 1 / scale, if that explains its
    first bone; whether it was. A limb the sensor pulls into the torso is pulled along the lines to the
    torso, every joint by one share: its bones shrink by that share and keep their directions, so the
    share its distal bones measure of their recent lengths, scale (standard deviation sigma), gives
    where the limb is. It is taken only where it puts the first bone (carrier to first joint, which the
    share was not measured on) back to its recent length (`first`), within RADIAL_FIT of it plus
    RADIAL_SIGMAS times the error the push amplifies (the first joint's distance from the torso joint
    times sigma / scale): an independent check of the model. Only checked unless `apply`."""
    c = carrier[i]
    mc = lparent[lparent[c]] if i < 2 else lparent[c]
    if mc < 0 or not ok[mc] or scale < RADIAL_LEAST or n == 0:
        return False
    k = limb_joint[i, 0]
    d = 0.0
    r = 0.0
    for j in range(3):
        x = (P[k, j] - P[mc, j]) / scale
        d += (P[mc, j] + x - P[c, j]) ** 2
        r += x * x
    if abs(np.sqrt(d) - first) > RADIAL_FIT * first + RADIAL_SIGMAS * np.sqrt(r) * sigma / scale:
        return False
    if not apply:
        return True
    for m in range(n):
        k = limb_joint[i, m]
        # published as pushed while that amplifies the sensor's noise less than 1 / (1 - SHRINK_FULL) times;
        # beyond, the model's pose fitted to it (inverse kinematics smooths what the push amplified)
        occl[k] = OCCL_PUSHED if scale >= 1.0 - SHRINK_FULL else OCCL_PREDICTED
        for j in range(3):
            P[k, j] = P[mc, j] + (P[k, j] - P[mc, j]) / scale
    # the joints the dynamic model leaves out that hang from the limb (a hand tip, a thumb) were pulled
    # by the same share: pushed back with it (else their constraint on the hand, dynamics.extremities,
    # would take the pushed hand plus their pulled offset for a measurement)
    for k in range(P.shape[0]):
        p = lparent[k]
        below = False
        for m in range(n):
            below = below or p == limb_joint[i, m]
        for m in range(n):
            below = below and k != limb_joint[i, m]
        if below and ok[k]:
            occl[k] = OCCL_PUSHED if scale >= 1.0 - SHRINK_FULL else OCCL_PREDICTED   # (published as repaired)
            for j in range(3):
                P[k, j] = P[mc, j] + (P[k, j] - P[mc, j]) / scale
    return True


@njit(cache=True, **CALLEE_ONLY)
def _partner_term(dy, cov, var_o, var_s):
    """What the other limb's deviation from its recent mean, dy, tells of this one's (one coordinate of
    one joint): the regression gain cov / var_o times the share of this limb's variance it explained
    (cov^2 / (var_o var_s)), bounded by PARTNER_BOUND of this limb's own standard deviations."""
    if var_o <= 1e-12 or var_s <= 1e-12:
        return 0.0
    r2 = min(1.0, cov * cov / (var_o * var_s))
    bound = PARTNER_BOUND * np.sqrt(var_s)
    return min(bound, max(-bound, r2 * cov / var_o * dy))


@njit(cache=True, **CALLEE_ONLY)
def _axes(P, carrier, pair):
    """The body's axes at positions P, for limb pair `pair` (0 arms, 1 legs), as nine scalars (rows:
    lateral, from the right limb's carrier to the left one's; up, from the hips' middle to the shoulders',
    orthogonal to it; forward, their cross product). Zero where the joints coincide (no data)."""
    a, b = carrier[2 * pair], carrier[2 * pair + 1]
    ux, uy, uz = P[a, 0] - P[b, 0], P[a, 1] - P[b, 1], P[a, 2] - P[b, 2]
    r = np.sqrt(ux * ux + uy * uy + uz * uz)
    r = 1.0 / r if r > 1e-9 else 0.0
    ux, uy, uz = ux * r, uy * r, uz * r
    vx = 0.5 * (P[carrier[0], 0] + P[carrier[1], 0] - P[carrier[2], 0] - P[carrier[3], 0])
    vy = 0.5 * (P[carrier[0], 1] + P[carrier[1], 1] - P[carrier[2], 1] - P[carrier[3], 1])
    vz = 0.5 * (P[carrier[0], 2] + P[carrier[1], 2] - P[carrier[2], 2] - P[carrier[3], 2])
    d = vx * ux + vy * uy + vz * uz
    vx, vy, vz = vx - d * ux, vy - d * uy, vz - d * uz
    r = np.sqrt(vx * vx + vy * vy + vz * vz)
    r = 1.0 / r if r > 1e-9 else 0.0
    vx, vy, vz = vx * r, vy * r, vz * r
    return ux, uy, uz, vx, vy, vz, uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx


@njit(cache=True, **CALLEE_ONLY)
def _twin_fit(i, n, ring, head, count, skip, twin, twin_fit):
    """At the onset of limb i's occlusion: what the other limb's mirror image (its offsets in the body's
    axes, the lateral one negated) some frames ago, plus a constant, says of this limb's offsets, and how
    much that is worth. The lag (0..TWIN_LAG frames) and the constant are fitted on TWIN_WINDOW trusted
    frames before the newest TWIN_CHECK ones, and judged on those, which the fit did not see:
    twin_fit[i] = (lag, the share of the check frames' variance about the fit window's mean that the
    twin predicted, never below 0; 0 without the history), so that a fit that only explains its own
    window counts for nothing, and the twin is worth what it adds over the mean the own prediction
    reverts to. twin[i, 0] is the constant refitted on both stretches at that lag, twin[i, 1] the
    residual at the last trusted frame (handed over as the own prediction hands over from its last
    pose). The ring's newest `skip` frames are the onset's held ones, left out. Mirror symmetry in a
    two-handed motion gives a short lag, gait or an arm swing half a cycle."""
    o = i ^ 1
    a = head - 1 - skip             # the ring's slot of the last trusted frame (modulo RING)
    lmax = min(TWIN_LAG, count - skip - TWIN_WINDOW - TWIN_CHECK)
    twin_fit[i, 0] = 0.0
    twin_fit[i, 1] = 0.0
    if lmax < 0 or n == 0:
        return
    # one pass over the fit window per lag: its error's spread, and its sum kept (in twin[i, 1], while the
    # lag is the best so far, in twin[i, 0]) for the constant and the check frames below
    best, lag = np.inf, 0
    for g in range(lmax + 1):
        err = 0.0
        for col in range(3 * n):
            sign = -1.0 if col % 3 == 0 else 1.0
            s1 = 0.0
            s2 = 0.0
            for k in range(TWIN_CHECK, TWIN_CHECK + TWIN_WINDOW):
                e = ring[(a - k) % RING, i, col] - sign * ring[(a - k - g) % RING, o, col]
                s1 += e
                s2 += e * e
            twin[i, 1, col] = s1
            err += s2 / TWIN_WINDOW - (s1 / TWIN_WINDOW) ** 2
        if err < best or g == 0:        # (the sums of lag 0 kept even where its error is not a number)
            for col in range(3 * n):
                twin[i, 0, col] = twin[i, 1, col]
        if err < best:
            best, lag = err, g
    miss = 0.0                      # the twin's error on the check frames, and the fit window's mean's
    spread = 0.0
    for col in range(3 * n):
        sign = -1.0 if col % 3 == 0 else 1.0
        s1 = twin[i, 0, col]
        s2 = 0.0
        for k in range(TWIN_CHECK, TWIN_CHECK + TWIN_WINDOW):
            s2 += ring[(a - k) % RING, i, col]
        b, mu = s1 / TWIN_WINDOW, s2 / TWIN_WINDOW
        for k in range(TWIN_CHECK):
            x = ring[(a - k) % RING, i, col]
            y = sign * ring[(a - k - lag) % RING, o, col]
            miss += (x - y - b) ** 2
            spread += (x - mu) ** 2
            s1 += x - y
        twin[i, 0, col] = s1 / (TWIN_WINDOW + TWIN_CHECK)
        twin[i, 1, col] = ring[a % RING, i, col] - sign * ring[(a - lag) % RING, o, col] - twin[i, 0, col]
    if spread <= 1e-12:
        return
    twin_fit[i, 0] = lag
    twin_fit[i, 1] = max(0.0, 1.0 - miss / spread)


@njit(cache=True, **CALLEE_ONLY)
def limb_step(carrier, limb_joint, lparent, bone_length, P, ok, inferred, published, t, dt, horizon, revert,
              carry_time, mean_time, prev, prev2, nprev, cprev, frozen_n, shrunk_n, noise, speed, sh_mean, sh_var,
              sh_w, sh_fast, sh_fast_var, on, kind, t0, latched, quiet, was, mean, vel, last, tlast, seen, cov, var_o,
              var_s, mean_o, ring, ring_n, twin, twin_fit, occl, occl_quiet):
    """One frame of every limb (input positions P, usable ok, inferred by the sensor, time t, dt since the
    last frame; `published` still holds the last frame's published joints): the trusted limb's running
    offsets from its carrier learnt from what was published last frame (spikes there already repaired),
    the evidence judged on the input (on, kind 1 frozen / 2 shrunk, onset t0, latched past the horizon,
    quiet frames left after a release), and an occluded limb's input P replaced by its carrier's input
    plus its predicted offsets. Marks the limb's joints in occl (predicted now) and occl_quiet (just
    released: a snap back is the measurement returning)."""
    for k in range(occl.shape[0]):
        occl[k] = 0
        occl_quiet[k] = False
    w_noise = 1.0 - np.exp(-dt / NOISE_TIME) if dt > 0 else 0.0
    w_shrink = 1.0 - np.exp(-dt / SHRINK_TIME) if dt > 0 else 0.0
    w_fast = 1.0 - np.exp(-dt / PERSIST_TIME) if dt > 0 else 1.0
    head = ring_n[0]
    if dt > 0:
        # last frame's published offsets of every limb in the body's axes, into the ring (the other limb's
        # lagged mirror image, below)
        for pair in range(2):
            ux, uy, uz, vx, vy, vz, wx, wy, wz = _axes(published, carrier, pair)
            for i in range(2 * pair, 2 * pair + 2):
                c = carrier[i]
                for m in range(limb_joint.shape[1]):
                    k = limb_joint[i, m]
                    if k < 0:
                        continue
                    x = published[k, 0] - published[c, 0]
                    y = published[k, 1] - published[c, 1]
                    z = published[k, 2] - published[c, 2]
                    ring[head, i, 3 * m + 0] = ux * x + uy * y + uz * z
                    ring[head, i, 3 * m + 1] = vx * x + vy * y + vz * z
                    ring[head, i, 3 * m + 2] = wx * x + wy * y + wz * z
        head = (head + 1) % RING
        ring_n[0] = head
        ring_n[1] = min(ring_n[1] + 1, RING)
    for i in range(carrier.shape[0]):
        c = carrier[i]
        n = 0
        for m in range(limb_joint.shape[1]):
            if limb_joint[i, m] >= 0:
                n += 1
        shrink, bar, sigma = _shrink(i, carrier, limb_joint, lparent, bone_length, P, ok, sh_mean, sh_var, sh_w)
        # what was published last frame, if it was not this limb's own prediction, is its trusted state;
        # not while the limb is a candidate for a freeze or starts to shrink (that frame may be its first)
        h = (t - dt) - tlast[i]
        settled = shrink <= SHRINK_RELEASE * bar
        if dt > 0 and not was[i] and frozen_n[i] == 0 and settled and h > 0:
            w = 1.0 - np.exp(-h / mean_time)
            co = carrier[i ^ 1]                     # the other limb of the pair
            for m in range(n):
                k, ko = limb_joint[i, m], limb_joint[i ^ 1, m]
                for j in range(3):
                    x = published[k, j] - published[c, j]
                    y = published[ko, j] - published[co, j] if ko >= 0 else 0.0
                    if seen[i]:
                        vel[i, m, j] = _ema(vel[i, m, j], (x - last[i, m, j]) / h, VEL_WEIGHT)
                        dx, dy = x - mean[i, m, j], y - mean_o[i, m, j]
                        mean[i, m, j] += w * dx
                        mean_o[i, m, j] += w * dy
                        cov[i, m, j] = (1.0 - w) * (cov[i, m, j] + w * dx * dy)
                        var_o[i, m, j] = (1.0 - w) * (var_o[i, m, j] + w * dy * dy)
                        var_s[i, m, j] = (1.0 - w) * (var_s[i, m, j] + w * dx * dx)
                    else:
                        vel[i, m, j] = 0.0
                        mean[i, m, j] = x
                        mean_o[i, m, j] = y
                        cov[i, m, j] = 0.0
                        var_o[i, m, j] = 0.0
                        var_s[i, m, j] = 0.0
                    last[i, m, j] = x
            seen[i] = np.isfinite(last[i, 0, 0])
            tlast[i] = t - dt
        usable = ok[c] and n > 0
        all_inferred = True
        for m in range(n):
            k = limb_joint[i, m]
            usable = usable and ok[k]
            all_inferred = all_inferred and inferred[k]
        if not usable:
            # no data: the ordinary repair of missing joints takes the limb; its motion starts afresh
            nprev[i] = 0
            frozen_n[i] = 0
            shrunk_n[i] = 0
            on[i] = False
            latched[i] = False
            was[i] = False
            sh_fast[i] = 0.0
            continue
        # the shrink's short running mean, against its own running spread (learnt on trusted frames): a
        # shortening that lasts is evidence even where one frame of it is within the noise (each frame
        # counted up to the one-frame bar: a single glitch is the point repair's, not a lasting shrink)
        sh_fast[i] += w_fast * (min(shrink, bar) - sh_fast[i])
        fast_bar = max(SHRINK_MIN, SHRINK_SPREAD * np.sqrt(sh_fast_var[i] / sh_w[i])) if sh_w[i] > 0 else 1.0
        # relative motion: the offsets' first and second differences, mean over the limb's joints
        # (and `held`: the joints' own displacement, for a limb held where it was in the sensor's space)
        disp = 0.0
        rough = 0.0
        held = 0.0
        for m in range(n):
            k = limb_joint[i, m]
            d1 = 0.0
            d2 = 0.0
            da = 0.0
            for j in range(3):
                x = P[k, j] - P[c, j]
                d1 += (x - prev[i, m, j]) ** 2
                d2 += (x - 2.0 * prev[i, m, j] + prev2[i, m, j]) ** 2
                da += (x - prev[i, m, j] + P[c, j] - cprev[i, j]) ** 2
            disp += np.sqrt(d1)
            rough += np.sqrt(d2)
            held += np.sqrt(da)
        disp /= n
        rough /= n
        held /= n
        cmove = 0.0
        for j in range(3):
            cmove += (P[c, j] - cprev[i, j]) ** 2
        cmove = np.sqrt(cmove)
        if all_inferred:
            bar *= INFERRED_EASE
            fast_bar *= INFERRED_EASE
        frozen = nprev[i] >= 2 and min(disp, held) < min(FREEZE_MAX, FREEZE_SHARE * noise[i])
        if not frozen:
            frozen_n[i] = 0
        elif frozen_n[i] > 0 or (speed[i] > MOVING and cmove > CARRIER_MOVING):
            frozen_n[i] += 1        # a candidate: it was moving, and its carrier still moves
        # until the limb's own spread is known (SHRINK_KNOWN), a shrink beyond SHRINK_ALONE counts where pushing
        # the limb back out explains its first bone (a body that just entered is protected from its first frames)
        known = sh_w[i] >= SHRINK_KNOWN
        lasting = known and sh_fast[i] > fast_bar and shrink > SHRINK_MIN
        shrunk = nprev[i] >= 2 and (shrink > bar or lasting) and (known or shrink > SHRINK_ALONE)
        first = 0.0                 # the first bone's recent length, where it is needed
        if (shrunk or on[i]) and sh_w[i] > 0:
            k = limb_joint[i, 0]
            first = bone_length[k] * (1.0 - sh_mean[i, 0] / sh_w[i])
        # (n and the flag as plain int64 and bool: numba compiles a helper once per literal value it is
        # called with, and once more for n's literal 0 seen before its loop is typed)
        if shrunk and (shrink <= SHRINK_ALONE or not known) and \
                not _push_out(i, carrier, limb_joint, lparent, bone_length, P, ok, 1.0 - shrink, sigma, first,
                              np.int64(n), occl, np.bool_(False)):
            shrunk = False
        shrunk_n[i] = shrunk_n[i] + 1 if shrunk else 0
        if on[i]:
            still = frozen if kind[i] == 1 else (shrink > SHRINK_RELEASE * bar or (
                sh_fast[i] > SHRINK_RELEASE * fast_bar and shrink > SHRINK_RELEASE * SHRINK_MIN))
            if not still or t - t0[i] > horizon:
                latched[i] = still
                on[i] = False
                quiet[i] = QUIET_FRAMES
        elif latched[i]:
            latched[i] = frozen or shrunk
        elif shrunk_n[i] >= SHRINK_FRAMES and seen[i]:
            on[i] = True
            kind[i] = 2
            t0[i] = t
        elif frozen_n[i] >= FREEZE_FRAMES and seen[i]:
            on[i] = True
            kind[i] = 1
            t0[i] = t
        if not on[i] and not latched[i] and frozen_n[i] == 0 and nprev[i] >= 2:
            # a trusted input: the statistics learn from it
            noise[i] = _ema(noise[i], rough, w_noise) if noise[i] > 0 else rough
            speed[i] = _ema(speed[i], disp, w_noise)
            # each bone's share winsorised at SHRINK_LEARN of its running standard deviations once judged
            # (neither a glitch nor a slow drift that stays below the bar can teach the limb that it is
            # that short), at SHRINK_MIN before (the spread must first be learnt)
            for m in range(n):
                k = limb_joint[i, m]
                mu = sh_mean[i, m] / sh_w[i] if sh_w[i] > 0 else 0.0
                x = _share(k, lparent, bone_length, P)
                edge2 = SHRINK_MIN ** 2
                if sh_w[i] >= SHRINK_KNOWN:
                    edge2 = SHRINK_LEARN ** 2 * max(sh_var[i, m] / sh_w[i] - mu * mu, 0.0)
                if (x - mu) ** 2 > edge2:   # (a square root only where it is clipped)
                    x = mu + np.sqrt(edge2) if x > mu else mu - np.sqrt(edge2)
                sh_mean[i, m] += w_shrink * (x - sh_mean[i, m])
                sh_var[i, m] += w_shrink * (x * x - sh_var[i, m])
            edge2 = SHRINK_MIN ** 2 if sh_w[i] < SHRINK_KNOWN else SHRINK_LEARN ** 2 * sh_fast_var[i] / sh_w[i]
            sh_fast_var[i] += w_shrink * (min(sh_fast[i] ** 2, edge2) - sh_fast_var[i])
            sh_w[i] += w_shrink * (1.0 - sh_w[i])
        for m in range(n):
            k = limb_joint[i, m]
            for j in range(3):
                prev2[i, m, j] = prev[i, m, j]
                prev[i, m, j] = P[k, j] - P[c, j]
        for j in range(3):
            cprev[i, j] = P[c, j]
        nprev[i] = min(nprev[i] + 1, 2)
        if on[i]:
            d = t - tlast[i]
            pull = np.exp(-d / revert)
            carry = carry_time * (1.0 - np.exp(-d / carry_time)) if carry_time > 0 else 0.0
            o, co = i ^ 1, carrier[i ^ 1]
            partner = ok[co] and not on[o]
            for m in range(n):
                ko = limb_joint[o, m]
                partner = partner and (ko < 0 or ok[ko])
            # a shrunk limb's bones below its first joint keep their measured directions (a limb pulled
            # into the body shortens them, it need not turn them); its first bone is the prediction,
            # blended with the measured direction while the shrink is small
            trust = 1.0 if kind[i] == 1 else min(1.0, max(0.0, (shrink - SHRINK_SOME) / (SHRINK_FULL - SHRINK_SOME)))
            if kind[i] == 2 and _push_out(i, carrier, limb_joint, lparent, bone_length, P, ok, 1.0 - shrink, sigma,
                                          first, np.int64(n), occl, np.bool_(True)):
                n = 0                       # pushed back out: nothing left to predict
            if not was[i]:
                # the frames since the last trusted one are the onset's (held or shrinking): not fitted on
                skip = min(RING, max(0, int(np.floor((t - dt - tlast[i]) / dt + 0.5)))) if dt > 0 else 0
                _twin_fit(i, np.int64(n), ring, head, ring_n[1], np.int64(skip), twin, twin_fit)
            # the other limb's mirror image, twin_fit[i, 0] frames ago, in the body's axes now; taken by the
            # share of the check frames' variance it predicted before the onset; only with the body's axes
            # measured (both shoulders and both hips usable: _axes of a missing one points anywhere)
            axes = ok[carrier[0]] and ok[carrier[1]] and ok[carrier[2]] and ok[carrier[3]]
            gain = twin_fit[i, 1] if partner and axes else 0.0
            lag = int(twin_fit[i, 0])
            ux, uy, uz, vx, vy, vz, wx, wy, wz = _axes(P, carrier, i // 2)
            for m in range(n):
                k, ko = limb_joint[i, m], limb_joint[o, m]
                occl[k] = OCCL_PREDICTED
                if kind[i] == 2 and lparent[k] != c:
                    continue
                b0, b1, b2 = 0.0, 0.0, 0.0     # the twin's prediction in the body's axes
                if gain > 0:
                    slot = (head - lag) % RING
                    y0, y1, y2 = ring[slot, o, 3 * m], ring[slot, o, 3 * m + 1], ring[slot, o, 3 * m + 2]
                    if lag == 0:            # the other limb as measured now
                        y0, y1, y2 = P[ko, 0] - P[co, 0], P[ko, 1] - P[co, 1], P[ko, 2] - P[co, 2]
                        y0, y1, y2 = (ux * y0 + uy * y1 + uz * y2, vx * y0 + vy * y1 + vz * y2,
                                      wx * y0 + wy * y1 + wz * y2)
                    b0 = -y0 + twin[i, 0, 3 * m + 0] + twin[i, 1, 3 * m + 0] * pull
                    b1 = y1 + twin[i, 0, 3 * m + 1] + twin[i, 1, 3 * m + 1] * pull
                    b2 = y2 + twin[i, 0, 3 * m + 2] + twin[i, 1, 3 * m + 2] * pull
                told = (ux * b0 + vx * b1 + wx * b2, uy * b0 + vy * b1 + wy * b2, uz * b0 + vz * b1 + wz * b2)
                for j in range(3):
                    x = mean[i, m, j] + (last[i, m, j] - mean[i, m, j] + vel[i, m, j] * carry) * pull
                    if partner and ko >= 0:
                        x += (1.0 - pull) * _partner_term(P[ko, j] - P[co, j] - mean_o[i, m, j], cov[i, m, j],
                                                         var_o[i, m, j], var_s[i, m, j])
                    if gain > 0:
                        x += gain * (told[j] - x)
                    x = trust * x + (1.0 - trust) * (P[k, j] - P[c, j])
                    if kind[i] == 2:
                        for mm in range(m + 1, n):      # the bones below move with it
                            P[limb_joint[i, mm], j] += P[c, j] + x - P[k, j]
                    P[k, j] = P[c, j] + x
        elif quiet[i] > 0:
            for m in range(n):
                occl_quiet[limb_joint[i, m]] = True
            quiet[i] -= 1
        was[i] = on[i]



# fill_occlusions calls limb_step from Python, the online step through a native pointer (dynamics.stage_call):
# limb_step itself is built without the Python and C wrappers of its 46 arguments, which no pointer uses
# (0.4 s of the first start's compile), and this second dispatcher of the same function has them
_limb_step_py = python_twin(limb_step, "_limb_step_py")

def _offset_stats(off: np.ndarray, other: np.ndarray, t: np.ndarray, mean_time: float):
    """(mean, velocity, partner gain, other's mean, bound) of the trusted offsets `off` (n, m, 3) at times t
    (n,), the last of them nearest, and of the other limb's offsets `other` at the same frames: weighted
    as the online running moments are (forgetting over mean_time); the velocity the last slope (either
    side of a gap: t may run backward); the gain r2 * cov / var_o and bound PARTNER_BOUND * own std per
    coordinate (limb_step's partner term)."""
    w = np.exp(-np.abs(t[-1] - t) / mean_time)[:, None, None]
    w = w / w.sum()
    mean, mean_o = (w * off).sum(axis=0), (w * other).sum(axis=0)
    dx, dy = off - mean, other - mean_o
    cov, var_o, var_s = (w * dx * dy).sum(axis=0), (w * dy * dy).sum(axis=0), (w * dx * dx).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        gain = np.where((var_o > 1e-12) & (var_s > 1e-12),
                        np.minimum(1.0, cov * cov / (var_o * var_s)) * cov / var_o, 0.0)
    vel = (off[-1] - off[-2]) / (t[-1] - t[-2]) if len(t) > 1 and t[-1] != t[-2] else np.zeros_like(off[-1])
    return mean, vel, gain, mean_o, PARTNER_BOUND * np.sqrt(var_s)


def fill_occlusions(layout, joint_offset: np.ndarray, t: np.ndarray, P: np.ndarray, ok: np.ndarray,
                    inferred: np.ndarray, horizon: float = 2.5, revert: float = 0.25, carry: float = 0.1,
                    mean_time: float = 0.5) -> np.ndarray:
    """Offline: the occluded limbs of a whole track (positions P (T, J, 3), usable ok, inferred by the
    sensor, times t) found by the online evidence run over it (limb_step, causal), and each occluded run
    of frames filled from both sides: the online prediction from the last trusted frame before it,
    forward in time, and the same from the first trusted frame after it, backward in time, weighted
    linearly by nearness (at a recording's end, the one side there is). P is changed in place, each
    limb's offsets from its carrier replaced; returns the (T, J) masks of the joints filled and of those
    among them (and the hand tips and thumbs below them) that are the measurement pushed back out from
    the torso by less than 1 / (1 - SHRINK_FULL) (_push_out: the sensor's own pose, as online)."""
    T, J = P.shape[:2]
    carrier, limb_joint = limb_plan(layout)
    L = N_LIMBS
    z3, zl = lambda: np.zeros((L, LIMB_JOINTS, 3)), lambda: np.zeros(L)
    prev, prev2, cprev, mean, vel, last = z3(), z3(), np.zeros((L, 3)), z3(), z3(), z3()
    cov, var_o, var_s, mean_o = z3(), z3(), z3(), z3()
    nprev, frozen_n, shrunk_n, kind, quiet = (np.zeros(L, np.int64) for _ in range(5))
    noise, speed, sh_w, sh_fast, sh_fast_var, t0, tlast = zl(), zl(), zl(), zl(), zl(), zl(), zl()
    sh_mean, sh_var = np.zeros((L, LIMB_JOINTS)), np.zeros((L, LIMB_JOINTS))
    on, latched, was, seen = (np.zeros(L, np.bool_) for _ in range(4))
    occl, occl_quiet = np.zeros(J, np.uint8), np.zeros(J, np.bool_)
    ring, ring_n = np.zeros((RING, L, 3 * LIMB_JOINTS)), np.zeros(2, np.int64)
    twin, twin_fit = np.zeros((L, 2, 3 * LIMB_JOINTS)), np.zeros((L, 2))
    hidden = np.zeros((T, L), np.int64)          # the kind of each limb's occlusion per frame (0: none)
    Pn = np.where(ok[..., None], P, 0.0)
    parents = np.array(layout.parents, np.int64)
    ok, inferred = np.ascontiguousarray(ok, np.bool_), np.ascontiguousarray(inferred, np.bool_)
    lengths = offset_lengths(joint_offset)
    for n in range(T):
        dt = t[n] - t[n - 1] if n > 0 else 0.0
        frame = Pn[n].copy()
        _limb_step_py(carrier, limb_joint, parents, lengths, frame, ok[n], inferred[n],
                  Pn[n - 1] if n > 0 else Pn[0], t[n], dt, horizon, revert, carry, mean_time, prev, prev2, nprev,
                  cprev, frozen_n, shrunk_n, noise, speed, sh_mean, sh_var, sh_w, sh_fast, sh_fast_var, on, kind, t0,
                  latched, quiet, was,
                  mean, vel, last, tlast, seen, cov, var_o, var_s, mean_o, ring, ring_n, twin, twin_fit, occl,
                  occl_quiet)
        hidden[n] = np.where(on, kind, 0)
    filled = np.zeros((T, J), np.bool_)
    back = np.zeros((T, J), np.bool_)
    for i in range(L):
        js = limb_joint[i][limb_joint[i] >= 0]
        c = carrier[i]
        good = ok[:, js].all(axis=1) & ok[:, c] & (hidden[:, i] == 0)
        off = P[:, js] - P[:, c, None]
        o = i ^ 1                                   # the other limb of the pair
        jo = limb_joint[o][:len(js)]
        other = np.where((jo >= 0)[None, :, None], P[:, np.maximum(jo, 0)] - P[:, carrier[o], None], 0.0)
        other_ok = ok[:, jo[jo >= 0]].all(axis=1) & ok[:, carrier[o]] & (hidden[:, o] == 0)
        distal = [k for k in js if parents[k] != c]
        length = sum(np.linalg.norm(joint_offset[k]) for k in distal)
        measured = sum(np.linalg.norm(P[:, k] - P[:, parents[k]], axis=1) for k in distal)
        shrunk_by = 1.0 - measured / length
        trust = np.clip((shrunk_by - SHRINK_SOME) / (SHRINK_FULL - SHRINK_SOME), 0.0, 1.0)
        n = 0
        while n < T:
            if hidden[n, i] == 0:
                n += 1
                continue
            s = n
            while n < T and hidden[n, i] == hidden[s, i]:
                n += 1
            e = n                                   # frames s..e-1 are hidden
            span = t[s:e]
            sides = []
            before = np.flatnonzero(good[:s] & (t[:s] >= t[s] - 2.0 * mean_time))
            after = np.flatnonzero(good[e:] & (t[e:] <= t[e - 1] + 2.0 * mean_time)) + e
            for idx, sign in ((before, 1.0), (after[::-1], -1.0)):
                if len(idx) == 0:
                    continue
                mu, v, gain, mu_o, bound = _offset_stats(off[idx], other[idx], t[idx], mean_time)
                d = np.abs(span - t[idx[-1]])[:, None, None]
                pull = np.exp(-d / revert)
                reach = carry * (1.0 - np.exp(-d / carry)) if carry > 0 else 0.0
                told = np.clip(gain * (other[s:e] - mu_o), -bound, bound) * other_ok[s:e, None, None]
                sides.append((mu + (off[idx[-1]] - mu + sign * v * reach) * pull + (1.0 - pull) * told,
                              t[idx[-1]]))
            if not sides:
                continue
            if len(sides) == 2:
                (f, tf), (b, tb) = sides
                w = ((span - tf) / (tb - tf))[:, None, None]
                fill = (1.0 - w) * f + w * b
            else:
                fill = sides[0][0]
            if hidden[s, i] == 2:
                # shrunk: the distal bones keep their measured directions, the first bone is blended
                # with its measured direction by the shrink (as online, limb_step)
                a = trust[s:e, None]
                first = a * fill[:, 0] + (1.0 - a) * off[s:e, 0]
                fill = off[s:e] + (first - off[s:e, 0])[:, None, :]
            P[s:e, js] = P[s:e, c, None] + fill
            filled[s:e, js] = True
        # where pushing a shrunk limb back out from the torso explains its first bone, that instead (as
        # online, limb_step: each bone's share against its median over the recording's trusted frames,
        # weighted by its inverse squared robust spread, 1.4826 MAD)
        chain = list(js)
        share = np.stack([1.0 - np.linalg.norm(Pn[:, k] - Pn[:, parents[k]], axis=1) / np.linalg.norm(joint_offset[k])
                          for k in chain], axis=1)
        calm = good & np.isfinite(share).all(axis=1)
        if not calm.any():
            continue
        mu = np.median(share[calm], axis=0)
        var = np.maximum(1.4826 * np.median(np.abs(share[calm] - mu), axis=0),
                         LENGTH_FLOOR / np.linalg.norm(joint_offset[chain], axis=1)) ** 2
        distal_m = np.array([parents[k] != c for k in chain])
        weight = (1.0 / var)[distal_m]
        dev = ((share[:, distal_m] - mu[distal_m]) * weight).sum(axis=1) / weight.sum()
        sigma = 1.0 / np.sqrt(weight.sum())
        first = np.linalg.norm(joint_offset[chain[0]]) * (1.0 - mu[0])
        pushed = js.tolist() + [k for k in range(J) if parents[k] in js and k not in js]   # and a tip, a thumb
        for n in np.flatnonzero(hidden[:, i] == 2):
            frame = Pn[n].copy()
            if _push_out(i, carrier, limb_joint, parents, lengths, frame, ok[n], 1.0 - dev[n], sigma, first,
                         len(js), occl, True):
                P[n, pushed] = np.where(ok[n, pushed, None], frame[pushed], P[n, pushed])
                # the pushed measurement stands as such where the push amplifies its noise less than
                # 1 / (1 - SHRINK_FULL) times (online: OCCL_PUSHED)
                back[n, pushed] = ok[n, pushed] & (1.0 - dev[n] >= 1.0 - SHRINK_FULL)
    return filled, back
