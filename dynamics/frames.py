"""What every driver produces: timestamped frames of tracked bodies in one of our joint layouts."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Per-joint tracking state as the Kinect SDKs report it (NiTE confidences are mapped onto it).
NOT_TRACKED, INFERRED, TRACKED = 0, 1, 2


@dataclass(slots=True)
class Body:
    """One tracked person: `positions` (J, 3) float64 metres in the sensor frame, NaN where the sensor gave
    nothing; `state` (J,) uint8 NOT_TRACKED / INFERRED / TRACKED."""
    id: int
    positions: np.ndarray
    state: np.ndarray


@dataclass(slots=True)
class Frame:
    """All bodies seen at time `t` (seconds, monotonic within a recording)."""
    t: float
    bodies: tuple[Body, ...]


@dataclass
class Recording:
    """A whole session read from a file: its layout name, where it came from, and its frames in order.
    Single-body readers also keep `columns` = (t (F,), positions (F, J, 3), state (F, J), body id), the
    arrays the frames' bodies are views of, so that whole-recording processing need not restack them."""
    layout: str
    source: str
    frames: list[Frame] = field(default_factory=list)
    sensor: str = "file"
    columns: tuple | None = None

    def single_body_columns(self) -> tuple | None:
        """`columns` if they still back every frame (nobody replaced frames since reading), else None."""
        if self.columns is None or len(self.columns[0]) != len(self.frames) or not self.frames:
            return None
        positions = self.columns[1]
        for frame in (self.frames[0], self.frames[-1]):
            if len(frame.bodies) != 1 or not np.shares_memory(frame.bodies[0].positions, positions):
                return None
        return self.columns


# Per-joint state of a corrected skeleton (protocol v1).
VALID, INFERRED_VALID, REPAIRED, HELD = 0, 1, 2, 3
# Why a joint was repaired or held (protocol v1 `cause`, bit flags; 0: nothing wrong).
CAUSE_TORQUE = 1      # its bone's torque left the detector's threshold
CAUSE_ACCEL = 2       # its bone accelerated beyond what the motion so far makes plausible
CAUSE_STRETCH = 4     # measured off its bone's length (bones do not stretch)
CAUSE_SWAP = 8        # the sensor exchanged the legs
CAUSE_MISSING = 16    # no usable measurement
CAUSE_CARRIED = 32    # a joint above it failed: repaired with the sub-tree it belongs to
CAUSE_OFFSET = 64     # off its rigid offset from the hand (joints outside the dynamic model)
CAUSE_OCCLUDED = 128  # its limb is occluded (frozen on its carrier or shrunk): predicted (dynamics.occlusion)


@dataclass(slots=True)
class CorrectedBody:
    """One body as physkel publishes it: `joints` corrected and `raw` as received (NaN where missing),
    both (J, 3) float32 metres in layout order; `state` (J,) uint8 VALID / INFERRED_VALID / REPAIRED /
    HELD; `torque` (J,) float32 N m, the norm of the torque of the bone ending at each joint (0 where
    there is none); `track` (J,) uint8, the sensor's own tracking state, kept so that a recording can be
    re-processed exactly (None if unknown); `threshold` (J,) float32 N m, the online detector's torque
    threshold each joint was judged against in this frame, 0 where it was not judged (None if unknown:
    offline results); `orient` (J, 4) float32, the unit quaternion (x, y, z, w) of the bone ending at each
    joint in the sensor frame, y along the bone (dynamics.orientation; None if unknown); `cause` (J,) uint8
    CAUSE_* bits saying why a joint is REPAIRED or HELD (None if unknown); `q` (nq,) float32, the body
    model's configuration the online pipeline published (root position and quaternion, then one angle per
    revolute joint in the URDF's order; None while calibrating and offline). For joints outside the dynamic
    model (hand tips, thumbs) `torque` is the constraint residual instead: metres between the measured
    offset from the hand and the expected one. Once a body is calibrated the online pipeline publishes
    it `packed`: read-only arrays (views of one immutable block of bytes), copy one to change it; its
    `track` is the input frame's own state array, and the bodies published while it calibrates hold
    writable copies. Treat every published array as read-only."""
    id: int
    joints: np.ndarray
    raw: np.ndarray
    state: np.ndarray
    torque: np.ndarray
    track: np.ndarray | None = None
    threshold: np.ndarray | None = None
    orient: np.ndarray | None = None
    cause: np.ndarray | None = None
    q: np.ndarray | None = None
    # the bytes of a packed body (`packed`) and where its arrays lie in them (a PackedLayout), else None
    _packed: bytes | None = field(default=None, init=False, repr=False, compare=False)
    _layout: PackedLayout | None = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def packed(cls, body_id: int, data: bytes, track: np.ndarray | None, layout: PackedLayout) -> CorrectedBody:
        """A body whose arrays are parts of one immutable block of bytes `data`, laid out as `layout` says,
        each array made (a read-only view of the bytes) when first read. The online pipeline publishes its
        bodies so, with one copy of its output block per frame (`ndarray.tobytes`, about 0.1 us) instead of
        one array per field (a numpy array costs 0.15-0.25 us to make), and the protocol's encoder takes
        the bytes as they are (`blocks`)."""
        b = _new(_PackedInit)          # plain slot stores, then the class that unpacks on assignment
        b.id = body_id
        b.track = track
        b._packed = data
        b._layout = layout
        b.__class__ = _PackedBody
        return b

    def blocks(self) -> tuple[bytes, PackedLayout] | None:
        """(data, layout) if every array of this body except `track` is still the part of its bytes that
        `layout` says (a packed body none of whose arrays was assigned), else None."""
        return None if self._packed is None else (self._packed, self._layout)


