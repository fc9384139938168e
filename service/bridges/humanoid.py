"""From a corrected body (joints and `orient`, sensor frame) to what avatar apps take: Unity humanoid bones
(HumanBodyBones names) with world and local rotations relative to a T-pose, in Unity's axes.

Conventions (docs/clients.md):
- Unity's frame is the sensor's with x negated (Unity is left-handed, the sensor right-handed): a person
  facing the sensor faces -z in both. A rotation R becomes M R M with M = diag(-1, 1, 1), i.e. the
  quaternion (x, y, z, w) becomes (x, -y, -z, w). `mirror` first reflects the body through the sensor's
  x = 0 plane and exchanges left and right, so the avatar moves as a mirror image does.
- Rest: the T-pose of a VRM's normalised bones, every bone's rest rotation identity, facing +z (Unity's
  forward), arms lateral, legs down, feet as the body model's rest foot. A bone's world rotation is its
  orientation frame now times the inverse of the frame it has in that T-pose (orient's axes, standing in
  the T-pose facing +z), so it carries the T-pose bone onto the corrected bone; its local rotation is its
  parent's world rotation inverted times its own. Composing the local rotations down the hierarchy from
  the hips therefore reproduces the corrected skeleton's bone directions (tests/test_bridges.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physkel.dynamics.layouts import get_layout
from physkel.dynamics.orientation import rest_frame, template

# Unity HumanBodyBones name, its parent, and per layout (joint at the bone's end, joint at its origin):
# the bone's rotation is `orient` of its end joint (the bone that ends there); the hips take the root's.
_LEFT = [
    ("Hips", None, {"kinect_v2": ("SpineBase", "SpineBase"), "kinect_v1": ("HipCenter", "HipCenter"),
                    "nite2": ("Torso", "Torso")}),
    ("Spine", "Hips", {"kinect_v2": ("SpineMid", "SpineBase"), "kinect_v1": ("Spine", "HipCenter"),
                       "nite2": ("Neck", "Torso")}),
    ("Chest", "Spine", {"kinect_v2": ("SpineShoulder", "SpineMid"), "kinect_v1": ("ShoulderCenter", "Spine")}),
    ("Neck", "Chest", {"kinect_v2": ("Neck", "SpineShoulder")}),
    ("Head", "Neck", {"kinect_v2": ("Head", "Neck"), "kinect_v1": ("Head", "ShoulderCenter"),
                      "nite2": ("Head", "Neck")}),
    ("LeftShoulder", "Chest", {"kinect_v2": ("ShoulderLeft", "SpineShoulder"),
                               "kinect_v1": ("ShoulderLeft", "ShoulderCenter"), "nite2": ("LeftShoulder", "Neck")}),
    ("LeftUpperArm", "LeftShoulder", {"kinect_v2": ("ElbowLeft", "ShoulderLeft"),
                                      "kinect_v1": ("ElbowLeft", "ShoulderLeft"),
                                      "nite2": ("LeftElbow", "LeftShoulder")}),
    ("LeftLowerArm", "LeftUpperArm", {"kinect_v2": ("WristLeft", "ElbowLeft"), "kinect_v1": ("WristLeft", "ElbowLeft"),
                                      "nite2": ("LeftHand", "LeftElbow")}),
    ("LeftHand", "LeftLowerArm", {"kinect_v2": ("HandLeft", "WristLeft"), "kinect_v1": ("HandLeft", "WristLeft")}),
    ("LeftUpperLeg", "Hips", {"kinect_v2": ("KneeLeft", "HipLeft"), "kinect_v1": ("KneeLeft", "HipLeft"),
                              "nite2": ("LeftKnee", "LeftHip")}),
    ("LeftLowerLeg", "LeftUpperLeg", {"kinect_v2": ("AnkleLeft", "KneeLeft"), "kinect_v1": ("AnkleLeft", "KneeLeft"),
                                      "nite2": ("LeftFoot", "LeftKnee")}),
    ("LeftFoot", "LeftLowerLeg", {"kinect_v2": ("FootLeft", "AnkleLeft"), "kinect_v1": ("FootLeft", "AnkleLeft")}),
]


def _right(name: str | None) -> str | None:
    return None if name is None else name.replace("Left", "Right")


BONES = _LEFT + [(_right(n), _right(p), {lay: (_right(a), _right(b)) for lay, (a, b) in m.items()})
                 for n, p, m in _LEFT if "Left" in n]

# T-pose direction of each bone in the avatar's own frame (x anterior, y up, z right); the shoulders, arms
# and hands point to their side, the feet as the body model's rest foot (forward and down).
_UP, _DOWN = (0.0, 1.0, 0.0), (0.0, -1.0, 0.0)
T_POSE = {"Spine": _UP, "Chest": _UP, "Neck": _UP, "Head": _UP, "UpperLeg": _DOWN, "LowerLeg": _DOWN}

M = np.diag([-1.0, 1.0, 1.0])      # sensor <-> Unity
D = np.diag([1.0, 1.0, -1.0])      # a mirrored frame's z (lateral) axis turned back to the other side
# The avatar's frame (x anterior, y up, z right) standing in the T-pose facing the sensor's +z, which is
# Unity's forward once x is negated: anterior +z, up +y, right -x.
FACING = np.column_stack([(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0)])


@dataclass(frozen=True)
class Skeleton:
    """The humanoid bones a layout has: names, parent index (-1: the hips), end and origin joint indices,
    the T-pose orientation frames (n, 3, 3) in the sensor frame, and the left/right joint permutation."""
    layout: str
    names: tuple[str, ...]
    parent: np.ndarray
    end: np.ndarray
    origin: np.ndarray
    rest: np.ndarray
    swap: np.ndarray

    def index(self, name: str) -> int:
        return self.names.index(name)

    def present(self, name: str) -> str:
        """`name`, or its nearest ancestor the layout has (NiTE has no chest, neck, hands or feet)."""
        table = {n: p for n, p, _ in BONES}
        while name not in self.names:
            name = table[name]
        return name


def skeleton(layout: str) -> Skeleton:
    """The humanoid bones `layout` has (a missing bone's children hang from its nearest present ancestor),
    with their T-pose orientation frames."""
    lay = get_layout(layout)
    model = template(layout)
    kept = [(n, p, m[layout]) for n, p, m in BONES if layout in m]
    names = tuple(n for n, _, _ in kept)
    table = {n: p for n, p, _ in BONES}

    def present_parent(p):
        while p is not None and p not in names:
            p = table[p]
        return -1 if p is None else names.index(p)

    rest = np.zeros((len(kept), 3, 3))
    for i, (n, _, (end, origin)) in enumerate(kept):
        if n == "Hips":
            rest[i] = FACING
            continue
        kind = n.replace("Left", "").replace("Right", "")
        if kind in T_POSE:
            direction = T_POSE[kind]
        elif kind == "Foot":
            direction = model.rest_direction[lay.index(end)]
        else:
            direction = (0.0, 0.0, -1.0 if "Left" in n else 1.0)
        rest[i] = FACING @ rest_frame(np.asarray(direction))
    swap = np.array([lay.index(_swap_side(j)) if _swap_side(j) in lay.names else k
                     for k, j in enumerate(lay.names)], dtype=np.int64)
    return Skeleton(layout, names, np.array([present_parent(p) for _, p, _ in kept], dtype=np.int64),
                    np.array([lay.index(e) for _, _, (e, _) in kept], dtype=np.int64),
                    np.array([lay.index(o) for _, _, (_, o) in kept], dtype=np.int64), rest, swap)


def _swap_side(name: str) -> str:
    if "Left" in name:
        return name.replace("Left", "Right")
    return name.replace("Right", "Left")


def matrices(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) x, y, z, w."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def quaternions(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (n, 4) x, y, z, w of rotation matrices (n, 3, 3), w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R, axis1=1, axis2=2)
    diag = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    pick = diag.argmax(axis=1)
    q = np.zeros((len(R), 4))
    for case in range(4):
        i = np.flatnonzero(pick == case)
        if not len(i):
            continue
        r = R[i]
        if case == 0:
            s = 2.0 * np.sqrt(1.0 + tr[i])
            q[i] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                             (r[:, 1, 0] - r[:, 0, 1]) / s, 0.25 * s], axis=1)
        elif case == 1:
            s = 2.0 * np.sqrt(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])
            q[i] = np.stack([0.25 * s, (r[:, 0, 1] + r[:, 1, 0]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s,
                             (r[:, 2, 1] - r[:, 1, 2]) / s], axis=1)
        elif case == 2:
            s = 2.0 * np.sqrt(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2])
            q[i] = np.stack([(r[:, 0, 1] + r[:, 1, 0]) / s, 0.25 * s, (r[:, 1, 2] + r[:, 2, 1]) / s,
                             (r[:, 0, 2] - r[:, 2, 0]) / s], axis=1)
        else:
            s = 2.0 * np.sqrt(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1])
            q[i] = np.stack([(r[:, 0, 2] + r[:, 2, 0]) / s, (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s,
                             (r[:, 1, 0] - r[:, 0, 1]) / s], axis=1)
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def unity_euler(R: np.ndarray) -> np.ndarray:
    """Unity's Euler angles (n, 3) in degrees, each in [0, 360), of rotations R (n, 3, 3) in Unity's axes:
    R = Ry(y) Rx(x) Rz(z), as Quaternion.Euler composes them (z first, then x, then y)."""
    x = np.arcsin(np.clip(-R[:, 1, 2], -1.0, 1.0))
    y = np.arctan2(R[:, 0, 2], R[:, 2, 2])
    z = np.arctan2(R[:, 1, 0], R[:, 1, 1])
    return np.degrees(np.stack([x, y, z], axis=1)) % 360.0


@dataclass
class Pose:
    """One body in Unity's axes: joint positions (J, 3) metres, and per humanoid bone its world and local
    rotation matrices (n, 3, 3) relative to the T-pose."""
    joints: np.ndarray
    world: np.ndarray
    local: np.ndarray


def pose(sk: Skeleton, joints: np.ndarray, orient: np.ndarray, mirror: bool = False) -> Pose:
    """The Unity pose of one body from its corrected joints (J, 3) and orient (J, 4), sensor frame."""
    P = np.asarray(joints, dtype=np.float64)
    O = matrices(orient)
    if mirror:    # reflect through x = 0 and exchange sides: then x negated for Unity cancels out
        P = (P @ M)[sk.swap]
        O = (M @ O @ D)[sk.swap]
    world = M @ (O[sk.end] @ np.transpose(sk.rest, (0, 2, 1))) @ M
    parent = np.where(sk.parent[:, None, None] >= 0, world[np.maximum(sk.parent, 0)], np.eye(3))
    local = np.transpose(parent, (0, 2, 1)) @ world
    return Pose(P @ M, world, local)


def local_positions(sk: Skeleton, p: Pose) -> np.ndarray:
    """Each bone's origin in its parent bone's frame (n, 3); the hips': their position in the world."""
    origin = p.joints[sk.origin]
    out = origin.copy()
    has = sk.parent >= 0
    offset = origin[has] - origin[sk.parent[has]]
    out[has] = np.einsum("nji,nj->ni", p.world[sk.parent[has]], offset)
    return out


class Continuity:
    """Keeps each quaternion stream in the hemisphere of its previous value (no sign flips on the wire)."""

    def __init__(self, n: int):
        self.prev = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))

    def __call__(self, q: np.ndarray) -> np.ndarray:
        q = np.where((np.einsum("ij,ij->i", q, self.prev) < 0)[:, None], -q, q)
        self.prev = q
        return q

    def reset(self) -> None:
        self.prev[:] = (0.0, 0.0, 0.0, 1.0)
