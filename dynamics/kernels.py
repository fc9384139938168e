"""numba kernels over the Model arrays and Data buffers: forward kinematics, RNEA, ABA, CRBA.

Each algorithm follows Featherstone's spatial_v2 (ID.m, FDab.m, HandC.m) and the paper's Algorithms 1-2,
with the book's names: Xup (here E, r: rotation and translation of the parent -> body transform), S (the
joint axis s, S = [s; 0]), vJ = S qd, c = v x vJ, IA / pA (articulated inertia and bias force), U = IA S,
d = S^T U, u = tau - S^T pA. Spatial vectors are [angular; linear]. Body 0 is a free-flyer whose q, v and
tau follow Pinocchio (`dynamics.dofs`); bodies i >= 1 are revolute about axis[i] with one DOF at
q[idx_q(i)], v[idx_v(i)]. Nothing here allocates; nothing checks its input: the checked entry points are
`*_checked` below, called by `dynamics.api`.

The per-body helpers take whole arrays and the rows to use (body i, its parent p), not views such as
`E[i]`: so each is compiled once and inlined by LLVM (numba_cache.INLINED) with no reference counting of a
view per call, instead of being copied and typed again at every call site by numba's inliner.
"""
import numpy as np
from numba import njit, types

from .dofs import idx_q, idx_v, root_component, swap_root
from .numba_cache import CALLEE_ONLY, INLINED, configure, python_twin
from .rotations import axis_angle_to_rot, axis_angle_rot, quat_to_rot

configure()


@njit(cache=True, inline="always")
def _root_placement(q, E, r):
    """Xup of the root from its free-flyer coordinates: E = R^T (world -> root), r = position."""
    x, y, z, w = q[3], q[4], q[5], q[6]
    n = 1.0 / np.sqrt(x * x + y * y + z * z + w * w)
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = quat_to_rot(x * n, y * n, z * n, w * n)
    E[0, 0], E[0, 1], E[0, 2] = R00, R10, R20
    E[1, 0], E[1, 1], E[1, 2] = R01, R11, R21
    E[2, 0], E[2, 1], E[2, 2] = R02, R12, R22
    r[0], r[1], r[2] = q[0], q[1], q[2]


@njit(cache=True, inline="always")
def _joint_placement(axis, E_tree, r_tree, theta, E, r):
    """Xup = XJ(theta) * Xtree for a revolute joint: E = rot(axis, theta)^T E_tree, r = r_tree (on views,
    for online_step's forward kinematics; the kernels here use _joint_placement_at)."""
    a00, a10, a20, a01, a11, a21, a02, a12, a22 = axis_angle_to_rot(axis, np.cos(theta), np.sin(theta))
    for j in range(3):
        b0, b1, b2 = E_tree[0, j], E_tree[1, j], E_tree[2, j]
        E[0, j] = a00 * b0 + a01 * b1 + a02 * b2
        E[1, j] = a10 * b0 + a11 * b1 + a12 * b2
        E[2, j] = a20 * b0 + a21 * b1 + a22 * b2
    r[0], r[1], r[2] = r_tree[0], r_tree[1], r_tree[2]


@njit(cache=True, **INLINED)
def _XT_force_add(E, r, f, out):
    """out += X^T f for a force vector: f' = E^T f, n' = E^T n + r x f'."""
    n0 = E[0, 0] * f[0] + E[1, 0] * f[1] + E[2, 0] * f[2]
    n1 = E[0, 1] * f[0] + E[1, 1] * f[1] + E[2, 1] * f[2]
    n2 = E[0, 2] * f[0] + E[1, 2] * f[1] + E[2, 2] * f[2]
    g0 = E[0, 0] * f[3] + E[1, 0] * f[4] + E[2, 0] * f[5]
    g1 = E[0, 1] * f[3] + E[1, 1] * f[4] + E[2, 1] * f[5]
    g2 = E[0, 2] * f[3] + E[1, 2] * f[4] + E[2, 2] * f[5]
    out[0] += n0 + r[1] * g2 - r[2] * g1
    out[1] += n1 + r[2] * g0 - r[0] * g2
    out[2] += n2 + r[0] * g1 - r[1] * g0
    out[3] += g0
    out[4] += g1
    out[5] += g2


