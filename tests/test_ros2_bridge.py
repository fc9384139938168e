"""`physkel bridge ros2` between a real daemon (replaying a real recording) and a Zenoh peer standing in
for zenoh-bridge-ros2dds (its subscriptions on the topic keys are what that bridge declares when RViz
subscribes). The messages are decoded with rosbags' typestore, not with physkel's code."""
import math
import time

import msgpack
import numpy as np
from rosbags.typesys import Stores, get_typestore

from physkel.dynamics.frames import REPAIRED
from physkel.service.bridges.ros2 import SPHERE
from physkel.service.protocol import decode_frame

from service_helpers import FIXTURE, Collector, endpoint, free_port, physkel, session, terminate, wait_alive

TYPES = get_typestore(Stores.ROS2_HUMBLE)


class Raw(Collector):
    """Collects payloads as bytes (CDR is not msgpack)."""

    def __call__(self, sample) -> None:
        with self.lock:
            self.payloads.append(bytes(sample.payload))
            self.messages.append(None)

CDR_LE = b"\x00\x01\x00\x00"      # CDR encapsulation header, little-endian, as DDS puts it first


def snapshot(collector) -> list[bytes]:
    with collector.lock:
        return list(collector.payloads)


def stamp_ns(header) -> int:
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def test_marker_array_and_tf_decode_with_rosbags():
    zport, rport = free_port(), free_port()
    ros = session(listen=[endpoint(rport)])             # where zenoh-bridge-ros2dds would listen
    try:
        markers, tf, frames = Raw(), Raw(), Collector()
        subs = [ros.declare_subscriber("body_tracking_data", markers), ros.declare_subscriber("tf", tf)]
        with physkel("serve", "--source", f"replay:{FIXTURE}?loop=1&delay=4", "--listen", endpoint(zport),
                     "--sensor-id", "rosy") as daemon, \
                physkel("bridge", "ros2", "--connect", endpoint(zport), "--connect", endpoint(rport),
                        "--sensor-id", "rosy", "--frame-id", "kinect_link") as bridge:
            s = session(connect=[endpoint(zport)])
            try:
                assert wait_alive(s, "rosy", timeout=120)   # a first run compiles the kernels
                subs.append(s.declare_subscriber("physkel/rosy/frames", frames))
                assert markers.wait(40, timeout=30) and tf.wait(40, timeout=30), bridge.poll()
                for sub in subs:                        # all three stop together, then what they hold is kept
                    sub.undeclare()
                marker_payloads, tf_payloads, frame_payloads = snapshot(markers), snapshot(tf), snapshot(frames)
            finally:
                s.close()
            assert terminate(bridge)[0] == 0
            assert terminate(daemon)[0] == 0
    finally:
        ros.close()

    # the bridge stamps a frame's messages with the frame's `wall` (ns): that is how a marker finds its frame
    published = {int(msgpack.unpackb(p)["wall"] * 1e9): decode_frame(p) for p in frame_payloads}
    stamps, matched = [], 0
    for payload in marker_payloads:
        assert payload[:4] == CDR_LE
        msg = TYPES.deserialize_cdr(payload, "visualization_msgs/msg/MarkerArray")
        assert len(msg.markers) == 25                   # one body in the fixture: one sphere per joint
        assert [m.id for m in msg.markers] == list(range(25))       # body index * 100 + joint
        for m in msg.markers:
            assert m.header.frame_id == "kinect_link" and m.type == 2 and m.action == 0
            p = m.pose.position
            assert all(math.isfinite(v) for v in (p.x, p.y, p.z))
            assert 0.0 < m.scale.x < 0.2 and m.color.a == 1.0 and m.lifetime.nanosec > 0
            assert stamp_ns(m.header) == stamp_ns(msg.markers[0].header)
        stamps.append(stamp_ns(msg.markers[0].header))
        frame = published.get(stamps[-1])
        if frame is None:           # a frame the test's subscriber did not get (before it joined, or after)
            continue
        xyz = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in msg.markers])
        np.testing.assert_allclose(xyz, frame.bodies[0].joints, atol=1e-6)     # the spheres are the joints
        sizes = [SPHERE * (1.6 if state == REPAIRED else 1.0) for state in frame.bodies[0].state]
        np.testing.assert_allclose([m.scale.x for m in msg.markers], sizes, rtol=1e-6)   # repaired: larger
        matched += 1
    assert matched >= 30 and matched >= 0.8 * len(marker_payloads), (matched, len(marker_payloads))
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "stamps must increase"
    assert abs(stamps[-1] / 1e9 - time.time()) < 120      # Unix time, as ROS stamps are

    tf_stamps = []
    for payload in tf_payloads:
        assert payload[:4] == CDR_LE
        msg = TYPES.deserialize_cdr(payload, "tf2_msgs/msg/TFMessage")
        assert len(msg.transforms) == 25
        names = {t.child_frame_id for t in msg.transforms}
        assert len(names) == 25 and "body0/SpineBase" in names and "body0/HandLeft" in names
        for t in msg.transforms:
            assert t.header.frame_id == "kinect_link"
            r, v = t.transform.rotation, t.transform.translation
            assert all(math.isfinite(c) for c in (v.x, v.y, v.z))
            assert abs(math.sqrt(r.x ** 2 + r.y ** 2 + r.z ** 2 + r.w ** 2) - 1.0) < 1e-5
        # the daemon sends `orient`: the frames turn with the bones, they are not all the identity
        assert sum(abs(t.transform.rotation.w) < 0.999 for t in msg.transforms) >= 10
        tf_stamps.append(msg.transforms[0].header.stamp.sec * 10**9 + msg.transforms[0].header.stamp.nanosec)
    assert all(b > a for a, b in zip(tf_stamps, tf_stamps[1:]))
