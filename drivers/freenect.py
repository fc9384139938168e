"""libfreenect (Kinect v1) through its C API, by ctypes: colour at 640x480, depth registered to the colour
image in millimetres, and the motor device (accelerometer, tilt, LED). No Python binding to install, only
Debian's library (`apt-get install libfreenect0.5`).

The library is loaded by its soname, libfreenect.so.0.5, so the dynamic linker's search applies:
LD_LIBRARY_PATH=/usr/lib/x86_64-linux-gnu/fakenect selects fakenect, libfreenect's drop-in replacement
that replays a recorded dump (FAKENECT_PATH names its folder: INDEX.txt listing r-/d-/a- files; the tests
write theirs with tests/fakenect_dump.py). PHYSKEL_FREENECT_LIB names another copy.

One motor path: libfreenect opens the Kinect's motor sub-device itself (claiming its USB interface), so
while a `Camera` is open its accelerometer, tilt and LED go through libfreenect (`FreenectMotor`); when
nothing holds the device, pyusb's `usb.KinectMotor` drives the same requests. Both return the same
`usb.MotorState` and feed the same `usb.GravityMonitor`, so gravity has one meaning and one filter.

Structures and constants are those of Debian's /usr/include/libfreenect.h (0.5.3).
"""
from __future__ import annotations

import ctypes
import functools
import os
import threading
import time
from ctypes import POINTER, Structure, byref, c_double, c_int, c_int8, c_int16, c_int32, c_uint32, c_void_p
from typing import NamedTuple

import numpy as np
from numba import njit

from physkel.drivers import DriverError
from physkel.drivers.usb import LEDS, MAX_TILT, MotorState
from physkel.dynamics.numba_cache import configure

configure()

ENV_LIB = "PHYSKEL_FREENECT_LIB"
SONAME = "libfreenect.so.0.5"
APT_PACKAGES = "libfreenect0.5"

# libfreenect.h enums
DEVICE_MOTOR, DEVICE_CAMERA = 0x01, 0x02
RESOLUTION_MEDIUM = 1
VIDEO_RGB = 0
DEPTH_REGISTERED = 4
LOG_ERROR = 1
COUNTS_PER_G = 819.0                    # FREENECT_COUNTS_PER_G
WIDTH, HEIGHT = 640, 480

DEPTH_11BIT = 0
RAW_NO_VALUE = 2047                     # FREENECT_DEPTH_RAW_NO_VALUE

# A Kinect v1's calibration by Nicolas Burrus (2011, "Kinect calibration", widely reused): the colour
# camera's intrinsics fx, fy, cx, cy (pixels at 640x480), the depth camera's, the depth-to-colour rotation
# and translation (m), and raw 11-bit disparity d -> depth 1 / (d * A + B) metres. libfreenect registers
# depth to colour itself (FREENECT_DEPTH_REGISTERED, from the device's own calibration); when the library
# offers only raw 11-bit depth (fakenect 0.5.3 does), `register_raw` does the same with these figures.
KINECT_V1_RGB = (529.215, 525.564, 328.943, 267.481)
KINECT_V1_DEPTH = (594.214, 591.041, 339.308, 242.739)
DEPTH_TO_RGB_R = np.array([[0.999846, 0.001264, -0.017487],
                           [-0.001478, 0.999924, -0.012251],
                           [0.017470, 0.012275, 0.999772]])
DEPTH_TO_RGB_T = np.array([0.019985, -0.000744, -0.010917])
DISPARITY_A, DISPARITY_B = -0.0030711016, 3.3309495161
_RGB_INTRINSICS, _DEPTH_INTRINSICS = np.array(KINECT_V1_RGB), np.array(KINECT_V1_DEPTH)   # once, not per frame

EVENT_TIMEOUT = 0.1     # s per freenect_process_events_timeout: stop() is noticed within this
TILT_PERIOD = 0.1       # s between accelerometer reads in the event thread
FIRST_TILT_WAIT = 2.0   # s a motor read waits for the event thread's first reading after the camera opens
RING = 3                # frames read() cycles through (see Camera)


class FreenectError(DriverError):
    """A libfreenect call failed, the device is absent, or the library is missing."""


class _FrameMode(Structure):
    _fields_ = [("reserved", c_uint32), ("resolution", c_int), ("format", c_int32), ("bytes", c_int32),
                ("width", c_int16), ("height", c_int16), ("data_bits_per_pixel", c_int8),
                ("padding_bits_per_pixel", c_int8), ("framerate", c_int8), ("is_valid", c_int8)]