@njit(cache=True, **INLINED)
def _XT_inertia_X_add(E, r, Ia, bi, T, out, po):
    """out[po] += X^T Ia[bi] X for body bi's X = [E 0; -E rx E] (E = E[bi], r = r[bi]) and a symmetric
    Ia[bi] = [A B; B^T C] (articulated or composite inertia to the parent frame; T 6x6 scratch). Rotate the blocks, A' = E^T A E, B' = E^T B E,
    C' = E^T C E, then shift by r: C'' = C', B'' = B' + rx C', A'' = A' + rx B'^T - B'' rx. The diagonal
    blocks are computed on and above the diagonal and mirrored, so the result stays exactly symmetric."""
    # T[0:3, 0:3] = A E, T[0:3, 3:6] = B E, T[3:6, 3:6] = C E
    for i in range(3):
        for j in range(3):
            e0, e1, e2 = E[bi, 0, j], E[bi, 1, j], E[bi, 2, j]
            T[i, j] = Ia[bi, i, 0] * e0 + Ia[bi, i, 1] * e1 + Ia[bi, i, 2] * e2
            T[i, 3 + j] = Ia[bi, i, 3] * e0 + Ia[bi, i, 4] * e1 + Ia[bi, i, 5] * e2
            T[3 + i, 3 + j] = Ia[bi, 3 + i, 3] * e0 + Ia[bi, 3 + i, 4] * e1 + Ia[bi, 3 + i, 5] * e2
    # T[3:6, 0:3] = B'; then A' and C' in place, upper triangles (column j of A E is read before written)
    for i in range(3):
        for j in range(3):
            T[3 + i, j] = E[bi, 0, i] * T[0, 3 + j] + E[bi, 1, i] * T[1, 3 + j] + E[bi, 2, i] * T[2, 3 + j]
    for j in range(3):
        a0 = E[bi, 0, 0] * T[0, j] + E[bi, 1, 0] * T[1, j] + E[bi, 2, 0] * T[2, j]
        a1 = E[bi, 0, 1] * T[0, j] + E[bi, 1, 1] * T[1, j] + E[bi, 2, 1] * T[2, j]
        a2 = E[bi, 0, 2] * T[0, j] + E[bi, 1, 2] * T[1, j] + E[bi, 2, 2] * T[2, j]
        c0 = E[bi, 0, 0] * T[3, 3 + j] + E[bi, 1, 0] * T[4, 3 + j] + E[bi, 2, 0] * T[5, 3 + j]
        c1 = E[bi, 0, 1] * T[3, 3 + j] + E[bi, 1, 1] * T[4, 3 + j] + E[bi, 2, 1] * T[5, 3 + j]
        c2 = E[bi, 0, 2] * T[3, 3 + j] + E[bi, 1, 2] * T[4, 3 + j] + E[bi, 2, 2] * T[5, 3 + j]
        T[0, j], T[1, j], T[2, j] = a0, a1, a2
        T[3, 3 + j], T[4, 3 + j], T[5, 3 + j] = c0, c1, c2
    for j in range(3):   # mirror the upper triangles of A' and C'
        for i in range(j + 1, 3):
            T[i, j] = T[j, i]
            T[3 + i, 3 + j] = T[3 + j, 3 + i]
    r0, r1, r2 = r[bi, 0], r[bi, 1], r[bi, 2]
    # B'' = B' + r x (columns of C'), into T[0:3, 3:6] (B E is no longer needed)
    for j in range(3):
        c0, c1, c2 = T[3, 3 + j], T[4, 3 + j], T[5, 3 + j]
        T[0, 3 + j] = T[3, j] + (r1 * c2 - r2 * c1)
        T[1, 3 + j] = T[4, j] + (r2 * c0 - r0 * c2)
        T[2, 3 + j] = T[5, j] + (r0 * c1 - r1 * c0)
    # A'' = A' + rx B'^T - B'' rx: entry (i, j) = A'[i, j] + (r x B'[j, :])[i] - (B''[i, :] x r)[j]
    for i in range(3):
        for j in range(i, 3):
            b0, b1, b2 = T[3 + j, 0], T[3 + j, 1], T[3 + j, 2]       # row j of B' = column j of B'^T
            if i == 0:
                rb = r1 * b2 - r2 * b1
            elif i == 1:
                rb = r2 * b0 - r0 * b2
            else:
                rb = r0 * b1 - r1 * b0
            y0, y1, y2 = T[i, 3], T[i, 4], T[i, 5]                   # row i of B''
            if j == 0:
                yr = y1 * r2 - y2 * r1
            elif j == 1:
                yr = y2 * r0 - y0 * r2
            else:
                yr = y0 * r1 - y1 * r0
            x = T[i, j] + rb - yr
            out[po, i, j] += x
            if j != i:
                out[po, j, i] += x
    for i in range(3):
        for j in range(3):
            x = T[i, 3 + j]
            out[po, i, 3 + j] += x
            out[po, 3 + j, i] += x
        for j in range(i, 3):
            x = T[3 + i, 3 + j]
            out[po, 3 + i, 3 + j] += x
            if j != i:
                out[po, 3 + j, 3 + i] += x


@njit(cache=True, **INLINED)
def _I_times(I, i, m, mi, out):
    """out = I[i] m[mi]: a 6x6 inertia times a spatial vector."""
    for k in range(6):
        out[k] = (I[i, k, 0] * m[mi, 0] + I[i, k, 1] * m[mi, 1] + I[i, k, 2] * m[mi, 2]
                  + I[i, k, 3] * m[mi, 3] + I[i, k, 4] * m[mi, 4] + I[i, k, 5] * m[mi, 5])


@njit(cache=True, **INLINED)
def _I_times_axes(I, i, on_y, m, mi, out):
    """out = I[i] m[mi] (_I_times), from its 10 nonzero entries where on_y: an inertia nonzero only where
    that of a mass centred on the body's y axis is (Model.axis_index[i, 1] == 1), each row's terms in
    _I_times' order, the same values (its other terms are exact zeros, which can change only the sign of
    a zero sum). Indices known when compiled: the axis read at run time saved a third as much (docs/online.md)."""
    if on_y:
        w0, w1, w2, l0, l1, l2 = m[mi, 0], m[mi, 1], m[mi, 2], m[mi, 3], m[mi, 4], m[mi, 5]
        out[0] = I[i, 0, 0] * w0 + I[i, 0, 5] * l2
        out[1] = I[i, 1, 1] * w1
        out[2] = I[i, 2, 2] * w2 + I[i, 2, 3] * l0
        out[3] = I[i, 3, 2] * w2 + I[i, 3, 3] * l0
        out[4] = I[i, 4, 4] * l1
        out[5] = I[i, 5, 0] * w0 + I[i, 5, 5] * l2
    else:
        _I_times(I, i, m, mi, out)


