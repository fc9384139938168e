"""The online step of one body, as one compiled kernel over its preallocated state: inverse kinematics of
the measurement, causal derivatives, RNEA torques, the rolling-window detector and its attribution,
the repair state machine, forward simulation of the repaired sub-trees with hybrid ABA, blending back,
and forward kinematics of what is published. Frame t is final when frame t arrives.

State per bone (mode): FOLLOW the measurement; SIM, simulated forward from the last valid state under the
last valid torques decaying toward gravity compensation, with damping, bounded in velocity, range and
horizon; BLEND back to the measurement once it is valid again and near the simulation.
"""
import numpy as np
from numba import njit
from numba.core import types
from numba.experimental import structref

from .derivatives import MIN_STEP, _frame, _slopes
from .ik import ik_frame
from .kernels import aba_hybrid, forward_kinematics, rnea
from .numba_cache import configure
from .swaps import unswap

configure()

FOLLOW, SIM, BLEND = 0, 1, 2
# output states (dynamics.frames)
VALID, INFERRED_VALID, REPAIRED, HELD = 0, 1, 2, 3
# indices into the float settings vector `cfg`
C_ALPHA, C_WINDOW, C_MIN_WINDOW, C_DAMPING, C_TORQUE_DECAY, C_HORIZON, C_BLEND, C_ACCEPT, C_ACCEPT_RATE, \
    C_OK_FRAMES, C_V_MAX, C_SWAP_RATIO, C_MAX_GAP, C_TELEPORT, C_RANGE_MARGIN, C_STRETCH = range(16)
N_CFG = 16
STRETCH_MIN = 0.05      # m: bone length changes below this are sensor noise, whatever the bone
SANE_RANGE = 50.0       # m: coordinates beyond this are garbage, treated as missing
MAX_ROOT_SPEED = 10.0   # m/s: a root moving faster than this between frames is a different body (restart)


