"""Where each body's coordinates sit in q, v and tau (Pinocchio's idx_q / idx_v), and the free-flyer's
component order. The root owns q[0:7] = [position, quaternion xyzw] and v[0:6] = [linear, angular] in the
root frame (Pinocchio's JointModelFreeFlyer); revolute body i >= 1 owns q[idx_q(i)] and v[idx_v(i)]. The
kernels' spatial vectors are Featherstone's [angular; linear], so the root's six velocity, acceleration
and force components are swapped in halves on the way in and out (`swap_root`)."""
from numba import njit

from .numba_cache import configure

configure()

# scalar helpers are inlined by LLVM (numba_cache.INLINED), with a Python wrapper: tests call them; those
# taking arrays that callers pass as views made at the call stay inline="always"

ROOT_NQ = 7   # free-flyer configuration: position (3) and unit quaternion (4)
ROOT_NV = 6   # free-flyer velocity: linear (3) and angular (3)


@njit(cache=True, forceinline=True)
def idx_q(i):
    """Index in q of revolute body i's angle (i >= 1)."""
    return ROOT_NQ - 1 + i


@njit(cache=True, forceinline=True)
def idx_v(i):
    """Index in v, a and tau of revolute body i's rate, acceleration and torque (i >= 1)."""
    return ROOT_NV - 1 + i


@njit(cache=True, forceinline=True)
def root_component(k):
    """The spatial component ([angular; linear]) that is the root's Pinocchio DOF k ([linear; angular])."""
    return (k + 3) % 6


@njit(cache=True, inline="always")
def swap_root(x, out):
    """out[0:6] = [x[3:6]; x[0:3]]: a root 6-vector between Pinocchio's order and Featherstone's (the swap
    is its own inverse). x and out must not overlap."""
    out[0], out[1], out[2], out[3], out[4], out[5] = x[3], x[4], x[5], x[0], x[1], x[2]