@njit(cache=True, **INLINED)
def _crf_add(v, i, h, out):
    """out[i] += v[i] x* h (spatial force cross product)."""
    w0, w1, w2, l0, l1, l2 = v[i, 0], v[i, 1], v[i, 2], v[i, 3], v[i, 4], v[i, 5]
    n0, n1, n2, f0, f1, f2 = h[0], h[1], h[2], h[3], h[4], h[5]
    out[i, 0] += w1 * n2 - w2 * n1 + l1 * f2 - l2 * f1
    out[i, 1] += w2 * n0 - w0 * n2 + l2 * f0 - l0 * f2
    out[i, 2] += w0 * n1 - w1 * n0 + l0 * f1 - l1 * f0
    out[i, 3] += w1 * f2 - w2 * f1
    out[i, 4] += w2 * f0 - w0 * f2
    out[i, 5] += w0 * f1 - w1 * f0


@njit(cache=True, **INLINED)
def _X_motion(E, r, i, m, mi, out):
    """out[i] = X m[mi] for a motion vector and body i's placement X = (E[i], r[i]): w' = E w,
    v' = E (v - r x w)."""
    w0, w1, w2 = m[mi, 0], m[mi, 1], m[mi, 2]
    v0 = m[mi, 3] - (r[i, 1] * w2 - r[i, 2] * w1)
    v1 = m[mi, 4] - (r[i, 2] * w0 - r[i, 0] * w2)
    v2 = m[mi, 5] - (r[i, 0] * w1 - r[i, 1] * w0)
    for k in range(3):
        out[i, k] = E[i, k, 0] * w0 + E[i, k, 1] * w1 + E[i, k, 2] * w2
        out[i, 3 + k] = E[i, k, 0] * v0 + E[i, k, 1] * v1 + E[i, k, 2] * v2


@njit(cache=True, **INLINED)
def _XT_force_add_at(E, r, i, f, out, p):
    """out[p] += X_i^T f[i]: _XT_force_add on rows of whole arrays."""
    n0 = E[i, 0, 0] * f[i, 0] + E[i, 1, 0] * f[i, 1] + E[i, 2, 0] * f[i, 2]
    n1 = E[i, 0, 1] * f[i, 0] + E[i, 1, 1] * f[i, 1] + E[i, 2, 1] * f[i, 2]
    n2 = E[i, 0, 2] * f[i, 0] + E[i, 1, 2] * f[i, 1] + E[i, 2, 2] * f[i, 2]
    g0 = E[i, 0, 0] * f[i, 3] + E[i, 1, 0] * f[i, 4] + E[i, 2, 0] * f[i, 5]
    g1 = E[i, 0, 1] * f[i, 3] + E[i, 1, 1] * f[i, 4] + E[i, 2, 1] * f[i, 5]
    g2 = E[i, 0, 2] * f[i, 3] + E[i, 1, 2] * f[i, 4] + E[i, 2, 2] * f[i, 5]
    out[p, 0] += n0 + r[i, 1] * g2 - r[i, 2] * g1
    out[p, 1] += n1 + r[i, 2] * g0 - r[i, 0] * g2
    out[p, 2] += n2 + r[i, 0] * g1 - r[i, 1] * g0
    out[p, 3] += g0
    out[p, 4] += g1
    out[p, 5] += g2


@njit(cache=True, **INLINED)
def _joint_placement_at(axis, E_tree, r_tree, theta, E, r, i):
    """_joint_placement of body i on whole arrays: E[i] = rot(axis[i], theta)^T E_tree[i], r[i] = r_tree[i]."""
    a00, a10, a20, a01, a11, a21, a02, a12, a22 = axis_angle_rot(axis[i, 0], axis[i, 1], axis[i, 2],
                                                                        np.cos(theta), np.sin(theta))
    for j in range(3):
        b0, b1, b2 = E_tree[i, 0, j], E_tree[i, 1, j], E_tree[i, 2, j]
        E[i, 0, j] = a00 * b0 + a01 * b1 + a02 * b2
        E[i, 1, j] = a10 * b0 + a11 * b1 + a12 * b2
        E[i, 2, j] = a20 * b0 + a21 * b1 + a22 * b2
    r[i, 0], r[i, 1], r[i, 2] = r_tree[i, 0], r_tree[i, 1], r_tree[i, 2]