@njit(cache=True, inline="always")
def _push(win_t, win_n, win_a, head, count, sums, j, t, n, a, window):
    """Add (n, a) at time t to joint j's rolling window; drop entries older than `window` seconds.
    sums[j] = (sum n, sum n^2, sum a, sum a^2)."""
    W = win_t.shape[1]
    while count[j] > 0:
        tail = (head[j] - count[j]) % W
        if t - win_t[j, tail] <= window and count[j] < W:
            break
        on, oa = win_n[j, tail], win_a[j, tail]
        sums[j, 0] -= on
        sums[j, 1] -= on * on
        sums[j, 2] -= oa
        sums[j, 3] -= oa * oa
        count[j] -= 1
    win_t[j, head[j]], win_n[j, head[j]], win_a[j, head[j]] = t, n, a
    head[j] = (head[j] + 1) % W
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
def step(parent, axis, E_tree, r_tree, I, joint_body, joint_offset,
         bone_joint, bone_parent, parent_frame, a1, a2, d0, pelvis,
         lparent, subtree, depth, modelled, swap_pairs, cfg, g, floor,
         hist_t, hist_q, S2, H2, q_m, v_m, a_m, held, ok, P,
         win_t, win_n, win_a, win_head, win_count, win_sums,
         mode, sim_t0, blend_t0, ok_streak, q_sim, v_sim, tau_start, tau_last, qmin, qmax, qseen,
         q_out, joints_out, prev_joints, offsets, counters,
         E, r, vb, ab, fb, c, IA, pA, U, dd, u, T, h6, tau, tau2, qdd, oR, op, Rb, jp, W3, dv, simb, flag,
         anom, cause, rep, swp, no_use, norms,
         P_in, trk, t, out_state, out_torque):
    """One frame of one body. counters = [frames in history, frames processed]; returns 1 if the frame
    was a duplicate (outputs repeated), 2 if the body's motion state was restarted, else 0."""
    J = P_in.shape[0]
    nbones = bone_joint.shape[0]
    root = pelvis[0]
    alpha, window, horizon = cfg[C_ALPHA], cfg[C_WINDOW], cfg[C_HORIZON]

    # -- input sanity: unusable joints are simply missing
    for k in range(J):
        good = trk[k] != 0
        for j in range(3):
            x = P_in[k, j]
            good = good and np.isfinite(x) and abs(x) < SANE_RANGE
        ok[k] = good
        for j in range(3):
            P[k, j] = P_in[k, j] if good else 0.0

    status = 0
    n_hist = counters[0]
    if n_hist > 0:
        dt = t - hist_t[n_hist - 1]
        if dt < MIN_STEP:
            return 1
        jump = 0.0
        if ok[root]:
            for j in range(3):
                jump += (P[root, j] - q_m[j]) ** 2
        jump = np.sqrt(jump)
        if dt > cfg[C_MAX_GAP] or jump > cfg[C_TELEPORT] or jump > MAX_ROOT_SPEED * dt or not np.isfinite(dt):
            n_hist = 0
            status = 2
            for k in range(J):
                mode[k] = FOLLOW
    if n_hist == 0:
        counters[0] = 0

    # -- left/right leg swaps: exchange the measured legs if they fit the last published pose far better
    for k in range(J):
        swp[k] = False
    if counters[1] > 0 and n_hist > 0:
        unswap(P, ok, prev_joints, swap_pairs, cfg[C_SWAP_RATIO], swp)

    # -- measurement: IK continuing the previous measured solution
    q_prev = hist_q[n_hist - 1] if n_hist > 0 else q_out
    ik_frame(bone_joint, bone_parent, parent_frame, a1, a2, d0, pelvis, joint_offset, P, ok, P, no_use, q_out[:7],
             q_prev, q_m, held, Rb, jp, W3, dv)
    if n_hist == 3:
        for i in range(2):
            hist_t[i] = hist_t[i + 1]
            hist_q[i, :] = hist_q[i + 1, :]
        n_hist = 2
    hist_t[n_hist] = t
    hist_q[n_hist, :] = q_m
    n_hist += 1
    counters[0] = n_hist
    judged = n_hist == 3
    if judged:
        _slopes(hist_t, hist_q, S2, H2)
        _frame(hist_q[1], S2[0], S2[1], H2[0], H2[1], v_m, a_m)
        for k in range(v_m.shape[0]):
            v_m[k] += a_m[k] * H2[1]
    else:
        v_m[:] = 0.0
        a_m[:] = 0.0
    rnea(parent, axis, E_tree, r_tree, I, q_m, v_m, a_m, g, E, r, vb, ab, fb, h6, tau)

    # -- detector on the measurement (rolling window of valid frames), and attribution
    for k in range(J):
        anom[k] = False
        cause[k] = False
        rep[k] = False
        flag[k] = False
    norm_n = norms      # torque norms in [:J], acceleration norms in [J:]
    for n in range(nbones):
        k = bone_joint[n]
        norm_n[k] = np.sqrt(tau[6 + 2 * n] ** 2 + tau[7 + 2 * n] ** 2)
        norm_n[J + k] = np.sqrt(a_m[6 + 2 * n] ** 2 + a_m[7 + 2 * n] ** 2)
    norm_n[root] = np.sqrt(tau[0] ** 2 + tau[1] ** 2 + tau[2] ** 2)
    norm_n[J + root] = np.sqrt(a_m[0] ** 2 + a_m[1] ** 2 + a_m[2] ** 2 + a_m[3] ** 2 + a_m[4] ** 2 + a_m[5] ** 2)
    min_window = cfg[C_MIN_WINDOW]
    for k in range(J):
        norm_n[2 * J + k] = norm_n[k]           # what the window will take: winsorised at the thresholds
        norm_n[3 * J + k] = norm_n[J + k]
        if not modelled[k]:
            continue
        if held[k]:
            cause[k] = True             # no data: simulate it
            continue
        if judged and win_count[k] >= min_window:
            thr_n = max(_threshold(win_sums, win_count, k, 0, alpha), floor[k])
            thr_a = max(_threshold(win_sums, win_count, k, 2, alpha), floor[J + k])
            flag[k] = norm_n[k] > thr_n
            anom[k] = norm_n[J + k] > thr_a
            norm_n[2 * J + k] = min(norm_n[k], thr_n)
            norm_n[3 * J + k] = min(norm_n[J + k], thr_a)
    # Bones do not stretch: a joint measured far off its bone's length has jumped (also along the bone,
    # which leaves the bone's direction, and so the dynamics, unmoved).
    for n in range(nbones):
        k, p = bone_joint[n], bone_parent[n]
        if ok[k] and ok[p] and not held[k]:
            length = np.sqrt(joint_offset[k, 0] ** 2 + joint_offset[k, 1] ** 2 + joint_offset[k, 2] ** 2)
            measured = np.sqrt((P[k, 0] - P[p, 0]) ** 2 + (P[k, 1] - P[p, 1]) ** 2 + (P[k, 2] - P[p, 2]) ** 2)
            if abs(measured - length) > max(cfg[C_STRETCH] * length, STRETCH_MIN):
                cause[k] = True
    any_flag = False
    for k in range(J):
        any_flag = any_flag or flag[k] or cause[k]
    if any_flag:
        _attribute(J, lparent, subtree, depth, modelled, flag, anom, cause, rep)
    # Every judged frame feeds the window, flagged ones at the threshold (winsorised): excluding them
    # would truncate the distribution and drag the threshold down until everything is flagged; taking
    # them whole would let one glitch raise it for seconds. Valid frames are the ones a repair starts from.
    for n in range(nbones):
        k = bone_joint[n]
        if judged and not held[k]:
            _push(win_t, win_n, win_a, win_head, win_count, win_sums, k, t, norm_n[2 * J + k], norm_n[3 * J + k],
                  window)
        if not rep[k]:
            for m in (6 + 2 * n, 7 + 2 * n):
                tau_last[m] = tau[m]
                x = q_m[m + 1]
                if qseen[m + 1]:
                    qmin[m + 1] = min(qmin[m + 1], x)
                    qmax[m + 1] = max(qmax[m + 1], x)
                else:
                    qmin[m + 1] = qmax[m + 1] = x
                    qseen[m + 1] = True
    if judged and not held[root]:
        _push(win_t, win_n, win_a, win_head, win_count, win_sums, root, t, norm_n[2 * J + root],
              norm_n[3 * J + root], window)

    # -- repair state machine per joint (its bone's two DOF; the root: the free-flyer)
    for k in range(J):
        if not modelled[k]:
            continue
        if rep[k]:
            ok_streak[k] = 0
            if mode[k] != SIM:
                mode[k] = SIM
                sim_t0[k] = t
                if k != root:
                    n = _bone_of(bone_joint, k)
                    for m in (6 + 2 * n, 7 + 2 * n):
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
    for k in range(J):                 # a simulated bone carries its whole sub-tree with it
        p = lparent[k]
        if modelled[k] and p >= 0 and mode[p] == SIM and mode[k] != SIM:
            mode[k] = SIM
            sim_t0[k] = sim_t0[p]
            if k != root:
                n = _bone_of(bone_joint, k)
                for m in (6 + 2 * n, 7 + 2 * n):
                    tau_start[m] = tau_last[m]

    # -- the published configuration: measured, simulated, or a blend of the two
    h = H2[1] if judged else (t - hist_t[n_hist - 2] if n_hist > 1 else 0.0)
    any_sim = False
    simb[:] = False
    for n in range(nbones):
        k = bone_joint[n]
        if mode[k] != FOLLOW:
            simb[1 + 2 * n] = simb[2 + 2 * n] = True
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
        # the root coasts on its last velocity, decaying; it is not simulated (nothing holds a body up)
        decay = np.exp(-h / cfg[C_DAMPING])
        xq, yq, zq, wq = q_sim[3], q_sim[4], q_sim[5], q_sim[6]
        for j in range(3):
            v_sim[j] *= decay
            v_sim[3 + j] = 0.0
        R00, R01, R02 = 1 - 2 * (yq * yq + zq * zq), 2 * (xq * yq - zq * wq), 2 * (xq * zq + yq * wq)
        R10, R11, R12 = 2 * (xq * yq + zq * wq), 1 - 2 * (xq * xq + zq * zq), 2 * (yq * zq - xq * wq)
        R20, R21, R22 = 2 * (xq * zq - yq * wq), 2 * (yq * zq + xq * wq), 1 - 2 * (xq * xq + yq * yq)
        q_sim[0] += h * (R00 * v_sim[0] + R01 * v_sim[1] + R02 * v_sim[2])
        q_sim[1] += h * (R10 * v_sim[0] + R11 * v_sim[1] + R12 * v_sim[2])
        q_sim[2] += h * (R20 * v_sim[0] + R21 * v_sim[1] + R22 * v_sim[2])
    for n in range(nbones):
        k = bone_joint[n]
        if mode[k] == FOLLOW:
            for m in (7 + 2 * n, 8 + 2 * n):
                q_sim[m] = q_m[m]
                v_sim[m - 1] = v_m[m - 1]
    if any_sim and h > 0:
        # Torques: those that hold the simulated limbs' relative motion against gravity and the measured
        # motion of what carries them (inverse dynamics with their accelerations zero), plus the last valid
        # torques' excess over that, decaying. Holding against the carrier's *measured* acceleration is
        # what keeps sensor noise in the carrier from shaking the limb.
        for i in range(6):
            a_m[i] = a_m[i] if mode[root] == FOLLOW else 0.0
        for i in range(v_sim.shape[0]):
            qdd[i] = a_m[i]
        for n in range(nbones):
            if mode[bone_joint[n]] != FOLLOW:
                qdd[6 + 2 * n] = qdd[7 + 2 * n] = 0.0
        rnea(parent, axis, E_tree, r_tree, I, q_sim, v_sim, qdd, g, E, r, vb, ab, fb, h6, tau2)
        for n in range(nbones):
            k = bone_joint[n]
            if mode[k] != FOLLOW:
                w = np.exp(-(t - sim_t0[k]) / cfg[C_TORQUE_DECAY])
                for m in (6 + 2 * n, 7 + 2 * n):
                    tau2[m] = tau2[m] + w * (tau_start[m] - tau2[m])
        aba_hybrid(parent, axis, E_tree, r_tree, I, q_sim, v_sim, a_m, tau2, simb, g, E, r, vb, c, IA, pA, U, dd,
                   u, ab, T, h6, qdd)
        vmax, margin = cfg[C_V_MAX], cfg[C_RANGE_MARGIN]
        for n in range(nbones):
            k = bone_joint[n]
            if mode[k] == FOLLOW:
                continue
            for m in (6 + 2 * n, 7 + 2 * n):
                acc = qdd[m] - v_sim[m] / cfg[C_DAMPING]
                vel = v_sim[m] + h * acc
                if not np.isfinite(vel) or t - sim_t0[k] > horizon:
                    vel = 0.0
                vel = min(vmax, max(-vmax, vel))
                x = q_sim[m + 1] + h * vel
                if qseen[m + 1]:
                    lo, hi = qmin[m + 1] - margin, qmax[m + 1] + margin
                    if x < lo or x > hi:
                        x = min(hi, max(lo, x))
                        vel = 0.0
                v_sim[m] = vel
                q_sim[m + 1] = x
                out_torque[k] = np.sqrt(tau2[6 + 2 * n] ** 2 + tau2[7 + 2 * n] ** 2)
    for i in range(q_out.shape[0]):
        q_out[i] = q_sim[i]
    for n in range(nbones):
        k = bone_joint[n]
        if mode[k] == BLEND:
            w = min(1.0, (t - blend_t0[k]) / cfg[C_BLEND])
            w = w * w * (3.0 - 2.0 * w)
            for m in (7 + 2 * n, 8 + 2 * n):
                q_out[m] = (1.0 - w) * q_sim[m] + w * q_m[m]
    if mode[root] == BLEND:
        w = min(1.0, (t - blend_t0[root]) / cfg[C_BLEND])
        w = w * w * (3.0 - 2.0 * w)
        sign = 1.0 if q_sim[3] * q_m[3] + q_sim[4] * q_m[4] + q_sim[5] * q_m[5] + q_sim[6] * q_m[6] >= 0 else -1.0
        for i in range(7):
            q_out[i] = (1.0 - w) * q_sim[i] + w * (sign if i >= 3 else 1.0) * q_m[i]
    nq = 0.0
    for i in range(3, 7):
        nq += q_out[i] * q_out[i]
    for i in range(3, 7):
        q_out[i] /= np.sqrt(nq)

    # -- published positions, states and torques
    forward_kinematics(parent, axis, E_tree, r_tree, joint_body, joint_offset, q_out, E, r, oR, op, joints_out)
    for k in range(J):
        if modelled[k]:
            if mode[k] != FOLLOW or swp[k]:
                out_state[k] = REPAIRED
            else:
                out_state[k] = INFERRED_VALID if trk[k] == 1 else VALID
            if mode[k] == FOLLOW or k == root:
                out_torque[k] = norm_n[k]
        else:
            p = lparent[k]
            if ok[k] and ok[p]:
                for j in range(3):
                    offsets[k, j] = P[k, j] - P[p, j]
                out_state[k] = INFERRED_VALID if trk[k] == 1 else VALID
            else:
                out_state[k] = HELD
            for j in range(3):
                joints_out[k, j] = joints_out[p, j] + offsets[k, j]
            out_torque[k] = 0.0
    for k in range(J):
        for j in range(3):
            prev_joints[k, j] = joints_out[k, j]
    counters[1] += 1
    return status


