"""NTU RGB+D `.skeleton` files: Kinect v2 SDK output, 25 joints in SDK order, camera space in metres
(x to the subject's right when facing the sensor, y up, z away from the sensor), 30 fps with no
timestamps, so t = frame / 30.

Line 1 holds the frame count; each frame a body count, then per body a line of 10 fields (bodyID, a
uint64, first), the joint count (25) and 25 lines of 12 numbers `x y z depthX depthY colorX colorY orientW
orientX orientY orientZ trackingState`. Bodies keep the file's bodyID and joints its trackingState;
NOT_TRACKED joints get NaN positions. Body counts vary per frame, so the walk visits only the count lines
(one step per body); the numbers are read in one compiled pass and every other line is checked at once.
"""
from __future__ import annotations

from bisect import bisect_left, bisect_right
from pathlib import Path

import numpy as np

from physkel.dynamics.frames import NOT_TRACKED, Body, Frame, Recording

from .assemble import drop_collapsed, invalid_state
from .scan import RecordingError, Text

FPS = 30.0
N_JOINTS = 25
INFO_WIDTH, JOINT_WIDTH = 10, 12
XYZ_STATE = np.array([0, 1, 2, 11])


def read_ntu(path: str | Path) -> Recording:
    source, data = str(path), Path(path).read_bytes()
    frame_at, body_at = [], []  # line of each frame's body count, of each body's info line

    def locate(i: int) -> str:
        f = bisect_right(frame_at, i) - 1
        if f < 0:
            return f"line {i + 1}"
        where = f"frame {f}"
        k = bisect_right(body_at, i) - 1
        if k >= 0 and body_at[k] > frame_at[f]:
            where += f", body {k - bisect_left(body_at, frame_at[f])}"
            if i >= body_at[k] + 2:
                where += f", joint {i - body_at[k] - 2}"
        return f"line {i + 1} ({where})"

    text = Text(source, data, locate=locate)

    def check_bodies(before: int) -> None:
        """Fail on the first info or joint line before line `before` that has the wrong count."""
        info = np.asarray(body_at, dtype=np.int64)
        lines = np.concatenate([info, (info[:, None] + 2 + np.arange(N_JOINTS)).ravel()])
        width = np.repeat([INFO_WIDTH, JOINT_WIDTH], [len(info), len(info) * N_JOINTS])
        counts = np.append(text.counts, -1)  # index n_lines: past the end of the file
        wrong = np.flatnonzero((counts[np.minimum(lines, text.n_lines)] != width) & (lines < before))
        if len(wrong):
            k = wrong[np.argmin(lines[wrong])]
            text.fail(int(lines[k]), f"{width[k]} numbers")

    i = 1
    try:
        n_frames = text.integer(0, "the frame count")
        if n_frames == 0:
            text.fail(0, "a frame count of at least 1", "0")
        per_frame = []
        for _ in range(n_frames):
            frame_at.append(i)
            n_bodies = text.integer(i, "a body count")
            for _ in range(n_bodies):
                body_at.append(i + 1)
                if text.integer(i + 2, "the joint count") != N_JOINTS:
                    text.fail(i + 2, f"{N_JOINTS} joints", text.line(i + 2))
                i += 2 + N_JOINTS
            per_frame.append(n_bodies)
            i += 1
        text.end(i)
    except RecordingError:
        check_bodies(before=text.failed_at)
        raise
    check_bodies(before=text.n_lines + 1)

    ids = []
    for k in body_at:
        token = data[text.starts[k]:text.starts[k + 1]].split(None, 1)[0]
        if not token.isdigit() or int(token) >= 2 ** 64:
            text.fail(k, "a uint64 bodyID", repr(token.decode()))
        ids.append(int(token))
    lines = np.asarray(body_at, dtype=np.int64)[:, None] + 2 + np.arange(N_JOINTS)
    block = text.values[text.offsets[lines][..., None] + XYZ_STATE]
    bad = invalid_state(block[..., 3])
    if bad >= 0:
        text.fail(int(lines.flat[bad]), "a tracking state 0, 1 or 2", repr(block[..., 3].flat[bad].item()))
    state = block[..., 3].astype(np.uint8)
    positions = block[..., :3].copy()  # C-contiguous per body, as kernels expect
    if len(body_at):
        drop_collapsed(source, positions, state, lambda k: locate(body_at[k]))
    positions[state == NOT_TRACKED] = np.nan
    bodies = [Body(k, p, s) for k, p, s in zip(ids, positions, state)]
    frames, b = [], 0
    for f, n in enumerate(per_frame):
        frames.append(Frame(f / FPS, tuple(bodies[b:b + n])))
        b += n
    return Recording("kinect_v2", source, frames)