@njit(cache=True, inline="always")
def _coordinate_placement_at(axis, axis_index, r_tree, theta, E, r, i):
    """_joint_placement_at of a body whose joint turns about +-e_k (k = axis_index[i, 0] >= 0) with E_tree[i]
    the identity: E[i] = rot(x e_k, theta)^T, x = +-1, has five nonzero entries, E[k, k] = c + (1 - c) x x
    (as the general formula rounds it), c on the other two diagonal entries and +-s x off them: the values
    of the general formula and product, without their terms that are exact zeros (those could only make
    a zero entry -0; here every zero entry is +0), a handful of operations instead of the formula and 27
    products. Straight-line, indices read at run time (a, b: the other two axes, ascending): three
    versions with the indices known at compile time, and the motion and force transforms done the same
    way, saved 0.13 us more a call for about a second more of first compile (docs/online.md)."""
    k = axis_index[i, 0]
    a = 1 - (k > 0)
    b = 2 - (k > 1)
    c, s = np.cos(theta), np.sin(theta)
    x = axis[i, k]
    sx = (s * x) * (1.0 - 2.0 * (k == 1))      # E[a, b] = s x where (k, a, b) is cyclic, -s x for k = 1
    for m in range(3):
        for n in range(3):
            E[i, m, n] = 0.0
    E[i, k, k] = c + (1.0 - c) * x * x
    E[i, a, a] = c
    E[i, a, b] = sx
    E[i, b, a] = -sx
    E[i, b, b] = c
    r[i, 0], r[i, 1], r[i, 2] = r_tree[i, 0], r_tree[i, 1], r_tree[i, 2]


@njit(cache=True, **INLINED)
def _joint_velocity(E, r, axis, qd, vb, p, i, c):
    """Revolute joint i, forward pass: vb[i] = X vb[p] + vJ, c[i] = vb[i] x vJ, with vJ = S qd (S = [s; 0])."""
    _X_motion(E, r, i, vb, p, vb)
    s0, s1, s2 = axis[i, 0], axis[i, 1], axis[i, 2]
    w0, w1, w2, l0, l1, l2 = vb[i, 0], vb[i, 1], vb[i, 2], vb[i, 3], vb[i, 4], vb[i, 5]
    c[i, 0] = qd * (w1 * s2 - w2 * s1)
    c[i, 1] = qd * (w2 * s0 - w0 * s2)
    c[i, 2] = qd * (w0 * s1 - w1 * s0)
    c[i, 3] = qd * (l1 * s2 - l2 * s1)
    c[i, 4] = qd * (l2 * s0 - l0 * s2)
    c[i, 5] = qd * (l0 * s1 - l1 * s0)
    vb[i, 0] += s0 * qd
    vb[i, 1] += s1 * qd
    vb[i, 2] += s2 * qd


@njit(cache=True, **INLINED)
def _bias_acceleration(E, r, ab, p, i, c):
    """ab[i] = X ab[p] + c[i]: a body's acceleration before its own joint's (FDab.m's a')."""
    _X_motion(E, r, i, ab, p, ab)
    for k in range(6):
        ab[i, k] += c[i, k]


@njit(cache=True, **INLINED)
def _add_joint_acceleration(axis, i, qdd, ab):
    """ab[i] += S qdd for the revolute joint i, S = [axis[i]; 0]."""
    ab[i, 0] += axis[i, 0] * qdd
    ab[i, 1] += axis[i, 1] * qdd
    ab[i, 2] += axis[i, 2] * qdd


@njit(cache=True, **INLINED)
def _prescribed_acceleration(E, r, axis, ab, p, i, c, qdd):
    """ab[i] = X ab[p] + c[i] + S qdd for a joint whose qdd is given: RNEA's forward pass, and the prescribed
    bodies of hybrid ABA. ABA's last pass is the same step with qdd solved in between (_joint_acceleration)."""
    _bias_acceleration(E, r, ab, p, i, c)
    _add_joint_acceleration(axis, i, qdd, ab)


@njit(cache=True, **INLINED)
def _joint_acceleration(E, r, axis, ab, p, i, c, U, u, d):
    """ABA's last pass for the revolute joint i: a' = X ab[p] + c[i], qdd = (u - U[i].a') / d,
    ab[i] = a' + S qdd; returns qdd."""
    _bias_acceleration(E, r, ab, p, i, c)
    qdd = (u - (U[i, 0] * ab[i, 0] + U[i, 1] * ab[i, 1] + U[i, 2] * ab[i, 2] + U[i, 3] * ab[i, 3]
                + U[i, 4] * ab[i, 4] + U[i, 5] * ab[i, 5])) / d
    _add_joint_acceleration(axis, i, qdd, ab)
    return qdd


@njit(cache=True, inline="always")
def _root_motion(q, v, a, g, E, r, v0, a0):
    """The free-flyer root: its placement, v0 = vJ and a0 = X0 (-a_grav) + a_root (gravity as a fictitious
    base acceleration, as ID.m does), both swapped into [angular; linear]."""
    _root_placement(q, E, r)
    swap_root(v, v0)
    swap_root(a, a0)
    for k in range(3):
        a0[3 + k] -= E[k, 0] * g[0] + E[k, 1] * g[1] + E[k, 2] * g[2]


@njit(cache=True, **INLINED)
def _articulated_init(I, vb, h, IA, pA, i):
    """ABA's first pass for body i: IA[i] = I[i], pA[i] = v x* I v (h scratch; both zero for a massless
    link)."""
    for j in range(6):
        pA[i, j] = 0.0
        for k in range(6):
            IA[i, j, k] = I[i, j, k]
    if I[i, 3, 3] != 0.0:
        _I_times(I, i, vb, i, h)
        _crf_add(vb, i, h, pA)


