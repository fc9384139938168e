"""The file readers on every real recording in ../shared/data (skipped where it is absent) and on the
committed fixtures: counts, timestamps, units, axes, joint order, and one-line errors on damaged files."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from physkel.drivers.files import RecordingError, detect_format, read_bvh, read_recording
from physkel.drivers.files.bvh import CMU_UNIT
from physkel.dynamics.frames import INFERRED, NOT_TRACKED, TRACKED
from physkel.dynamics.layouts import get_layout

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
FIXTURES = Path(__file__).resolve().parent / "fixtures"
LABAN_FIXTURE = FIXTURES / "labanotation" / "Ges03_drawlines_cut.csv"
PRECOG_FIXTURE = FIXTURES / "precog" / "Seq1_1_cut.csv"
BVH_FIXTURES = sorted(FIXTURES.glob("cmu/*/*.bvh"))
CGSPEED_FIXTURE = FIXTURES / "cmu" / "cmu_cgspeed_3dsmax_bvh11" / "131_01_cut.bvh"
TWO_PERSON = ("A054", "A056", "A058")


def shared(pattern: str) -> list:
    files = sorted(SHARED.glob(pattern))
    if not files:
        return [pytest.param(None, marks=pytest.mark.skip(reason=f"no {pattern} in {SHARED}"))]
    return [pytest.param(f, id=f.name) for f in files]


def shared_file(relative: str) -> Path:
    path = SHARED / relative
    if not path.exists():
        pytest.skip(f"{path} absent")
    return path


def arrays(rec):
    """t (F,), positions (F, B, J, 3), state (F, B, J) of a recording with the same body count per frame."""
    t = np.array([f.t for f in rec.frames])
    p = np.stack([np.stack([b.positions for b in f.bodies]) for f in rec.frames])
    s = np.stack([np.stack([b.state for b in f.bodies]) for f in rec.frames])
    return t, p, s


def check_common(rec, path):
    """What holds for every reader: source, dtypes, shapes, contiguity, NaN exactly where NOT_TRACKED."""
    layout = get_layout(rec.layout)
    assert rec.source == str(path)
    for frame in rec.frames:
        for body in frame.bodies:
            assert body.positions.dtype == np.float64 and body.positions.shape == (layout.n_joints, 3)
            assert body.positions.flags.c_contiguous and body.state.flags.c_contiguous
            assert body.state.dtype == np.uint8 and body.state.shape == (layout.n_joints,)
            assert set(np.unique(body.state)) <= {NOT_TRACKED, INFERRED, TRACKED}
            assert np.array_equal(np.isnan(body.positions).any(axis=1), body.state == NOT_TRACKED)
            assert np.isnan(body.positions).all(axis=1).sum() == np.isnan(body.positions).any(axis=1).sum()


def joint(rec, p, name):
    return p[..., get_layout(rec.layout).index(name), :]


def bone(rec, p, s, a, b):
    """Lengths of bone a-b over frames where both ends are TRACKED."""
    la = get_layout(rec.layout)
    ok = (s[..., la.index(a)] == TRACKED) & (s[..., la.index(b)] == TRACKED)
    return np.linalg.norm(joint(rec, p, a)[ok] - joint(rec, p, b)[ok], axis=-1)


def mirrored_share(rec, p):
    """Share of frames where the subject's left is not on the side of up x forward (forward = ankle -> foot):
    near 0 when left/right labels and axes make a right-handed, y-up frame, near 1 when mirrored."""
    forward = (joint(rec, p, "FootLeft") - joint(rec, p, "AnkleLeft")
               + joint(rec, p, "FootRight") - joint(rec, p, "AnkleRight"))
    leftward = np.cross([0.0, 1.0, 0.0], forward)
    across = joint(rec, p, "ShoulderLeft") - joint(rec, p, "ShoulderRight")
    return np.nanmean(np.einsum("...i,...i", leftward, across) < 0)


def error_of(path, **kw) -> str:
    with pytest.raises(RecordingError) as info:
        read_recording(path, **kw)
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    return message


# --- NTU RGB+D ---------------------------------------------------------------------------------------------

def ntu_reference(path):
    """A slow, independent parse: per frame a list of (bodyID, rows of 12 floats)."""
    lines = path.read_text().split("\n")
    frames, i = [], 1
    for _ in range(int(lines[0])):
        bodies, i = [], i + 1
        for _ in range(int(lines[i - 1])):
            body_id = int(lines[i].split()[0])
            rows = [[float(v) for v in lines[i + 2 + j].split()] for j in range(int(lines[i + 1]))]
            bodies.append((body_id, np.array(rows)))
            i += 2 + len(rows)
        frames.append(bodies)
    return frames


@pytest.mark.parametrize("path", shared("kinect_v2/ntu/*.skeleton"))
def test_ntu(path):
    rec = read_recording(path)
    check_common(rec, path)
    ref = ntu_reference(path)
    assert rec.layout == "kinect_v2" and len(rec.frames) == int(path.read_text().split()[0]) == len(ref)
    assert np.allclose([f.t for f in rec.frames], np.arange(len(ref)) / 30, atol=1e-12)
    for frame, bodies in zip(rec.frames, ref):
        assert [b.id for b in frame.bodies] == [body_id for body_id, _ in bodies]
        for body, (_, rows) in zip(frame.bodies, bodies):
            assert np.array_equal(body.state, rows[:, 11])
            assert np.array_equal(body.positions, rows[:, :3])
    t, p, s = arrays(rec)
    assert p.shape[1] == (2 if path.stem[-4:] in TWO_PERSON else 1)
    assert len({b.id for f in rec.frames for b in f.bodies}) == p.shape[1]
    assert 0.5 < np.nanmin(p[..., 2]) and np.nanmax(p[..., 2]) < 5.5
    for side in ("Left", "Right"):
        thigh = bone(rec, p, s, "Hip" + side, "Knee" + side)
        assert 0.25 <= np.median(thigh) <= 0.6 and np.mean((thigh > 0.2) & (thigh < 0.65)) > 0.99
    for body in range(p.shape[1]):  # Kinect's feet are noisy when two people turn to each other
        assert mirrored_share(rec, p[:, body]) < 0.5
    assert 0.04 < np.mean(s == INFERRED) < 0.35  # the README's 4-33 %


def ntu_lines(name="S001C001P001R001A001.skeleton"):
    return shared_file(f"kinect_v2/ntu/{name}").read_text().split("\n")


def write(tmp_path, name, lines):
    path = tmp_path / name
    path.write_text("\n".join(lines))
    return path


def test_ntu_bad_field_count(tmp_path):
    lines = ntu_lines()
    lines[64] = lines[64].rsplit(" ", 1)[0]  # line 65: frame 2, body 0, joint 4
    message = error_of(write(tmp_path, "S001C001P001R001A001.skeleton", lines))
    assert "line 65 (frame 2, body 0, joint 4): expected 12 numbers, found 11 numbers" in message


def test_ntu_not_a_number(tmp_path):
    lines = ntu_lines()
    lines[64] = lines[64].replace(" ", " x1 ", 1)
    assert "line 65 (frame 2, body 0, joint 4): expected 12 numbers, found 'x1'" in error_of(
        write(tmp_path, "bad.skeleton", lines))


def test_ntu_truncated(tmp_path):
    lines = ntu_lines()
    n = int(lines[0])
    message = error_of(write(tmp_path, "cut.skeleton", lines[:-10]))
    assert re.search(rf"line \d+ \(frame {n - 1}, body 0, joint \d+\): expected 12 numbers, "
                     "found end of file", message)
    message = error_of(write(tmp_path, "more.skeleton", [str(n + 1)] + lines[1:]))
    assert f"(frame {n}): expected a body count, found end of file" in message
    message = error_of(write(tmp_path, "extra.skeleton", lines[:-1] + ["1 2 3", ""]))
    assert "expected end of file, found more data ('1 2 3')" in message
    text = "\n".join(lines)
    message = error_of(write(tmp_path, "half.skeleton", [text[:len(text) // 2]]))
    assert re.search(r": line \d+ \(frame \d+, body 0(, joint \d+)?\): expected \d+ numbers, found", message)


def test_ntu_wrong_counts(tmp_path):
    lines = ntu_lines()
    lines[3] = "24"
    assert "line 4 (frame 0, body 0): expected 25 joints, found 24" in error_of(
        write(tmp_path, "j.skeleton", lines))
    two = ntu_lines("S017C003P020R002A054.skeleton")
    two[1] = "3"
    assert "(frame 0, body 2): expected 10 numbers, found 1 number" in error_of(
        write(tmp_path, "b.skeleton", two))
    lines = ntu_lines()
    lines[3] = "twenty-five"
    assert "line 4 (frame 0, body 0): expected the joint count, found 'twenty-five'" in error_of(
        write(tmp_path, "w.skeleton", lines))
    lines = ntu_lines()
    lines[2] = "-5" + lines[2][lines[2].index(" "):]
    assert "line 3 (frame 0, body 0): expected a uint64 bodyID, found '-5'" in error_of(
        write(tmp_path, "id.skeleton", lines))
    lines = ntu_lines()
    lines[6] = lines[6].rsplit(" ", 1)[0] + " 3"
    assert "line 7 (frame 0, body 0, joint 2): expected a tracking state 0, 1 or 2, found 3.0" in error_of(
        write(tmp_path, "s.skeleton", lines))


def test_ntu_long_file(tmp_path):
    """An hour at 30 fps (10,800 frames made of a real frame) reads whole; its speed is benchmarks/readers.py's."""
    lines = ntu_lines()
    per_frame = lines[1:1 + 2 + 1 + 25]
    path = write(tmp_path, "long.skeleton", ["10800"] + per_frame * 10800 + [""])
    rec = read_recording(path)
    assert len(rec.frames) == 10800
    assert np.array_equal(rec.frames[-1].bodies[0].positions, rec.frames[0].bodies[0].positions)


