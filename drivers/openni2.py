"""OpenNI 2 and NiTE 2 through their C APIs, by ctypes: no Python binding to install, only the libraries.

OpenNI 2 is Debian's (`apt-get install libopenni2-0 libopenni2-dev`) or a private copy named by
PHYSKEL_OPENNI2_LIB (it loads the drivers in the OpenNI2/Drivers/ folder beside it). It gives depth for
diagnostics, ONI recording and ONI playback. Skeletons come from NiTE 2 (`NiteSource`), which is
proprietary and never packaged: the user installs it and names its folder by PHYSKEL_NITE2_DIR.

Layouts and constants are those of Debian's headers (/usr/include/openni2: OniCAPI.h, OniCTypes.h,
OniCEnums.h, OniCProperties.h, OniVersion.h, OpenNI.h) and of NiTE 2.2's NiteCAPI.h / NiteCTypes.h.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import struct
import sysconfig
import threading
import time
from contextlib import contextmanager
from ctypes import POINTER, Structure, byref, c_bool, c_char, c_char_p, c_float, c_int, c_short, c_uint16, \
    c_uint64, c_void_p
from pathlib import Path
from typing import NamedTuple

import numpy as np

from physkel.drivers import DriverError
from physkel.dynamics.frames import INFERRED, NOT_TRACKED, TRACKED, Body, Frame
from physkel.dynamics.gravity import G

ENV_OPENNI2_LIB = "PHYSKEL_OPENNI2_LIB"
ENV_NITE2_DIR = "PHYSKEL_NITE2_DIR"
APT_PACKAGES = "libopenni2-0 libopenni2-dev"

# OniVersion.h: ONI_API_VERSION = ONI_CREATE_API_VERSION(2, 2)
ONI_API_VERSION = 2 * 1000 + 2
# OniCEnums.h
STATUS_OK, STATUS_TIME_OUT = 0, 102
SENSOR_DEPTH = 3
DEPTH_FORMATS = {100, 101}                         # ONI_PIXEL_FORMAT_DEPTH_1_MM, _DEPTH_100_UM: uint16
# OniCProperties.h
DEVICE_PROPERTY_PLAYBACK_SPEED = 100               # float; < 0: one frame per read
DEVICE_PROPERTY_PLAYBACK_REPEAT_ENABLED = 101      # OniBool
STREAM_PROPERTY_NUMBER_OF_FRAMES = 8               # int (recordings only)
# OniCTypes.h
ONI_MAX_STR, ONI_MAX_SENSORS = 256, 10

STOP_SETTLE = 0.1      # s between stopping a stream and destroying it: drivers (Dummy) do not join their thread
RECORDER_SETTLE = 0.1  # s between oniRecorderStart and the first frame: the recorder's own thread switches
                       # recording on (OniRecorder.cpp), frames raised before that are dropped


class OpenNI2Error(DriverError):
    """An OpenNI 2 call failed; the message carries oniGetExtendedError()."""


class OpenNI2NotFound(OpenNI2Error):
    """libOpenNI2 could not be found or loaded."""


class NiTE2Error(DriverError):
    """A NiTE 2 call failed (its status is in the message)."""


class NiTE2NotFound(NiTE2Error):
    """The NiTE 2 folder (libNiTE2.so, NiTE.ini, NiTE2/) is not where we were told to look."""


class DeviceInfo(NamedTuple):
    uri: str
    vendor: str
    name: str
    usb_vendor_id: int
    usb_product_id: int


class DepthFrame(NamedTuple):
    """One depth image: the driver's timestamp (us) and frame index, and depth (H, W) uint16 in the
    stream's unit (1 mm for the Kinect and the Dummy device)."""
    timestamp_us: int
    frame_index: int
    depth: np.ndarray


# --- C types (OniCTypes.h) ----------------------------------------------------------------------------

class _OniVersion(Structure):
    _fields_ = [("major", c_int), ("minor", c_int), ("maintenance", c_int), ("build", c_int)]


class _OniVideoMode(Structure):
    _fields_ = [("pixelFormat", c_int), ("resolutionX", c_int), ("resolutionY", c_int), ("fps", c_int)]


class _OniDeviceInfo(Structure):
    _fields_ = [("uri", c_char * ONI_MAX_STR), ("vendor", c_char * ONI_MAX_STR), ("name", c_char * ONI_MAX_STR),
                ("usbVendorId", c_uint16), ("usbProductId", c_uint16)]