@njit(cache=True, **INLINED)
def _joint_projection(axis, tau, IA, pA, U, i):
    """U[i] = IA[i] S, and returns (d = S^T U, u = tau - S^T pA[i]) for the revolute joint i, S = [axis[i]; 0]."""
    s0, s1, s2 = axis[i, 0], axis[i, 1], axis[i, 2]
    for k in range(6):
        U[i, k] = IA[i, k, 0] * s0 + IA[i, k, 1] * s1 + IA[i, k, 2] * s2
    return s0 * U[i, 0] + s1 * U[i, 1] + s2 * U[i, 2], tau - (s0 * pA[i, 0] + s1 * pA[i, 1] + s2 * pA[i, 2])


@njit(cache=True, **INLINED)
def _articulated_to_parent(E, r, c, U, u, d, IA, pA, T, h, i, p):
    """Ia = IA[i] - U U^T / d, pa = pA[i] + Ia c + U u / d (both in place), then added to the parent's:
    IA[p] += X^T Ia X, pA[p] += X^T pa (FDab.m's backward pass; T and h scratch)."""
    inv_d = 1.0 / d
    for j in range(6):   # symmetric: on and above the diagonal, mirrored
        for k in range(j, 6):
            x = IA[i, j, k] - U[i, j] * U[i, k] * inv_d
            IA[i, j, k] = x
            IA[i, k, j] = x
    _I_times(IA, i, c, i, h)
    for k in range(6):
        pA[i, k] += h[k] + U[i, k] * u * inv_d
    _XT_inertia_X_add(E, r, IA, i, T, IA, p)
    _XT_force_add_at(E, r, i, pA, pA, p)


# the online step's stages call rnea and aba_hybrid through a pointer (dynamics.stage_call) and compiled
# code calls them directly: no Python or C wrapper; Python calls rnea_py (numba_cache.python_twin)
@njit(cache=True, **CALLEE_ONLY)
def rnea(parent, axis, axis_index, E_tree, r_tree, I, q, v, a, g, E, r, vb, ab, fb, h, tau):
    """Inverse dynamics tau = ID(q, v, a) under gravity g (world frame): the paper's Algorithm 1 (ID.m).
    Bodies turning about a coordinate axis of their parent (axis_index[i, 0] >= 0, Model.axis_index) are
    placed by the nonzero entries of their rotation only (_coordinate_placement_at: the same values), and
    those whose inertia is that of a mass on their y axis (axis_index[i, 1] == 1) multiplied by its 10
    nonzero entries (_I_times_axes: the same values)."""
    nb = parent.shape[0]
    # forward pass: Xup, v, a and the body forces f = I a + v x* I v, root to leaves
    _root_motion(q, v, a, g, E[0], r[0], vb[0], ab[0])
    for i in range(nb):
        if i > 0:
            if axis_index[i, 0] >= 0:
                _coordinate_placement_at(axis, axis_index, r_tree, q[idx_q(i)], E, r, i)
            else:
                _joint_placement_at(axis, E_tree, r_tree, q[idx_q(i)], E, r, i)
            p = parent[i]
            _joint_velocity(E, r, axis, v[idx_v(i)], vb, p, i, fb)     # fb[i] = c until the force is known
            _prescribed_acceleration(E, r, axis, ab, p, i, fb, a[idx_v(i)])
        if I[i, 3, 3] == 0.0:   # the massless links between a bone's two revolutes
            for k in range(6):
                fb[i, k] = 0.0
            continue
        on_y = axis_index[i, 1] == 1
        _I_times_axes(I, i, on_y, ab, i, h)
        for k in range(6):
            fb[i, k] = h[k]
        _I_times_axes(I, i, on_y, vb, i, h)
        _crf_add(vb, i, h, fb)
    # backward pass: tau = S^T f, f_parent += X^T f, leaves to root
    for i in range(nb - 1, 0, -1):
        tau[idx_v(i)] = axis[i, 0] * fb[i, 0] + axis[i, 1] * fb[i, 1] + axis[i, 2] * fb[i, 2]
        _XT_force_add_at(E, r, i, fb, fb, parent[i])
    swap_root(fb[0], tau)
    return tau


rnea_py = python_twin(rnea, "rnea_py")     # rnea for Python callers (api.rnea_unchecked)


