"""Protocol v1: exact round trips for every layout, the refusals on encode, and a named one-line
ProtocolError for every way a foreign producer can get a message or header wrong."""
import dataclasses
import math
import re
import struct

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from physkel.dynamics.frames import CorrectedBody, CorrectedFrame
from physkel.dynamics.layouts import LAYOUTS
from physkel.service.protocol import (UINT64_MAX, ProtocolError, decode_frame, decode_header, encode_frame, encode_header,
                              model_nq, parse_frame)


def make_frame(layout="kinect_v2", n_bodies=2, seed=0, seq=7, t=12.25, sensor="kinect0"):
    rng = np.random.default_rng(seed)
    n = LAYOUTS[layout].n_joints
    bodies = []
    for i in range(n_bodies):
        raw = rng.normal(size=(n, 3)).astype(np.float32)
        raw[i % n] = np.nan
        bodies.append(CorrectedBody(1000 + i, rng.normal(size=(n, 3)).astype(np.float32), raw,
                                    rng.integers(0, 4, n).astype(np.uint8), rng.random(n).astype(np.float32)))
    return CorrectedFrame(seq, t, layout, sensor, tuple(bodies))


def assert_same(a: CorrectedFrame, b: CorrectedFrame):
    assert (a.seq, a.t, a.layout, a.sensor, len(a.bodies)) == (b.seq, b.t, b.layout, b.sensor, len(b.bodies))
    for x, y in zip(a.bodies, b.bodies):
        assert x.id == y.id
        np.testing.assert_array_equal(np.asarray(x.joints, np.float32), y.joints)
        np.testing.assert_array_equal(np.asarray(x.raw, np.float32), y.raw)  # NaN == NaN here
        np.testing.assert_array_equal(np.asarray(x.state, np.uint8), y.state)
        np.testing.assert_array_equal(np.asarray(x.torque, np.float32), y.torque)


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("n_bodies", [0, 1, 6])
def test_round_trip(layout, n_bodies):
    frame = make_frame(layout, n_bodies)
    decoded = decode_frame(encode_frame(frame))
    assert_same(frame, decoded)
    n = LAYOUTS[layout].n_joints
    for b in decoded.bodies:
        assert (b.joints.dtype, b.joints.shape, b.raw.dtype, b.raw.shape) == (np.float32, (n, 3), np.float32, (n, 3))
        assert (b.state.dtype, b.state.shape, b.torque.dtype, b.torque.shape) == (np.uint8, (n,), np.float32, (n,))


def test_wire_layout_is_as_documented():
    frame = make_frame("nite2", 1)
    m = msgpack.unpackb(encode_frame(frame), raw=False)
    assert list(m) == ["v", "sensor", "seq", "t", "layout", "bodies"]
    assert list(m["bodies"][0]) == ["id", "joints", "raw", "state", "torque"]
    assert m["bodies"][0]["joints"] == frame.bodies[0].joints.astype("<f4").tobytes()
    assert m["bodies"][0]["state"] == frame.bodies[0].state.tobytes()
    # t is a float64 (0xcb), even when it is a whole number
    assert b"\xa1t\xcb" + struct.pack(">d", 3.0) in encode_frame(make_frame("nite2", 0, t=3))


def test_float64_input_and_extreme_ids():
    frame = make_frame("kinect_v1", 2)
    b = frame.bodies[0]
    wide = CorrectedBody(UINT64_MAX, b.joints.astype(np.float64), b.raw.astype(np.float64), b.state.astype(np.int64),
                         b.torque.astype(np.float64))
    zero = CorrectedBody(0, *(getattr(b, k) for k in ("joints", "raw", "state", "torque")))
    frame = CorrectedFrame(UINT64_MAX, -1.5, "kinect_v1", "s", (wide, zero))
    decoded = decode_frame(encode_frame(frame))
    assert [x.id for x in decoded.bodies] == [UINT64_MAX, 0]
    assert_same(frame, decoded)