class _OniFrame(Structure):
    _fields_ = [("dataSize", c_int), ("data", c_void_p), ("sensorType", c_int), ("timestamp", c_uint64),
                ("frameIndex", c_int), ("width", c_int), ("height", c_int), ("videoMode", _OniVideoMode),
                ("croppingEnabled", c_int), ("cropOriginX", c_int), ("cropOriginY", c_int), ("stride", c_int)]


_HANDLE = c_void_p
_PROTOTYPES = {
    "oniInitialize": (c_int, [c_int]),
    "oniShutdown": (None, []),
    "oniGetVersion": (_OniVersion, []),
    "oniGetExtendedError": (c_char_p, []),
    "oniGetDeviceList": (c_int, [POINTER(POINTER(_OniDeviceInfo)), POINTER(c_int)]),
    "oniReleaseDeviceList": (c_int, [POINTER(_OniDeviceInfo)]),
    "oniDeviceOpen": (c_int, [c_char_p, POINTER(_HANDLE)]),
    "oniDeviceClose": (c_int, [_HANDLE]),
    "oniDeviceGetInfo": (c_int, [_HANDLE, POINTER(_OniDeviceInfo)]),
    "oniDeviceSetProperty": (c_int, [_HANDLE, c_int, c_void_p, c_int]),
    "oniDeviceCreateStream": (c_int, [_HANDLE, c_int, POINTER(_HANDLE)]),
    "oniStreamStart": (c_int, [_HANDLE]),
    "oniStreamStop": (None, [_HANDLE]),
    "oniStreamDestroy": (None, [_HANDLE]),
    "oniStreamGetProperty": (c_int, [_HANDLE, c_int, c_void_p, POINTER(c_int)]),
    "oniStreamReadFrame": (c_int, [_HANDLE, POINTER(POINTER(_OniFrame))]),
    "oniFrameRelease": (None, [POINTER(_OniFrame)]),
    "oniWaitForAnyStream": (c_int, [POINTER(_HANDLE), c_int, POINTER(c_int), c_int]),
    "oniCreateRecorder": (c_int, [c_char_p, POINTER(_HANDLE)]),
    "oniRecorderAttachStream": (c_int, [_HANDLE, _HANDLE, c_int]),
    "oniRecorderStart": (c_int, [_HANDLE]),
    "oniRecorderStop": (None, [_HANDLE]),
    "oniRecorderDestroy": (c_int, [POINTER(_HANDLE)]),
}


# --- finding and loading libOpenNI2 ---------------------------------------------------------------------

def _missing_openni(detail: str) -> OpenNI2NotFound:
    return OpenNI2NotFound(f"OpenNI2 not found ({detail}): install it with `apt-get install {APT_PACKAGES}`, "
                           f"or set {ENV_OPENNI2_LIB}=/path/to/libOpenNI2.so for a private copy (with its "
                           f"OpenNI2/Drivers/ beside it)")


def find_library(path: str | os.PathLike | None = None) -> str:
    """The libOpenNI2 to load: `path` (a file, or a folder holding libOpenNI2.so), else $PHYSKEL_OPENNI2_LIB,
    else Debian's copy in the multiarch folder, else whatever the dynamic linker knows. A path given but
    absent is an error, not a reason to fall back: the user asked for that copy."""
    given = path if path is not None else os.environ.get(ENV_OPENNI2_LIB) or None
    if given is not None:
        p = Path(given)
        if p.is_dir():
            p = next((q for q in (p / "libOpenNI2.so", p / "libOpenNI2.so.0") if q.is_file()), p)
        if not p.is_file():
            source = "the path given" if path is not None else ENV_OPENNI2_LIB
            raise _missing_openni(f"no libOpenNI2 at {given} from {source}")
        return str(p)
    arch = sysconfig.get_config_var("MULTIARCH")
    folders = ([Path("/usr/lib") / arch] if arch else []) + [Path("/usr/lib")]
    for folder in folders:
        for name in ("libOpenNI2.so.0", "libOpenNI2.so"):
            if (folder / name).is_file():
                return str(folder / name)
    found = ctypes.util.find_library("OpenNI2")
    if found is None:
        raise _missing_openni("no libOpenNI2.so in " + ", ".join(map(str, folders)) + " nor on the linker path")
    return found


_libraries: dict[str, ctypes.CDLL] = {}
_libraries_lock = threading.Lock()


