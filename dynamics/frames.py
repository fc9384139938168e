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
    offset from the hand and the expected one."""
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
    # (float32 block, uint8 block, where) of a packed body (`packed`), else None
    _packed: tuple | None = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def packed(cls, body_id: int, f32: np.ndarray, u8: np.ndarray, track: np.ndarray | None,
               where: PackedLayout) -> CorrectedBody:
        """A body whose arrays are parts of two blocks, f32 (float32) and u8 (uint8), laid out as `where`
        says, each array made (a view of its block) when first read. The online pipeline publishes its
        bodies so, with one copy per block and frame instead of one per array (a numpy array costs about
        150 ns to make), and the protocol's encoder takes the blocks' bytes as they are (`blocks`)."""
        b = _PackedInit(body_id, track, (f32, u8, where))
        b.__class__ = _PackedBody
        return b

    def blocks(self) -> tuple[np.ndarray, np.ndarray, PackedLayout] | None:
        """(f32, u8, where) if every array of this body except `track` is still the part of its block
        that `where` says (a packed body none of whose arrays was assigned), else None."""
        return self._packed


_set = object.__setattr__


class _PackedBody(CorrectedBody):
    """CorrectedBody.packed: a CorrectedBody whose arrays are made from its blocks on first access.
    Assigning any attribute first makes all of them (the body then no longer depends on its blocks)."""

    __slots__ = ()

    def __getattr__(self, name: str):
        packed = None if name == "_packed" else self._packed
        if packed is None or name not in packed[2].parts:
            raise AttributeError(f"{CorrectedBody.__name__!r} object has no attribute {name!r}")
        k, start, stop, shape = packed[2].parts[name]
        a = packed[k][start:stop].reshape(shape)
        _set(self, name, a)
        return a

    def __setattr__(self, name: str, value) -> None:
        packed = getattr(self, "_packed", None)
        if packed is not None:
            for part in packed[2].parts:
                getattr(self, part)
            _set(self, "_packed", None)
        _set(self, name, value)


class _PackedInit(CorrectedBody):
    """How CorrectedBody.packed builds a _PackedBody (the same slots, the class switched after): its
    fields stored by plain attribute stores, where _PackedBody's own __setattr__ (or object.__setattr__, a
    call each) made it about 0.9 us instead of 0.4 (loaded machine)."""

    __slots__ = ()

    def __init__(self, body_id: int, track, packed: tuple):
        self.id = body_id
        self.track = track
        self._packed = packed


class PackedLayout:
    """Where a packed CorrectedBody's arrays lie in its two blocks, for J joints and nq coordinates: the
    float32 block holds raw (J, 3), joints (J, 3), torque (J,), threshold (J,), orient (J, 4) and q (nq,)
    in that order (raw first: the only one that may hold NaN, so the rest is one range to check); the
    uint8 block state (J,), then cause (J,)."""

    F32 = (("raw", 3), ("joints", 3), ("torque", 0), ("threshold", 0), ("orient", 4))

    def __init__(self, J: int, nq: int):
        self.J, self.nq = J, nq
        parts, start = {}, 0
        for name, width in self.F32:
            size = J * max(width, 1)
            parts[name] = (0, start, start + size, (J, width) if width else (J,))
            start += size
        parts["q"] = (0, start, start + nq, (nq,))
        self.n32 = start + nq
        parts["state"] = (1, 0, J, (J,))
        parts["cause"] = (1, J, 2 * J, (J,))
        self.n8 = 2 * J
        self.parts = parts

    def views(self, f32: np.ndarray, u8: np.ndarray) -> dict[str, np.ndarray]:
        """Every array of the layout as a view of the blocks f32 and u8."""
        return {name: (f32, u8)[k][a:b].reshape(shape) for name, (k, a, b, shape) in self.parts.items()}


@dataclass(slots=True)
class CorrectedFrame:
    """What the service publishes per sensor frame (one protocol-v1 message)."""
    seq: int
    t: float
    layout: str
    sensor: str
    bodies: tuple[CorrectedBody, ...]