_set, _new = object.__setattr__, object.__new__


class _PackedBody(CorrectedBody):
    """CorrectedBody.packed: a CorrectedBody whose arrays are made from its bytes on first access (read-only:
    the bytes are immutable; copy an array to change it). Assigning any attribute first makes all of them
    (the body then no longer depends on its bytes)."""

    __slots__ = ()

    def __getattr__(self, name: str):
        data = None if name in ("_packed", "_layout") else self._packed
        if data is None or name not in self._layout.parts:
            raise AttributeError(f"{CorrectedBody.__name__!r} object has no attribute {name!r}")
        shape, dtype, offset = self._layout.parts[name]
        a = np.ndarray(shape, dtype, data, offset)
        _set(self, name, a)
        return a

    def __setattr__(self, name: str, value) -> None:
        if getattr(self, "_packed", None) is not None:
            for part in self._layout.parts:
                getattr(self, part)
            _set(self, "_packed", None)
        _set(self, name, value)


class _PackedInit(CorrectedBody):
    """How CorrectedBody.packed builds a _PackedBody (the same slots, the class switched after): its fields
    stored by plain attribute stores, where _PackedBody's own __setattr__ (a Python call each) would
    cost about 0.2 us each."""

    __slots__ = ()


class PackedLayout:
    """Where a packed CorrectedBody's arrays lie in its bytes, for J joints and nq coordinates: float32
    raw (J, 3), joints (J, 3), torque (J,), threshold (J,), orient (J, 4) and q (nq,) in that order (raw
    first: the only one that may hold NaN, so the rest is one range to check), then uint8 state (J,) and
    cause (J,). `parts`: name -> (shape, dtype, byte offset); `spans`: name -> (first byte, end); `floats`
    the float32 count, `size` the bytes."""

    F32 = (("raw", 3), ("joints", 3), ("torque", 0), ("threshold", 0), ("orient", 4))

    def __init__(self, J: int, nq: int):
        self.J, self.nq = J, nq
        f4, u1 = np.dtype(np.float32), np.dtype(np.uint8)
        parts, start = {}, 0
        for name, width in self.F32:
            parts[name] = ((J, width) if width else (J,), f4, 4 * start)
            start += J * max(width, 1)
        parts["q"] = ((nq,), f4, 4 * start)
        self.floats = start + nq
        parts["state"] = ((J,), u1, 4 * self.floats)
        parts["cause"] = ((J,), u1, 4 * self.floats + J)
        self.size = 4 * self.floats + 2 * J
        self.parts = parts
        self.spans = {name: (offset, offset + int(np.prod(shape)) * dtype.itemsize)
                      for name, (shape, dtype, offset) in parts.items()}

    def views(self, block: np.ndarray) -> dict[str, np.ndarray]:
        """Every array of the layout as a (writable) view of `block`, a uint8 array of `size` bytes."""
        return {name: block[slice(*self.spans[name])].view(dtype).reshape(shape)
                for name, (shape, dtype, _) in self.parts.items()}


@dataclass(slots=True)
class CorrectedFrame:
    """What the service publishes per sensor frame (one protocol-v1 message)."""
    seq: int
    t: float
    layout: str
    sensor: str
    bodies: tuple[CorrectedBody, ...]