class _TiltState(Structure):
    _fields_ = [("accelerometer_x", c_int16), ("accelerometer_y", c_int16), ("accelerometer_z", c_int16),
                ("tilt_angle", c_int8), ("tilt_status", c_int)]


class _Timeval(Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_usec", ctypes.c_long)]


class _DeviceAttributes(Structure):
    pass


_DeviceAttributes._fields_ = [("next", POINTER(_DeviceAttributes)), ("camera_serial", ctypes.c_char_p)]

_FRAME_CB = ctypes.CFUNCTYPE(None, c_void_p, c_void_p, c_uint32)
_PROTOTYPES = {
    "freenect_init": (c_int, [POINTER(c_void_p), c_void_p]),
    "freenect_shutdown": (c_int, [c_void_p]),
    "freenect_set_log_level": (None, [c_void_p, c_int]),
    "freenect_num_devices": (c_int, [c_void_p]),
    "freenect_select_subdevices": (None, [c_void_p, c_int]),
    "freenect_open_device": (c_int, [c_void_p, POINTER(c_void_p), c_int]),
    "freenect_close_device": (c_int, [c_void_p]),
    "freenect_process_events_timeout": (c_int, [c_void_p, POINTER(_Timeval)]),
    "freenect_set_depth_callback": (None, [c_void_p, _FRAME_CB]),
    "freenect_set_video_callback": (None, [c_void_p, _FRAME_CB]),
    "freenect_find_video_mode": (_FrameMode, [c_int, c_int]),
    "freenect_get_depth_mode_count": (c_int, []),
    "freenect_get_depth_mode": (_FrameMode, [c_int]),
    "freenect_set_video_mode": (c_int, [c_void_p, _FrameMode]),
    "freenect_set_depth_mode": (c_int, [c_void_p, _FrameMode]),
    "freenect_start_depth": (c_int, [c_void_p]),
    "freenect_start_video": (c_int, [c_void_p]),
    "freenect_stop_depth": (c_int, [c_void_p]),
    "freenect_stop_video": (c_int, [c_void_p]),
    "freenect_update_tilt_state": (c_int, [c_void_p]),
    "freenect_get_tilt_state": (POINTER(_TiltState), [c_void_p]),
    "freenect_get_tilt_degs": (c_double, [POINTER(_TiltState)]),
    "freenect_set_tilt_degs": (c_int, [c_void_p, c_double]),
    "freenect_set_led": (c_int, [c_void_p, c_int]),
}
# Present in libfreenect, absent from fakenect (which has one device and no serials).
_OPTIONAL = {
    "freenect_list_device_attributes": (c_int, [c_void_p, POINTER(POINTER(_DeviceAttributes))]),
    "freenect_free_device_attributes": (None, [POINTER(_DeviceAttributes)]),
}

_lib: ctypes.CDLL | None = None
_lib_lock = threading.Lock()


def load_library() -> ctypes.CDLL:
    """libfreenect with its prototypes declared (once per process): $PHYSKEL_FREENECT_LIB, else the soname
    (LD_LIBRARY_PATH first, so fakenect can stand in)."""
    global _lib
    with _lib_lock:
        if _lib is None:
            name = os.environ.get(ENV_LIB) or SONAME
            try:
                lib = ctypes.CDLL(name)
            except OSError as e:
                raise FreenectError(f"libfreenect not found ({e}): install it with `apt-get install "
                                    f"{APT_PACKAGES}`, or set {ENV_LIB}=/path/to/libfreenect.so") from None
            for fn, (restype, argtypes) in {**_PROTOTYPES, **_OPTIONAL}.items():
                f = getattr(lib, fn, None)
                if f is None and fn in _PROTOTYPES:
                    raise FreenectError(f"{name} has no {fn}: not a libfreenect 0.5")
                if f is not None:
                    f.restype, f.argtypes = restype, argtypes
            _lib = lib
        return _lib


class _Context:
    """A freenect context: `with _Context(subdevices) as (lib, ctx):`."""

    def __init__(self, subdevices: int = DEVICE_MOTOR | DEVICE_CAMERA):
        self.lib = load_library()
        self.ctx = c_void_p()
        if self.lib.freenect_init(byref(self.ctx), None) < 0:
            raise FreenectError("freenect_init failed (no USB access? Debian's libfreenect0.5 udev rule "
                                "gives the plugdev group access)")
        self.lib.freenect_set_log_level(self.ctx, LOG_ERROR)
        self.lib.freenect_select_subdevices(self.ctx, subdevices)

    def close(self) -> None:
        if self.ctx:
            self.lib.freenect_shutdown(self.ctx)
            self.ctx = c_void_p()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class DeviceInfo(NamedTuple):
    index: int
    serial: str | None


def devices() -> list[DeviceInfo]:
    """The Kinect v1 devices libfreenect sees (index, camera serial when the library reports it)."""
    with _Context() as c:
        n = c.lib.freenect_num_devices(c.ctx)
        serials: list[str | None] = [None] * max(n, 0)
        listing = getattr(c.lib, "freenect_list_device_attributes", None)
        if listing is not None and n > 0:
            head = POINTER(_DeviceAttributes)()
            if listing(c.ctx, byref(head)) >= 0:
                node, k = head, 0
                while node and k < n:
                    serials[k] = (node.contents.camera_serial or b"").decode(errors="replace") or None
                    node, k = node.contents.next, k + 1
                c.lib.freenect_free_device_attributes(head)
        return [DeviceInfo(i, serials[i]) for i in range(max(n, 0))]


class CameraFrame(NamedTuple):
    """One colour image and the newest registered depth with it. `t` monotonic s at the colour frame's
    arrival; `rgb` (480, 640, 3) uint8; `depth` (480, 640) uint16 mm, 0 where unknown, or None before the
    first depth frame."""
    t: float
    rgb: np.ndarray
    depth: np.ndarray | None


class Camera:
    """An open Kinect v1 through libfreenect: colour (RGB, 640x480) and depth registered to it (mm), 30 Hz
    each, delivered by libfreenect's callbacks on an event thread started here, which also reads the
    accelerometer every TILT_PERIOD. `read(timeout)` returns the next colour frame with the newest depth,
    copied into the next of RING preallocated slots (nothing is allocated per frame): a frame's arrays stay
    as they are until RING - 1 further reads, so one reader (read is not for several threads at once) may
    keep the previous frames while it takes the next. `motor` is the device's FreenectMotor. `close()`
    stops it all."""

    def __init__(self, index: int = 0):
        self._context = _Context()
        self.lib, self.index = self._context.lib, index
        self.dev = c_void_p()
        n = self.lib.freenect_num_devices(self._context.ctx)
        if n <= index:
            self._context.close()
            raise FreenectError(f"freenect:{index}: libfreenect sees {max(n, 0)} Kinect v1 device(s)")
        if self.lib.freenect_open_device(self._context.ctx, byref(self.dev), index) < 0:
            self._context.close()
            raise FreenectError(f"freenect:{index}: cannot open the device (in use, or no USB permission)")
        self._lock = threading.Lock()                    # guards the buffers below and the device calls
        self._new = threading.Condition(self._lock)
        self._rgb = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
        self._depth = np.zeros((HEIGHT, WIDTH), np.uint16)     # as delivered: registered mm, or raw 11-bit
        self._raw = np.zeros((HEIGHT, WIDTH), np.uint16)       # the reader's copy of raw depth to register
        self._ring_rgb = np.zeros((RING, HEIGHT, WIDTH, 3), np.uint8)
        self._ring_depth = np.zeros((RING, HEIGHT, WIDTH), np.uint16)
        self._slot = 0
        self._rgb_seq = self._depth_seq = 0
        self._rgb_t = 0.0
        self._tilt: MotorState | None = None
        self._error: str | None = None
        self._stopping = threading.Event()
        self._callbacks = (_FRAME_CB(self._on_video), _FRAME_CB(self._on_depth))   # kept alive
        try:
            video = self.lib.freenect_find_video_mode(RESOLUTION_MEDIUM, VIDEO_RGB)
            depth = _depth_mode(self.lib)
            if not video.is_valid:
                raise FreenectError("libfreenect offers no 640x480 RGB mode")
            self.registered = depth.format == DEPTH_REGISTERED
            for what, status in (("video mode", self.lib.freenect_set_video_mode(self.dev, video)),
                                 ("depth mode", self.lib.freenect_set_depth_mode(self.dev, depth))):
                if status < 0:
                    raise FreenectError(f"freenect:{index}: setting the {what} failed")
            self.lib.freenect_set_video_callback(self.dev, self._callbacks[0])
            self.lib.freenect_set_depth_callback(self.dev, self._callbacks[1])
            if self.lib.freenect_start_video(self.dev) < 0 or self.lib.freenect_start_depth(self.dev) < 0:
                raise FreenectError(f"freenect:{index}: starting the streams failed")
        except BaseException:
            self._shutdown()
            raise
        self.motor = FreenectMotor(self)
        self._thread = threading.Thread(target=self._events, name="freenect-events", daemon=True)
        self._thread.start()

    # -- the event thread (libfreenect calls the callbacks from inside process_events)
    def _on_video(self, _dev, data, _timestamp) -> None:
        with self._lock:
            ctypes.memmove(self._rgb.ctypes.data, data, self._rgb.nbytes)
            self._rgb_seq += 1
            self._rgb_t = time.monotonic()
            self._new.notify_all()

    def _on_depth(self, _dev, data, _timestamp) -> None:
        with self._lock:
            ctypes.memmove(self._depth.ctypes.data, data, self._depth.nbytes)
            self._depth_seq += 1

    def _events(self) -> None:
        timeout = _Timeval(0, int(EVENT_TIMEOUT * 1e6))
        next_tilt = 0.0
        while not self._stopping.is_set():
            if self.lib.freenect_process_events_timeout(self._context.ctx, byref(timeout)) < 0:
                with self._lock:
                    self._error = f"freenect:{self.index}: the device stopped delivering (process_events failed)"
                    self._new.notify_all()
                return
            now = time.monotonic()
            if now >= next_tilt:
                next_tilt = now + TILT_PERIOD
                self._read_tilt()

    def _read_tilt(self) -> None:
        with self._lock:
            if self.lib.freenect_update_tilt_state(self.dev) < 0:
                return
            raw = self.lib.freenect_get_tilt_state(self.dev)
            if not raw:
                return
            s = raw.contents
            counts = (int(s.accelerometer_x), int(s.accelerometer_y), int(s.accelerometer_z))
            self._tilt = MotorState(np.array(counts, dtype=np.float64) / COUNTS_PER_G, counts,
                                    float(self.lib.freenect_get_tilt_degs(raw)), int(s.tilt_status) & 0xFF)
            self._new.notify_all()

    # -- the reader's side
    def read(self, timeout: float = 2.0) -> CameraFrame:
        """The next colour frame (waits at most `timeout` s: TimeoutError) with the newest depth."""
        with self._lock:
            seen = self._rgb_seq
            if not self._new.wait_for(lambda: self._rgb_seq != seen or self._error or self._stopping.is_set(),
                                      timeout):
                raise TimeoutError(f"freenect:{self.index}: no colour frame within {timeout} s")
            if self._error:
                raise FreenectError(self._error)
            if self._stopping.is_set():
                raise FreenectError(f"freenect:{self.index}: closed")
            k, self._slot = self._slot, (self._slot + 1) % RING
            rgb, depth, t = self._ring_rgb[k], self._ring_depth[k] if self._depth_seq else None, self._rgb_t
            np.copyto(rgb, self._rgb)
            if depth is not None:
                np.copyto(depth if self.registered else self._raw, self._depth)
        if depth is not None and not self.registered:        # outside the lock: the callbacks go on meanwhile
            register_raw(self._raw, depth)
        return CameraFrame(t, rgb, depth)

    def tilt_state(self, timeout: float = 0.0) -> MotorState | None:
        """The newest accelerometer and tilt reading; before the event thread's first one, wait up to
        `timeout` s for it (None if it has not come)."""
        with self._lock:
            if self._tilt is None and timeout > 0:
                self._new.wait_for(lambda: self._tilt is not None or self._stopping.is_set(), timeout)
            return self._tilt

    def close(self) -> None:
        """Stop the event thread, the streams and the device (idempotent)."""
        if self._stopping.is_set():
            return
        self._stopping.set()
        with self._lock:
            self._new.notify_all()
        self._thread.join(2 * EVENT_TIMEOUT + 1.0)
        self._shutdown()

    def _shutdown(self) -> None:
        if self.dev:
            self.lib.freenect_stop_video(self.dev)
            self.lib.freenect_stop_depth(self.dev)
            self.lib.freenect_close_device(self.dev)
            self.dev = c_void_p()
        self._context.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class FreenectMotor:
    """The motor sub-device of an open Camera, with usb.KinectMotor's interface (read_state, gravity via
    usb.gravity_from_accel, set_tilt, set_led, reopen, close), so that usb.GravityMonitor filters it the
    same way. The readings are the event thread's latest (libfreenect's own request 0x32)."""

    def __init__(self, camera: Camera):
        self.camera = camera

    def read_state(self) -> MotorState:
        state = self.camera.tilt_state(timeout=FIRST_TILT_WAIT)
        if state is None:
            raise FreenectError(f"freenect:{self.camera.index}: no accelerometer reading yet")
        return state

    def set_tilt(self, degrees: float) -> float:
        half = round(2 * min(max(float(degrees), -MAX_TILT), MAX_TILT))
        with self.camera._lock:
            self.camera.lib.freenect_set_tilt_degs(self.camera.dev, half / 2.0)
        return half / 2.0

    def set_led(self, name: str) -> None:
        if name not in LEDS:
            raise ValueError(f"LED: expected one of {', '.join(LEDS)}, got {name!r}")
        with self.camera._lock:
            self.camera.lib.freenect_set_led(self.camera.dev, LEDS[name])

    def reopen(self) -> None:
        """The camera owns the device: nothing to reopen here (a lost Kinect is reopened with its source)."""

    def close(self) -> None:
        """The camera closes the device."""


def _depth_mode(lib) -> _FrameMode:
    """Registered 640x480 depth if the library offers it, else raw 11-bit 640x480 (registered here).
    The modes are enumerated, not looked up: fakenect 0.5.3 aborts on a lookup of any other format."""
    modes = [lib.freenect_get_depth_mode(i) for i in range(lib.freenect_get_depth_mode_count())]
    modes = [m for m in modes if m.is_valid and (m.width, m.height) == (WIDTH, HEIGHT)]
    for wanted in (DEPTH_REGISTERED, DEPTH_11BIT):
        for m in modes:
            if m.format == wanted:
                return m
    raise FreenectError("libfreenect offers neither registered nor raw 11-bit 640x480 depth")


@njit(cache=True)
def _register(raw, out, z_of_raw, column, row, t, rgb):
    out[:, :] = 0
    h, w = raw.shape
    for v in range(h):
        for u in range(w):
            d = raw[v, u]
            if d >= RAW_NO_VALUE:                 # no depth (and never an index past the table)
                continue
            z = z_of_raw[d]
            if z == 0.0:                          # beyond 10 m
                continue
            pz = z * (column[u, 2] + row[v, 2]) + t[2]
            if pz <= 0.0:
                continue
            inv = 1.0 / pz
            ur = int(rgb[0] * (z * (column[u, 0] + row[v, 0]) + t[0]) * inv + rgb[2] + 0.5)
            vr = int(rgb[1] * (z * (column[u, 1] + row[v, 1]) + t[1]) * inv + rgb[3] + 0.5)
            if 0 <= ur < w and 0 <= vr < h:
                mm = int(pz * 1000.0 + 0.5)
                if mm > 0 and (out[vr, ur] == 0 or mm < out[vr, ur]):   # the nearest surface wins
                    out[vr, ur] = mm


@functools.cache
def _registration_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What registration needs, computed once: the depth in m of each 11-bit raw value (0: beyond 10 m),
    and each depth pixel's ray (its back-projection at z = 1 m) rotated into the colour camera's frame,
    split into a part per column and a part per row (the ray is linear in u and v), so a frame costs one
    lookup, a few multiply-adds and one division per pixel, with tables small enough to stay in cache."""
    inv = np.arange(RAW_NO_VALUE) * DISPARITY_A + DISPARITY_B
    z_of_raw = np.where(inv > 0.1, 1.0 / np.maximum(inv, 0.1), 0.0)
    fx, fy, cx, cy = _DEPTH_INTRINSICS
    column = np.outer((np.arange(WIDTH) - cx) / fx, DEPTH_TO_RGB_R[:, 0])
    row = np.outer((np.arange(HEIGHT) - cy) / fy, DEPTH_TO_RGB_R[:, 1]) + DEPTH_TO_RGB_R[:, 2]
    return z_of_raw, np.ascontiguousarray(column), np.ascontiguousarray(row)


def register_raw(raw: np.ndarray, out: np.ndarray) -> None:
    """Raw 11-bit Kinect v1 depth (H, W) -> depth in mm on the colour image (H, W) uint16, 0 where unknown:
    each depth pixel back-projected with the depth camera's intrinsics, moved into the colour camera's frame,
    projected with its intrinsics; where two land on one pixel the nearer wins."""
    _register(raw, out, *_registration_tables(), DEPTH_TO_RGB_T, _RGB_INTRINSICS)