@njit(cache=True, inline="always")
def _attribute(J, lparent, subtree, depth, modelled, flag, anom, cause, rep):
    """Blame each flag on the nearest anomalously accelerating bones of its sub-tree, climb while the
    bone above accelerates anomalously too, and mark the blamed sub-trees for repair (the offline
    detector's rule, dynamics.detector, one frame at a time). Online, a torque flag that no anomalous
    acceleration explains is not repaired: with only a rolling window to judge by, such flags are the
    heavy tail of real motion far more often than tracking failures."""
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
    for j in range(J):
        if cause[j]:
            for k in range(J):
                if subtree[j, k]:
                    rep[k] = True


@njit(cache=True, inline="always")
def _bone_of(bone_joint, k):
    for n in range(bone_joint.shape[0]):
        if bone_joint[n] == k:
            return n
    return -1


@structref.register
class BodyKernelType(types.StructRef):
    """numba type of one body's kernel state: every array `step` takes but the frame's own."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class BodyKernel(structref.StructRefProxy):
    """One body's model, plan, state and scratch arrays in a single object, so that a frame's call
    crosses from Python into the kernel with 6 arguments instead of 89 (each costs about 60 ns)."""

    def __new__(cls, *arrays):
        # numba's own constructor is compiled afresh in every process (about 2 s); this one is cached
        return _new_body_kernel(*arrays)


FIELDS = ("parent", "axis", "E_tree", "r_tree", "I", "joint_body", "joint_offset", "bone_joint", "bone_parent",
          "parent_frame", "a1", "a2", "d0", "pelvis", "lparent", "subtree", "depth", "modelled", "swap_pairs",
          "cfg", "g", "floor", "hist_t", "hist_q", "S2", "H2", "q_m", "v_m", "a_m", "held", "ok", "P", "win_t",
          "win_n", "win_a", "win_head", "win_count", "win_sums", "mode", "sim_t0", "blend_t0", "ok_streak",
          "q_sim", "v_sim", "tau_start", "tau_last", "qmin", "qmax", "qseen", "q_out", "joints_out",
          "prev_joints", "offsets", "counters", "E", "r", "vb", "ab", "fb", "c", "IA", "pA", "U", "dd", "u", "T",
          "h6", "tau", "tau2", "qdd", "oR", "op", "Rb", "jp", "W3", "dv", "simb", "flag", "anom", "cause", "rep",
          "swp", "no_use", "norms")
structref.define_proxy(BodyKernel, BodyKernelType, list(FIELDS))


@njit(cache=True)
def _new_body_kernel(*arrays):
    return BodyKernel(*arrays)


@njit(cache=True)
def step_body(s, P_in, trk, t, out_state, out_torque):
    """`step` with the body's arrays taken from its BodyKernel."""
    return step(s.parent, s.axis, s.E_tree, s.r_tree, s.I, s.joint_body, s.joint_offset, s.bone_joint,
                s.bone_parent, s.parent_frame, s.a1, s.a2, s.d0, s.pelvis, s.lparent, s.subtree, s.depth,
                s.modelled, s.swap_pairs, s.cfg, s.g, s.floor, s.hist_t, s.hist_q, s.S2, s.H2, s.q_m, s.v_m,
                s.a_m, s.held, s.ok, s.P, s.win_t, s.win_n, s.win_a, s.win_head, s.win_count, s.win_sums,
                s.mode, s.sim_t0, s.blend_t0, s.ok_streak, s.q_sim, s.v_sim, s.tau_start, s.tau_last, s.qmin,
                s.qmax, s.qseen, s.q_out, s.joints_out, s.prev_joints, s.offsets, s.counters, s.E, s.r, s.vb,
                s.ab, s.fb, s.c, s.IA, s.pA, s.U, s.dd, s.u, s.T, s.h6, s.tau, s.tau2, s.qdd, s.oR, s.op, s.Rb,
                s.jp, s.W3, s.dv, s.simb, s.flag, s.anom, s.cause, s.rep, s.swp, s.no_use, s.norms, P_in, trk,
                t, out_state, out_torque)
