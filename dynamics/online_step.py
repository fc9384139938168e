"""The online step of one body, compiled, over its preallocated state (dynamics.online_state), in named
stages that `step` runs in order: sanitise the input, restart after a gap or a jump, measure (legs
un-swapped, inverse kinematics, history), measured_torques (causal derivatives, RNEA), detect against the
rolling windows (or, while a window is young, the body's own floors), attribute the flags to the bones
that caused them, point_repair the glitched joints (dropped from the measurement, IK solved again), learn
(feed the windows, keep the valid state), advance_modes of the repair state machine, simulate the
sub-trees of joints without data (hybrid ABA), blend back, publish (forward kinematics, states, torques,
causes; hand tips and thumbs as constraints on the hand, dynamics.extremities; bone orientations,
dynamics.orientation). Frame t is final when frame t arrives.

State per bone (mode): FOLLOW the measurement (repaired in place by point_repair where it glitched); SIM,
simulated forward from the last valid state under the last valid torques decaying toward gravity
compensation, with damping, bounded in velocity, range and horizon; BLEND back to the measurement once it
is valid again and near the simulation. Output states are dynamics.frames' VALID / INFERRED_VALID /
REPAIRED / HELD, with CAUSE_* bits saying why.
"""
import numpy as np
from numba import njit

from .derivatives import MIN_STEP, _frame, _slope, _slopes
from .dofs import idx_q, idx_v
from .extremities import extremity_step
from .frames import (CAUSE_ACCEL, CAUSE_CARRIED, CAUSE_MISSING, CAUSE_OCCLUDED, CAUSE_STRETCH, CAUSE_SWAP,
                     CAUSE_TORQUE, INFERRED, INFERRED_VALID, REPAIRED, VALID)
from .ik import ik_frame
from .jumps import RETURN, bone_fit, jump_step
from .kernels import _joint_placement, _joint_positions, _root_placement, _world_placements, aba_hybrid, rnea
from .numba_cache import CALLEE_ONLY, configure
from .occlusion import OCCL_PUSHED, limb_step
from .online_state import kernel_at
from .orientation import orient_pose
from .rotations import quat_to_rot
from .stage_call import call
from .swaps import swap_step

configure()

FOLLOW, SIM, BLEND = 0, 1, 2                # repair mode of a joint
STEPPED, DUPLICATE, RESTARTED, MISFIT = 0, 1, 2, 3     # what `step` did with a frame
# indices into the float settings vector `cfg`
C_ALPHA, C_WINDOW, C_MIN_WINDOW, C_DAMPING, C_TORQUE_DECAY, C_HORIZON, C_BLEND, C_ACCEPT, C_ACCEPT_RATE, \
    C_OK_FRAMES, C_V_MAX, C_MAX_GAP, C_TELEPORT, C_RANGE_MARGIN, C_STRETCH, C_YOUNG, C_JUMP_ALPHA, C_JUMP_FLOOR, \
    C_JUMP_FRAMES, C_OCC_HORIZON, C_OCC_REVERT, C_OCC_CARRY, C_OCC_MEAN = range(23)
N_CFG = 23
TORQUE_DEPART = 4.0     # a torque blame is repaired where the joint departs twice its jump threshold too
POINT_FRAMES = 3        # a joint is held against its measurement for at most this many frames in a row
STRETCH_MIN = 0.05      # m: bone length changes below this are sensor noise, whatever the bone
STRETCH_SPREAD = 4.5    # ... and so are changes below this many times the spread of the bone's length
LENGTH_LEARN = 1.0 / 60.0   # per frame: the running bone lengths and spreads forget over about 2 s at 30 Hz
LENGTH_PRIOR = 0.01     # m: the spread of a bone's measured length before any frame is seen
SANE_RANGE = 50.0       # m: coordinates beyond this are garbage, treated as missing
MAX_ROOT_SPEED = 10.0   # m/s: a root moving faster than this between frames is a different body (restart)


@njit(cache=True, inline="always")
def _push(win_t, win_n, win_a, head, count, sums, j, t, n, a, window):
    """Add (n, a) at time t to joint j's rolling window; drop entries older than `window` seconds.
    sums[j] = (sum n, sum n^2, sum a, sum a^2). The ring's indices wrap by a comparison, not `%` (an
    integer division, about 10 ns; 0 <= head < W and 0 <= count <= W)."""
    W = win_t.shape[1]
    while count[j] > 0:
        tail = head[j] - count[j]
        if tail < 0:
            tail += W
        if t - win_t[j, tail] <= window and count[j] < W:
            break
        on, oa = win_n[j, tail], win_a[j, tail]
        sums[j, 0] -= on
        sums[j, 1] -= on * on
        sums[j, 2] -= oa
        sums[j, 3] -= oa * oa
        count[j] -= 1
    win_t[j, head[j]], win_n[j, head[j]], win_a[j, head[j]] = t, n, a
    head[j] = head[j] + 1 if head[j] + 1 < W else 0
    count[j] += 1
    sums[j, 0] += n
    sums[j, 1] += n * n
    sums[j, 2] += a
    sums[j, 3] += a * a


@njit(cache=True, inline="always")
def _threshold(sums, count, j, k, alpha):
    """mean + alpha * std of column pair k (0: torque, 2: acceleration) of joint j's window."""
    c = count[j]
    mean = sums[j, k] / c
    var = max(sums[j, k + 1] / c - mean * mean, 0.0)
    return mean + alpha * np.sqrt(var)


