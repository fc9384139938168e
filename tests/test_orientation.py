"""Bone orientations (protocol `orient`): along the published bones within 1 degree on every frame of real
recordings, online and offline; unit, finite, free of sign flips; the documented axes at rest; kept by the
protocol and by recordings."""
import dataclasses

import msgpack
import numpy as np
import pytest

from physkel.drivers.files import read_recording
from physkel.dynamics.frames import CorrectedFrame
from physkel.dynamics.layouts import get_layout
from physkel.dynamics.offline import Settings, correct_recording
from physkel.dynamics.online import OnlineSettings, Pipeline
from physkel.dynamics.orientation import Orientation, template
from physkel.dynamics.api import forward_kinematics
from physkel.dynamics.model import Data
from physkel.service.protocol import ProtocolError, decode_frame, encode_frame
from physkel.service.recording import RecordingWriter, read_physkel_recording

from conftest import SHARED_DATA

REPO = "tests/fixtures"
RECORDINGS = [f"{REPO}/labanotation/Ges03_drawlines_cut.csv", f"{REPO}/precog/Seq1_1_cut.csv",
              SHARED_DATA / "kinect_v2/ntu/S017C003P020R002A058.skeleton",        # two people
              SHARED_DATA / "kinect_v2/labanotation/Ges01_wavehand.csv",
              SHARED_DATA / "kinect_v1/precog/Seq1_1.csv"]


def rotation(q):
    x, y, z, w = np.moveaxis(np.asarray(q, np.float64), -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                     np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                     np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], -2)


def check_track(layout, orient, joints):
    """Unit, finite, continuous (q . q_prev > 0), y along every bone within 1 degree; returns the worst angle."""
    assert np.isfinite(orient).all()
    np.testing.assert_allclose(np.linalg.norm(orient.astype(np.float64), axis=2), 1.0, atol=1e-6)
    assert (np.einsum("tjk,tjk->tj", orient[1:], orient[:-1]) > 0).all(), "sign flip between frames"
    R = rotation(orient)
    worst = 0.0
    for k, p in enumerate(layout.parents):
        if p < 0:
            continue
        d = joints[:, k].astype(np.float64) - joints[:, p]
        n = np.linalg.norm(d, axis=1)
        seen = n > 1e-3
        cos = np.einsum("ti,ti->t", R[seen, k, :, 1], d[seen] / n[seen, None])
        worst = max(worst, float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max(initial=0.0)))
    assert worst < 1.0
    return worst


@pytest.mark.parametrize("path", RECORDINGS, ids=lambda p: str(p).rsplit("/", 1)[-1])
@pytest.mark.parametrize("mode", ["online", "offline"])
def test_orient_follows_the_bones_on_every_frame(path, mode):
    if not str(path).startswith(REPO) and not path.exists():
        pytest.skip(f"{path} not present")
    rec = read_recording(path)
    lay = get_layout(rec.layout)
    if mode == "online":
        pipe = Pipeline(OnlineSettings(), rec.layout)
        frames = pipe.run(rec)
    else:
        frames = correct_recording(rec, Settings())[0]
    ids = sorted({b.id for f in frames for b in f.bodies})
    for bid in ids:
        bodies = [b for f in frames for b in f.bodies if b.id == bid]
        assert all(b.orient.dtype == np.float32 and b.orient.shape == (lay.n_joints, 4) for b in bodies)
        check_track(lay, np.stack([b.orient for b in bodies]), np.stack([b.joints for b in bodies]))
        if mode == "online":     # the root's is the pose's root rotation (the pelvis frame), either sign
            q = pipe.bodies[bid].q_out[3:7]
            assert abs(float(np.dot(bodies[-1].orient[lay.root], q))) > 1 - 1e-6


ANT, UP, DOWN, RIGHT, LEFT = (1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)   # the body's directions
PELVIS, ARM, CLAVICLE_L, CLAVICLE_R = (ANT, UP, RIGHT), (ANT, DOWN, LEFT), (ANT, LEFT, UP), (ANT, RIGHT, DOWN)
HIP_L, HIP_R = (ANT, (LEFT, DOWN), (UP, LEFT)), (ANT, (RIGHT, DOWN), (DOWN, LEFT))
FOOT = ((UP, ANT), (ANT, DOWN), LEFT)
# docs/protocol.md's table of axes at rest (x, y, z), every joint of every layout; (a, b) is "a and b"
V2_LIMBS = {f"{j}{s}": ARM for s in ("Left", "Right")
            for j in ("Elbow", "Wrist", "Hand", "HandTip", "Thumb", "Knee", "Ankle")}