def test_optional_track_round_trips_and_is_optional():
    frame = make_frame("nite2", 2)
    track = np.array([2, 1, 0] * 5, np.uint8)
    decoded, tracks = parse_frame(msgpack.unpackb(encode_frame(frame, [track, None]), raw=False))
    assert_same(frame, decoded)
    np.testing.assert_array_equal(tracks[0], track)
    assert tracks[1] is None
    assert parse_frame(msgpack.unpackb(encode_frame(frame), raw=False))[1] == (None, None)
    with pytest.raises(ProtocolError, match=r"^tracks: expected one per body \(2\), got 1$"):
        encode_frame(frame, [track])
    with pytest.raises(ProtocolError, match=r"^bodies\[0\]\.track: joint 0 has code 3, expected 0\.\.2$"):
        encode_frame(frame, [np.full(15, 3), None])


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
def test_optional_q_round_trips_is_checked_and_its_length_is_the_urdf_s(layout):
    import pinocchio as pin
    from physkel.dynamics import body_model
    from physkel.dynamics.urdf import to_urdf

    nq = pin.buildModelFromXML(to_urdf(body_model(layout, 1.75, 70.0)), pin.JointModelFreeFlyer()).nq
    assert model_nq(layout) == nq
    frame = make_frame(layout, 2)
    q = np.random.default_rng(1).normal(size=nq).astype(np.float32)
    q[3:7] = [0.0, 0.6, 0.0, 0.8]
    frame = dataclasses.replace(frame, bodies=(dataclasses.replace(frame.bodies[0], q=q), frame.bodies[1]))
    payload = encode_frame(frame)
    assert msgpack.unpackb(payload)["bodies"][0]["q"] == q.astype("<f4").tobytes()
    decoded = decode_frame(payload)
    np.testing.assert_array_equal(decoded.bodies[0].q, q)
    assert decoded.bodies[1].q is None
    for bad, message in (([np.nan], "q: NaN or inf at joint 3"), ([0.0, 0.0, 0.0, 0.9], "not a unit quaternion")):
        wrong = q.copy()
        wrong[3:3 + len(bad)] = bad
        body = dataclasses.replace(frame.bodies[0], q=wrong)
        with pytest.raises(ProtocolError, match=re.escape(message)):
            encode_frame(dataclasses.replace(frame, bodies=(body,)))
    with pytest.raises(ProtocolError, match=rf"^bodies\[0\]\.q: expected shape \({nq},\), got \({nq - 1},\)$"):
        encode_frame(dataclasses.replace(frame, bodies=(dataclasses.replace(frame.bodies[0], q=q[1:]),)))
    m = msgpack.unpackb(payload, raw=False)
    m["bodies"][0]["q"] = m["bodies"][0]["q"][:-4]
    with pytest.raises(ProtocolError, match=rf"^bodies\[0\]\.q: expected {4 * nq} bytes \({nq} float32\), got {4 * nq - 4}$"):
        parse_frame(m)


@pytest.mark.filterwarnings("ignore:overflow encountered in cast")
@pytest.mark.parametrize("field", ["joints", "torque"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e39])  # 1e39 overflows float32 to inf
def test_encode_refuses_non_finite(field, bad):
    frame = make_frame("kinect_v2", 3)
    arr = np.array(getattr(frame.bodies[1], field), np.float64)
    arr[4] = bad
    bodies = list(frame.bodies)
    bodies[1] = dataclasses.replace(frame.bodies[1], **{field: arr})
    with pytest.raises(ProtocolError, match=rf"^bodies\[1\]\.{field}: NaN or inf at joint 4 \(body id 1001\); "
                                            r"nothing NaN is ever published$"):
        encode_frame(CorrectedFrame(1, 0.0, "kinect_v2", "k", tuple(bodies)))