@njit(cache=True)
def step(address, P_in, trk, t):
    """One frame of one body (positions P_in (J, 3), the sensor's tracking states trk (J,), time t) over
    its state, the body kernel at `address` (online_state.BodyKernel.address: the caller holds the
    kernel); the result is in its joints32, raw32, state_out, torque32, threshold32, cause_out, orient32
    and q32 (one block: dynamics.frames.PackedLayout).
    Returns MISFIT, doing nothing, if P_in or trk is not of the body's J joints in C order (the caller
    converts them and calls again: the step's types say C-contiguous, its loops index by J); DUPLICATE if
    the frame repeated the last one's time (outputs unchanged), RESTARTED if the body's motion state was
    restarted, else STEPPED. Each stage is called through its pointer in the kernel's stage_addr
    (dynamics.stage_call): the step's compile does not compile the stages again."""
    s = kernel_at(address)
    J = s.ok.shape[0]
    if P_in.shape[0] != J or P_in.shape[1] != 3 or P_in.strides[0] != 24 or P_in.strides[1] != 8 or \
            trk.shape[0] != J or trk.strides[0] != 1:
        return MISFIT
    n_hist = s.counters[0]
    if n_hist > 0 and t - s.hist_t[n_hist - 1] < MIN_STEP:
        return DUPLICATE        # before sanitise: the published raw stays the last frame's, like the rest
    call(sanitise, s, (P_in, trk))
    status = call(restart, s, (t,))
    judged = call(measure, s, (t,))
    call(measured_torques, s, (judged,))
    if call(detect, s, (judged,)):
        call(attribute, s, (t,))
        if call(point_repair, s, ()):
            call(measured_torques, s, (judged,))
    call(learn, s, (t, judged))
    call(advance_modes, s, (t,))
    call(simulate, s, (t, judged))
    call(blend, s, (t,))
    call(publish, s, (trk,))
    return status


@njit(cache=True)
def sanitise(s, P_in, trk):
    """Unusable joints (not tracked, not finite, or beyond SANE_RANGE) are simply missing: s.ok False and
    s.P zero there, s.P the input elsewhere. s.raw32 is the input as published. Branch-free: |x| <
    SANE_RANGE is false for NaN and inf too."""
    ok, P, raw32, inferred = s.ok, s.P, s.raw32, s.inferred
    for k in range(P_in.shape[0]):
        x0, x1, x2 = P_in[k, 0], P_in[k, 1], P_in[k, 2]
        raw32[k, 0], raw32[k, 1], raw32[k, 2] = x0, x1, x2
        inferred[k] = trk[k] == INFERRED
        good = (trk[k] != 0) & (abs(x0) < SANE_RANGE) & (abs(x1) < SANE_RANGE) & (abs(x2) < SANE_RANGE)
        ok[k] = good
        P[k, 0], P[k, 1], P[k, 2] = (x0, x1, x2) if good else (0.0, 0.0, 0.0)


@njit(cache=True)
def restart(s, t):
    """RESTARTED (history emptied, every joint following the measurement) after a gap longer than max_gap
    or a root jump beyond teleport or MAX_ROOT_SPEED; else STEPPED (the step has already returned
    DUPLICATE for a frame no later than the last one)."""
    hist_t, counters, cfg = s.hist_t, s.counters, s.cfg
    n_hist = counters[0]
    if n_hist == 0:
        return STEPPED
    dt = t - hist_t[n_hist - 1]
    # how far the body moved: the least displacement of the pelvis joints (root and hips) since the last
    # frame (a different body moves all of them; a spike moves one, and is dynamics.jumps' to repair)
    P, ok, pelvis, last, have = s.P, s.ok, s.pelvis, s.jump_hist, s.jump_have
    jump = np.inf
    for i in range(pelvis.shape[0]):
        k = pelvis[i]
        if ok[k] and have[k] >= 1:
            d = 0.0
            for j in range(3):
                d += (P[k, j] - last[1, k, j]) ** 2
            jump = min(jump, np.sqrt(d))
    if jump == np.inf:
        root, q_m = pelvis[0], s.q_m
        jump = 0.0
        if ok[root]:
            for j in range(3):
                jump += (P[root, j] - q_m[j]) ** 2
        jump = np.sqrt(jump)
    if dt > cfg[C_MAX_GAP] or jump > cfg[C_TELEPORT] or jump > MAX_ROOT_SPEED * dt or not np.isfinite(dt):
        counters[0] = 0
        mode, swap_prev_ok = s.mode, s.swap_prev_ok
        for k in range(mode.shape[0]):
            mode[k] = FOLLOW
            swap_prev_ok[k] = False
        swap_D = s.swap_D
        for i in range(swap_D.shape[0]):
            swap_D[i] = 0.0
        jump_have, jump_run = s.jump_have, s.jump_run
        for k in range(jump_have.shape[0]):
            jump_have[k] = 0
            jump_run[k] = 0
        for i in range(s.occ_nprev.shape[0]):
            s.occ_nprev[i] = 0          # the limbs' relative motion starts afresh too
            s.occ_on[i] = False
            s.occ_latched[i] = False
            s.occ_seen[i] = False
            s.occ_was[i] = False        # an onset right after the restart fits its twin afresh
        s.occ_ring_n[1] = 0             # and so does the ring of the limbs' past offsets
        return RESTARTED
    return STEPPED