# --- LabanotationSuite -------------------------------------------------------------------------------------

@pytest.mark.parametrize("path", shared("kinect_v2/labanotation/*.csv") + [pytest.param(LABAN_FIXTURE,
                                                                                        id="fixture")])
def test_labanotation(path):
    rec = read_recording(path)
    check_common(rec, path)
    rows = np.loadtxt(path, delimiter=",", usecols=range(101))
    t, p, s = arrays(rec)
    assert rec.layout == "kinect_v2" and len(rec.frames) == len(rows) and p.shape[1] == 1
    assert np.allclose(t, (rows[:, 0] - rows[0, 0]) * 1e-7) and t[0] == 0
    dt = np.diff(t)
    assert (dt > 0).all() and abs(np.median(dt) - 1 / 30.3) < 0.002
    assert ((dt / np.median(dt) > 1.8) & (dt / np.median(dt) < 3.2)).any()  # real dropped frames
    assert np.array_equal(p[:, 0], rows[:, 1:].reshape(-1, 25, 4)[..., :3])
    assert 0.5 < np.nanmin(p[..., 2]) and np.nanmax(p[..., 2]) < 4.5
    for side in ("Left", "Right"):
        assert 0.25 <= np.median(bone(rec, p, s, "Hip" + side, "Knee" + side)) <= 0.6
    assert mirrored_share(rec, p) < 0.05


