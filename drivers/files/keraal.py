"""KERAAL dataset text files (Nguyen et al., IJCNN 2024; BSD-2-Clause): a Kinect v2 skeleton recording, and
the Vicon recording of the same exercise used as ground truth.

Kinect files (`*Kinect*.txt`): one frame per line, 25 joints x `x y z qx qy qz qw` (175 numbers), camera
space metres, the joints in Kinect v2 SDK JointType order (kinect_v2's), one body. The files carry no
timestamps and no tracking state: t = frame / 30 (the sensor's nominal rate); a joint whose position is
exactly (0, 0, 0), which the SDK writes for a joint it did not track, is NOT_TRACKED, every other TRACKED.
The orientations are read past (physkel works on positions; leaf joints have none, written as zeros).

Vicon files (`*Vicon*.txt`): one frame per line, 17 rigid-body targets x `x y z qx qy qz qw` (119
numbers), millimetres, nominal 60 Hz, no timestamps, in the order of VICON_TARGETS (the dataset's readme).
They are targets on body segments, not a skeleton, so `read_keraal_vicon` returns arrays for benchmarks
(benchmarks/paired.py) and `read_recording` refuses them with a line saying so. A target the system lost
(all seven numbers zero) is NaN.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from physkel.dynamics.frames import NOT_TRACKED, TRACKED, Recording
from physkel.dynamics.layouts import KINECT_V2

from .assemble import recording
from .scan import RecordingError, Text

KINECT_FPS = 30.0
VICON_FPS = 60.0
FIELDS = 7              # x y z qx qy qz qw per joint or target
N_JOINTS = KINECT_V2.n_joints
VICON_TARGETS = ("RightForearm", "LeftForearm", "RightArm", "LeftArm", "Chest", "RightThigh", "LeftThigh",
                 "RightShoulder", "LeftShoulder", "RightHand", "LeftHand", "RightFoot", "LeftFoot", "Hips", "Head",
                 "RightTibia", "LeftTibia")
MM = 0.001


@dataclass
class ViconRecording:
    """A KERAAL Vicon file: `t` (F,) seconds at the nominal rate, `positions` (F, 17, 3) metres and
    `quaternions` (F, 17, 4) as x y z w, NaN where a target was lost; `targets` names the 17 columns."""
    source: str
    t: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray
    targets: tuple[str, ...] = VICON_TARGETS


def numbers_on_first_line(path: str | Path) -> int:
    """How many blank-separated numbers the first line of `path` holds (0 if it holds anything else or
    cannot be read: the caller then reports an unknown format)."""
    try:
        with open(path, "rb") as f:
            first = f.readline(1 << 16).split()
    except OSError:
        return 0
    try:
        [float(x) for x in first]
    except ValueError:
        return 0
    return len(first)


def _rows(path: str | Path, width: int, what: str) -> tuple[str, np.ndarray]:
    source = str(path)
    text = Text(source, Path(path).read_bytes())
    if text.n_lines == 0:
        text.fail(0, f"a frame of {width} numbers ({what})")
    return source, text.rows(0, text.n_lines, width).reshape(text.n_lines, width // FIELDS, FIELDS)


def read_keraal(path: str | Path) -> Recording:
    """A KERAAL Kinect file as a kinect_v2 Recording (module docstring)."""
    source, rows = _rows(path, N_JOINTS * FIELDS, f"{N_JOINTS} Kinect v2 joints x x y z qx qy qz qw")
    xyz = rows[..., :3]
    state = np.where((xyz == 0).all(axis=2), NOT_TRACKED, TRACKED).astype(np.uint8)
    return recording(KINECT_V2.name, source, np.arange(len(rows)) / KINECT_FPS, xyz, state,
                     where=lambda k: f"line {k + 1}")


def read_keraal_vicon(path: str | Path) -> ViconRecording:
    """A KERAAL Vicon file (module docstring)."""
    n = len(VICON_TARGETS)
    source, rows = _rows(path, n * FIELDS, f"{n} Vicon targets x x y z qx qy qz qw, mm")
    lost = (rows == 0).all(axis=2)
    positions = rows[..., :3] * MM
    quaternions = rows[..., 3:].copy()
    positions[lost], quaternions[lost] = np.nan, np.nan
    if not len(rows):
        raise RecordingError(f"{source}: line 1: expected a frame, found end of file")
    return ViconRecording(source, np.arange(len(rows)) / VICON_FPS, positions, quaternions)