@njit(cache=True)
def measure(s, t):
    """The measured configuration s.q_m: legs exchanged back where the sensor swapped them (the assignment
    consistent with the legs' motion and the knees' sides, dynamics.swaps), joints that jumped away from
    their neighbours' motion put back where that motion takes them (dynamics.jumps), an occluded limb's
    input replaced by its prediction (occlusion), then IK continuing the previous measured solution, appended to the three-frame history. Returns whether the history is full
    (the frame can be judged)."""
    counters, hist_t, hist_q, q_m, swp = s.counters, s.hist_t, s.hist_q, s.q_m, s.swp
    P, ok = s.P, s.ok
    n_hist = counters[0]
    for k in range(swp.shape[0]):
        swp[k] = False
    swap_step(P, ok, s.hips, s.swap_pairs, s.swap_prev, s.swap_prev_ok, s.swap_D, swp)
    # where the legs' assignment changed, their accepted history is in the other one: judged afresh
    pairs, jump_swp, jump_have = s.swap_pairs, s.jump_swp, s.jump_have
    for i in range(pairs.shape[0]):
        for j in range(2):
            k = pairs[i, j]
            if swp[k] != jump_swp[k]:
                jump_have[pairs[i, 0]] = 0
                jump_have[pairs[i, 1]] = 0
    for k in range(swp.shape[0]):
        jump_swp[k] = swp[k]
    cfg = s.cfg
    call(jump_step, s, (P, ok, t, s.jump_nbr, s.jump_w, s.jump_len, s.jump_hist, s.jump_t, s.jump_have, s.jump_scale,
                        s.jump_run, s.jump_e_last, s.jump_rho, s.jump_e, s.jump_ray, s.jump_thr, s.jump_r2, s.jump_lr2,
                        s.jump_gain, s.jump_judged, s.jumped, cfg[C_JUMP_ALPHA], cfg[C_JUMP_FLOOR], cfg[C_JUMP_FRAMES]))
    # a limb the occlusion stage found hidden on the last frame is its to judge and predict: a joint of it
    # put back by the jump test would hide the limb's fold from that stage's evidence (and its input is
    # replaced by the prediction anyway), so its measurement is kept and accepted as it is
    jumped, e, limb_joint, occ_on, jump_hist = s.jumped, s.jump_e, s.limb_joint, s.occ_on, s.jump_hist
    for i in range(limb_joint.shape[0]):
        if occ_on[i]:
            for m in range(limb_joint.shape[1]):
                k = limb_joint[i, m]
                if k >= 0 and jumped[k]:
                    jumped[k] = False
                    s.jump_run[k] = 0
                    for j in range(3):
                        P[k, j] += e[k, j]
                        jump_hist[1, k, j] = P[k, j]
    # a joint put back keeps its bone to its parent within the stretch tolerance (bones do not stretch)
    lparent, bone_length, stretch = s.lparent, s.bone_length, cfg[C_STRETCH]
    for k in range(jumped.shape[0]):
        p = lparent[k]
        if jumped[k] and p >= 0 and ok[p]:
            length = bone_length[k]
            d = np.sqrt((P[k, 0] - P[p, 0]) ** 2 + (P[k, 1] - P[p, 1]) ** 2 + (P[k, 2] - P[p, 2]) ** 2)
            want = min(length * (1.0 + stretch), max(length * (1.0 - stretch), d))
            if d > 1e-9 and want != d:
                for j in range(3):
                    P[k, j] = P[p, j] + (P[k, j] - P[p, j]) * want / d
                    s.jump_hist[1, k, j] = P[k, j]      # the accepted position the next frame is judged from
    call(occlusion, s, (t,))     # through pointers (as jump_step, ik_frame): measure's compile compiles none again
    q_out = s.q_out
    q_prev = hist_q[n_hist - 1] if n_hist > 0 else q_out
    call(ik_frame, s, (s.bone_joint, s.bone_parent, s.parent_frame, s.a1, s.a2, s.d0, s.arc, s.pelvis, s.joint_offset,
                       P, ok, P, s.no_use, q_out[:7], q_prev, q_m, s.held, s.Rb, s.jp, s.W3))
    if n_hist == 3:
        for i in range(2):
            hist_t[i] = hist_t[i + 1]
            _copy(hist_q[i + 1], hist_q[i])
        n_hist = 2
    hist_t[n_hist] = t
    _copy(q_m, hist_q[n_hist])
    n_hist += 1
    counters[0] = n_hist
    return n_hist == 3


@njit(cache=True)
def occlusion(s, t):
    """Each limb judged for occlusion on this frame's input (dynamics.occlusion.limb_step: frozen on its
    carrier, or its bones shrunk); an occluded limb's input replaced by its prediction, its joints marked
    in s.occl (published as repaired), those of a limb just released in s.occl_quiet."""
    tprev, cfg = s.occ_tprev, s.cfg
    dt = t - tprev[0] if s.counters[1] > 0 else 0.0
    call(limb_step, s, (s.limb_carrier, s.limb_joint, s.lparent, s.bone_length, s.P, s.ok, s.inferred, s.joints_out,
                        t, dt, cfg[C_OCC_HORIZON], cfg[C_OCC_REVERT], cfg[C_OCC_CARRY], cfg[C_OCC_MEAN], s.occ_prev,
                        s.occ_prev2, s.occ_nprev, s.occ_cprev, s.occ_frozen_n, s.occ_shrunk_n, s.occ_noise, s.occ_speed,
                        s.occ_sh_mean, s.occ_sh_var, s.occ_sh_w, s.occ_sh_fast, s.occ_sh_fast_var, s.occ_on, s.occ_kind,
                        s.occ_t0, s.occ_latched, s.occ_quiet_n, s.occ_was, s.occ_mean, s.occ_vel, s.occ_last, s.occ_tlast,
                        s.occ_seen, s.occ_cov, s.occ_var_o, s.occ_var_s, s.occ_mean_o, s.occ_ring, s.occ_ring_n,
                        s.occ_twin, s.occ_twin_fit, s.occl, s.occl_quiet))
    tprev[0] = t


@njit(cache=True)
def measured_torques(s, judged):
    """Causal velocity s.v_m and acceleration s.a_m of the measurement (zero until the history is full)
    and the torques s.tau that produce them (RNEA)."""
    v_m, a_m, H2 = s.v_m, s.a_m, s.H2
    if judged:
        hist_t, hist_q, S2, S2_t = s.hist_t, s.hist_q, s.S2, s.S2_t
        if S2_t[0] == hist_t[0] and S2_t[1] == hist_t[1]:
            # the older step is the last judged frame's newer one (history times only increase, and a
            # history frame changes only as the newest: point_repair, which computes the slopes again)
            for k in range(S2.shape[1]):
                S2[0, k] = S2[1, k]
            H2[0] = H2[1]
            _slope(hist_t, hist_q, S2, H2, 1)
        else:
            _slopes(hist_t, hist_q, S2, H2)
        S2_t[0], S2_t[1] = hist_t[1], hist_t[2]
        _frame(hist_q[1], S2[0], S2[1], H2[0], H2[1], v_m, a_m)
        for k in range(v_m.shape[0]):
            v_m[k] += a_m[k] * H2[1]
    else:
        for k in range(v_m.shape[0]):
            v_m[k] = 0.0
            a_m[k] = 0.0
    q_m = s.q_m
    call(rnea, s, (s.parent, s.axis, s.axis_index, s.E_tree, s.r_tree, s.I, q_m, v_m, a_m, s.g, s.E, s.r, s.vb, s.ab,
                   s.fb, s.h6, s.tau))
    _copy(q_m, s.q_E)


