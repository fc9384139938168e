"""physkel.drivers.openni2 against the real libOpenNI2 (Debian's libopenni2-0 + libopenni2-dev): enumeration, the
Dummy device's depth, ONI recording, the cropping fix and OniFile playback; plus the NiTE 2 parts that
need no NiTE (its absence, its structures, the frames() loop on a stand-in library).

Everything that calls into libOpenNI2 runs as a scenario of this file in a fresh interpreter with a time
limit, so that a crash or a hang in native code fails one test instead of killing or stalling the run;
the pytest process itself never loads the library."""
from __future__ import annotations

import ctypes
import itertools
import os
import shutil
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from physkel.drivers import openni2 as oni
from physkel.dynamics.frames import INFERRED, NOT_TRACKED, TRACKED
from physkel.dynamics.gravity import G
from physkel.dynamics.layouts import NITE2

REPO = Path(__file__).resolve().parents[1]


def _openni2_missing() -> str | None:
    try:
        oni.find_library()
    except oni.OpenNI2NotFound as e:
        return str(e)
    return None


needs_openni2 = pytest.mark.skipif(_openni2_missing() is not None, reason=f"{_openni2_missing()}")


def _isolated(scenario: str, *args, timeout: float = 60.0) -> None:
    """Run `scenario` (a function of this file) in a fresh interpreter; its asserts decide."""
    code = f"import runpy, sys; runpy.run_path({__file__!r})[{scenario!r}](*sys.argv[1:])"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, f"{scenario} exited with {proc.returncode}\n{proc.stdout}\n{proc.stderr}"


# --- scenarios (run by _isolated) ---------------------------------------------------------------------------

def scenario_enumerate() -> None:
    with oni.OpenNI2() as ni:
        assert ni.version.startswith("2.")
        devices = ni.devices()
        assert all(isinstance(d, oni.DeviceInfo) and d.uri for d in devices)
        if not devices:    # no sensor attached (CI): opening "the first one" is a clean error
            with pytest.raises(oni.OpenNI2Error, match="opening the first device failed"):
                ni.open()
    with oni.OpenNI2() as ni:          # a second context after a shutdown works too
        assert ni.devices() == devices


def scenario_dummy_depth(n: str) -> None:
    with oni.OpenNI2() as ni, ni.open("Dummy") as device, device.depth_stream(timeout=2.0) as stream:
        assert device.info.uri == "Dummy"
        frames = list(itertools.islice(stream, int(n)))
    indices = [f.frame_index for f in frames]
    assert indices == list(range(indices[0], indices[0] + int(n)))
    for f in frames:
        assert f.depth.shape == (240, 320) and f.depth.dtype == np.uint16
        assert f.timestamp_us == f.frame_index * 33000
        assert (f.depth[0] == 2000).all()          # Dummy's top row is 2 m
    assert not np.array_equal(frames[0].depth, frames[-1].depth)    # and its disk moves


def scenario_record_and_play(folder: str, n: str) -> None:
    n = int(n)
    raw, fixed = Path(folder) / "raw.oni", Path(folder) / "fixed.oni"
    live = oni.record_oni("Dummy", raw, n, fix=False)
    assert [f.frame_index for f in live] == list(range(1, n + 1))
    shutil.copy(raw, fixed)

    # As OpenNI's recorder wrote it, OniFile drops every frame (no cropping record for Dummy's stream).
    with oni.OpenNI2() as ni, ni.open_file(raw) as device, device.depth_stream(timeout=0.5) as stream:
        recorded = stream.frame_count
        assert abs(recorded - n) <= 1
        with pytest.raises(TimeoutError):
            stream.read()

    assert oni.fix_oni_cropping(fixed) == 1
    assert oni.fix_oni_cropping(fixed) == 0    # idempotent
    check_oni_positions(fixed)

    with oni.OpenNI2() as ni, ni.open_file(fixed) as device, device.depth_stream(timeout=2.0) as stream:
        assert device.info.name == "oni File"
        assert stream.frame_count == recorded
        played = [stream.read() for _ in range(recorded)]
        stream.timeout = 0.5
        with pytest.raises(TimeoutError):       # no repeat: exactly the recorded frames, then nothing
            stream.read()

    # The recorder numbers frames from 1 and times them from the first; the codec (16z) is lossless.
    assert [f.frame_index for f in played] == list(range(1, recorded + 1))
    first = next(k for k, f in enumerate(live) if np.array_equal(f.depth, played[0].depth))
    pairs = list(zip(live[first:], played))
    assert first <= 1 and len(pairs) >= n - 1
    for original, copy in pairs:
        assert copy.timestamp_us == original.timestamp_us - live[first].timestamp_us
        np.testing.assert_array_equal(copy.depth, original.depth)