def test_labanotation_bad(tmp_path):
    lines = LABAN_FIXTURE.read_text().split("\n")
    message = error_of(write(tmp_path, "cut.csv", lines[:39] + [lines[39][:200]]))
    assert re.search(r"line 40: expected 101 numbers, found \d+ numbers", message)
    bad = lines.copy()
    bad[5] = bad[5].replace(",", ",abc,", 1)
    assert "line 6: expected 101 numbers, found 'abc'" in error_of(write(tmp_path, "word.csv", bad))
    bad = lines.copy()
    bad[7] = bad[5]
    assert "line 8: expected a timestamp after the previous one" in error_of(write(tmp_path, "time.csv", bad))
    bad = lines.copy()
    bad[2] = bad[2].replace(",2,", ",7,", 1)
    assert "line 3: expected a tracking state 0, 1 or 2, found 7.0" in error_of(
        write(tmp_path, "state.csv", bad))


# --- PRECOG ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("path", shared("kinect_v1/precog/*.csv") + [pytest.param(PRECOG_FIXTURE,
                                                                                   id="fixture")])
def test_precog(path):
    rec = read_recording(path)
    check_common(rec, path)
    lines = path.read_text().strip().split("\n")
    t, p, s = arrays(rec)
    assert rec.layout == "kinect_v1" and len(rec.frames) == len(lines) - 1
    assert np.allclose(t, np.arange(len(t)) / 30)
    assert (s == TRACKED).all()
    head = lines[1].split(";")[3]
    assert np.array_equal(joint(rec, p, "Head")[0, 0], [float(v) for v in head.split()])
    assert 0.5 < np.nanmin(p[..., 2]) and np.nanmax(p[..., 2]) < 4.5
    assert 1.2 < np.median(joint(rec, p, "Head")[..., 1] - joint(rec, p, "FootLeft")[..., 1]) < 2.0
    assert mirrored_share(rec, p) < 0.05