@njit(cache=True)
def detect(s, judged):
    """Flags on the measurement: a joint's torque norm over its rolling window's mean + alpha std (and the
    floor) flags it, an acceleration norm over its own threshold marks it anomalous; a joint with no data,
    or measured far off its bone's length, is a cause by itself. Norms go to s.norms: torque [:J],
    acceleration [J:2J], and both as the window will take them [2J:]; each joint's torque threshold to
    s.threshold_out (0 where not judged). Returns whether anything was flagged."""
    tau, a_m, norm_n = s.tau, s.a_m, s.norms
    bone_joint, bone_parent, modelled, held = s.bone_joint, s.bone_parent, s.modelled, s.held
    anom, cause, rep, flag, stretched = s.anom, s.cause, s.rep, s.flag, s.stretched
    win_sums, win_count, floor, cfg = s.win_sums, s.win_count, s.floor, s.cfg
    J = modelled.shape[0]
    nbones = bone_joint.shape[0]
    root = s.pelvis[0]
    alpha = cfg[C_ALPHA]
    # every field a loop reads is read once before it (each read of s.<field> is a reference count pair,
    # two calls, that nothing moves out of the loop)
    pointed, subst, jumped, occl, lengthened = s.pointed, s.subst, s.jumped, s.occl, s.lengthened
    for k in range(J):
        anom[k] = False
        cause[k] = False
        rep[k] = False
        flag[k] = False
        stretched[k] = False
        pointed[k] = False
        subst[k] = jumped[k] or occl[k] == OCCL_PUSHED     # measurements put back, published as such
    for n in range(nbones):
        k = bone_joint[n]
        m1, m2 = _bone_v(n)
        norm_n[k] = np.sqrt(tau[m1] ** 2 + tau[m2] ** 2)
        norm_n[J + k] = np.sqrt(a_m[m1] ** 2 + a_m[m2] ** 2)
    norm_n[root] = np.sqrt(tau[0] ** 2 + tau[1] ** 2 + tau[2] ** 2)
    norm_n[J + root] = np.sqrt(a_m[0] ** 2 + a_m[1] ** 2 + a_m[2] ** 2 + a_m[3] ** 2 + a_m[4] ** 2 + a_m[5] ** 2)
    min_window = cfg[C_MIN_WINDOW]
    thr_out = s.threshold_out
    for k in range(J):
        norm_n[2 * J + k] = norm_n[k]           # what the window will take: winsorised at the thresholds
        norm_n[3 * J + k] = norm_n[J + k]
        thr_out[k] = 0.0
        if not modelled[k]:
            continue
        if held[k]:
            cause[k] = True             # no data: simulate it
            continue
        if not judged:
            continue
        # Until its window holds min_window frames a joint is judged by the body's own scale alone (the
        # floors, from its mass and lengths, times `young`): a person who just stepped in is protected
        # from the first judged frame.
        if win_count[k] >= min_window:
            thr_n = max(_threshold(win_sums, win_count, k, 0, alpha), floor[k])
            thr_a = max(_threshold(win_sums, win_count, k, 2, alpha), floor[J + k])
        else:
            thr_n, thr_a = cfg[C_YOUNG] * floor[k], cfg[C_YOUNG] * floor[J + k]
        flag[k] = norm_n[k] > thr_n
        anom[k] = norm_n[J + k] > thr_a
        thr_out[k] = thr_n
        norm_n[2 * J + k] = min(norm_n[k], thr_n)
        norm_n[3 * J + k] = min(norm_n[J + k], thr_a)
    # Bones do not stretch: a joint measured far off its bone's length has jumped (also along the bone,
    # which leaves the bone's direction, and so the dynamics, unmoved). "Far" is beyond the share of the
    # bone, STRETCH_MIN and STRETCH_SPREAD times the spread of this bone's measured length (a depth
    # sensor's bones at 4 m vary by centimetres, a foot's by a third of its length); the length is
    # measured against its running mean, which starts at calibration and follows the sensor's own
    # skeleton as it settles (from frames whose torque and acceleration are calm and which did not jump,
    # clipped at the tolerance: a glitch cannot move it).
    P, ok, bone_length, stretch = s.P, s.ok, s.bone_length, cfg[C_STRETCH]
    len_ref, len_spread = s.len_ref, s.len_spread
    for n in range(nbones):
        k, p = bone_joint[n], bone_parent[n]
        if ok[k] and ok[p] and not held[k]:
            length = bone_length[k]
            measured = np.sqrt((P[k, 0] - P[p, 0]) ** 2 + (P[k, 1] - P[p, 1]) ** 2 + (P[k, 2] - P[p, 2]) ** 2)
            d = measured - len_ref[k]
            tol = max(stretch * length, STRETCH_MIN, STRETCH_SPREAD * np.sqrt(len_spread[k]))
            if abs(d) > tol:
                cause[k] = True
                stretched[k] = True
                lengthened[k] = d > 0
            elif not (flag[k] or anom[k] or jumped[k]):   # learnt from calm frames only
                len_spread[k] += LENGTH_LEARN * (min(d * d, 9.0 * len_spread[k]) - len_spread[k])
            if not (flag[k] or anom[k] or jumped[k]):
                len_ref[k] += LENGTH_LEARN * min(tol, max(-tol, d))
    any_flag = False
    for k in range(J):
        any_flag = any_flag or flag[k] or cause[k]
    return any_flag


@njit(cache=True)
def attribute(s, t):
    """Blame each flag on the nearest anomalously accelerating bones of its sub-tree, climb while the
    bone above accelerates anomalously too (the offline detector's rule, dynamics.detector, one frame at a
    time); a blamed joint without data has its sub-tree marked for simulation in s.rep, one with data is
    marked for point_repair in s.pointed. Online, a torque flag that no anomalous acceleration explains is
    not repaired: with only a rolling window to judge by, such flags are the heavy tail of real motion far
    more often than tracking failures."""
    lparent, subtree, depth, modelled = s.lparent, s.subtree, s.depth, s.modelled
    flag, anom, cause, rep = s.flag, s.anom, s.cause, s.rep
    J = modelled.shape[0]
    for j in range(J):
        if not (flag[j] and modelled[j]) or cause[j]:
            continue
        best = 1 << 30
        for k in range(J):
            if subtree[j, k] and anom[k] and depth[k] < best:
                best = depth[k]
        if best < 1 << 30:               # a torque outlier with nothing accelerating absurdly is real motion
            for k in range(J):
                if subtree[j, k] and anom[k] and depth[k] == best:
                    cause[k] = True
    for _ in range(J):               # climb while the bone above accelerates anomalously too
        moved = False
        for k in range(J):
            p = lparent[k]
            if cause[k] and p >= 0 and modelled[p] and anom[p] and not cause[p]:
                cause[p] = True
                cause[k] = False
                moved = True
        if not moved:
            break
    held, pointed, point_run, point_t0, stretched = s.held, s.pointed, s.point_run, s.point_t0, s.stretched
    for j in range(J):
        if cause[j] and held[j]:
            for k in range(J):
                if subtree[j, k]:
                    rep[k] = True
        elif cause[j] and not (s.occl[j] or s.occl_quiet[j]):
            if point_run[j] == 0:
                point_t0[j] = t
            point_run[j] += 1
            if stretched[j]:        # bones do not stretch: held while it lasts, up to the horizon ...
                pointed[j] = t - point_t0[j] <= s.cfg[C_HORIZON]
                # ... if it shrank (a hidden limb folded into the body); a bone that stays longer than it
                # was is the sensor refitting its skeleton (a real Kinect v2 over its first second): taken
                # again after a few frames
                if s.lengthened[j] and point_run[j] > POINT_FRAMES:
                    pointed[j] = False
            else:
                # a jump lasts a few frames; blame by acceleration that goes on is the measurement moving
                # on (a limb coming back from an occlusion): it is taken again, not held against. Torque
                # and acceleration alone are the tail of real motion as often as a glitch: repaired only
                # where the positions say the joint departed from its neighbours' motion too
                # (dynamics.jumps, which repairs clear jumps itself)
                pointed[j] = point_run[j] <= POINT_FRAMES and s.jump_judged[j] and s.jump_r2[j] > TORQUE_DEPART


