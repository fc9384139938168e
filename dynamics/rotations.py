"""Rotation matrices from the two parametrisations the body uses, written once for every kernel: the
free-flyer's unit quaternion (x, y, z, w), and a revolute joint's axis and angle (Rodrigues). Both return
the nine entries of R row by row as a tuple, so a caller stores R, its transpose, or keeps scalars; and
back from R to a quaternion. Scalars in and out: a helper that branches over array arguments keeps numba's
reference counting of each array per call, which in a loop over joints costs more than the arithmetic."""
import numpy as np
from numba import njit

from .numba_cache import configure

configure()

# scalar helpers are inlined by LLVM (numba_cache.INLINED), with a Python wrapper: tests call them; those
# taking arrays that callers pass as views made at the call stay inline="always"


@njit(cache=True, forceinline=True)
def quat_to_rot(x, y, z, w):
    """R (R00, R01, ..., R22) of the unit quaternion x i + y j + z k + w (Pinocchio's xyzw order)."""
    return (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y))


@njit(cache=True, inline="always")
def quat_to_matrix(qv, R):
    """R (3, 3) = the rotation of the unit quaternion qv = (x, y, z, w)."""
    R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2] = \
        quat_to_rot(qv[0], qv[1], qv[2], qv[3])


@njit(cache=True, inline="always")
def axis_angle_to_rot(k, c, s):
    """R (R00, ..., R22) of the rotation about the unit axis k by the angle with cosine c and sine s."""
    return axis_angle_rot(k[0], k[1], k[2], c, s)


@njit(cache=True, forceinline=True)
def axis_angle_rot(x, y, z, c, s):
    """axis_angle_to_rot of the axis (x, y, z)."""
    u = 1.0 - c
    return (c + u * x * x, u * x * y - s * z, u * x * z + s * y,
            u * x * y + s * z, c + u * y * y, u * y * z - s * x,
            u * x * z - s * y, u * y * z + s * x, c + u * z * z)


@njit(cache=True, forceinline=True)
def rot_to_quat(R00, R01, R02, R10, R11, R12, R20, R21, R22, p0, p1, p2, p3):
    """The unit quaternion (x, y, z, w) of R (row by row), of the sign nearest p (continuity: q and -q are
    the same rotation)."""
    tr = R00 + R11 + R22
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (R21 - R12) / s, (R02 - R20) / s, (R10 - R01) / s
    elif R00 > R11 and R00 > R22:
        s = 2.0 * np.sqrt(1.0 + R00 - R11 - R22)
        w, x, y, z = (R21 - R12) / s, 0.25 * s, (R01 + R10) / s, (R02 + R20) / s
    elif R11 > R22:
        s = 2.0 * np.sqrt(1.0 + R11 - R00 - R22)
        w, x, y, z = (R02 - R20) / s, (R01 + R10) / s, 0.25 * s, (R12 + R21) / s
    else:
        s = 2.0 * np.sqrt(1.0 + R22 - R00 - R11)
        w, x, y, z = (R10 - R01) / s, (R02 + R20) / s, (R12 + R21) / s, 0.25 * s
    n = np.sqrt(w * w + x * x + y * y + z * z)
    if x * p0 + y * p1 + z * p2 + w * p3 < 0:
        n = -n
    return x / n, y / n, z / n, w / n