def load_library(path: str | os.PathLike | None = None) -> ctypes.CDLL:
    """libOpenNI2 with its prototypes declared, loaded once per file. RTLD_GLOBAL, so that libNiTE2, loaded
    later, binds to this same copy (one OpenNI context, whose device handles NiTE can use)."""
    name = find_library(path)
    with _libraries_lock:
        if name not in _libraries:
            try:
                lib = ctypes.CDLL(name, mode=ctypes.RTLD_GLOBAL)
                for fn, (restype, argtypes) in _PROTOTYPES.items():
                    getattr(lib, fn).restype, getattr(lib, fn).argtypes = restype, argtypes
            except (OSError, AttributeError) as e:
                raise _missing_openni(f"cannot load {name}: {e}") from None
            _libraries[name] = lib
        return _libraries[name]


def _check(lib: ctypes.CDLL, status: int, what: str) -> None:
    if status != STATUS_OK:
        detail = (lib.oniGetExtendedError() or b"").decode(errors="replace").strip()
        raise OpenNI2Error(f"{what} failed (OpenNI status {status})" + (f": {detail}" if detail else ""))


def _info(raw: _OniDeviceInfo) -> DeviceInfo:
    return DeviceInfo(raw.uri.decode(errors="replace"), raw.vendor.decode(errors="replace"),
                      raw.name.decode(errors="replace"), raw.usbVendorId, raw.usbProductId)


# --- context, devices, streams ---------------------------------------------------------------------------

class OpenNI2:
    """One OpenNI 2 context: `with OpenNI2() as ni: ni.devices(); ni.open(uri)`. OpenNI counts
    initialisations, so several contexts in one process share the library's single state."""

    def __init__(self, library: str | os.PathLike | None = None):
        self.lib = load_library(library)
        self._initialized = False

    def initialize(self) -> None:
        if not self._initialized:
            _check(self.lib, self.lib.oniInitialize(ONI_API_VERSION), "oniInitialize")
            self._initialized = True

    def shutdown(self) -> None:
        if self._initialized:
            self._initialized = False
            self.lib.oniShutdown()

    def __enter__(self) -> OpenNI2:
        self.initialize()
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()

    @property
    def version(self) -> str:
        v = self.lib.oniGetVersion()
        return f"{v.major}.{v.minor}.{v.maintenance}.{v.build}"

    def devices(self) -> list[DeviceInfo]:
        """The sensors connected now (recordings and URI-only devices such as Dummy are not listed)."""
        listing, count = POINTER(_OniDeviceInfo)(), c_int()
        _check(self.lib, self.lib.oniGetDeviceList(byref(listing), byref(count)), "oniGetDeviceList")
        try:
            return [_info(listing[i]) for i in range(count.value)]
        finally:
            self.lib.oniReleaseDeviceList(listing)

    def open(self, uri: str | None = None) -> Device:
        """A device by URI (a sensor's, "Dummy", or an .oni file's path), or the first sensor for None."""
        return Device(self, uri)

    def open_file(self, path: str | os.PathLike, speed: float = -1.0, repeat: bool = False) -> Device:
        """An ONI recording played back by the OniFile driver. speed < 0 plays one frame per read (the
        player waits for the reader: deterministic), 1.0 in real time; without `repeat` it ends at the end."""
        device = self.open(os.fspath(path))
        try:
            device.set_playback(speed, repeat)
        except BaseException:
            device.close()
            raise
        return device


class Device:
    """An open OpenNI 2 device; close it (or use `with`) before the context shuts down."""

    def __init__(self, openni: OpenNI2, uri: str | None = None):
        self.lib = openni.lib
        self.handle = _HANDLE()
        target = uri if uri is not None else "the first device"
        _check(self.lib, self.lib.oniDeviceOpen(None if uri is None else uri.encode(), byref(self.handle)),
               f"opening {target}")
        raw = _OniDeviceInfo()
        try:
            _check(self.lib, self.lib.oniDeviceGetInfo(self.handle, byref(raw)), "oniDeviceGetInfo")
        except OpenNI2Error:
            self.close()
            raise
        self.raw_info = raw
        self.info = _info(raw)

    def close(self) -> None:
        if self.handle:
            self.lib.oniDeviceClose(self.handle)
            self.handle = _HANDLE()

    def __enter__(self) -> Device:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def set_playback(self, speed: float, repeat: bool) -> None:
        """Playback speed and repeat of a recording (device properties the OniFile driver implements)."""
        value, flag = c_float(speed), c_int(int(repeat))
        _check(self.lib, self.lib.oniDeviceSetProperty(self.handle, DEVICE_PROPERTY_PLAYBACK_SPEED, byref(value),
                                                       ctypes.sizeof(value)), "setting the playback speed")
        _check(self.lib, self.lib.oniDeviceSetProperty(self.handle, DEVICE_PROPERTY_PLAYBACK_REPEAT_ENABLED,
                                                       byref(flag), ctypes.sizeof(flag)), "setting playback repeat")

    def depth_stream(self, timeout: float = 2.0) -> DepthStream:
        """A new (not yet started) depth stream; `with device.depth_stream() as s:` starts it."""
        return DepthStream(self, timeout)