@njit(cache=True)
def point_repair(s):
    """A joint blamed while it had data (a glitch: it jumped, or stretched its bone) is dropped from the
    measurement and IK solved again: its bone keeps its angles relative to its parent, and the bones
    below it follow their own measurements from where it is held, unless they would stretch from there
    (then they are dropped too, and so on down). The frame's history entry is replaced, so the glitch
    never reaches the derivatives of the frames after it. Returns whether anything was dropped."""
    pointed, ok, held, subst, jumped, judged, e = s.pointed, s.ok, s.held, s.subst, s.jumped, s.jump_judged, \
        s.jump_e
    J = ok.shape[0]
    n_hist = s.counters[0]
    history = n_hist > 1    # a frame before this one to hold a bone's angles from (none after a (re)start)
    any_pointed = False
    for k in range(J):
        if pointed[k]:
            any_pointed = True
            if jumped[k]:
                continue            # already where its neighbours' motion takes it
            if judged[k]:
                # where its neighbours' motion takes it (dynamics.jumps), a repair that keeps up with a
                # moving limb where holding the bone's angles would leave it behind, if that brings its
                # bones back to their lengths. Else a shrunk bone, or a torque blame on a joint whose
                # child's bone shrank (a hidden limb folding in) is dropped from the measurement (its bone
                # held on its carrier); a lengthened bone (a sensor refitting its skeleton) and any other
                # torque blame (the tail of a real motion as often as a glitch) are left as measured
                meas, sub = bone_fit(s.P, ok, k, e, s.jump_nbr, s.jump_len)
                if sub < meas - RETURN and sub < STRETCH_MIN:
                    for j in range(3):
                        s.P[k, j] -= e[k, j]
                    subst[k] = True
                elif s.stretched[k] and s.lengthened[k] or not (s.stretched[k] or _child_stretched(s, k)):
                    pointed[k] = False
                elif history:
                    ok[k] = False
                else:
                    pointed[k] = False  # nothing earlier to hold it from (the rest pose is no estimate)
            elif s.stretched[k] and s.lengthened[k] or not history:
                pointed[k] = False      # no history to repair it from: a lengthened bone is taken
            else:
                ok[k] = False
    if not any_pointed:
        return False
    q_prev = s.hist_q[n_hist - 2] if history else s.q_out
    bone_joint, bone_parent, joint_offset, P, jp, stretch = s.bone_joint, s.bone_parent, s.joint_offset, s.P, s.jp, \
        s.cfg[C_STRETCH]
    for _ in range(J):
        call(ik_frame, s, (bone_joint, bone_parent, s.parent_frame, s.a1, s.a2, s.d0, s.arc, s.pelvis, joint_offset, P,
                           ok, P, s.no_use, s.q_out[:7], q_prev, s.q_m, held, s.Rb, s.jp, s.W3))
        again = False
        for n in range(bone_joint.shape[0]):
            k, p = bone_joint[n], bone_parent[n]
            if ok[k] and pointed[p] and not ok[p]:
                if _stretched(joint_offset[k, 0], joint_offset[k, 1], joint_offset[k, 2], P[k, 0] - jp[p, 0],
                              P[k, 1] - jp[p, 1], P[k, 2] - jp[p, 2], stretch):
                    ok[k] = False
                    pointed[k] = True
                    again = True
        if not again:
            break
    _copy(s.q_m, s.hist_q[n_hist - 1])
    for k in range(J):
        if pointed[k]:
            held[k] = False         # it had data: the windows still take its (winsorised) norms
    return True


@njit(cache=True)
def _child_stretched(s, k):
    lparent, stretched = s.lparent, s.stretched
    for c in range(lparent.shape[0]):
        if lparent[c] == k and stretched[c]:
            return True
    return False


@njit(cache=True)
def learn(s, t, judged):
    """Every judged frame feeds the window, flagged ones at the threshold (winsorised): excluding them
    would truncate the distribution and drag the threshold down until everything is flagged; taking
    them whole would let one glitch raise it for seconds. The torques and coordinate ranges of the
    joints not to be repaired are the valid state a repair starts from."""
    bone_joint, held, rep, norm_n = s.bone_joint, s.held, s.rep, s.norms
    win_t, win_n, win_a, win_head, win_count, win_sums = s.win_t, s.win_n, s.win_a, s.win_head, s.win_count, \
        s.win_sums
    tau, tau_last, q_m, qmin, qmax, qseen = s.tau, s.tau_last, s.q_m, s.qmin, s.qmax, s.qseen
    J = held.shape[0]
    root = s.pelvis[0]
    window = s.cfg[C_WINDOW]
    for n in range(bone_joint.shape[0]):
        k = bone_joint[n]
        if judged and not held[k]:
            _push(win_t, win_n, win_a, win_head, win_count, win_sums, k, t, norm_n[2 * J + k], norm_n[3 * J + k],
                  window)
        if not rep[k]:
            for i in _bone_bodies(n):
                m, mq = idx_v(i), idx_q(i)
                tau_last[m] = tau[m]
                x = q_m[mq]
                if qseen[mq]:
                    qmin[mq] = min(qmin[mq], x)
                    qmax[mq] = max(qmax[mq], x)
                else:
                    qmin[mq] = qmax[mq] = x
                    qseen[mq] = True
    if judged and not held[root]:
        _push(win_t, win_n, win_a, win_head, win_count, win_sums, root, t, norm_n[2 * J + root],
              norm_n[3 * J + root], window)


