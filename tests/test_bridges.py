"""The avatar bridges end to end: a real daemon subprocess replays a real recording, a real bridge
subprocess follows it, and a real python-osc UDP server on 127.0.0.1 receives what the bridge sends: OSC
names and argument types, unit quaternions, one bundle per corrected frame (matched by its time or its
joints), VRChat's 60 Hz cap on the frames' time, VMC's local rotations composed down the hierarchy
against the corrected skeleton's bone directions, and the life cycle (a body that vanishes is said to be
gone, the daemon restarting, exit 0 on SIGTERM). Rates in Hz are benchmarks/latency.py's."""
import json
import threading
from collections import Counter
import time

import numpy as np
import pytest
from pythonosc import osc_server
from pythonosc.parsing import osc_types
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_packet import OscPacket

from physkel.dynamics.layouts import KINECT_V2
from physkel.dynamics.api import forward_kinematics
from physkel.dynamics.model import Data
from physkel.dynamics.orientation import template
from physkel.service.protocol import decode_frame

from service_helpers import FIXTURE, REPO, collecting_frames, endpoint, free_port, physkel, terminate

M = np.diag([-1.0, 1.0, 1.0])   # sensor -> Unity
UP, DOWN, LEFT, RIGHT = (0, 1, 0), (0, -1, 0), (-1, 0, 0), (1, 0, 0)   # Unity, an avatar facing +z
_foot = template("kinect_v2").rest_direction[KINECT_V2.index("FootLeft")]     # anterior, up, right
FOOT_L, FOOT_R = (_foot[2], _foot[1], _foot[0]), (-_foot[2], _foot[1], _foot[0])
# Unity bone: (parent, T-pose direction, Kinect v2 joints at its origin and end)
VMC_BONES = {
    "Hips": (None, None, ("SpineBase", "SpineBase")),
    "Spine": ("Hips", UP, ("SpineBase", "SpineMid")), "Chest": ("Spine", UP, ("SpineMid", "SpineShoulder")),
    "Neck": ("Chest", UP, ("SpineShoulder", "Neck")), "Head": ("Neck", UP, ("Neck", "Head")),
    **{f"{s}Shoulder": ("Chest", d, ("SpineShoulder", f"Shoulder{s}")) for s, d in (("Left", LEFT), ("Right", RIGHT))},
    **{f"{s}UpperArm": (f"{s}Shoulder", d, (f"Shoulder{s}", f"Elbow{s}"))
       for s, d in (("Left", LEFT), ("Right", RIGHT))},
    **{f"{s}LowerArm": (f"{s}UpperArm", d, (f"Elbow{s}", f"Wrist{s}")) for s, d in (("Left", LEFT), ("Right", RIGHT))},
    **{f"{s}Hand": (f"{s}LowerArm", d, (f"Wrist{s}", f"Hand{s}")) for s, d in (("Left", LEFT), ("Right", RIGHT))},
    **{f"{s}UpperLeg": ("Hips", DOWN, (f"Hip{s}", f"Knee{s}")) for s in ("Left", "Right")},
    **{f"{s}LowerLeg": (f"{s}UpperLeg", DOWN, (f"Knee{s}", f"Ankle{s}")) for s in ("Left", "Right")},
    **{f"{s}Foot": (f"{s}LowerLeg", d, (f"Ankle{s}", f"Foot{s}")) for s, d in (("Left", FOOT_L), ("Right", FOOT_R))},
}
# VRChat and VMT bundles carry no time: they are matched to frames by their joints, so the recording must be
# longer than the test (a second lap would repeat the first one's joints)
SAMPLE = REPO / "service/samples/Ges01_wavehand.csv"
LIMBS = [n for n in VMC_BONES if any(k in n for k in ("Arm", "Hand", "Leg", "Foot"))]


