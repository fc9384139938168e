"""Bone orientations for avatars (protocol `orient`): per joint j, the rotation of the bone that ends at j,
in the sensor frame, as a unit quaternion (x, y, z, w).

Games and VR apps animate avatars from bone rotations, not joint positions. The frame of the bone ending
at joint j (the Kinect SDK's hierarchical convention) is:

- y: from the parent joint to j, exactly along the published (corrected) joints;
- at the body model's rest pose (standing, arms hanging), x is the root's anterior axis made
  perpendicular to the bone (for bones pointing mostly forward, the feet: the root's up axis) and
  z = x cross y. So up-pointing bones (spine, neck, head) have the pelvis frame, down-pointing ones (arms,
  legs) x anterior and z to the body's left, the left clavicle and hip link z up, the right ones z down,
  the feet x up and z left (docs/protocol.md lists every bone);
- in motion, each bone's frame is its parent's frame carried rigidly to the bone's reference direction
  and then turned by the shortest arc onto the bone: no twist relative to the parent. The model's bones
  have two swing degrees of freedom and no twist, and a Kinect measures none. The reference direction is
  the bone's rest direction in its parent's frame (the model's IK rest directions), except for the upper
  arms, whose reference is the T-pose (lateral): the one direction a shortest arc cannot follow
  continuously is the opposite of the reference, and for an upper arm hanging at rest that would be
  straight overhead, while opposite to lateral (through the chest) no arm goes. A joint outside the model
  (Kinect v2 hand tips and thumbs) refers to its parent bone's direction; a bone of zero length takes its
  reference frame;
- the root's is the pelvis frame (x anterior, y up, z right) of the pose's root rotation.

Quaternions keep the hemisphere of the previous frame per body (q and -q are the same rotation; a sign
flip would make a receiver that interpolates spin the avatar). The kernels allocate nothing.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

from .borrowed import Borrowing, plain
from .ik import _copy33, _mul33, _root_frame, plan
from .layouts import Layout, get_layout
from .model import Model, _read_only, body_model
from .numba_cache import CALLEE_ONLY, INLINED, configure
from .rotations import quat_to_matrix, rot_to_quat

configure()

FORWARD = 0.7    # a bone whose rest direction has at least this anterior component takes x from the up axis
LATERAL_REFERENCE = {"ElbowLeft", "ElbowRight", "LeftElbow", "RightElbow"}   # upper arms: T-pose reference


def rest_frame(d: np.ndarray) -> np.ndarray:
    """The orientation frame (3, 3), columns (x, y, z), of a bone with direction d in the root's frame:
    y along d, x the anterior axis made perpendicular to it (the up axis for forward bones), z = x cross y."""
    y = np.asarray(d, dtype=np.float64) / np.linalg.norm(d)
    ref = np.array([0.0, 1.0, 0.0]) if y[0] >= FORWARD else np.array([1.0, 0.0, 0.0])
    x = ref - (ref @ y) * y
    x /= np.linalg.norm(x)
    return np.column_stack([x, y, np.cross(x, y)])


def references(model: Model) -> np.ndarray:
    """Per joint k (J, 3, 3): the reference frame of the bone ending at k in its parent bone's orientation
    frame (identity for the root and for joints outside the model)."""
    lay = model.layout
    rest = np.tile(np.eye(3), (lay.n_joints, 1, 1))
    for k in lay.model_order()[1:]:
        rest[k] = rest_frame(model.rest_direction[k])
    out = np.tile(np.eye(3), (lay.n_joints, 1, 1))
    for k in lay.model_order()[1:]:
        p = lay.parents[k]
        frame = rest[k]
        if lay.names[k] in LATERAL_REFERENCE:
            frame = rest_frame(np.array([0.0, 0.0, np.sign(model.rest_direction[p, 2])]))
        out[k] = rest[p].T @ frame
    return out


@njit(cache=True, **INLINED)
def _shortest_arc(x0, x1, x2, y0, y1, y2, d0, d1, d2):
    """The rotation (row by row) carrying the y axis of a frame with axes x, y onto the unit direction d
    by the shortest arc (a half turn about x where d is opposite). Scalars in and out (dynamics.rotations
    says why)."""
    c = y0 * d0 + y1 * d1 + y2 * d2
    if c < -0.999999:
        return (2 * x0 * x0 - 1, 2 * x0 * x1, 2 * x0 * x2,
                2 * x1 * x0, 2 * x1 * x1 - 1, 2 * x1 * x2,
                2 * x2 * x0, 2 * x2 * x1, 2 * x2 * x2 - 1)
    v0, v1, v2 = y1 * d2 - y2 * d1, y2 * d0 - y0 * d2, y0 * d1 - y1 * d0
    f = 1.0 / (1.0 + c)
    return (1 - f * (v1 * v1 + v2 * v2), -v2 + f * v0 * v1, v1 + f * v0 * v2,
            v2 + f * v0 * v1, 1 - f * (v0 * v0 + v2 * v2), -v0 + f * v1 * v2,
            -v1 + f * v0 * v2, v0 + f * v1 * v2, 1 - f * (v0 * v0 + v1 * v1))


@njit(cache=True, **CALLEE_ONLY)
def orient_frame(order, parents, ref, R_root, joints, O, prev, out):
    """Orientations out (J, 4) of the published joints (J, 3) with root rotation R_root (3, 3), each
    quaternion in the hemisphere of prev (J, 4; may be out itself). `order`: the non-root joints, parents
    first. Scratch: O (J, 3, 3). Each bone's frame: its parent's carried to the reference (ref), then
    turned by the shortest arc onto the bone; in scalars, stored once."""
    for i in range(parents.shape[0]):
        if parents[i] < 0:
            _copy33(R_root, O[i])
    for i in range(order.shape[0]):
        k = order[i]
        p = parents[k]
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = _mul33(
            O[p, 0, 0], O[p, 0, 1], O[p, 0, 2], O[p, 1, 0], O[p, 1, 1], O[p, 1, 2], O[p, 2, 0], O[p, 2, 1], O[p, 2, 2],
            ref[k, 0, 0], ref[k, 0, 1], ref[k, 0, 2], ref[k, 1, 0], ref[k, 1, 1], ref[k, 1, 2], ref[k, 2, 0],
            ref[k, 2, 1], ref[k, 2, 2])
        d0, d1, d2 = joints[k, 0] - joints[p, 0], joints[k, 1] - joints[p, 1], joints[k, 2] - joints[p, 2]
        n = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        m00, m01, m02, m10, m11, m12, m20, m21, m22 = a00, a01, a02, a10, a11, a12, a20, a21, a22
        if n >= 1e-9:
            w00, w01, w02, w10, w11, w12, w20, w21, w22 = _shortest_arc(a00, a10, a20, a01, a11, a21, d0 / n, d1 / n,
                                                                        d2 / n)
            m00, m01, m02, m10, m11, m12, m20, m21, m22 = _mul33(w00, w01, w02, w10, w11, w12, w20, w21, w22,
                                                                 a00, a01, a02, a10, a11, a12, a20, a21, a22)
        O[k, 0, 0], O[k, 0, 1], O[k, 0, 2] = m00, m01, m02
        O[k, 1, 0], O[k, 1, 1], O[k, 1, 2] = m10, m11, m12
        O[k, 2, 0], O[k, 2, 1], O[k, 2, 2] = m20, m21, m22
    for k in range(out.shape[0]):
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = rot_to_quat(
            O[k, 0, 0], O[k, 0, 1], O[k, 0, 2], O[k, 1, 0], O[k, 1, 1], O[k, 1, 2], O[k, 2, 0], O[k, 2, 1], O[k, 2, 2],
            prev[k, 0], prev[k, 1], prev[k, 2], prev[k, 3])
    return out


@njit(cache=True)
def orient_pose(order, parents, ref, q, joints, R, O, prev, out):
    """orient_frame with the root rotation of model coordinates q (nq,) (R: scratch (3, 3))."""
    quat_to_matrix(q[3:7], R)
    return orient_frame(order, parents, ref, R, joints, O, prev, out)


@njit(cache=True)
def orient_measured(order, parents, ref, pelvis, P, ok, joints, R_prev, R, O, prev, out):
    """orient_frame with the root rotation measured from the pelvis in P where ok (else R_prev)."""
    _root_frame(P, ok, pelvis, plain(R_prev), plain(R))     # of the IK's types (its R are views)
    return orient_frame(order, parents, ref, R, joints, O, prev, out)


@njit(cache=True)
def orient_batch(order, parents, ref, Q, JOINTS, R, O, first, OUT):
    """orient_pose over T frames, each continuing the previous (frame 0 continues `first`)."""
    prev = first
    for t in range(Q.shape[0]):
        orient_pose(order, parents, ref, Q[t], JOINTS[t], R, O, prev, OUT[t])
        prev = OUT[t]
    return OUT


@lru_cache(maxsize=None)
def _orient_measured() -> Borrowing:
    """orient_measured for the online kernel's field types (borrowed arrays, dynamics.borrowed): the
    orient_frame it calls is then the publish stage's, compiled once for both."""
    from .online_state import field_types

    return Borrowing(orient_measured, field_types("orient_order", "lparent", "orient_ref", "pelvis", "P", "ok",
                                                  "joints_out", "orient_R", "orient_R", "orient_O", "orient",
                                                  "orient"))