@njit(cache=True)
def aba(parent, axis, E_tree, r_tree, I, q, v, tau, g, E, r, vb, c, IA, pA, U, d, u, ab, T, L, h, qdd):
    """Forward dynamics qdd = FD(q, v, tau) under gravity g: the articulated-body algorithm (the paper's
    Algorithm 2; FDab.m), with the free-flyer root solved as a 6x6 articulated inertia."""
    nb = parent.shape[0]
    # forward pass: Xup, v, c and the rigid-body IA = I, pA = v x* I v, root to leaves
    _root_placement(q, E[0], r[0])
    swap_root(v, vb[0])
    for i in range(nb):
        for k in range(6):
            c[i, k] = 0.0
        if i > 0:
            _joint_placement_at(axis, E_tree, r_tree, q[idx_q(i)], E, r, i)
            _joint_velocity(E, r, axis, v[idx_v(i)], vb, parent[i], i, c)
        _articulated_init(I, vb, h, IA, pA, i)
    # backward pass: U, d, u, and IA, pA carried to the parent, leaves to root
    for i in range(nb - 1, 0, -1):
        d[i], u[i] = _joint_projection(axis, tau[idx_v(i)], IA, pA, U, i)
        _articulated_to_parent(E, r, c, U, u[i], d[i], IA, pA, T, h, i, parent[i])
    # root: IA0 a0 = f0 - pA0 with f0 the applied root wrench, a0 its total acceleration (gravity folded)
    swap_root(tau, h)
    for k in range(6):
        h[k] -= pA[0, k]
    _solve6(IA[0], h, L, ab[0])
    swap_root(ab[0], qdd)
    for k in range(3):
        qdd[k] += E[0, k, 0] * g[0] + E[0, k, 1] * g[1] + E[0, k, 2] * g[2]
    # forward pass: qdd and a, root to leaves
    for i in range(1, nb):
        qdd[idx_v(i)] = _joint_acceleration(E, r, axis, ab, parent[i], i, c, U, u[i], d[i])
    return qdd


@njit(cache=True, inline="always")
def _solve6(A, b, L, x):
    """x = A^-1 b for a symmetric positive-definite 6x6 A, by Cholesky A = L L^T into the scratch L."""
    for j in range(6):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, 6):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    for i in range(6):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = x[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]


@njit(cache=True)
def placements(parent, axis, E_tree, r_tree, q, E, r, oR, op):
    """Xup of every body, and its placement in the world (oR: body -> world rotation, op: origin)."""
    _root_placement(q, E[0], r[0])
    for i in range(1, parent.shape[0]):
        _joint_placement_at(axis, E_tree, r_tree, q[idx_q(i)], E, r, i)
    _world_placements(parent, E, r, oR, op)


@njit(cache=True)
def _world_placements(parent, E, r, oR, op):
    """Each body's placement in the world (oR, op) from the parent-to-body placements (E, r), root first."""
    for j in range(3):
        op[0, j] = r[0, j]
        for k in range(3):
            oR[0, j, k] = E[0, k, j]
    for i in range(1, parent.shape[0]):
        p = parent[i]
        for j in range(3):
            op[i, j] = op[p, j] + oR[p, j, 0] * r[i, 0] + oR[p, j, 1] * r[i, 1] + oR[p, j, 2] * r[i, 2]
            for k in range(3):
                oR[i, j, k] = oR[p, j, 0] * E[i, k, 0] + oR[p, j, 1] * E[i, k, 1] + oR[p, j, 2] * E[i, k, 2]


@njit(cache=True)
def forward_kinematics(parent, axis, E_tree, r_tree, joint_body, joint_offset, q, E, r, oR, op, joints):
    """Body placements and the world position of every modelled layout joint (NaN for the others)."""
    placements(parent, axis, E_tree, r_tree, q, E, r, oR, op)
    _joint_positions(joint_body, joint_offset, oR, op, joints)
    return joints


@njit(cache=True, **INLINED)
def _joint_positions(joint_body, joint_offset, oR, op, joints):
    """The world position of every modelled layout joint from the body placements (NaN for the others)."""
    for k in range(joint_body.shape[0]):
        b = joint_body[k]
        for j in range(3):
            if b < 0:
                joints[k, j] = np.nan
            else:
                joints[k, j] = op[b, j] + (oR[b, j, 0] * joint_offset[k, 0] + oR[b, j, 1] * joint_offset[k, 1]
                                           + oR[b, j, 2] * joint_offset[k, 2])


@njit(cache=True)
def crba(parent, axis, E_tree, r_tree, I, q, E, r, IC, T, h, M):
    """Joint-space mass matrix M(q) by the composite-rigid-body algorithm (HandC.m), Pinocchio's order."""
    nb = parent.shape[0]
    _root_placement(q, E[0], r[0])
    for i in range(1, nb):
        _joint_placement_at(axis, E_tree, r_tree, q[idx_q(i)], E, r, i)
    # composite inertias IC, leaves to root
    for i in range(nb):
        for j in range(6):
            for k in range(6):
                IC[i, j, k] = I[i, j, k]
    for i in range(nb - 1, 0, -1):
        _XT_inertia_X_add(E, r, IC, i, T, IC, parent[i])
    # M = S^T IC S: the root block, then each joint's column up its path to the root
    for a in range(6):
        for b in range(6):
            M[a, b] = IC[0, root_component(a), root_component(b)]
    for i in range(1, nb):
        iv = idx_v(i)
        for k in range(6):
            h[k] = IC[i, k, 0] * axis[i, 0] + IC[i, k, 1] * axis[i, 1] + IC[i, k, 2] * axis[i, 2]
        M[iv, iv] = axis[i, 0] * h[0] + axis[i, 1] * h[1] + axis[i, 2] * h[2]
        j = i
        while parent[j] > 0:
            for k in range(6):
                T[0, k] = 0.0
            _XT_force_add(E[j], r[j], h, T[0])
            for k in range(6):
                h[k] = T[0, k]
            j = parent[j]
            Mji = axis[j, 0] * h[0] + axis[j, 1] * h[1] + axis[j, 2] * h[2]
            M[idx_v(j), iv] = Mji
            M[iv, idx_v(j)] = Mji
        for k in range(6):
            T[0, k] = 0.0
        _XT_force_add(E[j], r[j], h, T[0])
        for a in range(6):
            M[a, iv] = T[0, root_component(a)]
            M[iv, a] = T[0, root_component(a)]
    return M


