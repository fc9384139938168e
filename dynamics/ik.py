"""Inverse kinematics: measured joint positions (NaN where missing) to the model's coordinates q.

The root pose comes from the pelvis (hip line for the lateral axis, the spine for up); then, from the root
outwards, each bone's two angles are solved in closed form from the direction between the *reconstructed*
parent joint and the measured child joint, so bone-length errors do not accumulate down the chain. Of the
two solutions, the one nearest the previous frame is kept (angles are continuous, never wrapped); near a
bone's singular direction its first angle is held. Missing joints hold their previous angles.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .dofs import idx_q
from .model import Model, _read_only
from .numba_cache import CALLEE_ONLY, INLINED, configure
from .rotations import axis_angle_rot, quat_to_matrix, rot_to_quat

configure()

SINGULAR_SIN = 0.035   # sin(2 deg): closer than this to +-a1, the first angle is held


@dataclass(frozen=True, eq=False)
class IKPlan:
    """Per-model constants of the IK kernel (built once)."""
    bone_joint: np.ndarray   # (nbones,) layout joint at the end of each bone, model order
    bone_parent: np.ndarray  # (nbones,) its parent joint
    parent_frame: np.ndarray  # (nbones,) row of the parent bone's frame in the frame buffer (0: root)
    a1: np.ndarray
    a2: np.ndarray
    d0: np.ndarray
    arc: np.ndarray          # (nbones, 8) what solve_bone needs of a1, a2 and d0 alone (_arcs), then 1.0
                             # where a1 is +-e_z (solve_bone's and ik_frame's z path), else 0.0
    pelvis: np.ndarray       # (6,) root joint, then the PELVIS joints of the layout


# root frame sources per layout: (up joint, left hip, right hip, left shoulder, right shoulder)
PELVIS = {
    "kinect_v2": ("SpineMid", "HipLeft", "HipRight", "ShoulderLeft", "ShoulderRight"),
    "kinect_v1": ("Spine", "HipLeft", "HipRight", "ShoulderLeft", "ShoulderRight"),
    "nite2": ("Neck", "LeftHip", "RightHip", "LeftShoulder", "RightShoulder"),
}


def plan(model: Model) -> IKPlan:
    lay = model.layout
    bones = lay.model_order()[1:]
    i1 = np.array([model.joint_body[k] - 1 for k in bones])
    row = {k: n + 1 for n, k in enumerate(bones)}
    a1, a2, d0 = model.axis[i1], model.axis[i1 + 1], model.rest_direction[np.array(bones)]
    # read-only, as the model's arrays and the online kernel's given fields: one type for every caller
    return IKPlan(bone_joint=_read_only(np.array(bones, dtype=np.int64)),
                  bone_parent=_read_only(np.array([lay.parents[k] for k in bones], dtype=np.int64)),
                  parent_frame=_read_only(np.array([row.get(lay.parents[k], 0) for k in bones], dtype=np.int64)),
                  a1=_read_only(a1), a2=_read_only(a2), d0=_read_only(d0), arc=_read_only(_arcs(a1, a2, d0)),
                  pelvis=_read_only(np.array([lay.root] + [lay.index(n) for n in PELVIS[lay.name]], dtype=np.int64)))


def _arcs(a1: np.ndarray, a2: np.ndarray, d0: np.ndarray) -> np.ndarray:
    """Per bone, the constants of its second angle's equation (solve_bone): e = a2 x d0 (so that
    R(a2, t2) d0 = cos t2 d0 + sin t2 e), then r, cos phi, sin phi and phi with a1 . R(a2, t2) d0 =
    r cos(t2 - phi). The same operations in the same order as solve_bone did them every frame (libm's
    atan2 and sqrt through math, as numba calls them), so the same bits. Last, 1.0 where a1 is the z axis
    (+-0, +-0, +-1) exactly (ik_frame solves and places such a bone without the products by a1's zeros)."""
    out = np.zeros((len(d0), 8))
    for n in range(len(d0)):
        a10, a11, a12 = (float(x) for x in a1[n])
        a20, a21, a22 = (float(x) for x in a2[n])
        b0, b1, b2 = (float(x) for x in d0[n])
        e0 = a21 * b2 - a22 * b1
        e1 = a22 * b0 - a20 * b2
        e2 = a20 * b1 - a21 * b0
        A = a10 * b0 + a11 * b1 + a12 * b2
        B = a10 * e0 + a11 * e1 + a12 * e2
        r = math.sqrt(A * A + B * B)
        out[n, :7] = e0, e1, e2, r, A / r, B / r, math.atan2(B, A)
        out[n, 7] = float(a10 == 0.0 and a11 == 0.0 and abs(a12) == 1.0)
    return out


@njit(cache=True, **INLINED)
def _mul33(a00, a01, a02, a10, a11, a12, a20, a21, a22, b00, b01, b02, b10, b11, b12, b20, b21, b22):
    """A B of two 3x3 matrices given and returned row by row."""
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22)