def test_precog_maps_columns_by_name(tmp_path):
    lines = PRECOG_FIXTURE.read_text().strip().split("\n")
    order = list(range(20))[::-1]
    swapped = [";".join(line.split(";")[k] for k in order) for line in lines[:1]]
    swapped += [";".join([line.split(";")[k] for k in order] + [line.split(";")[20]]) for line in lines[1:]]
    _, p, _ = arrays(read_recording(PRECOG_FIXTURE))
    _, q, _ = arrays(read_recording(write(tmp_path, "reversed.csv", swapped)))
    assert np.array_equal(p, q)


def test_precog_blank_and_zero_joints(tmp_path):
    lines = PRECOG_FIXTURE.read_text().strip().split("\n")
    fields = lines[3].split(";")
    fields[3], fields[7] = " ", "0 0 0"  # Head blank, HandLeft all zero
    lines[3] = ";".join(fields)
    rec = read_recording(write(tmp_path, "holes.csv", lines))
    check_common(rec, tmp_path / "holes.csv")
    body = rec.frames[2].bodies[0]
    layout = get_layout("kinect_v1")
    for name in ("Head", "HandLeft"):
        k = layout.index(name)
        assert body.state[k] == NOT_TRACKED and np.isnan(body.positions[k]).all()
    assert (np.delete(body.state, [layout.index("Head"), layout.index("HandLeft")]) == TRACKED).all()


def test_precog_bad(tmp_path):
    lines = PRECOG_FIXTURE.read_text().strip().split("\n")
    bad = lines.copy()
    bad[0] = bad[0].replace("ShoulderLeft", "LeftShoulder")
    assert "line 1: expected the 20 Kinect v1 joint names, found unknown joint 'LeftShoulder'" in error_of(
        write(tmp_path, "names.csv", bad))
    bad = lines.copy()
    bad[4] = bad[4].rsplit(";", 1)[0]
    assert "line 5 (frame 3): expected 21 ';'-separated fields" in error_of(write(tmp_path, "label.csv", bad))
    bad = lines.copy()
    bad[6] = bad[6].replace(";", " 1.5;", 1)
    expected = "line 7 (frame 5, joint HipCenter): expected 3 numbers or a blank joint, found 4 numbers"
    assert expected in error_of(write(tmp_path, "four.csv", bad))