@njit(cache=True)
def advance_modes(s, t):
    """The repair state machine per joint (its bone's two DOF; the root: the free-flyer): a joint to be
    repaired is simulated (SIM) from its last valid torques; a simulated one blends back (BLEND) once
    the measurement has been valid for ok_frames and is near the simulation, or the horizon is over;
    a blend ends after `blend` seconds. A simulated joint carries its whole sub-tree with it."""
    modelled, rep, mode, ok_streak, sim_t0, blend_t0 = s.modelled, s.rep, s.mode, s.ok_streak, s.sim_t0, \
        s.blend_t0
    bone_joint, lparent, jp, prev_joints, cfg = s.bone_joint, s.lparent, s.jp, s.prev_joints, s.cfg
    tau_start, tau_last = s.tau_start, s.tau_last
    J = modelled.shape[0]
    root = s.pelvis[0]
    horizon = cfg[C_HORIZON]
    for k in range(J):
        if not modelled[k]:
            continue
        if rep[k]:
            ok_streak[k] = 0
            if mode[k] != SIM:
                mode[k] = SIM
                sim_t0[k] = t
                if k != root:
                    for m in _bone_v(_bone_of(bone_joint, k)):
                        tau_start[m] = tau_last[m]
        elif mode[k] == SIM:
            ok_streak[k] += 1
            dist = 0.0
            for j in range(3):
                dist += (jp[k, j] - prev_joints[k, j]) ** 2
            trust = cfg[C_ACCEPT] + cfg[C_ACCEPT_RATE] * (t - sim_t0[k])
            if ok_streak[k] >= cfg[C_OK_FRAMES] and (np.sqrt(dist) < trust or t - sim_t0[k] > horizon):
                mode[k] = BLEND
                blend_t0[k] = t
        elif mode[k] == BLEND and t - blend_t0[k] >= cfg[C_BLEND]:
            mode[k] = FOLLOW
    for k in range(J):
        p = lparent[k]
        if modelled[k] and p >= 0 and mode[p] == SIM and mode[k] != SIM:
            mode[k] = SIM
            sim_t0[k] = sim_t0[p]
            if k != root:
                for m in _bone_v(_bone_of(bone_joint, k)):
                    tau_start[m] = tau_last[m]


@njit(cache=True)
def simulate(s, t, judged):
    """The simulated configuration s.q_sim: the measurement where a joint follows it; elsewhere one step
    forward (hybrid ABA) under the torques that hold the simulated limbs against gravity and the measured
    motion of what carries them, plus the last valid torques' excess over that, decaying; damped, bounded
    in velocity, range and horizon. The root is not simulated: it coasts on its last velocity, decaying
    (nothing holds a body up)."""
    mode, bone_joint, q_sim, v_sim, q_m, v_m, a_m = s.mode, s.bone_joint, s.q_sim, s.v_sim, s.q_m, s.v_m, s.a_m
    hist_t, H2, simb, cfg, sim_t0 = s.hist_t, s.H2, s.simb, s.cfg, s.sim_t0
    nbones = bone_joint.shape[0]
    root = s.pelvis[0]
    n_hist = s.counters[0]
    h = H2[1] if judged else (t - hist_t[n_hist - 2] if n_hist > 1 else 0.0)
    any_sim = False
    for i in range(simb.shape[0]):
        simb[i] = False
    for n in range(nbones):
        k = bone_joint[n]
        if mode[k] != FOLLOW:
            b1, b2 = _bone_bodies(n)
            simb[b1] = simb[b2] = True
            any_sim = True
    if mode[root] != FOLLOW:
        any_sim = True
    for i in range(7):
        if mode[root] == FOLLOW:
            q_sim[i] = q_m[i]
    if mode[root] == FOLLOW:
        for i in range(6):
            v_sim[i] = v_m[i]
    elif h > 0:
        decay = np.exp(-h / cfg[C_DAMPING])
        xq, yq, zq, wq = q_sim[3], q_sim[4], q_sim[5], q_sim[6]
        for j in range(3):
            v_sim[j] *= decay
            v_sim[3 + j] = 0.0
        R00, R01, R02, R10, R11, R12, R20, R21, R22 = quat_to_rot(xq, yq, zq, wq)
        q_sim[0] += h * (R00 * v_sim[0] + R01 * v_sim[1] + R02 * v_sim[2])
        q_sim[1] += h * (R10 * v_sim[0] + R11 * v_sim[1] + R12 * v_sim[2])
        q_sim[2] += h * (R20 * v_sim[0] + R21 * v_sim[1] + R22 * v_sim[2])
    for n in range(nbones):
        k = bone_joint[n]
        if mode[k] == FOLLOW:
            for i in _bone_bodies(n):
                q_sim[idx_q(i)] = q_m[idx_q(i)]
                v_sim[idx_v(i)] = v_m[idx_v(i)]
    if not (any_sim and h > 0):
        return
    # Holding against the carrier's *measured* acceleration is what keeps sensor noise in the carrier
    # from shaking the limb.
    qdd, tau2, tau_start, torque_out = s.qdd, s.tau2, s.tau_start, s.torque_out
    for i in range(6):
        a_m[i] = a_m[i] if mode[root] == FOLLOW else 0.0
    for i in range(v_sim.shape[0]):
        qdd[i] = a_m[i]
    for n in range(nbones):
        if mode[bone_joint[n]] != FOLLOW:
            m1, m2 = _bone_v(n)
            qdd[m1] = qdd[m2] = 0.0
    call(rnea, s, (s.parent, s.axis, s.axis_index, s.E_tree, s.r_tree, s.I, q_sim, v_sim, qdd, s.g, s.E, s.r, s.vb,
                   s.ab, s.fb, s.h6, tau2))
    for n in range(nbones):
        k = bone_joint[n]
        if mode[k] != FOLLOW:
            w = np.exp(-(t - sim_t0[k]) / cfg[C_TORQUE_DECAY])
            for m in _bone_v(n):
                tau2[m] = tau2[m] + w * (tau_start[m] - tau2[m])
    call(aba_hybrid, s, (s.parent, s.axis, s.E_tree, s.r_tree, s.I, q_sim, v_sim, a_m, tau2, simb, s.g, s.E, s.r, s.vb,
                         s.c, s.IA, s.pA, s.U, s.dd, s.u, s.ab, s.T, s.h6, qdd))
    _copy(q_sim, s.q_E)
    vmax, margin, damping, horizon = cfg[C_V_MAX], cfg[C_RANGE_MARGIN], cfg[C_DAMPING], cfg[C_HORIZON]
    qmin, qmax, qseen = s.qmin, s.qmax, s.qseen
    for n in range(nbones):
        k = bone_joint[n]
        if mode[k] == FOLLOW:
            continue
        m1, m2 = _bone_v(n)
        for i in _bone_bodies(n):
            m, mq = idx_v(i), idx_q(i)
            acc = qdd[m] - v_sim[m] / damping
            vel = v_sim[m] + h * acc
            if not np.isfinite(vel) or t - sim_t0[k] > horizon:
                vel = 0.0
            vel = min(vmax, max(-vmax, vel))
            x = q_sim[mq] + h * vel
            if qseen[mq]:
                lo, hi = qmin[mq] - margin, qmax[mq] + margin
                if x < lo or x > hi:
                    x = min(hi, max(lo, x))
                    vel = 0.0
            v_sim[m] = vel
            q_sim[mq] = x
            torque_out[k] = np.sqrt(tau2[m1] ** 2 + tau2[m2] ** 2)


