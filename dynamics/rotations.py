"""Rotation matrices from the two parametrisations the body uses, written once for every kernel: the
free-flyer's unit quaternion (x, y, z, w), and a revolute joint's axis and angle (Rodrigues). Both return
the nine entries of R row by row as a tuple, so a caller stores R, its transpose, or keeps scalars."""
import numpy as np
from numba import njit

from .numba_cache import configure

configure()


@njit(cache=True, inline="always")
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
    u = 1.0 - c
    x, y, z = k[0], k[1], k[2]
    return (c + u * x * x, u * x * y - s * z, u * x * z + s * y,
            u * x * y + s * z, c + u * y * y, u * y * z - s * x,
            u * x * z - s * y, u * y * z + s * x, c + u * z * z)