def test_encode_refuses_malformed_frames():
    frame = make_frame("kinect_v2", 1)
    b = frame.bodies[0]

    def with_body(**change):
        return CorrectedFrame(1, 0.0, "kinect_v2", "k", (dataclasses.replace(b, **change),))

    cases = [
        (with_body(joints=b.joints[:24]), r"bodies\[0\]\.joints: expected shape \(25, 3\), got \(24, 3\)"),
        (with_body(state=np.full(25, 4)), r"bodies\[0\]\.state: joint 0 has code 4, expected 0\.\.3"),
        (with_body(state=np.full(25, -1)), r"bodies\[0\]\.state: joint 0 has code 255, expected 0\.\.3"),
        (with_body(id=-1), r"bodies\[0\]\.id: -1 does not fit uint64"),
        (with_body(id=UINT64_MAX + 1), r"bodies\[0\]\.id: 18446744073709551616 does not fit uint64"),
        (CorrectedFrame(1, 0.0, "kinect_v3", "k", ()), r"layout: unknown layout 'kinect_v3'; expected one of "),
        (CorrectedFrame(1, math.nan, "nite2", "k", ()), r"t: expected a finite time, got nan"),
        (CorrectedFrame(-1, 0.0, "nite2", "k", ()), r"seq: -1 does not fit uint64"),
    ]
    for frame, message in cases:
        with pytest.raises(ProtocolError, match="^" + message):
            encode_frame(frame)


def mutated(change, layout="kinect_v2"):
    """A valid encoded message of two bodies, unpacked, changed by `change(m)`, packed again."""
    m = msgpack.unpackb(encode_frame(make_frame(layout, 2)), raw=False)
    change(m)
    return msgpack.packb(m, use_bin_type=True)


def body1(**kv):
    return lambda m: m["bodies"][1].update(kv)


def drop(key, body=None):
    return lambda m: (m if body is None else m["bodies"][body]).pop(key)


@pytest.mark.parametrize("change,message", [
    (drop("v"), "v: missing"),
    (drop("sensor"), "sensor: missing"),
    (drop("seq"), "seq: missing"),
    (drop("t"), "t: missing"),
    (drop("layout"), "layout: missing"),
    (drop("bodies"), "bodies: missing"),
    *[(drop(k, 1), f"bodies[1].{k}: missing") for k in ("id", "joints", "raw", "state", "torque")],
    (lambda m: m.update(v=2), "v: expected 1, got 2"),
    (lambda m: m.update(v="1"), "v: expected int, got str"),
    (lambda m: m.update(layout="kinect_v3"),
     "layout: unknown layout 'kinect_v3'; expected one of ['kinect_v1', 'kinect_v2', 'nite2']"),
    (lambda m: m.update(layout="nite2"), "bodies[0].joints: expected 180 bytes (15 x 3 float32), got 300"),
    (lambda m: m.update(seq=True), "seq: expected int, got bool"),
    (lambda m: m.update(seq=-1), "seq: -1 does not fit uint64"),
    (lambda m: m.update(t="now"), "t: expected float or int, got str"),
    (lambda m: m.update(t=math.inf), "t: expected a finite time, got inf"),
    (lambda m: m.update(sensor=b"k"), "sensor: expected str, got bytes"),
    (lambda m: m.update(bodies={}), "bodies: expected list, got dict"),
    (lambda m: m["bodies"].append([]), "bodies[2]: expected a map, got list"),
    (body1(id=-1), "bodies[1].id: -1 does not fit uint64"),
    (body1(id=1.0), "bodies[1].id: expected int, got float"),
    (body1(joints=bytes(296)), "bodies[1].joints: expected 300 bytes (25 x 3 float32), got 296"),
    (body1(raw=bytes(304)), "bodies[1].raw: expected 300 bytes (25 x 3 float32), got 304"),
    (body1(state=bytes(24)), "bodies[1].state: expected 25 bytes (25 uint8), got 24"),
    (body1(torque=bytes(96)), "bodies[1].torque: expected 100 bytes (25 float32), got 96"),
    (body1(joints="x" * 300), "bodies[1].joints: expected bytes, got str"),
    (body1(state=bytes([0] * 24 + [4])), "bodies[1].state: joint 24 has code 4, expected 0..3"),
    (body1(track=bytes([3] * 25)), "bodies[1].track: joint 0 has code 3, expected 0..2"),
    (body1(track=bytes(15)), "bodies[1].track: expected 25 bytes (25 uint8), got 15"),
    (body1(joints=np.full((25, 3), np.nan, "<f4").tobytes()), "bodies[1].joints: NaN or inf at joint 0"),
    (body1(torque=np.r_[np.zeros(9), np.inf, np.zeros(15)].astype("<f4").tobytes()),
     "bodies[1].torque: NaN or inf at joint 9"),
])
def test_decode_errors_name_the_field(change, message):
    with pytest.raises(ProtocolError) as e:
        decode_frame(mutated(change))
    assert str(e.value) == message