class DepthStream:
    """A depth stream: `with` starts it and, at the end, stops and destroys it; iterating yields DepthFrame
    as they come (each read waits at most `timeout` s, then raises TimeoutError)."""

    def __init__(self, device: Device, timeout: float = 2.0):
        self.lib, self.device, self.timeout = device.lib, device, timeout
        self.handle = _HANDLE()
        _check(self.lib, self.lib.oniDeviceCreateStream(device.handle, SENSOR_DEPTH, byref(self.handle)),
               f"creating a depth stream on {device.info.uri}")
        self._started = False

    def start(self) -> None:
        if not self._started:
            _check(self.lib, self.lib.oniStreamStart(self.handle), "oniStreamStart")
            self._started = True

    def close(self) -> None:
        """Stop, wait STOP_SETTLE for the driver's thread to notice, destroy."""
        if not self.handle:
            return
        if self._started:
            self.lib.oniStreamStop(self.handle)
            self._started = False
            time.sleep(STOP_SETTLE)
        self.lib.oniStreamDestroy(self.handle)
        self.handle = _HANDLE()

    def __enter__(self) -> DepthStream:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __iter__(self):
        while True:
            yield self.read()

    @property
    def frame_count(self) -> int | None:
        """Frames in the recording being played back; None for a live device."""
        n, size = c_int(), c_int(ctypes.sizeof(c_int))
        status = self.lib.oniStreamGetProperty(self.handle, STREAM_PROPERTY_NUMBER_OF_FRAMES, byref(n), byref(size))
        return n.value if status == STATUS_OK else None

    def read(self) -> DepthFrame:
        """The next frame, copied out of OpenNI's buffer (which is released at once)."""
        index = c_int()
        status = self.lib.oniWaitForAnyStream(byref(self.handle), 1, byref(index), int(self.timeout * 1000))
        if status == STATUS_TIME_OUT:
            raise TimeoutError(f"no depth frame from {self.device.info.uri} within {self.timeout} s")
        _check(self.lib, status, "oniWaitForAnyStream")
        frame = POINTER(_OniFrame)()
        _check(self.lib, self.lib.oniStreamReadFrame(self.handle, byref(frame)), "oniStreamReadFrame")
        try:
            f = frame.contents
            if f.videoMode.pixelFormat not in DEPTH_FORMATS:
                raise OpenNI2Error(f"depth stream delivered pixel format {f.videoMode.pixelFormat}, not 16-bit depth")
            rows = np.frombuffer((c_char * (f.height * f.stride)).from_address(f.data), dtype="<u2")
            depth = rows.reshape(f.height, f.stride // 2)[:, :f.width].copy()
            return DepthFrame(int(f.timestamp), int(f.frameIndex), depth)
        finally:
            self.lib.oniFrameRelease(frame)


# --- ONI recording ------------------------------------------------------------------------------------------

def record_oni(uri: str | None, path: str | os.PathLike, n_frames: int, library: str | os.PathLike | None = None,
               timeout: float = 2.0, fix: bool = True) -> list[DepthFrame]:
    """Record the depth stream of device `uri` to the ONI file `path` with OpenNI's own recorder, for as
    long as it takes to read `n_frames` frames, which are returned. The recorder takes frames as the driver
    delivers them, not as we read them, so on a loaded machine the file can miss the first frame or hold
    one more at the end. With `fix`, the file then gets the cropping record that playback needs
    (fix_oni_cropping)."""
    path = os.fspath(path)
    with OpenNI2(library) as ni, ni.open(uri) as device:
        lib = ni.lib
        stream = device.depth_stream(timeout)
        try:
            recorder = _HANDLE()
            _check(lib, lib.oniCreateRecorder(path.encode(), byref(recorder)), f"creating a recorder for {path}")
            try:
                _check(lib, lib.oniRecorderAttachStream(recorder, stream.handle, 0), "oniRecorderAttachStream")
                _check(lib, lib.oniRecorderStart(recorder), "oniRecorderStart")
                time.sleep(RECORDER_SETTLE)
                stream.start()
                frames = [stream.read() for _ in range(n_frames)]
                lib.oniRecorderStop(recorder)
            finally:
                lib.oniRecorderDestroy(byref(recorder))   # writes the end record, seek tables, closes the file
        finally:
            stream.close()
    if fix:
        fix_oni_cropping(path)
    return frames


# The ONI format as OpenNI 2 writes it (Source/Core/OniDataRecords.h, all packed, little-endian) and reads
# it (Source/Drivers/OniFile/DataRecords.h): a file header, then records, each a header + fields + payload.
_FILE_HEADER = struct.Struct("<4sBBHIQI")     # identity "NI10", version (u8 u8 u16 u32), max timestamp, max node id
_RECORD_HEADER = struct.Struct("<IIIIIQ")     # magic, type, node id, fields size (header included), payload size,
                                              # undo record position (previous record of the same kind, 0 = none)
_SEEK_ENTRY = struct.Struct("<QIQ")           # DataIndexEntry: timestamp, configuration id, record position
_RECORD_MAGIC = 0x0052494E                    # "NIR\0"
_FIRST_64BIT_VERSION = (1, 0, 1, 0)           # older files have 32-bit positions
_INT_PROPERTY, _REAL_PROPERTY, _STRING_PROPERTY, _GENERAL_PROPERTY = 0x03, 0x04, 0x05, 0x06
_NODE_DATA_BEGIN, _NODE_STATE_READY, _NEW_DATA, _END = 0x08, 0x09, 0x0A, 0x0B
_NODE_ADDED, _SEEK_TABLE = 0x0D, 0x0E
_MAP_NODE_TYPES = {2, 3, 5}                   # depth, image, IR: the nodes the player crops
_CROPPING = b"xnCropping"                     # general property: XnCropping {XnBool; 4 x XnUInt16}, 12 bytes


def _string_field(data: bytes, offset: int) -> tuple[bytes, int]:
    """A record's string field (u32 size with the NUL, then the bytes) -> (string, offset after it)."""
    (size,) = struct.unpack_from("<I", data, offset)
    return data[offset + 4:offset + 4 + size].rstrip(b"\0"), offset + 4 + size


def _records(data: bytes) -> list[tuple[int, int, int, int, int]]:
    """(position, type, node id, fields size, payload size) of each record, up to the end record."""
    out, pos = [], _FILE_HEADER.size
    while pos + _RECORD_HEADER.size <= len(data):
        magic, kind, node, fields, payload, _ = _RECORD_HEADER.unpack_from(data, pos)
        if magic != _RECORD_MAGIC or fields < _RECORD_HEADER.size:
            raise ValueError(f"corrupt ONI file: bad record header at byte {pos}")
        out.append((pos, kind, node, fields, payload))
        if kind == _END:
            return out
        pos += fields + payload
    raise ValueError("truncated ONI file: no end record")


def _cropping_record(node: int) -> bytes:
    """A general-property record setting xnCropping to all zero (cropping off) for `node`."""
    name = _CROPPING + b"\0"
    fields = struct.pack("<I", len(name)) + name + struct.pack("<I", 12) + bytes(12)
    return _RECORD_HEADER.pack(_RECORD_MAGIC, _GENERAL_PROPERTY, node, _RECORD_HEADER.size + len(fields), 0, 0) + fields


def fix_oni_cropping(path: str | os.PathLike) -> int:
    """Make an ONI recording of a device without a cropping property playable; returns how many streams
    needed it (0: nothing to do, the file is left alone).

    OpenNI's recorder writes the xnCropping record only for streams that support cropping (the Kinect's
    PS1080 driver does; Dummy and others do not), and the OniFile player drops every frame of a stream
    whose cropping property is unset. So before each such stream's first frame (its STATE_READY record)
    we insert an all-zero xnCropping record, then move every file position the format stores (record undo
    positions, each node's seek-table position, seek-table entries) past the inserted bytes."""
    path = Path(path)
    data = path.read_bytes()
    identity, *version = _FILE_HEADER.unpack_from(data)[:5]
    if identity != b"NI10" or tuple(version) < _FIRST_64BIT_VERSION:
        raise ValueError(f"{path}: not an ONI file written by OpenNI 2 (identity {identity!r}, version {version})")
    records = _records(data)
    maps, cropped, first_data = set(), set(), {}
    for pos, kind, node, _, _ in records:
        if kind == _NODE_ADDED:
            _, after_name = _string_field(data, pos + _RECORD_HEADER.size)
            if struct.unpack_from("<I", data, after_name)[0] in _MAP_NODE_TYPES:
                maps.add(node)
        elif kind in (_INT_PROPERTY, _REAL_PROPERTY, _STRING_PROPERTY, _GENERAL_PROPERTY):
            if _string_field(data, pos + _RECORD_HEADER.size)[0] == _CROPPING:
                cropped.add(node)
        elif kind in (_NODE_STATE_READY, _NODE_DATA_BEGIN, _NEW_DATA):
            first_data.setdefault(node, pos)
    inserts = {first_data[node]: _cropping_record(node) for node in sorted(maps - cropped) if node in first_data}
    if not inserts:
        return 0

    def moved(p: int) -> int:
        return p + sum(len(r) for at, r in inserts.items() if at <= p) if p else 0

    out = bytearray(data[:_FILE_HEADER.size])
    undo_at = _RECORD_HEADER.size - 8
    for pos, kind, node, fields, payload in records:
        out += inserts.get(pos, b"")
        record = bytearray(data[pos:pos + fields + payload])
        struct.pack_into("<Q", record, undo_at, moved(struct.unpack_from("<Q", record, undo_at)[0]))
        if kind == _NODE_ADDED:      # its last field is the position of the node's seek table
            struct.pack_into("<Q", record, fields - 8, moved(struct.unpack_from("<Q", record, fields - 8)[0]))
        elif kind == _SEEK_TABLE:    # payload: a DataIndexEntry per frame (entry 0 empty)
            for at in range(fields, len(record) - _SEEK_ENTRY.size + 1, _SEEK_ENTRY.size):
                timestamp, configuration, target = _SEEK_ENTRY.unpack_from(record, at)
                _SEEK_ENTRY.pack_into(record, at, timestamp, configuration, moved(target))
        out += record
    pos, _, _, fields, payload = records[-1]
    out += data[pos + fields + payload:]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(out)
    os.replace(tmp, path)
    return len(inserts)


# --- NiTE 2 skeletons ----------------------------------------------------------------------------------------

NITE_JOINT_COUNT = 15                 # NiteJointType 0..14 is the nite2 layout's order
NITE_STATUS_OK = 0
NITE_SKELETON_TRACKED = 2             # NiteSkeletonState
NITE_USER_STATE_NEW, NITE_USER_STATE_LOST = 2, 4
TRACKED_CONFIDENCE = 0.5              # positionConfidence >= this: TRACKED; > 0: INFERRED; else NOT_TRACKED


class _NitePoint3f(Structure):
    _fields_ = [("x", c_float), ("y", c_float), ("z", c_float)]


class _NiteSkeletonJoint(Structure):
    _fields_ = [("jointType", c_int), ("position", _NitePoint3f), ("positionConfidence", c_float),
                ("orientation", c_float * 4), ("orientationConfidence", c_float)]


class _NiteSkeleton(Structure):
    _fields_ = [("joints", _NiteSkeletonJoint * NITE_JOINT_COUNT), ("state", c_int)]


class _NiteUserData(Structure):
    _fields_ = [("id", c_short), ("boundingBox", _NitePoint3f * 2), ("centerOfMass", _NitePoint3f), ("state", c_int),
                ("skeleton", _NiteSkeleton), ("poses", c_int * 4)]   # poses: NitePoseData {type, state} x 2


class _NitePlane(Structure):
    _fields_ = [("point", _NitePoint3f), ("normal", _NitePoint3f)]


class _NiteUserMap(Structure):
    _fields_ = [("pixels", POINTER(c_short)), ("width", c_int), ("height", c_int), ("stride", c_int)]


class _NiteUserTrackerFrame(Structure):
    _fields_ = [("userCount", c_int), ("pUser", POINTER(_NiteUserData)), ("userMap", _NiteUserMap),
                ("pDepthFrame", POINTER(_OniFrame)), ("timestamp", c_uint64), ("frameIndex", c_int),
                ("floorConfidence", c_float), ("floor", _NitePlane)]


_READY_CALLBACK = ctypes.CFUNCTYPE(None, c_void_p)   # OniGeneralCallback


class _NiteUserTrackerCallbacks(Structure):
    _fields_ = [("readyForNextFrame", _READY_CALLBACK)]


class _CppSensorInfo(Structure):
    """openni::SensorInfo (OpenNI.h): const OniSensorInfo*, then Array<VideoMode> {data, count, owner}."""
    _fields_ = [("pInfo", c_void_p), ("modes", c_void_p), ("modeCount", c_int), ("modesOwned", c_bool)]


class _CppDevice(Structure):
    """openni::Device as laid out by OpenNI.h (1040 bytes on x86-64): niteInitializeUserTrackerByDevice takes
    a pointer to that C++ object, not an OniDeviceHandle, and NiTE reads the handle out of it."""
    _fields_ = [("pPlaybackControl", c_void_p), ("device", c_void_p), ("deviceInfo", _OniDeviceInfo),
                ("sensorInfo", _CppSensorInfo * ONI_MAX_SENSORS), ("isOwner", c_bool)]


_NITE_PROTOTYPES = {
    "niteInitialize": (c_int, []),
    "niteShutdown": (None, []),
    "niteInitializeUserTrackerByDevice": (c_int, [c_void_p, POINTER(_HANDLE)]),
    "niteShutdownUserTracker": (c_int, [_HANDLE]),
    "niteStartSkeletonTracking": (c_int, [_HANDLE, c_short]),
    "niteRegisterUserTrackerCallbacks": (c_int, [_HANDLE, POINTER(_NiteUserTrackerCallbacks), c_void_p]),
    "niteUnregisterUserTrackerCallbacks": (None, [_HANDLE, POINTER(_NiteUserTrackerCallbacks)]),
    "niteReadUserTrackerFrame": (c_int, [_HANDLE, POINTER(POINTER(_NiteUserTrackerFrame))]),
    "niteUserTrackerFrameRelease": (c_int, [_HANDLE, POINTER(_NiteUserTrackerFrame)]),
}


def find_nite(path: str | os.PathLike | None = None) -> Path:
    """The NiTE 2 folder: `path`, else $PHYSKEL_NITE2_DIR; it must hold libNiTE2.so, NiTE.ini and NiTE2/."""
    given = path if path is not None else os.environ.get(ENV_NITE2_DIR) or None
    hint = ("NiTE2 not found: it is proprietary and not packaged; install NiTE 2 (libNiTE2.so, NiTE.ini, NiTE2/) "
            f"and set {ENV_NITE2_DIR}=/path/to/that/folder")
    if given is None:
        raise NiTE2NotFound(f"{hint} ({ENV_NITE2_DIR} is not set)")
    folder = Path(given)
    missing = [name for name, ok in (("libNiTE2.so", (folder / "libNiTE2.so").is_file()),
                                     ("NiTE.ini", (folder / "NiTE.ini").is_file()),
                                     ("NiTE2/", (folder / "NiTE2").is_dir())) if not ok]
    if missing:
        raise NiTE2NotFound(f"{hint} (no {', '.join(missing)} in {folder})")
    return folder


_chdir_lock = threading.Lock()


@contextmanager
def _working_directory(folder: Path):
    """NiTE 2 finds NiTE.ini and its NiTE2/ data relative to the working directory, so it is initialised
    from inside its own folder (process-wide, briefly, under a lock)."""
    with _chdir_lock:
        previous = os.getcwd()
        os.chdir(folder)
        try:
            yield
        finally:
            os.chdir(previous)


def _body(user: _NiteUserData) -> Body | None:
    """A tracked user's skeleton in nite2 order: mm -> m; confidence >= 0.5 TRACKED, > 0 INFERRED, else
    NOT_TRACKED with NaN. None for a user without a tracked skeleton (new, calibrating, lost)."""
    if user.state & NITE_USER_STATE_LOST or user.skeleton.state != NITE_SKELETON_TRACKED:
        return None
    positions = np.full((NITE_JOINT_COUNT, 3), np.nan)
    state = np.full(NITE_JOINT_COUNT, NOT_TRACKED, dtype=np.uint8)
    for joint in user.skeleton.joints:
        k, confidence = joint.jointType, joint.positionConfidence
        if 0 <= k < NITE_JOINT_COUNT and confidence > 0:
            positions[k] = (joint.position.x / 1000.0, joint.position.y / 1000.0, joint.position.z / 1000.0)
            state[k] = TRACKED if confidence >= TRACKED_CONFIDENCE else INFERRED
    return Body(int(user.id), positions, state)


def _gravity(frame: _NiteUserTrackerFrame) -> np.ndarray | None:
    """Gravity (3,) m/s^2 in the sensor frame from NiTE's floor plane (its normal points up), or None
    while NiTE has no floor."""
    normal = np.array([frame.floor.normal.x, frame.floor.normal.y, frame.floor.normal.z], dtype=np.float64)
    norm = np.linalg.norm(normal)
    if not (frame.floorConfidence > 0 and np.isfinite(norm) and norm > 0):
        return None
    return -G * normal / norm


class NiteSource:
    """Live skeletons from NiTE 2's user tracker on an OpenNI 2 device, as the daemon's source interface:
    `.layout`, `.sensor`, `.frames()` (blocking generator of Frame) and `.stop()` (from any thread; frames()
    then returns within 0.1 s). `.gravity` is the latest gravity from NiTE's floor plane, or None.

    The device is opened here, so a missing NiTE, OpenNI or sensor is reported at once; frames() releases
    everything when it ends (close() does it if frames() is never run)."""

    layout = "nite2"
    POLL = 0.1   # s between checks of stop() while waiting for NiTE

    def __init__(self, uri: str | None = None, nite_path: str | os.PathLike | None = None,
                 library: str | os.PathLike | None = None):
        folder = find_nite(nite_path)
        self.gravity: np.ndarray | None = None
        self._stop, self._ready = threading.Event(), threading.Event()
        self._nite, self._tracker, self._callbacks, self._device = None, _HANDLE(), None, None
        self._openni = OpenNI2(library)
        self._openni.initialize()
        try:
            self._device = self._openni.open(uri)
            self.sensor = f"openni2:{self._device.info.name or self._device.info.uri}"
            try:
                nite = ctypes.CDLL(str(folder / "libNiTE2.so"), mode=ctypes.RTLD_GLOBAL)
            except OSError as e:
                raise NiTE2NotFound(f"cannot load {folder / 'libNiTE2.so'}: {e} (it links against libOpenNI2.so, "
                                    f"which `apt-get install {APT_PACKAGES}` provides)") from None
            for fn, (restype, argtypes) in _NITE_PROTOTYPES.items():
                getattr(nite, fn).restype, getattr(nite, fn).argtypes = restype, argtypes
            with _working_directory(folder):
                self._nite_check(nite.niteInitialize(), "niteInitialize")
                self._nite = nite
                self._cpp_device = _CppDevice(device=self._device.handle.value, deviceInfo=self._device.raw_info)
                self._nite_check(nite.niteInitializeUserTrackerByDevice(byref(self._cpp_device), byref(self._tracker)),
                                 "niteInitializeUserTrackerByDevice")
            callbacks = _NiteUserTrackerCallbacks(_READY_CALLBACK(lambda _cookie: self._ready.set()))
            self._nite_check(nite.niteRegisterUserTrackerCallbacks(self._tracker, byref(callbacks), None),
                             "niteRegisterUserTrackerCallbacks")
            self._callbacks = callbacks   # kept alive: NiTE calls it from its own thread
        except BaseException:
            self.close()
            raise

    @staticmethod
    def _nite_check(status: int, what: str) -> None:
        if status != NITE_STATUS_OK:
            raise NiTE2Error(f"{what} failed (NiTE status {status})")

    def stop(self) -> None:
        self._stop.set()

    def frames(self):
        try:
            while not self._stop.is_set():
                if not self._ready.wait(self.POLL):
                    continue
                self._ready.clear()
                pointer = POINTER(_NiteUserTrackerFrame)()
                self._nite_check(self._nite.niteReadUserTrackerFrame(self._tracker, byref(pointer)),
                                 "niteReadUserTrackerFrame")
                try:
                    frame = pointer.contents
                    users = [frame.pUser[i] for i in range(frame.userCount)]
                    for user in users:
                        if user.state & NITE_USER_STATE_NEW:
                            self._nite.niteStartSkeletonTracking(self._tracker, user.id)
                    bodies = tuple(b for b in map(_body, users) if b is not None)
                    gravity = _gravity(frame)
                    t = frame.timestamp / 1e6
                finally:
                    self._nite.niteUserTrackerFrameRelease(self._tracker, pointer)
                if gravity is not None:
                    self.gravity = gravity
                yield Frame(t, bodies)
        finally:
            self.close()

    def close(self) -> None:
        """Release the tracker, NiTE, the device and the OpenNI context (idempotent)."""
        if self._nite is not None:
            if self._callbacks is not None:
                self._nite.niteUnregisterUserTrackerCallbacks(self._tracker, byref(self._callbacks))
                self._callbacks = None
            if self._tracker:
                self._nite.niteShutdownUserTracker(self._tracker)
                self._tracker = _HANDLE()
            self._nite.niteShutdown()
            self._nite = None
        if self._device is not None:
            self._device.close()
            self._device = None
        self._openni.shutdown()
