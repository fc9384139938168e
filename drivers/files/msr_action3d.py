"""MSR Action3D `*_skeleton3D.txt` (Li, Zhang, Liu 2010; the "Real3D" skeletons): 20 joints per frame,
one `x y z c` row each, 15 fps with no timestamps, so t = frame / 15.

What the files hold (checked on the data, not documented with it):
- Units and axes: already metres in the Kinect SDK convention: y up, z the distance from the sensor
  (2.3-2.8 m), x towards the subject's right as they face the sensor; head-to-foot about 1.7 m. The
  screen-space twin `*_skeleton.txt` is the other one: u, v in 320x240 depth-image pixels (focal length
  about 286 px) and depth in 4 mm steps (= z * 250); this reader does not read it.
- Joint order: not the SDK's but the dataset's own (the one usually quoted for MSR Action3D):
  ShoulderLeft, ShoulderRight, ShoulderCenter, Spine, HipLeft, HipRight, HipCenter, ElbowLeft, ElbowRight,
  WristLeft, WristRight, HandLeft, HandRight, KneeLeft, KneeRight, AnkleLeft, AnkleRight, FootLeft,
  FootRight, Head. Left and right follow from the data: subjects used their right arm or leg for one-limb
  actions, and in a01 (high arm wave), a05 (forward punch) and a14 (forward kick) the moving limb is the
  larger-x one; the rows are remapped into kinect_v1 (SDK) order.
- c is a confidence in [0, 1], 0 for about a quarter of the joints: c == 0 -> INFERRED (position kept),
  otherwise TRACKED.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from physkel.dynamics.frames import INFERRED, TRACKED, Recording
from physkel.dynamics.layouts import KINECT_V1

from .assemble import recording
from .scan import Text

FPS = 15.0
FILE_ORDER = ("ShoulderLeft", "ShoulderRight", "ShoulderCenter", "Spine", "HipLeft", "HipRight", "HipCenter",
              "ElbowLeft", "ElbowRight", "WristLeft", "WristRight", "HandLeft", "HandRight", "KneeLeft",
              "KneeRight", "AnkleLeft", "AnkleRight", "FootLeft", "FootRight", "Head")
ROW_OF = np.array([FILE_ORDER.index(n) for n in KINECT_V1.names])  # kinect_v1 joint k is file row ROW_OF[k]
N_JOINTS = len(FILE_ORDER)


def read_msr_action3d(path: str | Path) -> Recording:
    source = str(path)
    text = Text(source, Path(path).read_bytes(),
                locate=lambda i: f"line {i + 1} (frame {i // N_JOINTS}, joint {FILE_ORDER[i % N_JOINTS]})")
    n_frames = -(-text.n_lines // N_JOINTS)
    if n_frames == 0:
        text.fail(0, "a frame")
    rows = text.rows(0, n_frames * N_JOINTS, 4).reshape(n_frames, N_JOINTS, 4)[:, ROW_OF]
    c = rows[..., 3]
    outside = np.flatnonzero((c < 0) | (c > 1))
    if len(outside):
        frame, k = divmod(int(outside[0]), N_JOINTS)
        text.fail(frame * N_JOINTS + int(ROW_OF[k]), "a confidence in [0, 1]",
                  repr(c.flat[outside[0]].item()))
    state = np.where(c == 0, INFERRED, TRACKED).astype(np.uint8)
    return recording(KINECT_V1.name, source, np.arange(n_frames) / FPS, rows[..., :3], state,
                     where=lambda k: f"line {k * N_JOINTS + 1} (frame {k})")