# --- MSR Action3D ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("path", shared("kinect_v1/msraction3d/*_skeleton3D.txt"))
def test_msr_action3d(path):
    rec = read_recording(path)
    check_common(rec, path)
    rows = np.loadtxt(path)
    t, p, s = arrays(rec)
    assert rec.layout == "kinect_v1" and len(rec.frames) * 20 == len(rows)
    assert np.allclose(t, np.arange(len(t)) / 15)
    assert (s == INFERRED).sum() == (rows[:, 3] == 0).sum() and not (s == NOT_TRACKED).any()
    assert np.array_equal(joint(rec, p, "Head")[:, 0], rows[19::20, :3])  # file row 20 is the head
    assert np.array_equal(joint(rec, p, "HipCenter")[:, 0], rows[6::20, :3])
    height = np.median(joint(rec, p, "Head")[..., 1] - joint(rec, p, "FootLeft")[..., 1])
    assert 1.4 < height < 2.0 and 1.5 < np.median(p[..., 2]) < 3.5  # metres, y up
    assert 0.25 <= np.median(bone(rec, p, s, "HipLeft", "KneeLeft")) <= 0.6
    assert mirrored_share(rec, p) < 0.05  # the left / right inferred from the data


@pytest.mark.parametrize("action, limb", [("a01", "HandRight"), ("a05", "HandRight"), ("a14", "FootRight")])
def test_msr_action3d_right_limb_moves(action, limb):
    """Subjects used their right limb: the reader's HandRight / FootRight must be the moving one."""
    rec = read_recording(shared_file(f"kinect_v1/msraction3d/{action}_s01_e01_skeleton3D.txt"))
    _, p, _ = arrays(rec)
    other = limb.replace("Right", "Left")
    assert joint(rec, p, limb).std(axis=0).sum() > 3 * joint(rec, p, other).std(axis=0).sum()


def test_msr_action3d_bad(tmp_path):
    lines = shared_file("kinect_v1/msraction3d/a01_s01_e01_skeleton3D.txt").read_text().strip().split("\n")
    assert "line 1078 (frame 53, joint FootLeft): expected 4 numbers, found end of file" in error_of(
        write(tmp_path, "a01_s01_e01_skeleton3D.txt", lines[:-3]))
    bad = lines.copy()
    bad[44] = bad[44].rsplit(" ", 1)[0] + " 2.5"
    assert "line 45 (frame 2, joint HipLeft): expected a confidence in [0, 1], found 2.5" in error_of(
        write(tmp_path, "c_skeleton3D.txt", bad))


# --- BVH ---------------------------------------------------------------------------------------------------

DATA_SPIKES = {"05_15.bvh": 2, "60_10_scaled.bvh": 3}  # Daz conversions: a leg flips ~70 ms near gimbal lock


def bvh_frames(path):
    text = path.read_text()
    frames, frame_time = re.search(r"Frames:\s*(\d+)\s*Frame Time:\s*(\S+)", text).groups()
    return int(frames), float(frame_time)


def bvh_clips() -> list:
    """Every BVH clip in the shared data and the fixtures."""
    return [pytest.param(f, id=f"{f.parent.name}/{f.name}")
            for f in sorted(SHARED.glob("mocap/cmu/*/*.bvh")) + BVH_FIXTURES]