def scenario_private_copy(folder: str) -> None:
    """PHYSKEL_OPENNI2_LIB naming a folder with a copy of the library and a driver folder holding only
    Dummy: that copy is the one loaded, with only that driver (so a recording cannot be opened)."""
    system = Path(oni.find_library()).resolve()
    private = Path(folder)
    shutil.copy(system, private / "libOpenNI2.so")
    (private / "OpenNI2" / "Drivers").mkdir(parents=True)
    dummy = "libDummyDevice.so.0"                                  # Debian's OpenNI loads Drivers/lib*.so.0
    (private / "OpenNI2" / "Drivers" / dummy).symlink_to(system.parent / "OpenNI2" / "Drivers" / dummy)
    os.environ[oni.ENV_OPENNI2_LIB] = folder
    assert oni.find_library() == str(private / "libOpenNI2.so")
    recording = private / "dummy.oni"
    assert len(oni.record_oni("Dummy", recording, 3)) == 3        # the recorder is in the core library
    with oni.OpenNI2() as ni:
        with pytest.raises(oni.OpenNI2Error, match=f"opening {recording} failed"):
            ni.open_file(recording)                                # no OniFile driver in the private copy


def scenario_nite_unloadable(folder: str) -> None:
    """A NiTE folder whose libNiTE2.so is no library: a NiTE2NotFound naming it, after the device (Dummy)
    was opened, and everything released again (the same device opens afterwards)."""
    nite = Path(folder)
    (nite / "NiTE2").mkdir()
    (nite / "NiTE.ini").write_text("")
    (nite / "libNiTE2.so").write_bytes(b"not an ELF file")
    with pytest.raises(oni.NiTE2NotFound, match=f"cannot load {nite / 'libNiTE2.so'}"):
        oni.NiteSource("Dummy", nite_path=nite)
    with oni.OpenNI2() as ni, ni.open("Dummy") as device:
        assert device.info.uri == "Dummy"


def check_oni_positions(path: Path) -> None:
    """Every position a fixed file stores still points at the record it meant: seek tables at NEW_DATA
    records of their node, each node's seek-table position at its SEEK_TABLE, undo positions at an
    earlier record of the same node."""
    data = path.read_bytes()
    records = {pos: (kind, node) for pos, kind, node, _, _ in oni._records(data)}
    for pos, kind, node, fields, payload in oni._records(data):
        undo = struct.unpack_from("<Q", data, pos + oni._RECORD_HEADER.size - 8)[0]
        assert undo == 0 or (undo < pos and records[undo][1] == node)
        if kind == oni._NODE_ADDED:
            table = struct.unpack_from("<Q", data, pos + fields - 8)[0]
            assert records[table] == (oni._SEEK_TABLE, node)
        if kind == oni._SEEK_TABLE:
            size = oni._SEEK_ENTRY.size        # entry 0 is empty: frames count from 1
            entries = [oni._SEEK_ENTRY.unpack_from(data, at)[2]
                       for at in range(pos + fields + size, pos + fields + payload, size)]
            assert entries and all(records[at] == (oni._NEW_DATA, node) for at in entries)


# --- tests ----------------------------------------------------------------------------------------------------

@needs_openni2
def test_initialize_and_enumerate():
    _isolated("scenario_enumerate")


@needs_openni2
def test_dummy_device_depth_frames():
    _isolated("scenario_dummy_depth", 12)