@njit(cache=True, inline="always")
def _nearest(t, ref):
    # np.rint, not np.round: the same value (half to even), but np.round of a scalar compiles numba's
    # general round-to-ndigits (two more kernels, a third of a second of the first start)
    return t + 2.0 * np.pi * np.rint((ref - t) / (2.0 * np.pi))


@njit(cache=True, **INLINED)
def solve_bone(z, u0, u1, u2, a10, a11, a12, b0, b1, b2, e0, e1, e2, r, cphi, sphi, phi, t1p, t2p):
    """Angles (t1, t2) with R(a1, t1) R(a2, t2) b = u (unit, parent frame; b the bone's rest direction),
    nearest (t1p, t2p); also their cosines and sines (c1, s1, c2, s2), which the caller needs and which
    cost no more trigonometry. e, r, cphi, sphi, phi: the bone's constants (_arcs). Scalars in and out
    (dynamics.rotations says why).

    z: a1 is the z axis ((+-0, +-0, a12), a12 = +-1; the plan's arc[:, 7]): the same values without the
    products by a1's zero entries, which are exact zeros (a1 . u is a12 u2, u's part across a1 is
    (u0, u1, +0), since u2 - (a12 u2) a12 is u2 - u2 = +0, and so is w's in _arm). A sum that drops an
    exact zero term can differ only in the sign of a zero result, which reaches atan2 (whose angle for
    y = +-0 depends on the sign) only through y: where a y that decided the solution is zero, the cosine
    returned is 0.0; a zero c can also carry its sign into delta and so into c2 or s2. The caller solves
    again without z wherever any cosine or sine returned is zero, so the bone's frame, which its children
    read, has the general path's bits too."""
    if z:
        c = a12 * u2
        dp0, dp1, dp2 = u0, u1, 0.0
    else:
        c = a10 * u0 + a11 * u1 + a12 * u2
        dp0, dp1, dp2 = u0 - c * a10, u1 - c * a11, u2 - c * a12
    if np.sqrt(dp0 * dp0 + dp1 * dp1 + dp2 * dp2) < SINGULAR_SIN:
        # Near the singular direction t1 is undetermined: hold it, fit t2 to R(a1, -t1) u.
        c1, s1 = np.cos(t1p), np.sin(t1p)
        w00, w01, w02, w10, w11, w12, w20, w21, w22 = axis_angle_rot(a10, a11, a12, c1, -s1)
        r0 = w00 * u0 + w01 * u1 + w02 * u2
        r1 = w10 * u0 + w11 * u1 + w12 * u2
        r2 = w20 * u0 + w21 * u1 + w22 * u2
        y, x = r0 * e0 + r1 * e1 + r2 * e2, r0 * b0 + r1 * b1 + r2 * b2
        n = np.sqrt(x * x + y * y)
        return t1p, _nearest(np.arctan2(y, x), t2p), c1, s1, x / n, y / n
    # a1 . R(a2, t2) b = r cos(t2 - phi) = c  ->  t2 = phi +- delta; of the two, the one nearest
    # (t1p, t2p) (the first on a tie). The one whose t2 alone is nearer is solved first: the other, whose
    # cost is at least its own t2's, is solved only if that could still win (most frames: the two are far
    # apart), which saves its atan2. The same choice, so the same bits, as solving both.
    cdel = min(1.0, max(-1.0, c / r))
    sdel = np.sqrt(1.0 - cdel * cdel)
    delta = np.arccos(cdel)
    tp, tm = _nearest(phi + 1.0 * delta, t2p), _nearest(phi + -1.0 * delta, t2p)
    ep, em = (tp - t2p) ** 2, (tm - t2p) ** 2
    if ep <= em:
        cp, t1, xp, yp, ctp, stp = _arm(z, 1.0, tp, ep, a10, a11, a12, b0, b1, b2, e0, e1, e2, cphi, sphi, cdel,
                                        sdel, dp0, dp1, dp2, t1p)
        if cp < np.inf and em >= cp:
            n = np.sqrt(xp * xp + yp * yp)
            return t1, tp, xp / n, yp / n, ctp, stp
        cm, t1m, xm, ym, ctm, stm = _arm(z, -1.0, tm, em, a10, a11, a12, b0, b1, b2, e0, e1, e2, cphi, sphi, cdel,
                                         sdel, dp0, dp1, dp2, t1p)
    else:
        cm, t1m, xm, ym, ctm, stm = _arm(z, -1.0, tm, em, a10, a11, a12, b0, b1, b2, e0, e1, e2, cphi, sphi, cdel,
                                         sdel, dp0, dp1, dp2, t1p)
        if cm < np.inf and ep > cm:
            n = np.sqrt(xm * xm + ym * ym)
            return t1m, tm, xm / n, ym / n, ctm, stm
        cp, t1, xp, yp, ctp, stp = _arm(z, 1.0, tp, ep, a10, a11, a12, b0, b1, b2, e0, e1, e2, cphi, sphi, cdel,
                                        sdel, dp0, dp1, dp2, t1p)
    if z and (yp == 0.0 or ym == 0.0):      # atan2 of a signed zero decided a cost: solved again without z
        return t1p, t2p, 0.0, 0.0, 1.0, 0.0
    if cm < cp or (not cp < np.inf and cm < np.inf):
        n = np.sqrt(xm * xm + ym * ym)
        return t1m, tm, xm / n, ym / n, ctm, stm
    if cp < np.inf:
        n = np.sqrt(xp * xp + yp * yp)
        return t1, tp, xp / n, yp / n, ctp, stp
    return t1p, t2p, 1.0, 0.0, 1.0, 0.0