def test_decode_ignores_unknown_keys_and_accepts_integer_time():
    frame = make_frame("kinect_v2", 2)
    payload = mutated(lambda m: (m.update(extra={"a": [1, 2]}, t=12), m["bodies"][0].update(future=b"\x00")))
    decoded = decode_frame(payload)
    assert decoded.t == 12.0 and isinstance(decoded.t, float)
    assert_same(CorrectedFrame(frame.seq, 12.0, frame.layout, frame.sensor, frame.bodies), decoded)


@pytest.mark.parametrize("payload,message", [
    (b"", r"payload: not one msgpack object \(.+\)"),
    (b"\xc1", r"payload: not one msgpack object \(FormatError\)"),
    (encode_frame(make_frame("nite2", 1)) + b"\x00", r"payload: not one msgpack object \(ExtraData: .+\)"),
    (encode_frame(make_frame("nite2", 1))[:-1], r"payload: not one msgpack object \(.+\)"),
    (msgpack.packb([1, 2]), r"message: expected a map, got list"),
])
def test_decode_refuses_payloads_that_are_not_one_map(payload, message):
    with pytest.raises(ProtocolError) as e:
        decode_frame(payload)
    assert re.fullmatch(message, str(e.value)) and "\n" not in str(e.value)


def test_header_round_trip_and_errors():
    config = {"alpha": 3.0, "model": {"height": 1.75}, "joints": [1, 2]}
    payload = encode_header("nite2", "xtion0", "live", config, created=1700000000.5)
    assert decode_header(payload) == {"v": 1, "kind": "physkel-recording", "layout": "nite2", "sensor": "xtion0",
                                      "created": 1700000000.5, "source": "live", "config": config}
    assert isinstance(decode_header(encode_header("nite2", "s", "x", {}))["created"], float)
    good = msgpack.unpackb(payload, raw=False)
    for change, message in [
        (lambda h: h.pop("kind"), "header.kind: missing"),
        (lambda h: h.update(kind="other"), "header.kind: expected 'physkel-recording', got 'other'"),
        (lambda h: h.update(v=2), "header.v: expected 1, got 2"),
        (lambda h: h.update(layout="x"), "header.layout: unknown layout 'x'; expected one of "
                                         "['kinect_v1', 'kinect_v2', 'nite2']"),
        (lambda h: h.pop("config"), "header.config: missing"),
        (lambda h: h.update(config=[]), "header.config: expected dict, got list"),
        (lambda h: h.update(created="2024-01-01"), "header.created: expected float or int, got str"),
        (lambda h: h.update(source=None), "header.source: expected str, got NoneType"),
    ]:
        h = dict(good)
        change(h)
        with pytest.raises(ProtocolError) as e:
            decode_header(msgpack.packb(h, use_bin_type=True))
        assert str(e.value) == message
    with pytest.raises(ProtocolError, match=r"^header\.config: expected dict, got str$"):
        encode_header("nite2", "s", "x", "alpha=3")