@njit(cache=True)
def rnea_batch(parent, axis, axis_index, E_tree, r_tree, I, Q, V, A, g, E, r, vb, ab, fb, h, TAU):
    """RNEA over T frames: TAU[t] = ID(Q[t], V[t], A[t])."""
    for t in range(Q.shape[0]):
        rnea(parent, axis, axis_index, E_tree, r_tree, I, Q[t], V[t], A[t], g, E, r, vb, ab, fb, h, TAU[t])
    return TAU


@njit(cache=True)
def aba_batch(parent, axis, E_tree, r_tree, I, Q, V, TAU, g, E, r, vb, c, IA, pA, U, d, u, ab, T, L, h,
              QDD):
    """ABA over T frames: QDD[t] = FD(Q[t], V[t], TAU[t])."""
    for t in range(Q.shape[0]):
        aba(parent, axis, E_tree, r_tree, I, Q[t], V[t], TAU[t], g, E, r, vb, c, IA, pA, U, d, u, ab, T, L, h,
            QDD[t])
    return QDD


@njit(cache=True)
def forward_kinematics_batch(parent, axis, E_tree, r_tree, joint_body, joint_offset, Q, E, r, oR, op, JOINTS):
    """Joint positions over T frames: JOINTS[t] = FK(Q[t])."""
    for t in range(Q.shape[0]):
        forward_kinematics(parent, axis, E_tree, r_tree, joint_body, joint_offset, Q[t], E, r, oR, op,
                           JOINTS[t])
    return JOINTS


@njit(cache=True)
def momentum(parent, axis, E_tree, r_tree, I, body_mass, body_com, q, v, E, r, oR, op, vb, h, out):
    """Whole-body spatial momentum [angular about the world origin; linear] in world coordinates into
    out[0:6], the whole-body centre of mass into out[6:9]; returns the kinetic energy."""
    placements(parent, axis, E_tree, r_tree, q, E, r, oR, op)
    swap_root(v, vb[0])
    for i in range(1, parent.shape[0]):
        _X_motion(E, r, i, vb, parent[i], vb)
        for k in range(3):
            vb[i, k] += axis[i, k] * v[idx_v(i)]
    for k in range(9):
        out[k] = 0.0
    energy = 0.0
    total = 0.0
    for i in range(parent.shape[0]):
        _I_times(I, i, vb, i, h)
        for k in range(6):
            energy += 0.5 * vb[i, k] * h[k]
        # body -> world: f_w = oR f, n_w = oR n + op x f_w
        f0 = oR[i, 0, 0] * h[3] + oR[i, 0, 1] * h[4] + oR[i, 0, 2] * h[5]
        f1 = oR[i, 1, 0] * h[3] + oR[i, 1, 1] * h[4] + oR[i, 1, 2] * h[5]
        f2 = oR[i, 2, 0] * h[3] + oR[i, 2, 1] * h[4] + oR[i, 2, 2] * h[5]
        for k in range(3):
            out[k] += oR[i, k, 0] * h[0] + oR[i, k, 1] * h[1] + oR[i, k, 2] * h[2]
        out[0] += op[i, 1] * f2 - op[i, 2] * f1
        out[1] += op[i, 2] * f0 - op[i, 0] * f2
        out[2] += op[i, 0] * f1 - op[i, 1] * f0
        out[3] += f0
        out[4] += f1
        out[5] += f2
        m = body_mass[i]
        total += m
        for k in range(3):
            out[6 + k] += m * (op[i, k] + oR[i, k, 0] * body_com[i, 0] + oR[i, k, 1] * body_com[i, 1]
                               + oR[i, k, 2] * body_com[i, 2])
    for k in range(3):
        out[6 + k] /= total
    return energy


@njit(cache=True, **INLINED)
def _first_nonfinite(x):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return i
    return -1


@njit(cache=True)
def first_invalid(q, x1, x2, g, quat_tol):
    """Cheap validation for the checked entry points: -1 if all is well, else 10**6 * k + index of the
    first non-finite value of argument k (0 q, 1 x1, 2 x2, 3 g), or 4 * 10**6 for a non-unit quaternion."""
    i = _first_nonfinite(q)
    if i >= 0:
        return i
    i = _first_nonfinite(x1)
    if i >= 0:
        return 1000000 + i
    i = _first_nonfinite(x2)
    if i >= 0:
        return 2000000 + i
    i = _first_nonfinite(g)
    if i >= 0:
        return 3000000 + i
    n = np.sqrt(q[3] * q[3] + q[4] * q[4] + q[5] * q[5] + q[6] * q[6])
    if abs(n - 1.0) > quat_tol:
        return 4000000
    return -1


@njit(cache=True, **INLINED)
def _first_misshapen(nb, q, x1, x2, g):
    """-1 if q is (nq,), x1 and x2 (nv,) and g (3,) for nb bodies, else 5 * 10**6 + the first bad one's
    argument number (first_invalid's numbering)."""
    if q.shape[0] != idx_q(nb - 1) + 1:
        return 5000000
    if x1.shape[0] != idx_v(nb - 1) + 1:
        return 5000001
    if x2.shape[0] != idx_v(nb - 1) + 1:
        return 5000002
    if g.shape[0] != 3:
        return 5000003
    return -1