@njit(cache=True)
def blend(s, t):
    """The published configuration s.q_out: the simulation, blended into the measurement (smoothstep
    over `blend` seconds) where a joint is blending back; its quaternion renormalised."""
    mode, bone_joint, q_out, q_sim, q_m, blend_t0 = s.mode, s.bone_joint, s.q_out, s.q_sim, s.q_m, s.blend_t0
    duration = s.cfg[C_BLEND]
    root = s.pelvis[0]
    for i in range(q_out.shape[0]):
        q_out[i] = q_sim[i]
    for n in range(bone_joint.shape[0]):
        k = bone_joint[n]
        if mode[k] == BLEND:
            w = min(1.0, (t - blend_t0[k]) / duration)
            w = w * w * (3.0 - 2.0 * w)
            for m in _bone_q(n):
                q_out[m] = (1.0 - w) * q_sim[m] + w * q_m[m]
    if mode[root] == BLEND:
        w = min(1.0, (t - blend_t0[root]) / duration)
        w = w * w * (3.0 - 2.0 * w)
        sign = 1.0 if q_sim[3] * q_m[3] + q_sim[4] * q_m[4] + q_sim[5] * q_m[5] + q_sim[6] * q_m[6] >= 0 else -1.0
        for i in range(7):
            q_out[i] = (1.0 - w) * q_sim[i] + w * (sign if i >= 3 else 1.0) * q_m[i]
    nq = 0.0
    for i in range(3, 7):
        nq += q_out[i] * q_out[i]
    for i in range(3, 7):
        q_out[i] /= np.sqrt(nq)


@njit(cache=True)
def publish(s, trk):
    """Published joints (the trusted measurement, elsewhere forward kinematics of s.q_out plus the last
    trusted residual: _keep_residual), states (REPAIRED where simulated, blended or
    un-swapped), torque norms and causes (why each joint's current repair began: CAUSE_* bits); then the
    joints outside the model, constrained to the published hands (dynamics.extremities); then the bone
    orientations of the published pose (dynamics.orientation); and all of it as float32."""
    modelled, mode, swp, ok, rep, cause = s.modelled, s.mode, s.swp, s.ok, s.rep, s.cause
    held, stretched, why, trusted, pointed, jumped, subst = s.held, s.stretched, s.why, s.trusted, s.pointed, \
        s.jumped, s.subst
    joints_out, state_out, torque_out, cause_out, norm_n = s.joints_out, s.state_out, s.torque_out, s.cause_out, \
        s.norms
    point_run, joint_body, oR, P, residual, res_have = s.point_run, s.joint_body, s.oR, s.P, s.residual, s.res_have
    root, occl = s.pelvis[0], s.occl      # read once: each field read in the loop is a reference count pair
    _forward_kinematics(s)
    prev_joints = s.prev_joints
    for k in range(modelled.shape[0]):
        for j in range(3):
            prev_joints[k, j] = joints_out[k, j]
    for k in range(modelled.shape[0]):
        trusted[k] = False
        if not cause[k]:
            point_run[k] = 0
        if not modelled[k]:
            continue
        if occl[k]:
            why[k] = CAUSE_OCCLUDED
        elif pointed[k]:
            why[k] = CAUSE_STRETCH if stretched[k] else (CAUSE_TORQUE | CAUSE_ACCEL if cause[k] else CAUSE_CARRIED)
        elif rep[k]:
            if not cause[k]:
                why[k] = CAUSE_CARRIED
            elif held[k]:
                why[k] = CAUSE_MISSING
            elif stretched[k]:
                why[k] = CAUSE_STRETCH
            else:
                why[k] = CAUSE_TORQUE | CAUSE_ACCEL
        elif mode[k] == FOLLOW:
            why[k] = CAUSE_ACCEL if jumped[k] else 0     # put back where its neighbours' motion takes it
        elif why[k] == 0:
            why[k] = CAUSE_CARRIED          # simulated with the sub-tree of a joint above it
        if mode[k] != FOLLOW or swp[k] or pointed[k] or jumped[k] or occl[k]:
            state_out[k] = REPAIRED
            cause_out[k] = why[k] | (CAUSE_SWAP if swp[k] else 0)
            # a measurement put back where its neighbours' motion takes it is published as it is now
            trusted[k] = subst[k] and ok[k] and mode[k] == FOLLOW and not swp[k]
        else:
            state_out[k] = INFERRED_VALID if trk[k] == INFERRED else VALID
            cause_out[k] = 0
            trusted[k] = ok[k]
        if mode[k] == FOLLOW or k == root:
            torque_out[k] = norm_n[k]
        b = joint_body[k]
        if b >= 0 and trusted[k]:
            _keep_residual(oR, P, joints_out, residual, b, k)
            res_have[k] = True
        elif b >= 0 and res_have[k]:
            _add_residual(oR, joints_out, residual, b, k)
    extremity_step(s.ext_joint, s.ext_anchor, s.ext_hand, s.ext_length, s.P, ok, trk, trusted, joints_out, s.ext_ref,
                   s.ext_have, s.ext_spread, s.ext_stable, s.ext_last, state_out, torque_out, cause_out)
    orient = s.orient
    orient_pose(s.orient_order, s.lparent, s.orient_ref, s.q_out, joints_out, s.orient_R, s.orient_O, orient,
                orient)
    joints32, torque32, threshold_out, threshold32, orient32 = s.joints32, s.torque32, s.threshold_out, \
        s.threshold32, s.orient32
    for k in range(modelled.shape[0]):
        if occl[k] and not modelled[k]:     # a hand tip or thumb pushed back out with its limb (occlusion)
            state_out[k] = REPAIRED
            cause_out[k] |= CAUSE_OCCLUDED
        for j in range(3):
            joints32[k, j] = joints_out[k, j]
        torque32[k] = torque_out[k]
        threshold32[k] = threshold_out[k]
        for j in range(4):
            orient32[k, j] = orient[k, j]
    q_out, q32 = s.q_out, s.q32
    for i in range(q_out.shape[0]):
        q32[i] = q_out[i]
    s.counters[1] += 1