finite32 = st.floats(-1e6, 1e6, width=32)


@st.composite
def frames(draw):
    layout = draw(st.sampled_from(sorted(LAYOUTS)))
    n = LAYOUTS[layout].n_joints
    bodies = tuple(CorrectedBody(
        draw(st.integers(0, UINT64_MAX)),
        draw(arrays(np.float32, (n, 3), elements=finite32)),
        draw(arrays(np.float32, (n, 3), elements=st.floats(width=32, allow_nan=True, allow_infinity=True))),
        draw(arrays(np.uint8, n, elements=st.integers(0, 3))),
        draw(arrays(np.float32, n, elements=finite32)),
    ) for _ in range(draw(st.integers(0, 6))))
    t = draw(st.floats(allow_nan=False, allow_infinity=False))
    return CorrectedFrame(draw(st.integers(0, UINT64_MAX)), t, layout, draw(st.text(max_size=20)), bodies)


@settings(max_examples=200, deadline=None)
@given(frames())
def test_round_trip_property(frame):
    assert_same(frame, decode_frame(encode_frame(frame)))


def test_packed_bodies_encode_as_their_arrays_and_refuse_the_same():
    """The online pipeline's bodies (CorrectedBody.packed: one block of bytes, read-only arrays made on first
    read) encode from their bytes: the same message as a body holding the same arrays, and the same refusal
    naming the same field when one is bad. Assigning an array unpacks the body (its bytes no longer used)."""
    from physkel.drivers.files import read_recording
    from physkel.dynamics.online import Pipeline
    from pathlib import Path

    rec = read_recording(Path(__file__).resolve().parents[1] / "service/samples/Ges01_wavehand.csv")
    out = Pipeline(layout=rec.layout).run(rec)[:40]
    packed = [f for f in out if f.bodies and f.bodies[0].blocks() is not None]
    assert len(packed) >= 25          # every frame after calibration

    def plain(b):
        return CorrectedBody(*(getattr(b, f.name) for f in dataclasses.fields(CorrectedBody) if f.init))

    for f in packed[:5] + packed[-3:]:
        fresh = dataclasses.replace(f, bodies=(plain(f.bodies[0]),))
        for validated in (False, True):
            assert encode_frame(f, validated=validated) == encode_frame(fresh, validated=validated)
        assert encode_frame(f, [None]) == encode_frame(fresh, [None])
    for name, index, value, message in (("joints", (3, 1), np.nan, r"bodies\[0\]\.joints: NaN or inf at joint 3"),
                                        ("threshold", (5,), np.inf, r"bodies\[0\]\.threshold: NaN or inf at joint 5"),
                                        ("orient", (2, 0), 3.0, r"bodies\[0\]\.orient: joint 2 is not a unit"),
                                        ("state", (4,), 9, r"bodies\[0\]\.state: joint 4 has code 9")):
        f = Pipeline(layout=rec.layout).run(rec)[-1]
        b = f.bodies[0]
        with pytest.raises(ValueError, match="read-only"):
            getattr(b, name)[index] = value        # the bytes are immutable
        data, lay = b.blocks()
        bad = bytearray(data)                      # a packed body whose bytes hold the bad value
        shape, dtype, offset = lay.parts[name]
        np.ndarray(shape, dtype, bad, offset)[index] = value
        b = CorrectedBody.packed(b.id, bytes(bad), b.track, lay)
        v = getattr(b, name)[index]
        assert b.blocks() is not None and (v == value or (np.isnan(value) and np.isnan(v)))
        with pytest.raises(ProtocolError, match=message):
            encode_frame(dataclasses.replace(f, bodies=(b,)))
    b = Pipeline(layout=rec.layout).run(rec)[-1].bodies[0]
    joints = b.joints.copy()
    joints[0] = 1.0
    b.joints = joints
    assert b.blocks() is None and b.joints is joints and b.q.shape == (model_nq(rec.layout),)