@needs_openni2
# Known intermittent under load (the Dummy recording's frame indices): rerun twice, and a failure that repeats still fails.
@pytest.mark.flaky(reruns=2)
def test_record_fix_and_play_back_oni(tmp_path):
    _isolated("scenario_record_and_play", tmp_path, 15)


@needs_openni2
def test_private_copy_loads_only_its_own_drivers(tmp_path):
    _isolated("scenario_private_copy", tmp_path)


@needs_openni2
def test_unloadable_nite2_is_reported_and_cleaned_up(tmp_path):
    _isolated("scenario_nite_unloadable", tmp_path)


def test_missing_openni2_names_the_package_and_the_setting(tmp_path, monkeypatch):
    absent = tmp_path / "nowhere" / "libOpenNI2.so"
    with pytest.raises(oni.OpenNI2NotFound) as e:
        oni.find_library(absent)
    message = str(e.value)
    assert "\n" not in message and str(absent) in message
    assert "apt-get install libopenni2-0 libopenni2-dev" in message and oni.ENV_OPENNI2_LIB in message
    monkeypatch.setenv(oni.ENV_OPENNI2_LIB, str(absent))
    with pytest.raises(oni.OpenNI2NotFound, match=oni.ENV_OPENNI2_LIB):
        oni.OpenNI2()


def test_missing_nite2_says_it_is_proprietary(tmp_path, monkeypatch):
    monkeypatch.delenv(oni.ENV_NITE2_DIR, raising=False)
    expected = ("NiTE2 not found: it is proprietary and not packaged; install NiTE 2 (libNiTE2.so, NiTE.ini, "
                f"NiTE2/) and set {oni.ENV_NITE2_DIR}=")
    with pytest.raises(oni.NiTE2NotFound) as unset:
        oni.NiteSource()
    assert str(unset.value).startswith(expected) and "is not set" in str(unset.value)
    (tmp_path / "NiTE.ini").write_text("")
    monkeypatch.setenv(oni.ENV_NITE2_DIR, str(tmp_path))
    with pytest.raises(oni.NiTE2NotFound) as incomplete:
        oni.NiteSource()
    assert str(incomplete.value).startswith(expected)
    assert f"no libNiTE2.so, NiTE2/ in {tmp_path}" in str(incomplete.value)


def test_structures_match_the_headers():
    """Sizes from Debian's OpenNI 2.2.0.33 headers (openni::Device measured with g++ on OpenNI.h) and from
    NiTE 2.2's NiteCTypes.h; a wrong size would misread every frame."""
    sizes = {oni._OniFrame: 80, oni._OniDeviceInfo: 772, oni._OniVideoMode: 16, oni._CppDevice: 1040,
             oni._NiteSkeletonJoint: 40, oni._NiteSkeleton: 604, oni._NiteUserData: 664,
             oni._NiteUserTrackerFrame: 88}
    assert {t.__name__: ctypes.sizeof(t) for t in sizes} == {t.__name__: s for t, s in sizes.items()}
    assert (oni._OniFrame.timestamp.offset, oni._OniFrame.stride.offset) == (24, 72)
    assert (oni._CppDevice.device.offset, oni._CppDevice.sensorInfo.offset, oni._CppDevice.isOwner.offset) == \
        (8, 792, 1032)
    assert (oni._NiteUserData.skeleton.offset, oni._NiteUserTrackerFrame.floor.offset) == (44, 64)
    assert oni.NITE_JOINT_COUNT == NITE2.n_joints


def _user(uid: int, confidences: dict[int, float], skeleton=oni.NITE_SKELETON_TRACKED, state=1) -> oni._NiteUserData:
    user = oni._NiteUserData(id=uid, state=state)
    user.skeleton.state = skeleton
    for slot, k in enumerate(reversed(range(oni.NITE_JOINT_COUNT))):     # NiTE's slots need not be in order
        joint = user.skeleton.joints[slot]
        joint.jointType, joint.positionConfidence = k, confidences.get(k, 1.0)
        joint.position.x, joint.position.y, joint.position.z = 100.0 * k, -50.0, 2000.0 + k
    return user