@pytest.mark.parametrize("path", bvh_clips())
def test_bvh(path):
    rec = read_recording(path)
    check_common(rec, path)
    n, frame_time = bvh_frames(path)
    t, p, s = arrays(rec)
    assert rec.layout == "kinect_v2" and p.shape[1] == 1 and (s == TRACKED).all()
    # The Daz and fairmotion conversions start with a lead-in from the bind pose, which the reader drops
    # (a few native frames at most).
    assert np.allclose(t, np.arange(len(t)) / 30)
    assert -(-(n - 12) // 4) <= len(t) <= -(-n // 4)
    assert n * frame_time * 30 - 4 <= len(t) <= n * frame_time * 30 + 1
    speed = np.linalg.norm(np.diff(p[:, 0], axis=0), axis=-1).max(axis=1) * 30  # fastest joint, m/s
    assert np.percentile(speed, 95) < 10
    assert (speed > 15).sum() == DATA_SPIKES.get(path.name, 0)
    for side in ("Left", "Right"):
        assert 0.3 < np.median(bone(rec, p, s, "Hip" + side, "Knee" + side)) < 0.6
        assert 0.3 < np.median(bone(rec, p, s, "Knee" + side, "Ankle" + side)) < 0.6
    assert mirrored_share(rec, p) < 0.1  # the dance 05_15 spins: 8 %


@pytest.mark.parametrize("path", bvh_clips())
def test_bvh_height(path):
    """A standing adult: Head-to-foot 1.3-2.0 m on the most upright frames (95th percentile); CMU subject
    131 is the shortest, 1.32 m from Head to toe base at rest in CMU units and in the metres file alike."""
    rec = read_recording(path)
    _, p, _ = arrays(rec)
    feet = np.minimum(joint(rec, p, "FootLeft")[..., 1], joint(rec, p, "FootRight")[..., 1])
    assert 1.3 <= np.percentile(joint(rec, p, "Head")[..., 1] - feet, 95) <= 2.0


def test_bvh_units_agree():
    """131_01 in CMU units and scaled_131_01 in metres are one clip: the default units make them equal."""
    folder = "mocap/cmu/cmu_cgspeed_3dsmax_bvh11"
    _, a, _ = arrays(read_recording(shared_file(f"{folder}/131_01.bvh")))
    _, b, _ = arrays(read_recording(shared_file(f"{folder}/scaled_131_01.bvh")))
    assert len(a) == len(b) and np.abs(a - b).max() < 0.001
    _, c, _ = arrays(read_bvh(shared_file(f"{folder}/131_01.bvh"), units=1.0))
    assert np.allclose(c * CMU_UNIT, a)


def test_bvh_kinect_v1_and_missing_fingers(tmp_path):
    v2 = read_recording(CGSPEED_FIXTURE)
    v1 = read_recording(CGSPEED_FIXTURE, layout="kinect_v1")
    _, p2, _ = arrays(v2)
    _, p1, _ = arrays(v1)
    assert v1.layout == "kinect_v1"
    for a, b in (("HipCenter", "SpineBase"), ("ShoulderCenter", "SpineShoulder"), ("HandRight", "HandRight")):
        assert np.array_equal(joint(v1, p1, a), joint(v2, p2, b))
    # drop the LThumb joint (its block and its 3 motion columns): ThumbLeft becomes NaN + NOT_TRACKED
    lines = CGSPEED_FIXTURE.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.split() == ["JOINT", "LThumb"])
    depth, stop = 0, start + 1
    while depth or stop == start + 1:
        depth += lines[stop].count("{") - lines[stop].count("}")
        stop += 1
    column = sum(int(line.split()[1]) for line in lines[:start] if line.split()[:1] == ["CHANNELS"])
    motion = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
    cut = lines[:start] + lines[stop:motion]
    for line in lines[motion:]:
        values = line.split()
        cut.append(" ".join(values[:column] + values[column + 3:]) if values else line)
    path = write(tmp_path, "no_thumb.bvh", cut)
    rec = read_recording(path)
    _, p, s = arrays(rec)
    thumb = get_layout("kinect_v2").index("ThumbLeft")
    assert (s[..., thumb] == NOT_TRACKED).all() and np.isnan(p[..., thumb, :]).all()
    keep = np.arange(25) != thumb
    assert np.allclose(p[..., keep, :], p2[..., keep, :]) and (s[..., keep] == TRACKED).all()


