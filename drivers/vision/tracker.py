"""A skeleton tracker on colour images (+ registered depth when there is one): MediaPipe's Pose solution
(BlazePose GHUM, the "full" landmark model and the person detector that ship inside the mediapipe 0.10.14
wheel: nothing is downloaded), its 33 landmarks lifted to metres and mapped onto the kinect_v2 layout by
`skeleton` (the axes, the derived joints and the lifting are documented there).

Why MediaPipe's own Pose API rather than its .tflite files run by ai-edge-litert: the models are the same
and only reachable by installing the mediapipe wheel, with all its dependencies, so running them
ourselves would add ai-edge-litert (56 MB installed) to the same footprint, and leave us the person detector's anchor
decoding, the rotated region of interest and the landmark-to-region tracking, which MediaPipe's graph
already does. Its whole graph costs 1.13-1.25 x one pass of the bare landmark network through ai-edge-litert,
timed alternately on the same core (benchmarks/tracker.py): little to win back.

Tracking state per joint from the landmarks' visibility (the weakest landmark a joint is made of):
>= TRACKED_VISIBILITY TRACKED, >= INFERRED_VISIBILITY INFERRED, else NOT_TRACKED; a joint whose depth
had to be predicted (depth given but not found near it) is at most INFERRED. MediaPipe follows one person
(the most prominent); that body keeps its id while it stays tracked frame after frame, and a person found
again after a frame without anyone gets a new id.
"""
from __future__ import annotations

import os
import sys
import warnings
from contextlib import contextmanager

import numpy as np

from physkel.dynamics.frames import INFERRED, NOT_TRACKED, TRACKED, Body
from physkel.drivers.vision import require_mediapipe
from physkel.drivers.vision.skeleton import MP_TO_KINECT, N_LANDMARKS, WINDOW, lift_depth, lift_prior, to_kinect

# protobuf 4 warns on every MediaPipe result about an API MediaPipe 0.10.14 still uses: not ours to act on.
warnings.filterwarnings("ignore", message=r"SymbolDatabase\.GetPrototype\(\) is deprecated", category=UserWarning)

TRACKED_VISIBILITY = 0.5
INFERRED_VISIBILITY = 0.1
DEFAULT_HEIGHT = 1.70       # m, the stature prior used without depth
DEFAULT_HFOV = 60.0         # degrees: a webcam's or a video's horizontal field of view when nothing says


def intrinsics_for(width: int, height: int, hfov_deg: float = DEFAULT_HFOV) -> np.ndarray:
    """(fx, fy, cx, cy) of an undistorted camera with square pixels and horizontal field of view hfov."""
    f = 0.5 * width / np.tan(np.radians(hfov_deg) / 2)
    return np.array([f, f, (width - 1) / 2, (height - 1) / 2])


@contextmanager
def _native_stderr_silenced():
    """MediaPipe's C++ start-up chatter (the TFLite delegate, absl warnings) goes straight to fd 2, where the
    daemon writes its JSON-lines log: hold fd 2 on /dev/null while the graph starts."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


class PoseTracker:
    """`track(rgb, intrinsics, depth=None) -> tuple[Body, ...]` (zero or one kinect_v2 body) for each
    image in turn. `static=True` treats every image as unrelated (photographs); else consecutive images
    are tracked (video, cameras). `height` is the stature prior (m) used when there is no depth."""

    def __init__(self, static: bool = False, height: float = DEFAULT_HEIGHT):
        mp = require_mediapipe()
        with _native_stderr_silenced():
            self._pose = mp.solutions.pose.Pose(static_image_mode=static, model_complexity=1,
                                                smooth_landmarks=True, enable_segmentation=False,
                                                min_detection_confidence=0.5, min_tracking_confidence=0.5)
            self._pose.process(np.zeros((64, 64, 3), np.uint8))      # the models load on the first image
        self.height = float(height)
        self._px = np.zeros((N_LANDMARKS, 2))
        self._world = np.zeros((N_LANDMARKS, 3))
        self._vis = np.zeros(N_LANDMARKS)
        self._cam = np.zeros((N_LANDMARKS, 3))
        self._measured = np.zeros(N_LANDMARKS, dtype=np.bool_)
        self._buf = np.zeros(4 * (2 * WINDOW + 1) ** 2)
        self._contrib = MP_TO_KINECT != 0.0          # (25, 33) which landmarks each joint is made of
        self._next_id, self._id = 1, None

    def close(self) -> None:
        self._pose.close()

    def track(self, rgb: np.ndarray, intrinsics, depth: np.ndarray | None = None) -> tuple[Body, ...]:
        """rgb (H, W, 3) uint8 in RGB order; intrinsics (fx, fy, cx, cy) of that image; depth (H, W)
        uint16 mm registered to it (0 = none) or None."""
        result = self._pose.process(rgb)
        if result.pose_landmarks is None or result.pose_world_landmarks is None:
            self._id = None
            return ()
        h, w = rgb.shape[:2]
        px, world, vis = self._px, self._world, self._vis
        for i, (lm, wl) in enumerate(zip(result.pose_landmarks.landmark, result.pose_world_landmarks.landmark)):
            px[i, 0], px[i, 1], vis[i] = lm.x * w, lm.y * h, lm.visibility
            world[i, 0], world[i, 1], world[i, 2] = wl.x, wl.y, wl.z
        intr = np.asarray(intrinsics, dtype=np.float64)
        self._measured[:] = True
        lifted = depth is not None and lift_depth(px, world, depth, intr, self._cam, self._measured, self._buf)
        if not lifted:
            self._measured[:] = depth is None
            if not lift_prior(px, world, vis, intr, self.height, self._cam):
                self._id = None
                return ()
        positions = np.empty((25, 3))
        to_kinect(self._cam, MP_TO_KINECT, positions)
        weakest = np.where(self._contrib, vis[None, :], np.inf).min(axis=1)
        all_measured = ~(self._contrib & ~self._measured[None, :]).any(axis=1)
        state = np.where(weakest >= TRACKED_VISIBILITY, TRACKED,
                         np.where(weakest >= INFERRED_VISIBILITY, INFERRED, NOT_TRACKED)).astype(np.uint8)
        state[(state == TRACKED) & ~all_measured] = INFERRED
        if self._id is None:
            self._id, self._next_id = self._next_id, self._next_id + 1
        return (Body(self._id, positions, state),)