def _array(ndim, dtype=types.float64, readonly=False):
    return types.Array(dtype, ndim, "C", readonly=readonly)


# The one signature of each checked entry point: exactly the arrays Model (read-only) and Data hold, and
# C-contiguous writable float64 vectors. dynamics.api compiles (or loads) just these and then refuses any
# other: a list, ints or a strided view is a TypeError at the call, which it converts or names, never a new
# compilation mid-stream. (Compiled on first use, not at import, so importing stays cheap.)
_MODEL = (_array(1, types.int64, True), _array(2, readonly=True), _array(3, readonly=True),
          _array(2, readonly=True), _array(3, readonly=True))
_VEC = _array(1)
_STATE = (_VEC, _VEC, _VEC, _VEC)   # q, v, a or tau, gravity
_RNEA_DATA = (_array(3), _array(2), _array(2), _array(2), _array(2), _VEC, _VEC)
_ABA_DATA = (_array(3), _array(2), _array(2), _array(2), _array(3), _array(2), _array(2), _VEC, _VEC,
             _array(2), _array(2), _array(2), _VEC, _VEC)
RNEA_CHECKED_SIG = types.int64(*_MODEL[:2], _array(2, types.int64, True), *_MODEL[2:], *_STATE, *_RNEA_DATA,
                                types.float64)
ABA_CHECKED_SIG = types.int64(*_MODEL, *_STATE, *_ABA_DATA, types.float64)


@njit(cache=True)
def rnea_checked(parent, axis, axis_index, E_tree, r_tree, I, q, v, a, g, E, r, vb, ab, fb, h, tau, quat_tol):
    """rnea after the shape and value checks, in one compiled call; returns -1 (tau is valid) or the code
    of the first bad argument (_first_misshapen, then first_invalid)."""
    code = _first_misshapen(parent.shape[0], q, v, a, g)
    if code < 0:
        code = first_invalid(q, v, a, g, quat_tol)
    if code < 0:
        rnea(parent, axis, axis_index, E_tree, r_tree, I, q, v, a, g, E, r, vb, ab, fb, h, tau)
    return code


@njit(cache=True)
def aba_checked(parent, axis, E_tree, r_tree, I, q, v, tau, g, E, r, vb, c, IA, pA, U, d, u, ab, T, L, h, qdd,
                quat_tol):
    """aba after the shape and value checks, in one compiled call; returns -1 (qdd is valid) or the code
    of the first bad argument."""
    code = _first_misshapen(parent.shape[0], q, v, tau, g)
    if code < 0:
        code = first_invalid(q, v, tau, g, quat_tol)
    if code < 0:
        aba(parent, axis, E_tree, r_tree, I, q, v, tau, g, E, r, vb, c, IA, pA, U, d, u, ab, T, L, h, qdd)
    return code


@njit(cache=True, **CALLEE_ONLY)
def aba_hybrid(parent, axis, E_tree, r_tree, I, q, v, a, tau, sim, g, E, r, vb, c, IA, pA, U, d, u, ab, T, h, qdd):
    """Hybrid dynamics: bodies with sim[i] get their acceleration from their torque tau (forward
    dynamics), all others follow the prescribed accelerations `a` (the root is always prescribed). The
    simulated bodies must form whole sub-trees (every child of a simulated body is simulated), which is
    what a repaired limb is; then this is the articulated-body algorithm on those sub-trees with their
    bases moving as prescribed. qdd = a for prescribed DOFs, forward dynamics for simulated ones."""
    nb = parent.shape[0]
    _root_motion(q, v, a, g, E[0], r[0], vb[0], ab[0])
    for k in range(6):
        qdd[k] = a[k]
    # forward pass: Xup, v, c; a of the prescribed bodies, IA = I and pA of the simulated ones
    for i in range(1, nb):
        _joint_placement_at(axis, E_tree, r_tree, q[idx_q(i)], E, r, i)
        p = parent[i]
        _joint_velocity(E, r, axis, v[idx_v(i)], vb, p, i, c)
        if sim[i]:
            _articulated_init(I, vb, h, IA, pA, i)
        else:
            qdd[idx_v(i)] = a[idx_v(i)]
            _prescribed_acceleration(E, r, axis, ab, p, i, c, a[idx_v(i)])
    # backward pass: U, d, u within the simulated sub-trees, IA and pA carried to simulated parents only
    for i in range(nb - 1, 0, -1):
        if not sim[i]:
            continue
        d[i], u[i] = _joint_projection(axis, tau[idx_v(i)], IA, pA, U, i)
        p = parent[i]
        if p > 0 and sim[p]:
            _articulated_to_parent(E, r, c, U, u[i], d[i], IA, pA, T, h, i, p)
    # forward pass: qdd and a of the simulated bodies from their (prescribed or simulated) parents
    for i in range(1, nb):
        if not sim[i]:
            continue
        qdd[idx_v(i)] = _joint_acceleration(E, r, axis, ab, parent[i], i, c, U, u[i], d[i])
    return qdd