def test_bvh_resamples_other_rates(tmp_path):
    """A file at 100 Hz (not a multiple of 30 Hz) is interpolated linearly to t = k / 30."""
    text = CGSPEED_FIXTURE.read_text()
    at_30 = write(tmp_path, "at_30.bvh", [re.sub(r"Frame Time:\s*\S+", "Frame Time: 0.0333333333333", text)])
    at_100 = write(tmp_path, "at_100.bvh", [re.sub(r"Frame Time:\s*\S+", "Frame Time: 0.01", text)])
    _, frames, _ = arrays(read_bvh(at_30, units=CMU_UNIT))  # one output frame per file frame
    t, p, _ = arrays(read_bvh(at_100, units=CMU_UNIT))
    assert len(frames) == 48 and len(t) == int(47 * 0.01 * 30) + 1 and np.allclose(t, np.arange(len(t)) / 30)
    index = np.arange(len(t)) * (100 / 30)
    i0, w = np.floor(index).astype(int), (index - np.floor(index))[:, None, None, None]
    assert np.allclose(p, frames[i0] * (1 - w) + frames[np.minimum(i0 + 1, 47)] * w)


def test_bvh_bad(tmp_path):
    lines = CGSPEED_FIXTURE.read_text().split("\n")
    motion = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
    message = error_of(write(tmp_path, "cut.bvh", lines[:motion + 30]))
    assert f"line {motion + 31} (frame 30): expected 96 numbers, found end of file" in message
    bad = lines.copy()
    bad[motion + 2] = bad[motion + 2].replace(" ", " nan ", 1)
    assert f"line {motion + 3} (frame 2): expected 96 numbers, found 'nan'" in error_of(
        write(tmp_path, "nan.bvh", bad))
    bad = lines.copy()
    bad[11] = "OFFSET 1 2"  # LeftHip's OFFSET, followed by its CHANNELS line
    assert "line 13: expected an OFFSET number, found 'CHANNELS'" in error_of(
        write(tmp_path, "offset.bvh", bad))
    bad = lines.copy()
    bad[12] = bad[12].replace("Zrotation", "Wrotation", 1)
    assert "line 13: expected a channel like Xposition or Zrotation, found 'Wrotation'" in error_of(
        write(tmp_path, "channel.bvh", bad))
    bad = [line.replace("LeftKnee", "LeftShin") for line in lines]
    assert "expected the joints of a known naming scheme" in error_of(write(tmp_path, "names.bvh", bad))


# --- dispatcher --------------------------------------------------------------------------------------------

def test_detect_format(tmp_path):
    assert detect_format(LABAN_FIXTURE) == "labanotation" and detect_format(PRECOG_FIXTURE) == "precog"
    assert {detect_format(f) for f in BVH_FIXTURES} == {"bvh"}
    assert detect_format(tmp_path / "S001C001P001R001A001.skeleton") == "ntu"
    assert detect_format(tmp_path / "a01_s01_e01_skeleton3D.txt") == "msr_action3d"
    other = write(tmp_path, "other.csv", ["a,b,c", "1,2,3"])
    for path in (other, tmp_path / "a01_s01_e01_skeleton.txt", tmp_path / "x.msgpack"):
        with pytest.raises(ValueError, match="unknown recording format") as info:
            read_recording(path)
        assert not isinstance(info.value, RecordingError)
    with pytest.raises(ValueError, match="layout 'kinect_v2', not 'kinect_v1'"):
        read_recording(LABAN_FIXTURE, layout="kinect_v1")
    with pytest.raises(ValueError, match="unknown format"):
        read_recording(LABAN_FIXTURE, fmt="c3d")
    assert read_recording(LABAN_FIXTURE, fmt="labanotation").layout == "kinect_v2"
