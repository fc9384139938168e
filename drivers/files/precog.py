"""PRECOG dataset CSVs (D. Jardim 2016): Kinect v1 SDK 1.8 skeletons, 20 joints, camera space metres,
nominal 30 fps with no timestamps, so t = frame / 30.

Line 1 names the joints, ';'-separated, with SDK names (HipCenter, ShoulderLeft, ...) in the file's column
order: columns are mapped onto kinect_v1 by name, not position. Each further line holds 20 ';'-separated
`x y z` and a last field, the frame's action label (dropped: frames carry no label). There is no tracking
state: joints are TRACKED, except blank or all-zero ones, which become NaN and NOT_TRACKED.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from physkel.dynamics.frames import NOT_TRACKED, TRACKED, Recording
from physkel.dynamics.layouts import KINECT_V1

from .assemble import recording
from .scan import RecordingError, Text

FPS = 30.0
N_JOINTS = KINECT_V1.n_joints


def read_precog(path: str | Path) -> Recording:
    source = str(path)
    lines = Path(path).read_bytes().split(b"\n")
    while lines and not lines[-1].strip():
        lines.pop()
    names = [n.strip().decode("utf-8", "replace") for n in (lines[0] if lines else b"").split(b";")]
    unknown = [n for n in names if n not in KINECT_V1.names]
    if unknown or sorted(names) != sorted(KINECT_V1.names):
        found = f"unknown joint {unknown[0]!r}" if unknown else f"{len(names)} names {names[:3]}..."
        raise RecordingError(f"{source}: line 1: expected the {N_JOINTS} Kinect v1 joint names, "
                             f"found {found}")
    if len(lines) < 2:
        raise RecordingError(f"{source}: line 2: expected a frame after the joint names, found the end of file")
    fields = [line.split(b";") for line in lines[1:]]
    for k, row in enumerate(fields):
        if len(row) != N_JOINTS + 1:
            raise RecordingError(f"{source}: line {k + 2} (frame {k}): expected {N_JOINTS + 1} ';'-separated "
                                 f"fields ({N_JOINTS} joints and a label), found {len(row)}")

    def locate(i: int) -> str:
        return f"line {i // N_JOINTS + 2} (frame {i // N_JOINTS}, joint {names[i % N_JOINTS]})"

    text = Text(source, b"\n".join(b"\n".join(row[:N_JOINTS]) for row in fields), locate=locate)
    counts = np.zeros(len(fields) * N_JOINTS, np.int64)
    counts[:text.n_lines] = text.counts
    wrong = np.flatnonzero((counts != 3) & (counts != 0))
    if len(wrong):
        text.fail(int(wrong[0]), "3 numbers or a blank joint")
    xyz = np.zeros((len(counts), 3))
    xyz[counts == 3] = text.values.reshape(-1, 3)
    xyz = xyz.reshape(len(fields), N_JOINTS, 3)
    column = [names.index(n) for n in KINECT_V1.names]
    xyz = xyz[:, column]
    state = np.where((xyz == 0).all(axis=2), NOT_TRACKED, TRACKED).astype(np.uint8)
    return recording(KINECT_V1.name, source, np.arange(len(fields)) / FPS, xyz, state,
                     where=lambda k: f"line {k + 2} (frame {k})")
