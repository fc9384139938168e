"""BVH motion capture (the CMU database as converted to BVH) mapped onto a Kinect layout, in metres, 30 Hz.

Parsing: HIERARCHY (ROOT / JOINT with OFFSET and CHANNELS in any order, End Site), then MOTION with
`Frames:`, `Frame Time:` and one line of channel values per frame. Forward kinematics runs on all frames at
once: a joint's local rotation is the product of its rotation channels in the order listed (R = R1 R2 R3,
degrees), its position is the parent's plus the parent's rotation applied to its OFFSET, whose components
are replaced by the joint's position channels where it has them (the root's). Axes are the file's, which
for the CMU conversions is Y up and right-handed, the same handedness as Kinect camera space.

Kinect joints come from a table per naming scheme; the scheme is the first whose joints the file has:
- cmu_cgspeed (cgspeed's 3dsMax-friendly BVH: LeftHip = femur, LeftShoulder = humerus, LeftCollar),
- cmu_fairmotion (ASF-like names: LeftUpLeg, LeftArm = humerus, LeftShoulder = clavicle),
- daz (Daz/Poser names: hip, abdomen, chest, lShldr, lThigh, fingers lThumb1..lPinky2).
SpineBase is the root; shoulders are the upper-arm joints, not the clavicles; Neck is the middle of the
upper neck bone, Head the middle of the head bone (Daz: between the eyes); HandLeft/Right a point on the
hand (the CMU finger joint, Daz halfway from wrist to middle knuckle), HandTip the middle-finger tip and
Thumb the thumb tip (NaN + NOT_TRACKED where the file lacks those finger joints); FootLeft/Right the toe
base (Daz: the foot's End Site). For kinect_v1, HipCenter, Spine and ShoulderCenter are SpineBase,
SpineMid and SpineShoulder.

Units (`units` = metres per file unit) default by where the file is and what it is: a folder named
*beemsoft* holds Daz values / 128 (1.28); other Daz-named files are centimetres (0.01); CMU-named files
whose name starts with `scaled_` are metres (1.0); other CMU-named files are CMU units (0.05644 m).
Resampling: t = k / 30; when the file's rate is a whole multiple of 30 Hz (CMU: 120 Hz) every n-th frame is
kept, otherwise positions are interpolated linearly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from physkel.dynamics.frames import NOT_TRACKED, TRACKED, Recording
from physkel.dynamics.layouts import KINECT_V1, KINECT_V2, get_layout

from .assemble import recording
from .scan import RecordingError, Text

FPS = 30.0
CMU_UNIT = 0.05644  # metres per CMU unit (mocap.cs.cmu.edu FAQ)
AXES = {"X": 0, "Y": 1, "Z": 2}
V2_OF_V1 = {"HipCenter": "SpineBase", "Spine": "SpineMid", "ShoulderCenter": "SpineShoulder"}
MAX_JOINTS = 1024               # joints and End Sites (CMU conversions have 31-100)
MIN_FRAME_TIME, MAX_FRAME_TIME = 1e-4, 1.0   # s: 10 kHz to 1 Hz
OPTIONAL = {"HandTipLeft", "ThumbLeft", "HandTipRight", "ThumbRight"}  # NaN + NOT_TRACKED if not in the file


def _scheme(middle: dict, sided: dict) -> dict:
    """Kinect v2 name -> BVH joint, 'joint/end' (its End Site) or a pair (their midpoint); `sided` keys are
    Kinect parts (Shoulder -> ShoulderLeft, ShoulderRight), values templates in {Left}, {L} and {l}."""
    table = dict(middle)
    for side in ("Left", "Right"):
        words = {"Left": side, "L": side[0], "l": side[0].lower()}
        for part, spec in sided.items():
            table[part + side] = (spec.format(**words) if isinstance(spec, str)
                                  else tuple(s.format(**words) for s in spec))
    return table


SCHEMES = {
    "cmu_cgspeed": _scheme(
        {"SpineBase": "Hips", "SpineMid": "Chest2", "SpineShoulder": "Neck", "Neck": ("Neck", "Head"),
         "Head": ("Head", "Head/end")},
        {"Shoulder": "{Left}Shoulder", "Elbow": "{Left}Elbow", "Wrist": "{Left}Wrist", "Hand": "{L}Fingers",
         "HandTip": "{L}Fingers/end", "Thumb": "{L}Thumb/end", "Hip": "{Left}Hip", "Knee": "{Left}Knee",
         "Ankle": "{Left}Ankle", "Foot": "{Left}Toe"}),
    "cmu_fairmotion": _scheme(
        {"SpineBase": "Hips", "SpineMid": "Spine1", "SpineShoulder": "Neck1", "Neck": ("Neck1", "Head"),
         "Head": ("Head", "Head/end")},
        {"Shoulder": "{Left}Arm", "Elbow": "{Left}ForeArm", "Wrist": "{Left}Hand", "Hand": "{L}Fingers",
         "HandTip": "{L}Fingers/end", "Thumb": "{L}Thumb/end", "Hip": "{Left}UpLeg", "Knee": "{Left}Leg",
         "Ankle": "{Left}Foot", "Foot": "{Left}ToeBase"}),
    "daz": _scheme(
        {"SpineBase": "hip", "SpineMid": "chest", "SpineShoulder": "neck", "Neck": ("neck", "head"),
         "Head": ("leftEye", "rightEye")},
        {"Shoulder": "{l}Shldr", "Elbow": "{l}ForeArm", "Wrist": "{l}Hand", "Hand": ("{l}Hand", "{l}Mid1"),
         "HandTip": "{l}Mid2/end", "Thumb": "{l}Thumb2/end", "Hip": "{l}Thigh", "Knee": "{l}Shin",
         "Ankle": "{l}Foot", "Foot": "{l}Foot/end"}),
}


@dataclass
class _Skeleton:
    """The HIERARCHY: joints in file order (End Sites named 'parent/end'), parents, offsets, and for each
    joint its channels as (column in a MOTION line, 'position' or 'rotation', axis 0-2)."""
    names: list[str] = field(default_factory=list)
    parents: list[int] = field(default_factory=list)
    offsets: list[list[float]] = field(default_factory=list)
    channels: list[list[tuple[int, str, int]]] = field(default_factory=list)
    width: int = 0


def _parse_header(source: str, header: list[str]) -> tuple[_Skeleton, int, float]:
    """Skeleton, frame count and frame time from the lines up to `Frame Time:`."""
    tokens = [(tok, n) for n, line in enumerate(header, 1) for tok in line.split()]
    pos = 0
    sk = _Skeleton()

    def fail(what: str):
        found = repr(tokens[pos][0]) if pos < len(tokens) else "end of file"
        line = tokens[min(pos, len(tokens) - 1)][1] if tokens else 1
        raise RecordingError(f"{source}: line {line}: expected {what}, found {found}")

    def peek() -> str:
        return tokens[pos][0] if pos < len(tokens) else ""

    def take(expected: str | None = None, what: str = "") -> str:
        nonlocal pos
        if pos >= len(tokens) or (expected is not None and peek().lower() != expected.lower()):
            fail(what or repr(expected))
        pos += 1
        return tokens[pos - 1][0]

    def number(what: str, cast=float):
        try:
            value = cast(peek())
        except ValueError:
            fail(what)
        if not math.isfinite(value):
            fail(what)
        take()
        return value

    def joint(name: str, parent: int, end: bool) -> None:
        """Read a joint's '{', OFFSET and CHANNELS (an End Site's '{ OFFSET }'); its children follow."""
        nonlocal pos
        if len(sk.names) >= MAX_JOINTS:
            raise RecordingError(f"{source}: line {tokens[pos - 1][1]}: expected at most {MAX_JOINTS} joints and "
                                 f"End Sites, found more (joint {name!r})")
        index = len(sk.names)
        sk.names.append(name)
        sk.parents.append(parent)
        sk.channels.append([])
        take("{")
        take("OFFSET")
        sk.offsets.append([number("an OFFSET number") for _ in range(3)])
        if end:
            take("}")
            return
        take("CHANNELS")
        count = number("a channel count", int)
        if not 0 <= count <= 6:
            pos -= 1
            fail("a channel count of 0 to 6")
        for _ in range(count):
            axis, kind = peek()[:1].upper(), peek()[1:].lower()
            if axis not in AXES or kind not in ("position", "rotation"):
                fail("a channel like Xposition or Zrotation")
            take()
            sk.channels[index].append((sk.width, kind, AXES[axis]))
            sk.width += 1
        open_joints.append(index)

    take("HIERARCHY")
    take("ROOT")
    open_joints: list[int] = []     # joints whose '}' is still to come (a stack: nesting has no depth limit)
    joint(take(None, "the root's name"), -1, False)
    while open_joints:
        current = open_joints[-1]
        if peek() == "}":
            take()
            open_joints.pop()
        elif peek().upper() == "JOINT":
            take()
            joint(take(None, "a joint name"), current, False)
        elif peek().lower() == "end":
            take()
            take("Site")
            joint(f"{sk.names[current]}/end", current, True)
        else:
            fail("JOINT, End Site or }")
    take("MOTION")
    take("Frames:")
    n_frames = number("the frame count", int)
    take("Frame")
    take("Time:")
    frame_time = number("the frame time")
    if not MIN_FRAME_TIME <= frame_time <= MAX_FRAME_TIME:
        pos -= 1
        fail(f"a frame time of {MIN_FRAME_TIME} to {MAX_FRAME_TIME} s")
    if n_frames < 1:
        pos -= 4
        fail("at least 1 frame")
    return sk, n_frames, frame_time


def _axis_rotations(axis: int, degrees: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations by `degrees` (F,) about axis 0, 1 or 2."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    j, k = (axis + 1) % 3, (axis + 2) % 3
    r = np.zeros((len(a), 3, 3))
    r[:, axis, axis] = 1.0
    r[:, j, j], r[:, k, k], r[:, j, k], r[:, k, j] = c, c, -s, s
    return r


def _forward_kinematics(sk: _Skeleton, motion: np.ndarray) -> np.ndarray:
    """World positions (F, joints, 3) in file units of every joint for `motion` (F, channels); absurd
    values may overflow to inf, which `recording` then refuses."""
    with np.errstate(all="ignore"):
        return _chain(sk, motion)


def _chain(sk: _Skeleton, motion: np.ndarray) -> np.ndarray:
    n = len(motion)
    positions = np.empty((n, len(sk.names), 3))
    rotations = np.empty((n, len(sk.names), 3, 3))
    for j, parent in enumerate(sk.parents):
        local_t = np.tile(np.asarray(sk.offsets[j], dtype=np.float64), (n, 1))
        local_r = np.broadcast_to(np.eye(3), (n, 3, 3))
        for column, kind, axis in sk.channels[j]:
            if kind == "position":
                local_t[:, axis] = motion[:, column]
            else:
                local_r = local_r @ _axis_rotations(axis, motion[:, column])
        if parent < 0:
            positions[:, j], rotations[:, j] = local_t, local_r
        else:
            positions[:, j] = positions[:, parent] + (rotations[:, parent] @ local_t[..., None])[..., 0]
            rotations[:, j] = rotations[:, parent] @ local_r
    return positions


MAX_JOINT_SPEED = 15.0   # m/s: faster than any human joint moves (a kick's foot reaches about 10)


def _without_bind_pose(sk: _Skeleton, values: np.ndarray, metres_per_second: float) -> np.ndarray:
    """Drop the lead-in from the bind (T-) pose that the Daz and fairmotion conversions put before the
    motion: leading frames from which some joint would have to move faster than MAX_JOINT_SPEED."""
    if len(values) < 2:
        return values
    head = _forward_kinematics(sk, values[:min(len(values), 60)])
    speed = np.linalg.norm(np.diff(head, axis=0), axis=2).max(axis=1) * metres_per_second
    fast = speed > MAX_JOINT_SPEED
    start = int(np.argmin(fast)) + 1 if fast[0] else 0
    return values[start:] if start < len(values) - 1 else values


def default_units(path: str | Path, scheme: str) -> float:
    """Metres per file unit when the caller gives none (the rule in the module docstring)."""
    path = Path(path)
    if any("beemsoft" in part.lower() for part in path.parent.parts):
        return 1.28
    if scheme == "daz":
        return 0.01
    return 1.0 if path.name.startswith("scaled_") else CMU_UNIT


def _parts(spec: str | tuple[str, ...]) -> tuple[str, ...]:
    return (spec,) if isinstance(spec, str) else spec


def _scheme_of(sk: _Skeleton) -> str | None:
    """The first naming scheme whose joints (fingers aside) the skeleton has."""
    for name, table in SCHEMES.items():
        if all(p in sk.names for k, spec in table.items() if k not in OPTIONAL for p in _parts(spec)):
            return name
    return None


def read_bvh(path: str | Path, *, units: float | None = None, layout: str = "kinect_v2") -> Recording:
    """The clip at 30 Hz in `layout` (kinect_v2 or kinect_v1), metres; `units` = metres per file unit."""
    source, data = str(path), Path(path).read_bytes()
    target = get_layout(layout)
    if target not in (KINECT_V2, KINECT_V1):
        raise ValueError(f"BVH maps onto kinect_v2 or kinect_v1, not {layout!r}")
    header, end = [], 0
    while end < len(data):
        stop = data.find(b"\n", end)
        line, end = data[end:len(data) if stop < 0 else stop], len(data) if stop < 0 else stop + 1
        header.append(line.decode("utf-8", "replace"))
        if line.split()[:2] == [b"Frame", b"Time:"]:
            break
    sk, n_frames, frame_time = _parse_header(source, header)
    first = len(header) + 1
    motion = Text(source, data[end:], first_line=first, locate=lambda i: f"line {first + i} (frame {i})")
    values = motion.rows(0, n_frames, sk.width)
    motion.end(n_frames)
    scheme = _scheme_of(sk)
    if scheme is None:
        raise RecordingError(f"{source}: line 2: expected the joints of a known naming scheme ("
                             f"{', '.join(SCHEMES)}), found root {sk.names[0]!r} with {len(sk.names)} joints")
    scale = default_units(path, scheme) if units is None else units
    values = _without_bind_pose(sk, values, default_units(path, scheme) / frame_time)
    n_frames = len(values)

    step = (1.0 / FPS) / frame_time
    if abs(step - round(step)) < 1e-3 and round(step) >= 1:
        world = _forward_kinematics(sk, values[::round(step)])
    else:
        at = np.arange(int((n_frames - 1) * frame_time * FPS + 1e-9) + 1) / FPS / frame_time
        world = _forward_kinematics(sk, values)
        world = np.stack([np.interp(at, np.arange(n_frames), c) for c in world.reshape(n_frames, -1).T],
                         axis=1).reshape(len(at), -1, 3)

    table = SCHEMES[scheme]
    positions = np.full((len(world), target.n_joints, 3), np.nan)
    state = np.full((len(world), target.n_joints), NOT_TRACKED, np.uint8)
    for k, name in enumerate(target.names):
        parts = _parts(table[V2_OF_V1.get(name, name)])
        if all(p in sk.names for p in parts):
            positions[:, k] = np.mean([world[:, sk.names.index(p)] for p in parts], axis=0) * scale
            state[:, k] = TRACKED
    return recording(target.name, source, np.arange(len(world)) / FPS, positions, state)
