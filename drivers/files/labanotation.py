"""Microsoft LabanotationSuite Kinect v2 captures (`.csv`): one frame per line, a timestamp in 100 ns
ticks then 25 x `x,y,z,trackingState` in Kinect v2 SDK joint order and camera space metres, a trailing
comma. One body. The sensor runs at ~30.3 fps and drops frames (gaps of 2 frame periods occur), so t is the
real timestamp in seconds from the first frame, and must increase, by at most an hour per frame;
NOT_TRACKED joints get NaN positions.
"""
from __future__ import annotations

from pathlib import Path

from physkel.dynamics.frames import Recording

from .assemble import MAX_GAP, invalid_state, recording
from .scan import Text

TICK = 1e-7  # seconds per timestamp tick
N_JOINTS = 25


def read_labanotation(path: str | Path) -> Recording:
    source = str(path)
    text = Text(source, Path(path).read_bytes(), sep=b",")
    if text.n_lines == 0:
        text.fail(0, "a frame")
    rows = text.rows(0, text.n_lines, 1 + 4 * N_JOINTS)
    t = (rows[:, 0] - rows[0, 0]) * TICK
    back = (t[1:] <= t[:-1]).nonzero()[0]
    if len(back):
        text.fail(int(back[0]) + 1, "a timestamp after the previous one", f"{rows[back[0] + 1, 0]:.0f}")
    jump = (t[1:] - t[:-1] > MAX_GAP).nonzero()[0]
    if len(jump):
        k = int(jump[0]) + 1
        text.fail(k, f"a timestamp at most {MAX_GAP:.0f} s after the previous one",
                  f"{rows[k, 0]:.0f}, {t[k] - t[k - 1]:.3g} s later")
    joints = rows[:, 1:].reshape(-1, N_JOINTS, 4)
    bad = invalid_state(joints[..., 3])
    if bad >= 0:
        text.fail(bad // N_JOINTS, "a tracking state 0, 1 or 2", repr(joints[..., 3].flat[bad].item()))
    return recording("kinect_v2", source, t, joints[..., :3], joints[..., 3].astype("uint8"),
                     where=lambda k: f"line {k + 1}")