@njit(cache=True, **INLINED)
def _arm(z, sign, t2, err, a10, a11, a12, b0, b1, b2, e0, e1, e2, cphi, sphi, cdel, sdel, dp0, dp1, dp2, t1p):
    """One of solve_bone's two solutions, t2 = phi + sign delta (given, with its squared distance err from
    the previous t2): (cost, t1, x, y, cos t2, sin t2), t1 = atan2(y, x) nearest t1p. With z (a1 the z
    axis, solve_bone), w's part across a1 is (w0, w1, +0): the cross product with u's part (dp) is along
    a1, its a1 component a12 (w0 dp1 - w1 dp0)."""
    ct, st = cphi * cdel - sign * sphi * sdel, sphi * cdel + sign * cphi * sdel
    w0, w1, w2 = ct * b0 + st * e0, ct * b1 + st * e1, ct * b2 + st * e2
    if z:
        y, x = a12 * (w0 * dp1 - w1 * dp0), w0 * dp0 + w1 * dp1
    else:
        cw = a10 * w0 + a11 * w1 + a12 * w2
        wp0, wp1, wp2 = w0 - cw * a10, w1 - cw * a11, w2 - cw * a12
        x0, x1, x2 = wp1 * dp2 - wp2 * dp1, wp2 * dp0 - wp0 * dp2, wp0 * dp1 - wp1 * dp0
        y, x = a10 * x0 + a11 * x1 + a12 * x2, wp0 * dp0 + wp1 * dp1 + wp2 * dp2
    t1 = _nearest(np.arctan2(y, x), t1p)
    return (t1 - t1p) ** 2 + err, t1, x, y, ct, st