class Receiver(Dispatcher):
    """A python-osc UDP server on 127.0.0.1 in a thread; keeps each datagram with its arrival time."""

    def __init__(self):
        super().__init__()
        self.set_default_handler(lambda *a: None)
        self.datagrams: list[tuple[float, bytes]] = []
        self.lock = threading.Lock()
        self.server = osc_server.ThreadingOSCUDPServer(("127.0.0.1", free_port()), self)
        self.port = self.server.server_address[1]
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def call_handlers_for_packet(self, data, client_address):
        with self.lock:
            self.datagrams.append((time.monotonic(), data))
        return super().call_handlers_for_packet(data, client_address)

    def bundles(self):
        """[(arrival, [(address, typetags, args), ...])] of every datagram, each of which must be a bundle."""
        with self.lock:
            grams = list(self.datagrams)
        out = []
        for at, data in grams:
            assert OscBundle.dgram_is_bundle(data), "every datagram is one OSC bundle"
            messages = []
            for timed in OscPacket(data).messages:
                m = timed.message
                _, i = osc_types.get_string(m.dgram, 0)
                tags, _ = osc_types.get_string(m.dgram, i)
                messages.append((m.address, tags, list(m.params)))
            out.append((at, messages))
        return out

    def wait(self, n: int, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if len(self.datagrams) >= n:
                    return True
            time.sleep(0.05)
        return False

    def close(self):
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receiver():
    r = Receiver()
    yield r
    r.close()


def serve(port, sensor, recording=FIXTURE):
    """The daemon replaying a real Kinect v2 recording at its own pace, looped (time running on)."""
    return ["serve", "--source", f"replay:{recording}?speed=1&loop=1",
            "--listen", endpoint(port), "--sensor-id", sensor]


def bridge(kind, port, sensor, udp, *extra):
    return ["bridge", kind, "--connect", endpoint(port), "--sensor-id", sensor, "--to", f"127.0.0.1:{udp}", *extra]


def once(frames: int, bundles_per_frame: list[int]) -> None:
    """One bundle per corrected frame: never two, and none missing but for the few frames the daemon's
    publisher may drop on a loaded machine (it uses Zenoh's DROP congestion control: late frames are not
    worth sending), so that the test subscriber got a frame the bridge did not. Counted from the bridge's
    first bundle: frames published before its Zenoh session reached the daemon (it retries with a backoff
    while a first-run daemon compiles) were never its to send."""
    start = next((i for i, n in enumerate(bundles_per_frame) if n), len(bundles_per_frame))
    sent = bundles_per_frame[start:]
    assert frames >= 70 and len(sent) >= 50 and max(sent) == 1, bundles_per_frame
    assert sum(sent) >= 0.9 * len(sent), bundles_per_frame


def rotation(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def angle(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def events(stderr: str, name: str) -> list[dict]:
    out = []
    for line in stderr.splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if record.get("event") == name:
            out.append(record)
    return out


def corrected_by_time(collector):
    with collector.lock:
        return {round(f.t, 3): f for f in map(decode_frame, collector.payloads)}


def check_vmc(bundles, frames, mirror=False):
    """Names, types, unit quaternions and the composed-rotation check on every received pose bundle;
    returns the worst limb angle (degrees) and the number of frames checked."""
    worst, checked = 0.0, 0
    index = {n: i for i, n in enumerate(KINECT_V2.names)}
    for _, messages in bundles:
        addresses = [a for a, _, _ in messages]
        assert addresses[-2:] == ["/VMC/Ext/OK", "/VMC/Ext/T"]
        ok, t = messages[-2], messages[-1]
        assert ok[1] == ",iiii" and t[1] == ",f"
        if ok[2][0] == 0:         # the followed body is gone: no pose in this bundle
            assert addresses == ["/VMC/Ext/OK", "/VMC/Ext/T"]
            continue
        assert ok[2] == [1, 3, 0, 1]
        assert addresses[0] == "/VMC/Ext/Root/Pos" and messages[0][1] == ",sfffffff"
        assert messages[0][2] == ["root", 0, 0, 0, 0, 0, 0, 1]
        bones = {args[0]: args[1:] for a, tags, args in messages if a == "/VMC/Ext/Bone/Pos"}
        assert all(tags == ",sfffffff" for a, tags, _ in messages if a == "/VMC/Ext/Bone/Pos")
        assert set(bones) == set(VMC_BONES) and len(addresses) == len(VMC_BONES) + 3
        for v in bones.values():
            assert abs(np.linalg.norm(v[3:]) - 1) < 1e-5 and np.isfinite(v).all()
        frame = frames.get(round(t[2][0], 3))
        if frame is None:
            continue
        joints = frame.bodies[0].joints.astype(np.float64)
        world = {}
        for name, (parent, direction, (origin, end)) in VMC_BONES.items():   # parents come first
            world[name] = (np.eye(3) if parent is None else world[parent]) @ rotation(bones[name][3:])
            if direction is None:
                continue
            if mirror:   # the image: the other side's bone, reflected through x = 0 (Unity x = sensor x)
                swap = lambda j: j.replace("Left", "#").replace("Right", "Left").replace("#", "Right")
                measured = joints[index[swap(end)]] - joints[index[swap(origin)]]
            else:
                measured = M @ (joints[index[end]] - joints[index[origin]])
            err = angle(world[name] @ np.asarray(direction, float), measured)
            if name in LIMBS:
                worst = max(worst, err)
            assert err < 3.0, (name, err)
        checked += 1
    return worst, checked


def test_vmc_bones_types_rate_composed_rotations_mirror_gone_and_daemon_restart(receiver):
    port, sensor = free_port(), "avm"
    mirrored = Receiver()
    try:
        with physkel(*bridge("vmc", port, sensor, receiver.port)) as plain, \
                physkel(*bridge("vmc", port, sensor, mirrored.port, "--mirror")) as mirror:
            with physkel(*serve(port, sensor)) as daemon:      # the bridges first: nobody to join yet
                with collecting_frames(port, sensor) as frames:
                    first = len(receiver.datagrams)     # bundles from here on have their frame collected too
                    assert receiver.wait(first + 70, timeout=40) and mirrored.wait(first + 70, timeout=10)
                assert terminate(daemon)[0] == 0     # the body vanishes with the daemon: said a second later
            time.sleep(1.6)
            corrected = corrected_by_time(frames)
            bundles = receiver.bundles()
            with physkel(*serve(port, sensor)) as daemon:      # the daemon restarts: the bridge goes on
                assert receiver.wait(len(bundles) + 10, timeout=40)
                assert terminate(daemon)[0] == 0
            assert plain.poll() is None
            assert terminate(plain)[0] == 0 and terminate(mirror)[0] == 0
            stderr = plain.communicate()[1]
        sent = Counter(m[-1][2][0] for _, m in bundles if m[-2][2][0] == 1)     # /VMC/Ext/T of posed bundles
        once(len(corrected), [sent[float(np.float32(f.t))] for f in corrected.values()])
        worst, checked = check_vmc(bundles, corrected)
        assert checked >= 0.8 * len(bundles[first + 1:]) and worst < 3.0
        assert bundles[-1][1][-2][2] == [0, 0, 0, 0]           # gone, said once the frames stopped
        assert sum(m[-2][2][0] == 0 for _, m in bundles) == 1
        worst_m, checked_m = check_vmc(mirrored.bundles(), corrected, mirror=True)
        assert checked_m >= 60 and worst_m < 3.0
        after = receiver.bundles()[len(bundles):]
        assert sum(m[-2][2] == [1, 3, 0, 1] for _, m in after) >= 10   # posing again after the restart
        followed = [e["body"] for e in events(stderr, "following")]
        assert len(followed) >= 2 and followed[0] == corrected[min(corrected)].bodies[0].id
        assert events(stderr, "gone")
    finally:
        mirrored.close()


def unity_euler_matrix(e):
    x, y, z = np.radians(e)
    rx = np.array([[1, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rz = np.array([[np.cos(z), -np.sin(z), 0], [np.sin(z), np.cos(z), 0], [0, 0, 1]])
    return ry @ rx @ rz          # Unity's Quaternion.Euler: z first, then x, then y


def test_vrchat_and_vmt_trackers(receiver):
    port, sensor = free_port(), "avr"
    vmt = Receiver()
    try:
        with physkel(*serve(port, sensor, SAMPLE)) as daemon, \
                physkel(*bridge("vrchat", port, sensor, receiver.port, "--floor", "1.25", "--scale", "1.1")) as br, \
                physkel(*bridge("vmt", port, sensor, vmt.port, "--floor", "0.8")) as bt:
            # collect from the bridges' first bundles on: frames collected while they were still joining
            # (slow on a loaded machine) could reach past one lap, whose joints the next lap repeats
            assert receiver.wait(1, timeout=60) and vmt.wait(1, timeout=60)
            with collecting_frames(port, sensor) as frames:
                first = len(receiver.datagrams)         # bundles from here on have their frame collected too
                assert receiver.wait(first + 70, timeout=40) and vmt.wait(70, timeout=10)
            assert terminate(daemon)[0] == 0           # the body vanishes with the daemon
            time.sleep(1.6)
            assert terminate(br)[0] == 0 and terminate(bt)[0] == 0
        corrected = list(map(decode_frame, frames.payloads))
        assert np.diff([f.t for f in corrected]).min() >= 1 / 60        # slower than VRChat's cap: all sent
        check_vrchat(receiver.bundles(), corrected)
        check_vmt(vmt.bundles(), corrected)
    finally:
        vmt.close()


TRACKER_JOINTS = ("SpineBase", "SpineShoulder", "AnkleLeft", "AnkleRight", "KneeLeft", "KneeRight", "ElbowLeft",
                  "ElbowRight", "Head")     # where trackers 1-8 and the head sit


def frame_of(positions, corrected, floor: float, scale: float) -> int | None:
    """The index of the corrected frame whose joints the trackers' positions (n, 3; Unity axes, lifted by
    `floor` and scaled) are, or None when none is within 1e-4 m."""
    at = [KINECT_V2.index(j) for j in TRACKER_JOINTS[:len(positions)]]
    expect = np.array([f.bodies[0].joints[at] for f in corrected], float) @ M    # (frames, n, 3) Unity
    err = np.abs(expect - (np.asarray(positions) / scale - (0, floor, 0))).max(axis=(1, 2))
    i = int(np.argmin(err))
    return i if err[i] <= 1e-4 else None


def check_vrchat(bundles, corrected):
    """Names, types and ranges of every bundle; one bundle per collected frame, its trackers where the
    frame's joints are; rotations: the upper arm (tracker 7) and the hip (tracker 1) turn the T-pose
    directions onto the corrected bones."""
    expected = [f"/tracking/trackers/{n}/{w}" for n in [*map(str, range(1, 9)), "head"]
                for w in ("position", "rotation")]
    n = KINECT_V2.index
    sent = Counter()
    for _, messages in bundles:
        assert [a for a, _, _ in messages] == expected
        assert all(tags == ",fff" for _, tags, _ in messages)
        assert all(0 <= v < 360 for a, _, args in messages if a.endswith("rotation") for v in args)
        got = dict((a, np.array(args)) for a, _, args in messages)
        pos = [got[f"/tracking/trackers/{a}/position"] for a in [*map(str, range(1, 9)), "head"]]
        i = frame_of(pos, corrected, floor=1.25, scale=1.1)
        if i is None:          # a frame sent before the test's subscriber joined
            continue
        sent[i] += 1
        j = corrected[i].bodies[0].joints.astype(float)
        arm = M @ (j[n("ElbowLeft")] - j[n("ShoulderLeft")])
        assert angle(unity_euler_matrix(got["/tracking/trackers/7/rotation"]) @ LEFT, arm) < 3.0
        spine = M @ (j[n("SpineMid")] - j[n("SpineBase")])
        assert angle(unity_euler_matrix(got["/tracking/trackers/1/rotation"]) @ UP, spine) < 10.0
    once(len(corrected), [sent[i] for i in range(len(corrected))])


def check_vmt(bundles, corrected):
    on = [(at, m) for at, m in bundles if m[0][2][1] == 1]
    for _, messages in bundles:
        assert [a for a, _, _ in messages] == ["/VMT/Room/Unity"] * 8
        assert all(tags == ",ii" + "f" * 8 for _, tags, _ in messages)
        assert [args[0] for _, _, args in messages] == list(range(8))
        assert all(args[2] == 0.0 and abs(np.linalg.norm(args[6:]) - 1) < 1e-5 for _, _, args in messages)
    sent = Counter(frame_of([args[3:6] for _, _, args in m], corrected, floor=0.8, scale=1.0) for _, m in on)
    once(len(corrected), [sent[i] for i in range(len(corrected))])
    feet = np.array([[m[2][2][4], m[3][2][4]] for _, m in on])      # y of the feet trackers
    assert (feet > 0.8 - 1.5).all() and (feet < 0.8 + 0.5).all()
    assert bundles[-1][1][0][2][1] == 0 and all(args[1] == 0 for _, _, args in bundles[-1][1])
    assert sum(m[0][2][1] == 0 for _, m in bundles) == 1         # disabled once


def test_vrchat_sends_at_most_60_frames_a_second_of_sensor_time(receiver):
    """Frames every 1/240 s of sensor time: every fourth is sent; at 30 Hz every one (no wall clock in it)."""
    from physkel.dynamics.frames import CorrectedBody, CorrectedFrame
    from physkel.dynamics.orientation import Orientation
    from physkel.service.bridges.vrchat import VRChat

    model = template("kinect_v2")
    joints = forward_kinematics(model, Data(model), model.neutral()).astype(np.float32)
    orient = Orientation(KINECT_V2).pose(model.neutral(), joints.astype(np.float64)).astype(np.float32)
    body = CorrectedBody(1, joints, joints, np.zeros(25, np.uint8), np.zeros(25, np.float32), orient=orient)
    bridge = VRChat(("127.0.0.1", receiver.port), floor=1.0)
    for k in range(240):                                      # one second at 240 Hz
        bridge.send(CorrectedFrame(k, float(np.float32(k / 240)), "kinect_v2", "s", (body,)), body)
    for k in range(30):                                       # a new source (time back to 0), 30 Hz
        bridge.send(CorrectedFrame(k, float(np.float32(k / 30)), "kinect_v2", "s", (body,)), body)
    assert receiver.wait(90, timeout=10)
    time.sleep(0.3)
    assert len(receiver.datagrams) == 60 + 30


def test_body_selection():
    from physkel.dynamics.frames import CorrectedBody, CorrectedFrame
    from physkel.service.bridges.follow import Follow, parse_target

    def body(bid, z):
        j = np.zeros((25, 3), np.float32)
        j[:, 2] = z
        return CorrectedBody(bid, j, j, np.zeros(25, np.uint8), np.zeros(25, np.float32),
                             orient=np.tile(np.float32([0, 0, 0, 1]), (25, 1)))

    def frame(*bodies):
        return CorrectedFrame(0, 0.0, "kinect_v2", "s", bodies)

    near = Follow("nearest")
    assert near.choose(frame(body(1, 3.0), body(2, 2.0))).id == 2            # the nearest
    assert near.choose(frame(body(1, 1.5), body(2, 2.0))).id == 2            # kept while it is seen
    assert near.choose(frame(body(1, 1.5), body(3, 1.0))).id == 3            # gone: the nearest again
    assert near.choose(frame()) is None and near.current is None
    by_id = Follow("1")
    assert by_id.choose(frame(body(2, 1.0))) is None
    assert by_id.choose(frame(body(2, 1.0), body(1, 4.0))).id == 1
    j = body(5, 1.0).joints
    no_orient = frame(CorrectedBody(5, j, j, np.zeros(25, np.uint8), np.zeros(25, np.float32)))
    assert Follow("nearest").choose(no_orient) is None                       # nothing to send without orient
    for bad in ("near", "-1", "1.5"):
        with pytest.raises(ValueError, match=r"^--body"):
            Follow(bad)
    assert parse_target("127.0.0.1:39539") == ("127.0.0.1", 39539)
    for bad in ("127.0.0.1", ":9000", "host:0", "host:x"):
        with pytest.raises(ValueError, match=r"^--to"):
            parse_target(bad)
