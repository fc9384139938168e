"""Skeletons from images, for sensors without a skeleton of their own: a Kinect v1 through libfreenect
(colour + registered depth), a webcam, or a video file / image / folder of images (`sources`), tracked by
MediaPipe's pose model (`tracker`) and mapped onto the kinect_v2 layout in metres (`skeleton`).

MediaPipe is an optional dependency: `pip install 'physkel[vision]'`. `require_mediapipe()` says so in one
line when it is missing."""
from __future__ import annotations

import importlib
import os

EXTRA = "pip install 'physkel[vision]'"


class VisionUnavailable(LookupError):
    """The optional vision dependencies (mediapipe, OpenCV) are not installed."""


def require_mediapipe():
    """The mediapipe module, or VisionUnavailable naming the extra to install."""
    try:
        return importlib.import_module("mediapipe")
    except ImportError as e:
        raise VisionUnavailable(f"the image skeleton tracker needs mediapipe ({e}): {EXTRA}") from None


def require_cv2():
    """The cv2 module (OpenCV, which the vision extra brings), or VisionUnavailable. OpenCV's own warnings
    (printed to stderr, where the daemon logs JSON lines) are limited to errors unless OPENCV_LOG_LEVEL says
    otherwise; our messages say what failed."""
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    try:
        return importlib.import_module("cv2")
    except ImportError as e:
        raise VisionUnavailable(f"reading webcams and videos needs OpenCV ({e}): {EXTRA}") from None