@njit(cache=True, inline="always")
def _keep_residual(oR, P, out, res, b, k):
    """A trusted joint k (carried by body b) is published as measured, and its residual from the model's
    joint kept in b's frame. Published joints are the measurement where it is trusted, elsewhere the
    model's joint plus the last trusted residual (_add_residual): the model's bone lengths are fixed at
    calibration, the sensor's are not (a Kinect v2 settles its skeleton over its first half second, and its
    forearms and hands vary by centimetres within a take), so publishing forward kinematics alone would
    move every valid joint by that difference, and a repair would jump by it on entry and exit.
    Straight-line on purpose (as _add_residual): a helper with branches taking arrays keeps numba's
    reference counting of each array per call (about 50 ns a joint here)."""
    p0, p1, p2 = P[k, 0], P[k, 1], P[k, 2]
    d0, d1, d2 = p0 - out[k, 0], p1 - out[k, 1], p2 - out[k, 2]
    r0 = oR[b, 0, 0] * d0 + oR[b, 1, 0] * d1 + oR[b, 2, 0] * d2
    r1 = oR[b, 0, 1] * d0 + oR[b, 1, 1] * d1 + oR[b, 2, 1] * d2
    r2 = oR[b, 0, 2] * d0 + oR[b, 1, 2] * d1 + oR[b, 2, 2] * d2
    res[k, 0], res[k, 1], res[k, 2] = r0, r1, r2
    out[k, 0], out[k, 1], out[k, 2] = p0, p1, p2


@njit(cache=True, inline="always")
def _add_residual(oR, out, res, b, k):
    """An untrusted joint k (carried by body b): the model's joint plus its last trusted residual."""
    r0, r1, r2 = res[k, 0], res[k, 1], res[k, 2]
    o0 = out[k, 0] + (oR[b, 0, 0] * r0 + oR[b, 0, 1] * r1 + oR[b, 0, 2] * r2)
    o1 = out[k, 1] + (oR[b, 1, 0] * r0 + oR[b, 1, 1] * r1 + oR[b, 1, 2] * r2)
    o2 = out[k, 2] + (oR[b, 2, 0] * r0 + oR[b, 2, 1] * r1 + oR[b, 2, 2] * r2)
    out[k, 0], out[k, 1], out[k, 2] = o0, o1, o2


@njit(cache=True, **CALLEE_ONLY)
def _forward_kinematics(s):
    """kernels.forward_kinematics of s.q_out into s.joints_out, reusing the joint placements (E, r) the
    dynamics of this frame computed wherever a joint's angle is still the one they were computed at
    (s.q_E): every joint that follows the measurement. The same arithmetic as kernels.placements, so
    the same bits, without most of its sines and cosines."""
    parent, axis, E_tree, r_tree, q, q_E = s.parent, s.axis, s.E_tree, s.r_tree, s.q_out, s.q_E
    E, r, oR, op, joint_body, joint_offset, joints = s.E, s.r, s.oR, s.op, s.joint_body, s.joint_offset, \
        s.joints_out
    _root_placement(q, E[0], r[0])
    for i in range(1, parent.shape[0]):
        if q[idx_q(i)] != q_E[idx_q(i)]:
            _joint_placement(axis[i], E_tree[i], r_tree[i], q[idx_q(i)], E[i], r[i])
    _world_placements(parent, E, r, oR, op)
    _joint_positions(joint_body, joint_offset, oR, op, joints)


@njit(cache=True, **CALLEE_ONLY)
def _copy(src, dst):
    """dst[:] = src, as a loop: numba compiles a slice assignment into a generic routine per array type
    (half a second each on a first run)."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(cache=True, inline="always")
def _bone_bodies(n):
    """The two bodies of bone n, one per revolute (dynamics.ik's plan): their DOF are dofs.idx_q / idx_v."""
    return 1 + 2 * n, 2 + 2 * n


@njit(cache=True, inline="always")
def _bone_v(n):
    """Indices in v, a and tau of bone n's two revolutes."""
    return idx_v(1 + 2 * n), idx_v(2 + 2 * n)


@njit(cache=True, inline="always")
def _bone_q(n):
    """Indices in q of bone n's two angles."""
    return idx_q(1 + 2 * n), idx_q(2 + 2 * n)


@njit(cache=True, inline="always")
def _stretched(o0, o1, o2, d0, d1, d2, stretch):
    """Whether a bone whose offset from its parent is o is stretched by the measured difference d: off its
    length by more than `stretch` of it, or STRETCH_MIN (bones do not stretch; below that is noise)."""
    length = np.sqrt(o0 ** 2 + o1 ** 2 + o2 ** 2)
    measured = np.sqrt(d0 ** 2 + d1 ** 2 + d2 ** 2)
    return abs(measured - length) > max(stretch * length, STRETCH_MIN)


@njit(cache=True, inline="always")
def _bone_of(bone_joint, k):
    for n in range(bone_joint.shape[0]):
        if bone_joint[n] == k:
            return n
    return -1
