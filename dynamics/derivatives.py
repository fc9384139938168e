"""Velocities and accelerations from a history of configurations q at real timestamps.

Joint angles use the three-point formulas for uneven steps: with slopes s- and s+ over the steps h- and
h+, v = (h- s+ + h+ s-) / (h- + h+) and a = 2 (s+ - s-) / (h- + h+). The free-flyer root is
differentiated on the manifold: its angular rate over a step is log(R_a^T R_b) / h (the same vector in
both frames, being the rotation's own axis), its linear velocity is expressed in the root frame, and the
root acceleration is Pinocchio's, the time derivative of those body-frame coordinates:
a_lin = R^T p'' - w x v_lin. Steps shorter than MIN_STEP (duplicated timestamps) reuse the last slope;
dropped frames are just longer steps.

`central` (offline) uses the steps on both sides of a frame; `causal` (online) only the past: its
estimate at frame t is the central estimate of frame t-1 carried forward one step (v + a h), so frame t
is final as soon as it arrives.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .dofs import ROOT_NQ, ROOT_NV
from .numba_cache import CALLEE_ONLY, configure
from .rotations import quat_to_rot

configure()

MIN_STEP = 1e-4   # seconds


@njit(cache=True, inline="always")
def _rot_log(qa, qb, out):
    """Rotation vector of R_a^T R_b for xyzw unit quaternions qa, qb."""
    ax, ay, az, aw = -qa[0], -qa[1], -qa[2], qa[3]   # conjugate of qa
    bx, by, bz, bw = qb[0], qb[1], qb[2], qb[3]
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    w = aw * bw - ax * bx - ay * by - az * bz
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    s = np.sqrt(x * x + y * y + z * z)
    k = 2.0 * np.arctan2(s, w) / s if s > 1e-12 else 2.0
    out[0], out[1], out[2] = k * x, k * y, k * z


@njit(cache=True, **CALLEE_ONLY)
def _slopes(t, Q, S, H):
    """Per step i (between frames i and i+1): the slope of every coordinate (root: world linear rate in
    S[i, 0:3], body angular rate in S[i, 3:6]; angles from S[i, 6]) and its length H[i]."""
    for i in range(Q.shape[0] - 1):
        _slope(t, Q, S, H, i)


@njit(cache=True, inline="always")
def _slope(t, Q, S, H, i):
    """_slopes' step i alone."""
    h = t[i + 1] - t[i]
    if h < MIN_STEP:
        H[i] = 0.0
        for k in range(S.shape[1]):     # a loop: a slice assignment compiles numba's error path
            S[i, k] = S[i - 1, k] if i > 0 else 0.0
        return
    H[i] = h
    for k in range(3):
        S[i, k] = (Q[i + 1, k] - Q[i, k]) / h
    _rot_log(Q[i, 3:7], Q[i + 1, 3:7], S[i, 3:6])
    for k in range(3):
        S[i, 3 + k] /= h
    for k in range(ROOT_NQ, Q.shape[1]):   # joint angles: q index k is v index k - 1
        S[i, k - ROOT_NQ + ROOT_NV] = (Q[i + 1, k] - Q[i, k]) / h


@njit(cache=True, inline="always")
def _frame(qf, sm, sp, hm, hp, v, a):
    """v, a at one frame from the slopes before (sm, step hm) and after (sp, step hp)."""
    n = v.shape[0]
    if hm <= 0.0 and hp <= 0.0:
        wm, wp, inv2 = 0.5, 0.5, 0.0
    elif hm <= 0.0:
        wm, wp, inv2 = 0.0, 1.0, 0.0
    elif hp <= 0.0:
        wm, wp, inv2 = 1.0, 0.0, 0.0
    else:
        wm, wp, inv2 = hp / (hm + hp), hm / (hm + hp), 2.0 / (hm + hp)
    # root rotation R (root -> world) for expressing world rates in the root frame
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = quat_to_rot(qf[3], qf[4], qf[5], qf[6])
    pd0 = wm * sm[0] + wp * sp[0]
    pd1 = wm * sm[1] + wp * sp[1]
    pd2 = wm * sm[2] + wp * sp[2]
    pa0, pa1, pa2 = inv2 * (sp[0] - sm[0]), inv2 * (sp[1] - sm[1]), inv2 * (sp[2] - sm[2])
    for k in range(3, n):
        v[k] = wm * sm[k] + wp * sp[k]
        a[k] = inv2 * (sp[k] - sm[k])
    # linear: v = R^T p', a = R^T p'' - w x v
    v0 = R00 * pd0 + R10 * pd1 + R20 * pd2
    v1 = R01 * pd0 + R11 * pd1 + R21 * pd2
    v2 = R02 * pd0 + R12 * pd1 + R22 * pd2
    v[0], v[1], v[2] = v0, v1, v2
    w0, w1, w2 = v[3], v[4], v[5]
    a[0] = R00 * pa0 + R10 * pa1 + R20 * pa2 - (w1 * v2 - w2 * v1)
    a[1] = R01 * pa0 + R11 * pa1 + R21 * pa2 - (w2 * v0 - w0 * v2)
    a[2] = R02 * pa0 + R12 * pa1 + R22 * pa2 - (w0 * v1 - w1 * v0)


@njit(cache=True)
def central(t, Q, S, H, V, A):
    """Offline: V, A (T, nv) from Q (T, nq) at times t (T >= 2,); S (T - 1, nv), H (T - 1,) scratch."""
    T = Q.shape[0]
    _slopes(t, Q, S, H)
    for i in range(T):
        im = max(i - 1, 0)
        ip = min(i, T - 2)
        hm = H[im] if i > 0 else 0.0
        hp = H[ip] if i < T - 1 else 0.0
        _frame(Q[i], S[im], S[ip], hm, hp, V[i], A[i])


@njit(cache=True)
def causal(t, Q, S, H, V, A):
    """Online: like `central`, but frame i only sees frames up to i: the central estimate at i-1,
    extrapolated by one step (v + a h; a held). T >= 2."""
    T = Q.shape[0]
    _slopes(t, Q, S, H)
    n = V.shape[1]
    V[0, :] = 0.0
    A[0, :] = 0.0
    for i in range(1, T):
        if i == 1:
            _frame(Q[1], S[0], S[0], H[0], 0.0, V[1], A[1])
            continue
        _frame(Q[i - 1], S[i - 2], S[i - 1], H[i - 2], H[i - 1], V[i], A[i])
        h = H[i - 1]
        for k in range(n):
            V[i, k] += A[i, k] * h


def estimate(t: np.ndarray, Q: np.ndarray, *, online: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(V, A) (T, nv) from timestamps t (T,) and configurations Q (T, nq): `central` offline, `causal`
    when `online`."""
    t = np.ascontiguousarray(t, dtype=np.float64)
    Q = np.ascontiguousarray(Q, dtype=np.float64)
    if t.ndim != 1 or Q.ndim != 2 or len(t) != len(Q):
        raise ValueError(f"t, Q: expected (T,) and (T, nq), got {t.shape} and {Q.shape}")
    T, nv = Q.shape[0], Q.shape[1] - 1
    if T < 2:                     # nothing to difference: at rest
        return np.zeros((T, nv)), np.zeros((T, nv))
    S, H = np.empty((T - 1, nv)), np.empty(T - 1)
    V, A = np.empty((T, nv)), np.empty((T, nv))
    (causal if online else central)(t, Q, S, H, V, A)
    return V, A