@lru_cache(maxsize=None)
def template(layout: str) -> Model:
    """The layout's body model at template proportions: its rest directions are every person's (measured
    bone lengths change lengths, never directions), so its reference frames serve any body of the layout."""
    return body_model(layout, 1.75, 70.0)


class Orientation:
    """The orientations of one tracked body, frame after frame: `pose(q, joints)` for a solved pose,
    `measured(P, ok, joints)` for a measurement alone (a body still being calibrated: the root frame is
    then measured from the pelvis). `out` (J, 4) float64 holds the latest (identity before the first)."""

    def __init__(self, layout: str | Layout):
        lay = get_layout(layout) if isinstance(layout, str) else layout
        model = template(lay.name)
        J = lay.n_joints
        order = list(lay.model_order()[1:])
        order += sorted((k for k in range(J) if not lay.modelled[k]), key=lambda k: _depth(lay, k))
        # the plan: joints in order, their parents, their bones' reference frames (also the online step's)
        # (read-only, as the online kernel's given fields that hold them: one type for both callers)
        self.order, self.parents, self.ref = (_read_only(np.array(order, dtype=np.int64)),
                                              _read_only(np.array(lay.parents, dtype=np.int64)),
                                              _read_only(references(model)))
        self._args = (self.order, self.parents, self.ref)
        self._pelvis = plan(model).pelvis
        self.R, self.R_prev = np.eye(3), np.eye(3)
        self.O = np.zeros((J, 3, 3))
        self.out = np.zeros((J, 4))
        self.out[:, 3] = 1.0

    def pose(self, q: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """Orientations for model coordinates q (nq,) whose published joints are `joints` (J, 3)."""
        return orient_pose(*self._args, q, joints, self.R, self.O, self.out, self.out)

    def measured(self, P: np.ndarray, ok: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """Orientations for measured positions P (J, 3) usable where ok (J,), published as `joints`."""
        if not P.flags.writeable:       # of the kernel's (writable) field type; calibration frames only
            P = P.copy()
        self.R_prev[:] = self.R
        return _orient_measured()(*self._args, self._pelvis, P, ok, joints, self.R_prev, self.R, self.O, self.out,
                               self.out)

    def batch(self, Q: np.ndarray, joints: np.ndarray) -> np.ndarray:
        """Orientations (T, J, 4) of T poses Q (T, nq) with published joints (T, J, 3), continuing `out`."""
        OUT = np.empty((len(Q), self.out.shape[0], 4))
        orient_batch(*self._args, np.ascontiguousarray(Q, dtype=np.float64),
                     np.ascontiguousarray(joints, dtype=np.float64), self.R, self.O, self.out, OUT)
        if len(Q):
            self.out[:] = OUT[-1]
        return OUT


def _depth(lay: Layout, k: int) -> int:
    n = 0
    while lay.parents[k] >= 0:
        k, n = lay.parents[k], n + 1
    return n
