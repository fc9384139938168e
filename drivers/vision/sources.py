"""Image sources tracked into kinect_v2 skeletons, with the daemon's source interface (`.layout`,
`.sensor`, `.frames()` yielding Frame, `.stop()` from any thread; `.ends` True for sources that finish):

- `freenect[:INDEX]`: a Kinect v1 through libfreenect, colour + registered depth (metres from depth),
  gravity from its accelerometer (`.accelerometer`, a usb.GravityMonitor over the camera's motor);
- `webcam[:/dev/videoN]`: a V4L2 camera through OpenCV (default /dev/video0), metres from the stature
  prior, a DEFAULT_HFOV field of view;
- `video:PATH[?fps=F&loop=1]`: a video file, one image, or a folder of images (sorted by name), paced at
  F frames/s (default: the file's own rate, 30 for images); loop=1 starts again at the end with time
  running on. Images are tracked one by one (static mode), videos as a sequence.

A frame's `t` is the monotonic time of its capture for cameras, the media time for videos."""
from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from urllib.parse import parse_qs

import numpy as np

from physkel.dynamics.frames import Frame
from physkel.drivers import DriverError
from physkel.drivers.vision import require_cv2, require_mediapipe
from physkel.drivers.vision.tracker import PoseTracker, intrinsics_for

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".pgm", ".tif", ".tiff", ".webp"}
LAYOUT = "kinect_v2"


class _Tracked:
    """Shared loop: grab an image, track it, yield a Frame. Each source defines `_grab()`, returning
    (t, rgb, depth or None, intrinsics) or None at the end, and `_release()`."""

    layout = LAYOUT
    ends = False

    def __init__(self, static: bool = False):
        self.tracker = PoseTracker(static=static)
        self._stop = threading.Event()

    def stop(self) -> None:
        self._stop.set()

    def frames(self):
        try:
            while not self._stop.is_set():
                grabbed = self._grab()
                if grabbed is None:
                    return
                t, rgb, depth, intrinsics = grabbed
                yield Frame(t, self.tracker.track(rgb, intrinsics, depth))
        finally:
            self._release()
            self.tracker.close()


class FreenectSource(_Tracked):
    """A Kinect v1 through libfreenect: skeletons from its colour image lifted with its registered depth."""

    def __init__(self, index: int = 0):
        from physkel.drivers.freenect import KINECT_V1_RGB, Camera
        from physkel.drivers.usb import GravityMonitor

        super().__init__()
        self.camera = Camera(index)
        self.sensor = f"freenect:{index}"
        self.intrinsics = np.array(KINECT_V1_RGB)
        self.accelerometer = GravityMonitor(self.camera.motor)

    def _grab(self):
        f = self.camera.read()
        return f.t, f.rgb, f.depth, self.intrinsics

    def _release(self) -> None:
        self.accelerometer.stop()
        self.camera.close()


class WebcamSource(_Tracked):
    """A V4L2 webcam through OpenCV at 640x480 (or what it gives)."""

    def __init__(self, device: str = "/dev/video0"):
        cv2 = require_cv2()
        super().__init__()
        self._cv2 = cv2
        self.sensor = f"webcam:{device}"
        if not Path(device).exists():
            self.tracker.close()
            raise ValueError(f"webcam {device}: no such device (`physkel devices` lists the webcams)")
        self._cap = cv2.VideoCapture(device, cv2.CAP_V4L2)
        if not self._cap.isOpened():
            self.tracker.close()
            raise ValueError(f"webcam {device}: cannot be opened (absent, busy, or no permission: the video group)")
        self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, 640)
        self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, 480)
        self._intrinsics = None

    def _grab(self):
        ok, bgr = self._cap.read()
        t = time.monotonic()
        if not ok:
            raise DriverError(f"{self.sensor}: no image (unplugged?)")
        if self._intrinsics is None:
            self._intrinsics = intrinsics_for(bgr.shape[1], bgr.shape[0])
        return t, self._cv2.cvtColor(bgr, self._cv2.COLOR_BGR2RGB), None, self._intrinsics

    def _release(self) -> None:
        self._cap.release()