V1_LIMBS = {k: v for k, v in V2_LIMBS.items() if not k.startswith(("HandTip", "Thumb"))}
AXES_AT_REST = {
    "kinect_v2": {**{j: PELVIS for j in ("SpineBase", "SpineMid", "SpineShoulder", "Neck", "Head")},
                  "ShoulderLeft": CLAVICLE_L, "ShoulderRight": CLAVICLE_R, **V2_LIMBS,
                  "HipLeft": HIP_L, "HipRight": HIP_R, "FootLeft": FOOT, "FootRight": FOOT},
    "kinect_v1": {**{j: PELVIS for j in ("HipCenter", "Spine", "ShoulderCenter", "Head")},
                  "ShoulderLeft": HIP_L, "ShoulderRight": HIP_R, **V1_LIMBS,      # clavicles down a little
                  "HipLeft": HIP_L, "HipRight": HIP_R, "FootLeft": FOOT, "FootRight": FOOT},
    "nite2": {**{j: PELVIS for j in ("Torso", "Neck", "Head")}, "LeftShoulder": CLAVICLE_L,
              "RightShoulder": CLAVICLE_R, **{f"{s}{j}": ARM for s in ("Left", "Right")
                                                for j in ("Elbow", "Hand", "Knee", "Foot")},
              "LeftHip": HIP_L, "RightHip": HIP_R},
}
# degrees: the model's rest has the upper arms ~3 degrees out from the body and the feet ~3 degrees outward,
# so a one-word axis is within 4 degrees of its direction; an "a and b" axis lies in their plane within as
# much, at least 10 degrees from each of them
ONE_WORD, BETWEEN = 4.0, 10.0


def degrees(u, v) -> float:
    u, v = np.asarray(u, float), np.asarray(v, float)
    return float(np.degrees(np.arccos(np.clip(u @ v / np.linalg.norm(u) / np.linalg.norm(v), -1, 1))))


@pytest.mark.parametrize("layout", ["kinect_v2", "kinect_v1", "nite2"])
def test_axes_at_rest_are_the_documented_ones(layout):
    """Standing with arms hanging, facing +x (the model's rest): the axes docs/protocol.md lists."""
    model = template(layout)
    lay = model.layout
    joints = forward_kinematics(model, Data(model), model.neutral()).copy()
    for k in range(lay.n_joints):
        if not lay.modelled[k]:
            joints[k] = joints[lay.parents[k]] + [0.0, -0.05, 0.0]   # a hand tip / thumb hanging down
    R = rotation(Orientation(lay).pose(model.neutral(), joints))
    table = AXES_AT_REST[layout]
    assert set(table) == set(lay.names)                 # every joint documented, every entry used
    for name, axes in table.items():
        for c, expect in enumerate(axes):
            axis = R[lay.index(name)][:, c]
            if isinstance(expect[0], tuple):            # "a and b": in their plane, strictly between
                a, b = expect
                normal = np.cross(a, b)
                assert abs(90.0 - degrees(axis, normal)) < ONE_WORD, (name, c, axis)
                assert BETWEEN < degrees(axis, a) < 90 - BETWEEN, (name, c, axis)
                assert BETWEEN < degrees(axis, b) < 90 - BETWEEN, (name, c, axis)
            else:
                assert degrees(axis, expect) < ONE_WORD, (name, c, axis)
    np.testing.assert_allclose(R[lay.root], np.eye(3), atol=1e-12)


def test_orient_round_trips_is_optional_and_must_be_unit(tmp_path):
    rec = read_recording(RECORDINGS[0])
    frames = Pipeline(OnlineSettings(), rec.layout).run(rec)
    frame = frames[-1]
    decoded = decode_frame(encode_frame(frame))
    np.testing.assert_array_equal(decoded.bodies[0].orient, frame.bodies[0].orient)
    bare = dataclasses.replace(frame.bodies[0], orient=None)
    m = msgpack.unpackb(encode_frame(CorrectedFrame(0, 0.0, frame.layout, "s", (bare,))), raw=False)
    assert "orient" not in m["bodies"][0]
    assert decode_frame(msgpack.packb(m, use_bin_type=True)).bodies[0].orient is None
    bad = frame.bodies[0].orient.copy()
    bad[3] *= 2
    with pytest.raises(ProtocolError, match=r"^bodies\[0\]\.orient: joint 3 is not a unit quaternion"):
        encode_frame(CorrectedFrame(0, 0.0, frame.layout, "s", (dataclasses.replace(bare, orient=bad),)))
    bad[3] = np.nan
    with pytest.raises(ProtocolError, match=r"^bodies\[0\]\.orient: NaN or inf at joint 3"):
        encode_frame(CorrectedFrame(0, 0.0, frame.layout, "s", (dataclasses.replace(bare, orient=bad),)))
    out = tmp_path / "o.physkel"
    with RecordingWriter(out, frame.layout, frame.sensor, "test", {}) as w:
        for f in frames:
            w.write(f)
    _, back = read_physkel_recording(out)
    for a, b in zip(frames, back):
        np.testing.assert_array_equal(a.bodies[0].orient, b.bodies[0].orient)