@njit(cache=True, inline="always")
def _copy33(A, out):
    """out = A for 3x3 matrices, as a loop: a slice assignment compiles numba's shape-mismatch error path
    (string formatting, about a second on a first run)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, j]


@njit(cache=True, **CALLEE_ONLY)
def _root_frame(P, ok, pelvis, Rprev, R):
    """Root rotation (columns x anterior, y up, z right in the world) from the pelvis, or Rprev where
    the pelvis is not seen. Returns True if measured."""
    root, up, lhip, rhip, lsh, rsh = pelvis[0], pelvis[1], pelvis[2], pelvis[3], pelvis[4], pelvis[5]
    if ok[lhip] and ok[rhip]:
        a, b = lhip, rhip
    elif ok[lsh] and ok[rsh]:
        a, b = lsh, rsh
    else:
        _copy33(Rprev, R)
        return False
    z0, z1, z2 = P[b, 0] - P[a, 0], P[b, 1] - P[a, 1], P[b, 2] - P[a, 2]
    if ok[root] and ok[up]:
        y0, y1, y2 = P[up, 0] - P[root, 0], P[up, 1] - P[root, 1], P[up, 2] - P[root, 2]
    else:
        y0, y1, y2 = Rprev[0, 1], Rprev[1, 1], Rprev[2, 1]
    nz = np.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    if nz < 1e-6:
        _copy33(Rprev, R)
        return False
    z0, z1, z2 = z0 / nz, z1 / nz, z2 / nz
    yz = y0 * z0 + y1 * z1 + y2 * z2
    y0, y1, y2 = y0 - yz * z0, y1 - yz * z1, y2 - yz * z2
    ny = np.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    if ny < 1e-6:
        _copy33(Rprev, R)
        return False
    y0, y1, y2 = y0 / ny, y1 / ny, y2 / ny
    R[0, 0], R[1, 0], R[2, 0] = y1 * z2 - y2 * z1, y2 * z0 - y0 * z2, y0 * z1 - y1 * z0
    R[0, 1], R[1, 1], R[2, 1] = y0, y1, y2
    R[0, 2], R[1, 2], R[2, 2] = z0, z1, z2
    return True


@njit(cache=True, **CALLEE_ONLY)
def _quat_from_rot(R, prev, out):
    """xyzw quaternion of R, sign chosen nearest `prev` (continuity)."""
    out[0], out[1], out[2], out[3] = rot_to_quat(R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0],
                                                 R[2, 1], R[2, 2], prev[0], prev[1], prev[2], prev[3])


@njit(cache=True, **CALLEE_ONLY)
def ik_frame(bone_joint, bone_parent, parent_frame, a1, a2, d0, arc, pelvis, joint_offset, P, ok, dirs, use_dir,
             root_pose, q_prev, q, held, Rb, jp, W):
    """One frame: q from positions P (J, 3) where ok, continuing q_prev; where use_dir[k], bone k takes
    the world direction dirs[k] instead, and where use_dir[root] the root takes root_pose (7,) (how
    repairs are applied). held[k] is set where joint k's
    coordinates were held for lack of data. Scratch: Rb (nbones + 1, 3, 3) bone frames in the world,
    jp (J, 3) reconstructed joints, W (3, 3, 3) (W[0]: the previous root rotation)."""
    for k in range(held.shape[0]):
        held[k] = False
    root = pelvis[0]
    quat_to_matrix(q_prev[3:7], W[0])
    if use_dir[root]:
        quat_to_matrix(root_pose[3:7], Rb[0])
    elif not _root_frame(P, ok, pelvis, W[0], Rb[0]):
        held[root] = True
    _quat_from_rot(Rb[0], q_prev[3:7], q[3:7])
    quat_to_matrix(q[3:7], Rb[0])
    if use_dir[root]:
        q[0], q[1], q[2] = root_pose[0], root_pose[1], root_pose[2]
    elif ok[root]:
        q[0], q[1], q[2] = P[root, 0], P[root, 1], P[root, 2]
    else:
        q[0], q[1], q[2] = q_prev[0], q_prev[1], q_prev[2]
        held[root] = True
    jp[root, 0], jp[root, 1], jp[root, 2] = q[0], q[1], q[2]
    for n in range(bone_joint.shape[0]):
        k, p, f = bone_joint[n], bone_parent[n], parent_frame[n]     # Rb[f]: the parent bone's frame
        i1, i2 = idx_q(1 + 2 * n), idx_q(2 + 2 * n)   # bone n's bodies: 1 + 2n, 2 + 2n
        t1p, t2p = q_prev[i1], q_prev[i2]
        t1, t2 = t1p, t2p
        c1, s1, c2, s2 = np.nan, 0.0, 0.0, 0.0
        solved = False
        z = arc[n, 7] != 0.0        # a1 is the z axis: solved, and R(a1, t1) built, from its nonzero entries
        if use_dir[k]:
            w0, w1, w2 = dirs[k, 0], dirs[k, 1], dirs[k, 2]
        else:
            w0, w1, w2 = P[k, 0] - jp[p, 0], P[k, 1] - jp[p, 1], P[k, 2] - jp[p, 2]
        if ok[k] or use_dir[k]:
            nw = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            if nw > 1e-6:
                # the direction in the parent bone's frame
                u0 = (Rb[f, 0, 0] * w0 + Rb[f, 1, 0] * w1 + Rb[f, 2, 0] * w2) / nw
                u1 = (Rb[f, 0, 1] * w0 + Rb[f, 1, 1] * w1 + Rb[f, 2, 1] * w2) / nw
                u2 = (Rb[f, 0, 2] * w0 + Rb[f, 1, 2] * w1 + Rb[f, 2, 2] * w2) / nw
                for _ in range(2):      # with z, then without it where a zero could carry another sign
                    t1, t2, c1, s1, c2, s2 = solve_bone(z, u0, u1, u2, a1[n, 0], a1[n, 1], a1[n, 2], d0[n, 0],
                                                        d0[n, 1], d0[n, 2], arc[n, 0], arc[n, 1], arc[n, 2],
                                                        arc[n, 3], arc[n, 4], arc[n, 5], arc[n, 6], t1p, t2p)
                    if not z or (c1 != 0.0 and s1 != 0.0 and c2 != 0.0 and s2 != 0.0):
                        break
                    z = False
                solved = True
        held[k] = not solved
        q[i1], q[i2] = t1, t2
        if not solved:
            c1, s1, c2, s2 = np.cos(t1), np.sin(t1), np.cos(t2), np.sin(t2)
            z = z and c1 != 0.0 and s1 != 0.0
        # the bone's frame Rb[n + 1] = Rb[f] R(a1, t1) R(a2, t2)
        y00, y01, y02, y10, y11, y12, y20, y21, y22 = axis_angle_rot(a2[n, 0], a2[n, 1], a2[n, 2], c2, s2)
        if z:
            # R(a1, t1) for a1 = (+-0, +-0, a12) is [[c1, -a12 s1, 0], [a12 s1, c1, 0], [0, 0, c1 + (1 - c1)]]
            # as axis_angle_rot rounds it (its other terms are exact zeros): R(a1, t1) R(a2, t2) without them
            ss = s1 * a1[n, 2]
            cz = c1 + (1.0 - c1)
            m00, m01, m02 = c1 * y00 + (-ss) * y10, c1 * y01 + (-ss) * y11, c1 * y02 + (-ss) * y12
            m10, m11, m12 = ss * y00 + c1 * y10, ss * y01 + c1 * y11, ss * y02 + c1 * y12
            m20, m21, m22 = cz * y20, cz * y21, cz * y22
        else:
            x00, x01, x02, x10, x11, x12, x20, x21, x22 = axis_angle_rot(a1[n, 0], a1[n, 1], a1[n, 2], c1, s1)
            m00, m01, m02, m10, m11, m12, m20, m21, m22 = _mul33(x00, x01, x02, x10, x11, x12, x20, x21, x22,
                                                                 y00, y01, y02, y10, y11, y12, y20, y21, y22)
        for i in range(3):
            g0, g1, g2 = Rb[f, i, 0], Rb[f, i, 1], Rb[f, i, 2]
            Rb[n + 1, i, 0] = g0 * m00 + g1 * m10 + g2 * m20
            Rb[n + 1, i, 1] = g0 * m01 + g1 * m11 + g2 * m21
            Rb[n + 1, i, 2] = g0 * m02 + g1 * m12 + g2 * m22
        o0, o1, o2 = joint_offset[k, 0], joint_offset[k, 1], joint_offset[k, 2]
        for j in range(3):
            jp[k, j] = jp[p, j] + (Rb[n + 1, j, 0] * o0 + Rb[n + 1, j, 1] * o1 + Rb[n + 1, j, 2] * o2)
    return q


@njit(cache=True)
def ik_batch(bone_joint, bone_parent, parent_frame, a1, a2, d0, arc, pelvis, joint_offset, P, OK, DIRS, USE, ROOT, q0,
             KEEP, Q, HELD, Rb, jp, W, old):
    """IK over T frames, each continuing the previous (frame 0 continues q0). Frames where KEEP[t] keep
    the solution Q[t] (and HELD[t]) they hold, unless a re-solved frame before them changed: then they
    are solved again until the new solution meets the old one (same branch, same turn)."""
    prev = q0
    chasing = False
    for t in range(P.shape[0]):
        if KEEP[t] and not chasing:
            prev = Q[t]
            continue
        if KEEP[t]:
            for i in range(old.shape[0]):
                old[i] = Q[t, i]
        ik_frame(bone_joint, bone_parent, parent_frame, a1, a2, d0, arc, pelvis, joint_offset, P[t], OK[t], DIRS[t],
                 USE[t], ROOT[t], prev, Q[t], HELD[t], Rb, jp, W)
        chasing = not KEEP[t] or np.abs(Q[t] - old).max() > 1e-9
        prev = Q[t]
    return Q


class IK:
    """Inverse kinematics for one Model, with its scratch buffers."""

    def __init__(self, model: Model):
        self.model = model
        self.plan = plan(model)
        nbones = len(self.plan.bone_joint)
        self.Rb = np.zeros((nbones + 1, 3, 3))
        self.jp = np.zeros((model.layout.n_joints, 3))
        self.W = np.zeros((3, 3, 3))
        self.old = np.zeros(model.nq)
        p = self.plan
        self._args = (p.bone_joint, p.bone_parent, p.parent_frame, p.a1, p.a2, p.d0, p.arc, p.pelvis,
                      model.joint_offset)

    def solve(self, positions: np.ndarray, ok: np.ndarray | None = None, q0: np.ndarray | None = None,
              directions: np.ndarray | None = None, root_pose: np.ndarray | None = None,
              use: np.ndarray | None = None, previous: tuple[np.ndarray, np.ndarray] | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """(Q (T, nq), held (T, J)) for positions (T, J, 3); `ok` (T, J) marks usable joints (default:
        finite); q0 is the state before frame 0 (default: the rest pose). Where `use` (T, J), bone k
        follows the world direction `directions` (T, J, 3) instead of the positions, and the root the
        pose `root_pose` (T, 7). With `previous` = an earlier (Q, held) of the same positions, only the
        frames that have a `use` are solved again."""
        P = np.ascontiguousarray(positions, dtype=np.float64)
        J = self.model.layout.n_joints
        if P.ndim != 3 or P.shape[1:] != (J, 3):
            raise ValueError(f"positions: expected shape (T, {J}, 3), got {P.shape}")
        finite = np.isfinite(P).all(axis=2)
        OK = finite if ok is None else (np.asarray(ok, dtype=bool) & finite)
        if previous is None:
            Q = np.empty((len(P), self.model.nq))
            HELD = np.empty((len(P), J), dtype=np.bool_)
            keep = np.zeros(len(P), dtype=np.bool_)
        else:
            Q, HELD = previous[0].copy(), previous[1].copy()
            keep = ~np.asarray(use).any(axis=1)
        q0 = self.model.neutral() if q0 is None else np.ascontiguousarray(q0, dtype=np.float64)
        if use is None:
            use = np.zeros((len(P), J), dtype=np.bool_)
        directions = np.zeros((len(P), J, 3)) if directions is None else directions
        root_pose = np.zeros((len(P), 7)) if root_pose is None else root_pose
        ik_batch(*self._args, P, np.ascontiguousarray(OK),   # NaN positions are never read: OK is False there
                 np.ascontiguousarray(directions, dtype=np.float64), np.ascontiguousarray(use, dtype=np.bool_),
                 np.ascontiguousarray(root_pose, dtype=np.float64), q0, keep, Q, HELD, self.Rb, self.jp, self.W,
                 self.old)
        return Q, HELD