class VideoSource(_Tracked):
    """A video file, one image or a folder of images, paced at `fps`, optionally looped."""

    ends = True

    def __init__(self, path: str | os.PathLike, fps: float | None = None, loop: bool = False):
        cv2 = require_cv2()
        self._cv2, self.path, self.loop = cv2, Path(path), loop
        if self.path.is_dir():
            self._images = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self._images:
                raise ValueError(f"video:{path}: no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in the folder")
        elif self.path.suffix.lower() in IMAGE_SUFFIXES:
            self._images = [self.path]
        elif self.path.is_file():
            self._images = None
        else:
            raise ValueError(f"video:{path}: no such file or folder")
        self._cap = None
        if self._images is None:
            self._cap = cv2.VideoCapture(str(self.path))
            if not self._cap.isOpened():
                raise ValueError(f"video:{path}: OpenCV cannot decode it")
            fps = fps or self._cap.get(cv2.CAP_PROP_FPS) or 30.0
        else:
            for p in self._images:             # every image must decode: say which does not, at start
                if cv2.imread(str(p), cv2.IMREAD_REDUCED_COLOR_8) is None:
                    raise ValueError(f"video:{p}: not an image OpenCV can read")
        super().__init__(static=self._images is not None)
        self.fps = float(fps or 30.0)
        self.sensor = f"video:{self.path.name}"
        self._n = 0
        self._start = None

    def _next_bgr(self):
        cv2 = self._cv2
        if self._images is not None:
            k = self._n % len(self._images) if self.loop else self._n
            return cv2.imread(str(self._images[k])) if k < len(self._images) else None
        ok, bgr = self._cap.read()
        if not ok and self.loop and self._n > 0:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self._cap.read()
        return bgr if ok else None

    def _grab(self):
        bgr = self._next_bgr()
        if bgr is None:
            return None
        t = self._n / self.fps
        if self._start is None:
            self._start = time.monotonic()
        if self._stop.wait(max(0.0, self._start + t - time.monotonic())):
            return None
        self._n += 1
        h, w = bgr.shape[:2]
        return t, self._cv2.cvtColor(bgr, self._cv2.COLOR_BGR2RGB), None, intrinsics_for(w, h)

    def _release(self) -> None:
        if self._cap is not None:
            self._cap.release()


def parse_video(spec: str) -> tuple[str, float | None, bool]:
    """`video:PATH[?fps=F&loop=1]` -> (path, fps or None, loop), or a ValueError naming what is wrong."""
    path, _, query = spec[len("video:"):].partition("?")
    options = {k: v[-1] for k, v in parse_qs(query, keep_blank_values=True).items()}
    unknown = set(options) - {"fps", "loop"}
    if unknown or not path:
        raise ValueError(f"source {spec!r}: expected video:PATH[?fps=F&loop=1]"
                         + (f"; unknown option(s) {sorted(unknown)}" if unknown else ""))
    fps = None
    if "fps" in options:
        try:
            fps = float(options["fps"])
        except ValueError:
            fps = -1.0
        if not 0.1 <= fps <= 1000:
            raise ValueError(f"source {spec!r}: fps must be a number within 0.1-1000, got {options['fps']!r}")
    return path, fps, options.get("loop", "0").lower() in ("1", "true", "yes", "")


def open_vision_source(spec: str):
    """The source for freenect[:INDEX], webcam[:/dev/videoN] or video:PATH[?fps=F&loop=1]. A missing
    vision extra is said first, before anything about the device or path."""
    require_mediapipe()
    require_cv2()
    if spec == "freenect" or spec.startswith("freenect:"):
        index = spec.partition(":")[2] or "0"
        if not index.isdigit():
            raise ValueError(f"source {spec!r}: expected freenect[:INDEX] with INDEX a device number")
        return FreenectSource(int(index))
    if spec == "webcam" or spec.startswith("webcam:"):
        return WebcamSource(spec.partition(":")[2] or "/dev/video0")
    if spec.startswith("video:"):
        path, fps, loop = parse_video(spec)
        return VideoSource(path, fps, loop)
    raise ValueError(f"source {spec!r}: not an image source")


def webcams() -> list[tuple[str, str]]:
    """(device, name) of the V4L2 capture devices (/dev/videoN, names from sysfs), without opening them."""
    out = []
    for dev in sorted(Path("/dev").glob("video*"), key=lambda p: (len(p.name), p.name)):
        name_file = Path("/sys/class/video4linux") / dev.name / "name"
        try:
            name = name_file.read_text().strip()
        except OSError:
            name = "?"
        out.append((str(dev), name))
    return out
