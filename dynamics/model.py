"""The constant body Model (topology, axes, placements, spatial inertias as flat arrays, built once) and
the mutable Data workspace the kernels reuse every frame, split as Pinocchio and MuJoCo do."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import anthropometry as anthro
from .dofs import ROOT_NQ, ROOT_NV, idx_v
from .layouts import Layout, get_layout

INERTIAS = ("de_leva", "cylinder")


@dataclass(frozen=True, eq=False)
class Model:
    """A free-flyer root (the pelvis, or NiTE's torso) and, per modelled non-root joint of the layout, one
    bone rotating at its parent joint through two chained revolute joints with a massless link between.

    Bodies are numbered depth-first, two per bone (first and second revolute), so parent[i] < i. Spatial
    quantities are Featherstone's [angular; linear]; q and v follow Pinocchio's free-flyer convention.
    """
    layout: Layout
    height: float
    mass: float
    sex: str
    inertia: str
    bone_length: np.ndarray   # (J,) metres, per layout joint (the bone ending there); NaN if none
    rest_direction: np.ndarray  # (J, 3) unit bone direction in its parent's frame at q = 0
    parent: np.ndarray        # (nb,) int64, -1 for the root
    axis: np.ndarray          # (nb, 3) revolute axis in the body frame (row 0 unused: free-flyer)
    axis_index: np.ndarray    # (nb, 2) int64: [i, 0] k where body i turns about +-e_k with E_tree[i] = 1,
                              # [i, 1] k where its inertia is that of a mass on e_k (coordinate_axes); else -1
    E_tree: np.ndarray        # (nb, 3, 3) fixed rotation parent -> joint frame (coordinate transform)
    r_tree: np.ndarray        # (nb, 3) joint origin in the parent body frame
    I: np.ndarray             # (nb, 6, 6) spatial inertia at the body origin, body frame
    body_mass: np.ndarray     # (nb,)
    body_com: np.ndarray      # (nb, 3) centre of mass in the body frame (0 for massless bodies)
    body_joint: np.ndarray    # (nb,) layout joint whose bone the body is (root: the root joint)
    joint_body: np.ndarray    # (J,) body carrying layout joint k's position, -1 if not modelled
    joint_offset: np.ndarray  # (J, 3) position of joint k in that body's frame

    def __post_init__(self):
        # rnea trusts axis_index to skip exact zeros: a model made with dataclasses.replace from another
        # (new inertias, axes or joint frames) must not keep a table that no longer holds (-1 always holds)
        sound = coordinate_axes(self.axis, self.E_tree, self.I)
        if not np.all((self.axis_index == -1) | (self.axis_index == sound)):
            raise ValueError("Model.axis_index does not hold for its axis, E_tree and I: "
                             "rebuild it with model.coordinate_axes(axis, E_tree, I)")

    @property
    def nb(self) -> int:
        return len(self.parent)

    @property
    def nq(self) -> int:
        return ROOT_NQ + self.nb - 1

    @property
    def nv(self) -> int:
        return ROOT_NV + self.nb - 1

    def body_name(self, i: int) -> str:
        name = self.layout.names[self.body_joint[i]]
        return name if i == 0 else f"{name}_{2 - i % 2}"

    def joint_dofs(self, joint: str) -> tuple[int, int]:
        """Velocity indices of the two revolute DOF of the bone ending at `joint`."""
        k = self.layout.index(joint)
        i = int(self.joint_body[k])
        if i <= 0:
            raise ValueError(f"joint {joint!r} has no bone in this model")
        return int(idx_v(i - 1)), int(idx_v(i))

    def neutral(self) -> np.ndarray:
        """The rest configuration q0: root at the origin, identity orientation, all angles zero."""
        q = np.zeros(self.nq)
        q[6] = 1.0
        return q


class Data:
    """Preallocated per-body buffers, one set per Model, reused by every kernel call (not thread-safe:
    give each thread its own Data)."""

    def __init__(self, model: Model):
        nb, nv, nj = model.nb, model.nv, model.layout.n_joints
        self.model = model
        self.E = np.zeros((nb, 3, 3))     # Xup rotation: parent coordinates -> body coordinates
        self.r = np.zeros((nb, 3))        # Xup translation: body origin in parent coordinates
        self.v = np.zeros((nb, 6))
        self.a = np.zeros((nb, 6))
        self.f = np.zeros((nb, 6))
        self.c = np.zeros((nb, 6))
        self.IA = np.zeros((nb, 6, 6))
        self.pA = np.zeros((nb, 6))
        self.U = np.zeros((nb, 6))
        self.d = np.zeros(nb)
        self.u = np.zeros(nb)
        self.T = np.zeros((6, 6))         # scratch for congruence transforms
        self.L = np.zeros((6, 6))         # scratch Cholesky factor of the root's articulated inertia
        self.h = np.zeros(6)              # scratch spatial vector
        self.tau = np.zeros(nv)
        self.qdd = np.zeros(nv)
        self.M = np.zeros((nv, nv))
        self.oR = np.zeros((nb, 3, 3))    # body orientation in the world
        self.op = np.zeros((nb, 3))       # body origin in the world
        self.joints = np.zeros((nj, 3))   # joint positions in the world, layout order
        # Kernel argument tuples, built once so a call costs one unpacking, not twenty attribute lookups.
        # Read-only views: the checked kernels are compiled for read-only Model arrays.
        self.model_args = tuple(_read_only(x) for x in (model.parent, model.axis, model.E_tree, model.r_tree,
                                                        model.I))
        # rnea's: the same with the coordinate axes after the axes (kernels.rnea)
        self.rnea_model_args = (*self.model_args[:2], _read_only(model.axis_index), *self.model_args[2:])
        self.rnea_args = (self.E, self.r, self.v, self.a, self.f, self.h, self.tau)
        self.aba_args = (self.E, self.r, self.v, self.c, self.IA, self.pA, self.U, self.d, self.u, self.a,
                         self.T, self.L, self.h, self.qdd)


def _read_only(x: np.ndarray) -> np.ndarray:
    view = x.view()
    view.flags.writeable = False
    return view


def body_model(layout: str | Layout, height_m: float, mass_kg: float, *, sex: str = "male",
               inertia: str = "de_leva", bone_lengths: np.ndarray | None = None) -> Model:
    """Build the body of a person of `height_m` and `mass_kg` for a sensor layout.

    Bone lengths come from the height (template proportions) unless `bone_lengths` (J,) gives measured
    ones (see `measured_bone_lengths`); NaN entries fall back to the proportions. Segment masses, centres
    of mass and inertias come from de Leva (1996), or the paper's cylinders (`inertia="cylinder"`).
    """
    lay = get_layout(layout) if isinstance(layout, str) else layout
    if not (np.isfinite(height_m) and 0.5 <= height_m <= 2.6):
        raise ValueError(f"height_m: expected 0.5-2.6 m, got {height_m!r}")
    if not (np.isfinite(mass_kg) and 5.0 <= mass_kg <= 400.0):
        raise ValueError(f"mass_kg: expected 5-400 kg, got {mass_kg!r}")
    if sex not in anthro.DE_LEVA:
        raise ValueError(f"sex: expected one of {sorted(anthro.DE_LEVA)}, got {sex!r}")
    if inertia not in INERTIAS:
        raise ValueError(f"inertia: expected one of {INERTIAS}, got {inertia!r}")
    J = lay.n_joints
    template = anthro.TEMPLATES[lay.name]
    tpos = np.array([template[n] for n in lay.names]) * height_m

    # Bones: direction from the template, length from the template or the measurement.
    order = lay.model_order()
    root = lay.root
    length = np.full(J, np.nan)
    direction = np.zeros((J, 3))
    for k in order[1:]:
        vec = tpos[k] - tpos[lay.parents[k]]
        direction[k] = vec / np.linalg.norm(vec)
        length[k] = np.linalg.norm(vec)
    if bone_lengths is not None:
        bl = np.asarray(bone_lengths, dtype=float)
        if bl.shape != (J,):
            raise ValueError(f"bone_lengths: expected shape ({J},), got {bl.shape}")
        ok = np.isfinite(bl) & (bl > 0.0)
        for k in order[1:]:
            if ok[k]:
                length[k] = bl[k]
    rest = np.zeros((J, 3))
    for k in order[1:]:
        rest[k] = rest[lay.parents[k]] + length[k] * direction[k]

    # Bodies: root, then two per bone in depth-first order.
    nb = 1 + 2 * (len(order) - 1)
    parent = np.full(nb, -1, dtype=np.int64)
    axis = np.zeros((nb, 3))
    r_tree = np.zeros((nb, 3))
    body_joint = np.full(nb, root, dtype=np.int64)
    joint_body = np.full(J, -1, dtype=np.int64)
    joint_offset = np.zeros((J, 3))
    joint_body[root] = 0
    origin = np.zeros((nb, 3))   # body origin in the rest pose
    for n, k in enumerate(order[1:]):
        i1, i2 = 1 + 2 * n, 2 + 2 * n
        p = lay.parents[k]
        parent[i1] = joint_body[p] if p != root else 0
        parent[i2] = i1
        r_tree[i1] = joint_offset[p] if p != root else 0.0
        a1, a2 = _bone_axes(lay.name, lay.names[k], direction[k])
        axis[i1], axis[i2] = a1, a2
        body_joint[i1] = body_joint[i2] = k
        origin[i1] = origin[i2] = rest[p]
        joint_body[k] = i2
        joint_offset[k] = length[k] * direction[k]

    # Inertias: each de Leva segment on the body that carries it.
    table = anthro.DE_LEVA[sex]
    I = np.zeros((nb, 6, 6))
    body_mass = np.zeros(nb)
    first_moment = np.zeros((nb, 3))
    for seg, carrier, end_a, end_b in anthro.segments(lay.name):
        i = joint_body[lay.index(carrier)]
        pa, pb = _landmark(lay, rest, end_a), _landmark(lay, rest, end_b)
        spec = table[seg]
        m = spec.mass * mass_kg
        ell = np.linalg.norm(pb - pa)
        u = (pb - pa) / ell
        t = np.array([0.0, 0.0, 1.0]) - u[2] * u
        t /= np.linalg.norm(t)
        s = np.cross(t, u)
        if inertia == "de_leva":
            com = pa + spec.com * (pb - pa)
            Ic = m * ell ** 2 * (spec.r_sag ** 2 * np.outer(s, s) + spec.r_trans ** 2 * np.outer(t, t)
                                 + spec.r_long ** 2 * np.outer(u, u))
        else:
            # The paper's Eq. 1 cylinder; radius chosen so the axial inertia matches de Leva's.
            rad = np.sqrt(2.0) * spec.r_long * ell
            com = 0.5 * (pa + pb)
            Ic = (m * rad ** 2 / 2.0) * np.outer(u, u) + (m * (3 * rad ** 2 + ell ** 2) / 12.0) * (
                np.outer(s, s) + np.outer(t, t))
        c = com - origin[i]
        I[i] += spatial_inertia(m, c, Ic)
        body_mass[i] += m
        first_moment[i] += m * c
    body_com = np.divide(first_moment, body_mass[:, None], out=np.zeros_like(first_moment),
                         where=body_mass[:, None] > 0)

    E_tree = np.broadcast_to(np.eye(3), (nb, 3, 3)).copy()
    arrays = dict(bone_length=length, rest_direction=direction, parent=parent, axis=axis,
                  axis_index=coordinate_axes(axis, E_tree, I), E_tree=E_tree,
                  r_tree=r_tree, I=I, body_mass=body_mass, body_com=body_com, body_joint=body_joint,
                  joint_body=joint_body, joint_offset=joint_offset)
    for a in arrays.values():
        a.flags.writeable = False
    return Model(layout=lay, height=float(height_m), mass=float(mass_kg), sex=sex, inertia=inertia,
                 **arrays)


def coordinate_axes(axis: np.ndarray, E_tree: np.ndarray, I: np.ndarray) -> np.ndarray:
    """(nb, 2) int64, for kernels.rnea. Column 0: for each revolute body i >= 1 whose joint frame is its
    parent's (E_tree[i] the identity) and whose axis is a coordinate axis (+-1 in component k, zero in the
    others), k; else -1 (and for the root). rnea places such a body from the nonzero entries of its
    rotation only (the same values as the general formula and product, whose other terms are exact
    zeros). Column 1: for each body with mass whose spatial inertia I[i] is nonzero only where that of a
    mass centred on the axis e_k with principal axes along the body's is (the diagonal, and the four
    entries of m c x pairing the other two axes a < b: (a, 3 + b), (b, 3 + a) and their transposes), the
    first such k; else -1 (and for massless bodies). rnea multiplies by I[i] from those 10 entries when k
    is 1 (kernels._I_times_axes: every upright segment of the template, whose centre of mass lies on the
    body's y axis), the same values as the 36-entry product, whose other terms are exact zeros."""
    out = np.full((len(axis), 2), -1, dtype=np.int64)
    for i in range(1, len(axis)):
        nonzero = np.flatnonzero(axis[i] != 0.0)
        if (len(nonzero) == 1 and abs(axis[i, nonzero[0]]) == 1.0
                and np.array_equal(E_tree[i], np.eye(3))):
            out[i, 0] = nonzero[0]
    for i in range(len(axis)):
        if I[i, 3, 3] == 0.0:
            continue
        for k in range(3):
            a, b = [j for j in range(3) if j != k]
            pattern = np.eye(6, dtype=bool)
            pattern[a, 3 + b] = pattern[b, 3 + a] = pattern[3 + b, a] = pattern[3 + a, b] = True
            if not np.any(I[i][~pattern] != 0.0):
                out[i, 1] = k
                break
    return out


def spatial_inertia(m: float, c: np.ndarray, Ic: np.ndarray) -> np.ndarray:
    """6x6 spatial inertia [angular; linear] at a frame origin, of mass m with CoM c and inertia Ic
    about the CoM (Featherstone, RBDA eq. 2.63)."""
    cx = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
    out = np.zeros((6, 6))
    out[:3, :3] = Ic + m * cx @ cx.T
    out[:3, 3:] = m * cx
    out[3:, :3] = m * cx.T
    out[3:, 3:] = m * np.eye(3)
    return out


def _bone_axes(layout: str, joint: str, d0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two revolute axes of a bone: a1 from the anatomy table (mirrored for the right side so that
    mirror poses give equal angles), a2 perpendicular to the bone at rest and to a1."""
    a1 = np.array(anthro.FIRST_AXIS[anthro.BONE_KIND[layout][joint]])
    a1 /= np.linalg.norm(a1)
    if "Right" in joint:
        a1 = -a1 * np.array([1.0, 1.0, -1.0])
    a2 = np.cross(d0, a1)
    return a1, a2 / np.linalg.norm(a2)


def _landmark(lay: Layout, rest: np.ndarray, spec) -> np.ndarray:
    if isinstance(spec, str):
        return rest[lay.index(spec)]
    kind = spec[0]
    if kind == "mid":
        return 0.5 * (_landmark(lay, rest, spec[1]) + _landmark(lay, rest, spec[2]))
    if kind == "ext":
        a, b = _landmark(lay, rest, spec[1]), _landmark(lay, rest, spec[2])
        return b + spec[3] * (b - a)
    if kind == "ahead":   # forward of a joint by a multiple of its bone's length (NiTE foot: toes)
        k = lay.index(spec[1])
        return rest[k] + spec[2] * np.linalg.norm(rest[k] - rest[lay.parents[k]]) * np.array([1.0, 0, 0])
    if kind == "trunk":
        pts = [_landmark(lay, rest, p) for p in anthro.TRUNK_LINES[lay.name]]
        seg = [np.linalg.norm(b - a) for a, b in zip(pts, pts[1:])]
        s = spec[1] * sum(seg)
        for a, b, ell in zip(pts, pts[1:], seg):
            if s <= ell or b is pts[-1]:
                return a + (b - a) * min(s / ell, 1.0)
            s -= ell
    raise ValueError(f"bad landmark {spec!r}")


def offset_lengths(joint_offset: np.ndarray) -> np.ndarray:
    """(J,) |joint_offset| of each joint, the calibrated length of the bone ending there, with the
    operations (and so the bits) of the compiled sqrt(o[0] ** 2 + o[1] ** 2 + o[2] ** 2) the kernels used
    to compute every frame: built once, given to them."""
    o = np.asarray(joint_offset, dtype=np.float64)
    return np.sqrt(o[:, 0] ** 2 + o[:, 1] ** 2 + o[:, 2] ** 2)


def measured_bone_lengths(layout: str | Layout, positions: np.ndarray, valid: np.ndarray | None = None,
                          min_frames: int = 5, max_frames: int = 9000) -> np.ndarray:
    """Robust bone lengths (J,) from joint positions (T, J, 3): the median over frames where both ends
    are valid and finite (at most `max_frames` of them, evenly spread: five minutes at 30 Hz is plenty);
    NaN for bones seen in fewer than `min_frames` frames."""
    lay = get_layout(layout) if isinstance(layout, str) else layout
    P = np.asarray(positions, dtype=float)
    if P.ndim != 3 or P.shape[1:] != (lay.n_joints, 3):
        raise ValueError(f"positions: expected shape (T, {lay.n_joints}, 3), got {P.shape}")
    step = max(1, len(P) // max_frames)
    P = P[::step]
    valid = None if valid is None else np.asarray(valid)[::step]
    ok = np.isfinite(P).all(axis=2)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    out = np.full(lay.n_joints, np.nan)
    for k, p in enumerate(lay.parents):
        if p < 0:
            continue
        both = ok[:, k] & ok[:, p]
        if both.sum() >= min_frames:
            out[k] = float(np.median(np.linalg.norm(P[both, k] - P[both, p], axis=1)))
    return out
