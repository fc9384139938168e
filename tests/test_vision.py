"""The image skeleton tracker on real photographs (../shared/data/images/coco, one person each, read from
../shared only): one body, left and right the right way round in the Kinect camera frame, head above
pelvis, bone lengths of a human; the depth lifting against a synthetic depth image with holes and a wall
behind the body; and `video:` of the photographs through a real daemon to a real Zenoh subscriber."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from physkel.dynamics.frames import TRACKED
from physkel.dynamics.layouts import KINECT_V2
from physkel.drivers.vision import skeleton
from physkel.drivers.vision.sources import VideoSource, parse_video
from physkel.drivers.vision.tracker import PoseTracker, intrinsics_for
from physkel.service.protocol import parse_frame

from service_helpers import REPO, Collector, endpoint, free_port, physkel, session, terminate, wait_alive

# What a person sees in each photograph: which way the body faces, in the camera frame (x to the sensor's
# left, y up, z away): "camera" = towards the sensor (-z), "image left" = +x, "image right" = -x.
PHOTOS = {
    "COCO_val2014_000000000415.jpg": "image right",   # tennis player, chest turned to the right of the picture
    "COCO_val2014_000000000474.jpg": "image left",    # crouching child in profile, facing left
    "COCO_val2014_000000000564.jpg": "camera",        # tennis player running at the camera
    "COCO_val2014_000000000589.jpg": "camera",        # person at night, facing the camera
}
FACING = {"camera": np.array([0.0, 0.0, -1.0]), "image left": np.array([1.0, 0.0, 0.0]),
          "image right": np.array([-1.0, 0.0, 0.0])}
# Straight-line bone lengths of people, m (wide: children to tall adults, and the model's own spread).
BONES = {("ShoulderLeft", "ElbowLeft"): (0.15, 0.45), ("ShoulderRight", "ElbowRight"): (0.15, 0.45),
         ("ElbowLeft", "WristLeft"): (0.12, 0.40), ("ElbowRight", "WristRight"): (0.12, 0.40),
         ("HipLeft", "KneeLeft"): (0.25, 0.60), ("HipRight", "KneeRight"): (0.25, 0.60),
         ("KneeLeft", "AnkleLeft"): (0.15, 0.60), ("KneeRight", "AnkleRight"): (0.15, 0.60),
         ("SpineBase", "SpineShoulder"): (0.35, 0.70), ("ShoulderLeft", "ShoulderRight"): (0.22, 0.50),
         ("HipLeft", "HipRight"): (0.12, 0.40), ("SpineShoulder", "Head"): (0.12, 0.40)}


def joint(positions, name):
    return positions[KINECT_V2.index(name)]


def photo(path):
    import cv2

    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


@pytest.fixture
def coco(shared_data):
    folder = shared_data / "images" / "coco"
    if not all((folder / name).is_file() for name in PHOTOS):
        pytest.skip(f"{folder}: the four COCO photographs are not there")
    return folder


def check_body(positions, state, facing: str) -> None:
    """The checks a person can make on a photograph, on one kinect_v2 body in the camera frame."""
    assert positions.shape == (25, 3) and np.isfinite(positions).all()
    assert (positions[:, 2] > 0.3).all(), "every joint in front of the camera"
    assert joint(positions, "Head")[1] > joint(positions, "SpineBase")[1] + 0.2, "head above pelvis"
    up = joint(positions, "Head") - joint(positions, "SpineBase")
    right = joint(positions, "ShoulderRight") - joint(positions, "ShoulderLeft")
    forward = np.cross(up, right)                       # the chest's direction for a right-handed body
    forward /= np.linalg.norm(forward)
    assert forward @ FACING[facing] > 0.25, f"faces {facing}: forward {forward.round(2)}"
    if facing == "camera":
        assert joint(positions, "ShoulderLeft")[0] < joint(positions, "ShoulderRight")[0]
        assert joint(positions, "HipLeft")[0] < joint(positions, "HipRight")[0]
    for (a, b), (lo, hi) in BONES.items():
        ka, kb = KINECT_V2.index(a), KINECT_V2.index(b)
        if state[ka] == TRACKED and state[kb] == TRACKED:
            length = float(np.linalg.norm(positions[ka] - positions[kb]))
            assert lo <= length <= hi, f"{a}-{b} {length:.3f} m outside {lo}-{hi}"
    assert (state == TRACKED).sum() >= 15


@pytest.mark.parametrize("name", sorted(PHOTOS))
def test_each_photograph_gives_one_human_body_the_right_way_round(coco, name):
    rgb = photo(coco / name)
    tracker = PoseTracker(static=True)
    try:
        bodies = tracker.track(rgb, intrinsics_for(rgb.shape[1], rgb.shape[0]))
    finally:
        tracker.close()
    assert len(bodies) == 1
    check_body(bodies[0].positions, bodies[0].state, PHOTOS[name])
    trunk = np.linalg.norm(joint(bodies[0].positions, "SpineShoulder") - joint(bodies[0].positions, "SpineBase"))
    assert trunk == pytest.approx(1.70 * skeleton.TRUNK_SHARE, rel=1e-6)     # scaled to the stature prior


def test_the_mapping_makes_every_kinect_joint_from_landmarks():
    w = skeleton.MP_TO_KINECT
    assert w.shape == (25, 33)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)       # affine: a translated body maps to the translated joints
    assert (np.abs(w).sum(axis=1) > 0).all()


def test_depth_lifting_takes_the_body_not_the_wall_behind_nor_the_holes():
    """A body 2 m away whose landmarks sit on a depth image with a wall at 3.5 m beside each one (a window
    straddling the silhouette's edge) and holes: every landmark gets the body's depth."""
    rng = np.random.default_rng(0)
    intr = np.array([525.0, 525.0, 319.5, 239.5])
    px = np.column_stack([rng.uniform(100, 540, 33), rng.uniform(80, 400, 33)])
    world = np.zeros((33, 3))
    world[:, 2] = rng.uniform(-0.1, 0.1, 33)            # the model's depths relative to the hips
    depth = np.full((480, 640), 3500, np.uint16)         # the wall
    for (u, v), dz in zip(px, world[:, 2]):
        cu, cv = int(round(u)), int(round(v))
        depth[cv - 3:cv + 4, cu - 3:cu + 1] = int((2.0 + dz) * 1000)   # body: the left half of each window
    depth[rng.random(depth.shape) < 0.15] = 0            # holes
    out, measured = np.zeros((33, 3)), np.zeros(33, np.bool_)
    assert skeleton.lift_depth(px, world, depth, intr, out, measured, np.zeros(4 * 49))
    assert measured.all()
    np.testing.assert_allclose(out[:, 2], 2.0 + world[:, 2] + skeleton.SURFACE_OFFSET, atol=0.006)
    # back-projection: x to the sensor's left means x = -(u - cx) z / fx, y up means y = -(v - cy) z / fy
    np.testing.assert_allclose(out[:, 0], -(px[:, 0] - intr[2]) * out[:, 2] / intr[0])
    np.testing.assert_allclose(out[:, 1], -(px[:, 1] - intr[3]) * out[:, 2] / intr[1])
    # no depth near a landmark: the expectation from the torso, flagged as not measured
    depth[int(px[5, 1]) - 8:int(px[5, 1]) + 9, int(px[5, 0]) - 8:int(px[5, 0]) + 9] = 0
    skeleton.lift_depth(px, world, depth, intr, out, measured, np.zeros(4 * 49))
    assert not measured[5] and measured[np.arange(33) != 5].all()
    assert abs(out[5, 2] - (2.0 + world[5, 2] + skeleton.SURFACE_OFFSET)) < 0.05   # the torso median's spread


def test_prior_lifting_places_the_metric_landmarks_where_they_project():
    """A synthetic body projected through a camera is put back at its distance by lift_prior."""
    rng = np.random.default_rng(1)
    intr = np.array([500.0, 500.0, 320.0, 240.0])
    world = rng.normal(0, 0.3, (33, 3))
    world[skeleton.L_SHOULDER] = (0.2, -0.5, 0.0)     # BlazePose axes: x right, y down, metres from the hips
    world[skeleton.R_SHOULDER] = (-0.2, -0.5, 0.0)
    world[skeleton.L_HIP], world[skeleton.R_HIP] = (0.1, 0.0, 0.0), (-0.1, 0.0, 0.0)
    trunk = 0.5
    height = trunk / skeleton.TRUNK_SHARE                 # the prior that keeps the model's own scale
    kinect = np.column_stack([-world[:, 0], -world[:, 1], world[:, 2]]) + (0.3, 0.1, 3.0)
    px = np.column_stack([intr[2] - intr[0] * kinect[:, 0] / kinect[:, 2], intr[3] - intr[1] * kinect[:, 1] / kinect[:, 2]])
    out = np.zeros((33, 3))
    assert skeleton.lift_prior(px, world, np.ones(33), intr, height, out)
    np.testing.assert_allclose(out, kinect, atol=1e-6)


def test_video_spec_options():
    assert parse_video("video:/x/y.mp4?fps=12.5&loop=1") == ("/x/y.mp4", 12.5, True)
    assert parse_video("video:/x") == ("/x", None, False)
    for bad in ("video:/x?fps=0", "video:/x?speed=2", "video:", "video:/x?fps=abc"):
        with pytest.raises(ValueError, match="video"):
            parse_video(bad)
    with pytest.raises(ValueError, match="no such file"):
        VideoSource("/nonexistent/clip.mp4")


def test_video_of_the_photographs_through_the_daemon_to_a_subscriber(coco):
    port, fps = free_port(), 4.0
    names = sorted(PHOTOS)
    with physkel("serve", "--source", f"video:{coco}?fps={fps}&loop=1", "--listen", endpoint(port),
                 "--sensor-id", "vid") as proc:
        s = session(connect=[endpoint(port)])
        try:
            assert wait_alive(s, "vid", timeout=60)
            frames = Collector()
            sub = s.declare_subscriber("physkel/vid/frames", frames)
            assert frames.wait(2 * len(names), timeout=60), len(frames.messages)
            sub.undeclare()
        finally:
            s.close()
        code, _ = terminate(proc)
        assert code == 0
    seen = set()
    for message in frames.messages:
        f, tracks = parse_frame(message)
        assert f.layout == "kinect_v2" and len(f.bodies) == 1
        name = names[int(round(f.t * fps)) % len(names)]
        body = f.bodies[0]
        assert np.isfinite(body.joints).all()
        check_body(body.raw.astype(np.float64), tracks[0], PHOTOS[name])
        seen.add(name)
    assert seen == set(names)
    assert not math.isnan(frames.messages[-1]["t"])


def test_without_the_vision_extra_one_line_says_what_to_install(tmp_path):
    """mediapipe made unimportable in a fresh process: the CLI stops with one line naming the extra."""
    code = ("import sys; sys.modules['mediapipe'] = None; from physkel.service.cli import main; "
            f"sys.exit(main(['serve', '--source', 'video:{tmp_path}']))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    lines = [l for l in out.stderr.splitlines() if l.startswith("physkel serve:")]
    assert len(lines) == 1 and "pip install 'physkel[vision]'" in lines[0] and "Traceback" not in out.stderr


def test_auto_says_why_each_kind_of_sensor_was_skipped():
    """No sensor, Kinect or webcam on this machine: auto names all three reasons in one line (exit 2). Only a
    logged `source_chosen` (auto found a live sensor, and serves it until killed) skips the test."""
    try:
        out = subprocess.run([sys.executable, "-m", "physkel", "serve", "--source", "auto"], cwd=REPO,
                             capture_output=True, text=True, timeout=120,
                             env={**os.environ, "PHYSKEL_LOGGING_FORMAT": "json"})
        code, stderr = out.returncode, out.stderr
    except subprocess.TimeoutExpired as e:
        code, stderr = None, e.stderr.decode() if isinstance(e.stderr, bytes) else e.stderr or ""
    if any(json.loads(l).get("event") == "source_chosen" for l in stderr.splitlines() if l.startswith("{")):
        pytest.skip("a live sensor is attached here: auto chose it")
    assert code == 2 and "Traceback" not in stderr, stderr[-2000:]
    line = [l for l in stderr.splitlines() if l.startswith("physkel serve:")]
    assert len(line) == 1, stderr[-2000:]
    for kind in ("NiTE2:", "libfreenect", "webcam"):
        assert kind in line[0]


def test_a_video_file_is_tracked_frame_after_frame_and_ends(coco, tmp_path):
    """An MJPEG .avi made here from one photograph: every frame tracked in sequence, one id, then the end."""
    import cv2

    bgr = cv2.resize(cv2.imread(str(coco / "COCO_val2014_000000000564.jpg")), (480, 592))
    clip = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (bgr.shape[1], bgr.shape[0]))
    for _ in range(6):
        writer.write(bgr)
    writer.release()
    source = VideoSource(clip, fps=200.0)
    assert source.ends and source.layout == "kinect_v2" and source.fps == 200.0
    frames = list(source.frames())
    assert len(frames) == 6
    np.testing.assert_allclose([f.t for f in frames], np.arange(6) / 200.0)
    assert all(len(f.bodies) == 1 for f in frames) and len({f.bodies[0].id for f in frames}) == 1
    for f in frames:
        check_body(f.bodies[0].positions, f.bodies[0].state, "camera")
