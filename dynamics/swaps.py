"""Left/right leg swaps, the Kinect's most confident mistake, decided frame by frame by which assignment of
the measured legs is consistent.

Two hypotheses per frame: the legs as measured, or exchanged (knee, ankle and foot of the two sides; the
hips are part of the pelvis and do not swap). Each is scored by two pieces of evidence:
- continuity: legs do not jump. Going from hypothesis h' at frame t-1 to h at t costs the squared distance
  between the legs of t under h and the legs of t-1 under h'. Staying costs the same under either
  hypothesis (the same distances, exchanged), so all that separates them is *where* an assignment changes:
  changing costs little where the legs nearly coincide and a lot where they are apart;
- anatomy: the left knee is on the left of the pelvis. A hypothesis whose knees sit on the wrong sides of
  the hip axis (beyond LATERAL_SLACK) pays LATERAL_WEIGHT times the square of the excess, every frame.
The best-scoring sequence ending in each hypothesis is kept (Viterbi's recursion over two states); online
the frame takes the hypothesis whose best sequence scores lower, so a swap that began unnoticed (legs
passing each other, or before the body was calibrated) is undone as soon as the anatomy outweighs it, and a
wrong exchange never outlives the evidence: when the sensor's legs come back the right way, continuing the
exchange would put the knees on the wrong sides again. Offline the whole recording's best sequence is
traced back.
"""
import numpy as np
from numba import njit

from .numba_cache import CALLEE_ONLY, configure

configure()

LATERAL_WEIGHT = 4.0    # per m^2 of knee on the wrong side, against m^2 of leg displacement
LATERAL_SLACK = 0.02    # m: knees this far across the midline are still plausible (crossed legs, noise)


@njit(cache=True, inline="always")
def _costs(P, ok, Q, qok, pairs):
    """(stay, switch): squared leg displacement from Q to P keeping, or exchanging, the sides."""
    stay = switch = 0.0
    for m in range(pairs.shape[0]):
        l, r = pairs[m, 0], pairs[m, 1]
        if ok[l] and ok[r] and qok[l] and qok[r]:
            for j in range(3):
                stay += (P[l, j] - Q[l, j]) ** 2 + (P[r, j] - Q[r, j]) ** 2
                switch += (P[l, j] - Q[r, j]) ** 2 + (P[r, j] - Q[l, j]) ** 2
    return stay, switch


@njit(cache=True, inline="always")
def _lateral(P, ok, hips, pairs):
    """(cost as measured, cost exchanged) of the knees' (pairs[0]) sides against the hip axis."""
    hl, hr, kl, kr = hips[0], hips[1], pairs[0, 0], pairs[0, 1]
    if not (ok[hl] and ok[hr] and ok[kl] and ok[kr]):
        return 0.0, 0.0
    n = lat = 0.0
    for j in range(3):
        n += (P[hr, j] - P[hl, j]) ** 2
    if n <= 1e-12:
        return 0.0, 0.0
    for j in range(3):
        lat += (P[kr, j] - P[kl, j]) * (P[hr, j] - P[hl, j])
    lat /= np.sqrt(n)
    same = max(0.0, -lat - LATERAL_SLACK)
    exchanged = max(0.0, lat - LATERAL_SLACK)
    return LATERAL_WEIGHT * same * same, LATERAL_WEIGHT * exchanged * exchanged


@njit(cache=True, inline="always")
def _exchange(P, ok, pairs, swapped):
    for m in range(pairs.shape[0]):
        l, r = pairs[m, 0], pairs[m, 1]
        for j in range(3):
            P[l, j], P[r, j] = P[r, j], P[l, j]
        ok[l], ok[r] = ok[r], ok[l]
        swapped[l] = swapped[r] = True


@njit(cache=True, **CALLEE_ONLY)
def swap_step(P, ok, hips, pairs, prev, prev_ok, D, swapped):
    """One frame online. P (J, 3) and ok (J,) are the frame as measured; prev/prev_ok the previous frame
    as measured (updated here); D (2,) the best sequence scores ending as measured / exchanged (updated;
    start them at 0 with prev_ok all False). Exchanges P and ok in place, and sets `swapped` for the
    exchanged joints, when the exchanged hypothesis scores lower. Returns True if it exchanged."""
    stay, switch = _costs(P, ok, prev, prev_ok, pairs)
    u_same, u_ex = _lateral(P, ok, hips, pairs)
    d_same = min(D[0] + stay, D[1] + switch) + u_same
    d_ex = min(D[1] + stay, D[0] + switch) + u_ex
    low = min(d_same, d_ex)
    D[0], D[1] = d_same - low, d_ex - low
    for k in range(P.shape[0]):
        prev_ok[k] = ok[k]
        for j in range(3):
            prev[k, j] = P[k, j]
    if d_ex < d_same:
        _exchange(P, ok, pairs, swapped)
        return True
    return False


@njit(cache=True)
def swap_recording(P, OK, hips, pairs, SWAPPED):
    """Offline: the best sequence of hypotheses over a whole recording (T, J, 3), traced back from its
    end, applied in place (P, OK exchanged where it says so, SWAPPED set)."""
    T = P.shape[0]
    if T == 0:
        return
    back = np.zeros((T, 2), np.int8)     # back[t, h]: hypothesis at t-1 on the best sequence to h at t
    D0, D1 = _lateral(P[0], OK[0], hips, pairs)
    for t in range(1, T):
        stay, switch = _costs(P[t], OK[t], P[t - 1], OK[t - 1], pairs)
        u_same, u_ex = _lateral(P[t], OK[t], hips, pairs)
        if D0 + stay <= D1 + switch:
            d0 = D0 + stay
        else:
            d0 = D1 + switch
            back[t, 0] = 1
        if D1 + stay < D0 + switch:
            d1 = D1 + stay
            back[t, 1] = 1
        else:
            d1 = D0 + switch
        low = min(d0, d1)
        D0, D1 = d0 + u_same - low, d1 + u_ex - low
    h = 1 if D1 < D0 else 0
    for t in range(T - 1, -1, -1):
        if h == 1:
            _exchange(P[t], OK[t], pairs, SWAPPED[t])
        h = back[t, h]


def leg_pairs(layout) -> np.ndarray:
    """(n, 2) layout indices of the left and right knee, ankle and foot joints the layout has, knees
    first."""
    parts = {"kinect_v2": ("Knee", "Ankle", "Foot"), "kinect_v1": ("Knee", "Ankle", "Foot"),
             "nite2": ("Knee", "Foot")}[layout.name]
    pairs = [(layout.index(n), layout.index(n.replace("Left", "Right"))) for p in parts for n in layout.names
             if "Left" in n and p in n]
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def hip_pair(layout) -> np.ndarray:
    """(2,) layout indices of the left and right hip."""
    return np.array([next(k for k, n in enumerate(layout.names) if "Hip" in n and side in n)
                     for side in ("Left", "Right")], dtype=np.int64)