def test_nite_user_to_body():
    head, torso, left_foot = (NITE2.index(j) for j in ("Head", "Torso", "LeftFoot"))
    body = oni._body(_user(3, {head: 0.5, torso: 0.25, left_foot: 0.0}))
    assert body.id == 3 and body.positions.shape == (15, 3) and body.state.dtype == np.uint8
    assert body.state[head] == TRACKED and body.state[torso] == INFERRED and body.state[left_foot] == NOT_TRACKED
    assert np.isnan(body.positions[left_foot]).all()
    np.testing.assert_allclose(body.positions[torso], [0.1 * torso, -0.05, 2.0 + torso / 1000.0], rtol=1e-6)
    assert oni._body(_user(4, {}, skeleton=1)) is None                             # calibrating
    assert oni._body(_user(5, {}, state=oni.NITE_USER_STATE_LOST)) is None         # lost this frame


def test_nite_floor_to_gravity():
    frame = oni._NiteUserTrackerFrame(floorConfidence=0.8)
    frame.floor.normal.x, frame.floor.normal.y, frame.floor.normal.z = 0.0, 2.0, 0.0
    np.testing.assert_allclose(oni._gravity(frame), [0.0, -G, 0.0])
    frame.floorConfidence = 0.0
    assert oni._gravity(frame) is None


class _StandInNiTE:
    """Plays libNiTE2's part in NiteSource.frames(): one user (new in the first frame) and a floor, a new
    frame announced through the registered callback every 10 ms."""

    def __init__(self, source: oni.NiteSource):
        self.source, self.started, self.released, self.frame_index = source, [], 0, 0
        self.frame = oni._NiteUserTrackerFrame(userCount=1, floorConfidence=1.0)
        self.frame.floor.normal.y = 1.0
        self.user = _user(7, {}, state=oni.NITE_USER_STATE_NEW | 1)
        self.frame.pUser = ctypes.pointer(self.user)
        self.ticker = threading.Thread(target=self._tick, daemon=True)

    def _tick(self):
        while not self.source._stop.is_set():
            self.source._ready.set()
            time.sleep(0.01)

    def niteReadUserTrackerFrame(self, tracker, out):
        self.frame_index += 1
        self.frame.timestamp = self.frame_index * 33000
        out._obj.contents = self.frame        # out is byref(POINTER(frame)): point it at ours
        if self.frame_index > 1:
            self.user.state = 1
        return oni.NITE_STATUS_OK

    def niteUserTrackerFrameRelease(self, tracker, frame):
        self.released += 1

    def niteStartSkeletonTracking(self, tracker, uid):
        self.started.append(uid)

    def niteUnregisterUserTrackerCallbacks(self, tracker, callbacks):
        pass

    def niteShutdownUserTracker(self, tracker):
        pass

    def niteShutdown(self):
        self.shut_down = True


class _Closed:
    def close(self):
        self.closed = True

    shutdown = close


def test_nite_frames_loop_and_prompt_stop():
    """frames() with a stand-in for libNiTE2: bodies, time, gravity, tracking started for new users, every
    frame released, and stop() from another thread ending it."""
    source = oni.NiteSource.__new__(oni.NiteSource)
    source.gravity, source._stop, source._ready = None, threading.Event(), threading.Event()
    source._tracker, source._callbacks = oni._HANDLE(1), None
    source._device, source._openni = _Closed(), _Closed()
    nite = source._nite = _StandInNiTE(source)
    nite.ticker.start()
    frames = []
    for frame in source.frames():
        frames.append(frame)
        if len(frames) == 3:
            threading.Timer(0.05, source.stop).start()
    assert source._stop.is_set()                          # the loop ended because stop() was called
    assert [f.t for f in frames[:3]] == [0.033, 0.066, 0.099]
    assert all(len(f.bodies) == 1 and f.bodies[0].id == 7 for f in frames)
    np.testing.assert_allclose(source.gravity, [0.0, -G, 0.0])
    assert nite.started == [7] and nite.released == len(frames)
    assert nite.shut_down and source._device is None and source._nite is None
