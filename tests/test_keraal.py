"""KERAAL files (drivers/files/keraal.py) on the shared pair and on the cut in tests/fixtures (BSD-2):
Kinect frames as kinect_v2 at the nominal 30 Hz, Vicon targets in metres at 60 Hz, one-line errors for bad
files; `physkel correct` and `serve --source replay:` take them; and benchmarks/paired.py on the shared
pair: the JSON's shape, a finite lag and a plausible alignment, and the same lag found again on a copy of
the Kinect file cut by a known number of frames."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from physkel.drivers.files import RecordingError, detect_format, read_keraal_vicon, read_recording
from physkel.dynamics.frames import NOT_TRACKED, TRACKED
from physkel.service.replay import Replay, parse
from tests.test_readers import FIXTURES, arrays, bone, check_common, error_of, mirrored_share

ROOT = Path(__file__).resolve().parents[1]
KINECT_FIXTURE = FIXTURES / "keraal" / "G3-Kinect-CTK-P1T1-Unknown-C-0_cut.txt"
VICON_FIXTURE = FIXTURES / "keraal" / "G3-Vicon-CTK-P1T1-Unknown-C-0_cut.txt"
PAIR = ("paired/keraal/G3-Kinect-CTK-P1T1-Unknown-C-0.txt", "paired/keraal/G3-Vicon-CTK-P1T1-Unknown-C-0.txt")


def kinect_files(shared_dir: Path | None) -> list[Path]:
    return [KINECT_FIXTURE] + ([shared_dir / PAIR[0]] if shared_dir else [])


def write(tmp_path: Path, name: str, lines: list[str]) -> Path:
    path = tmp_path / name
    path.write_text("\n".join(lines))
    return path


@pytest.mark.parametrize("which", ["fixture", "shared"])
def test_kinect(which, request):
    path = KINECT_FIXTURE if which == "fixture" else request.getfixturevalue("shared_data") / PAIR[0]
    assert detect_format(path) == "keraal"
    rec = read_recording(path)
    check_common(rec, path)
    rows = np.loadtxt(path)
    t, p, s = arrays(rec)
    assert rec.layout == "kinect_v2" and len(rec.frames) == len(rows) and p.shape[1] == 1
    np.testing.assert_allclose(np.diff(t), 1 / 30.0)
    assert t[0] == 0
    np.testing.assert_array_equal(p[:, 0], rows.reshape(-1, 25, 7)[..., :3])
    assert (s == TRACKED).all()
    assert 1.5 < np.nanmin(p[..., 2]) and np.nanmax(p[..., 2]) < 4.5
    for side in ("Left", "Right"):
        assert 0.25 <= np.median(bone(rec, p, s, "Hip" + side, "Knee" + side)) <= 0.6
        assert 0.2 <= np.median(bone(rec, p, s, "Elbow" + side, "Wrist" + side)) <= 0.35
    assert mirrored_share(rec, p) < 0.05


def test_kinect_zero_joints_are_not_tracked(tmp_path):
    lines = KINECT_FIXTURE.read_text().splitlines()
    fields = lines[3].split()
    fields[7 * 5:7 * 5 + 3] = ["0.000000"] * 3          # ElbowLeft of frame 3 at the origin
    lines[3] = " ".join(fields)
    rec = read_recording(write(tmp_path, "G3-Kinect-zero.txt", lines))
    assert rec.frames[3].bodies[0].state[5] == NOT_TRACKED and np.isnan(rec.frames[3].bodies[0].positions[5]).all()
    assert (rec.frames[2].bodies[0].state == TRACKED).all()


def test_kinect_bad(tmp_path):
    lines = KINECT_FIXTURE.read_text().splitlines()
    message = error_of(write(tmp_path, "cut.txt", lines[:9] + [lines[9][:300]]))
    assert re.search(r"line 10: expected 175 numbers, found \d+ numbers", message)
    bad = lines.copy()
    bad[4] = bad[4].replace(" ", " abc ", 1)
    assert "line 5: expected 175 numbers, found 'abc'" in error_of(write(tmp_path, "word.txt", bad))
    bad = lines.copy()
    bad[6] = bad[6] + " 1.0"
    assert "line 7: expected 175 numbers, found 176 numbers" in error_of(write(tmp_path, "long.txt", bad))
    empty = write(tmp_path, "empty.txt", [])
    with pytest.raises(ValueError, match="unknown recording format"):
        read_recording(empty)
    assert "line 1: expected a frame of 175 numbers" in error_of(empty, fmt="keraal")


def test_vicon_is_refused_as_a_recording_and_read_as_targets(tmp_path):
    with pytest.raises(ValueError, match="KERAAL Vicon file") as info:
        read_recording(VICON_FIXTURE)
    assert "\n" not in str(info.value) and str(VICON_FIXTURE) in str(info.value)
    v = read_keraal_vicon(VICON_FIXTURE)
    rows = np.loadtxt(VICON_FIXTURE).reshape(-1, 17, 7)
    assert v.positions.shape == (60, 17, 3) and v.quaternions.shape == (60, 17, 4)
    np.testing.assert_allclose(v.positions, rows[..., :3] / 1000.0)
    np.testing.assert_allclose(np.linalg.norm(v.quaternions, axis=2), 1.0, atol=1e-3)
    np.testing.assert_allclose(np.diff(v.t), 1 / 60.0)
    head, foot = v.targets.index("Head"), v.targets.index("RightFoot")
    assert (v.positions[:, head, 2] - v.positions[:, foot, 2] > 0.8).all()      # z up, metres
    lines = VICON_FIXTURE.read_text().splitlines()
    bad = lines.copy()
    bad[2] = " ".join(bad[2].split()[:100])
    with pytest.raises(RecordingError, match=r"line 3: expected 119 numbers, found 100 numbers") as info:
        read_keraal_vicon(write(tmp_path, "v.txt", bad))
    assert str(tmp_path / "v.txt") in str(info.value)
    lost = lines.copy()
    fields = lost[1].split()
    fields[:7] = ["0"] * 7
    lost[1] = " ".join(fields)
    v = read_keraal_vicon(write(tmp_path, "lost.txt", lost))
    assert np.isnan(v.positions[1, 0]).all() and np.isfinite(v.positions[0, 0]).all()


def test_correct_and_replay_take_keraal(tmp_path):
    out = tmp_path / "out.physkel"
    done = subprocess.run([sys.executable, "-m", "physkel", "correct", str(KINECT_FIXTURE), "-o", str(out),
                           "--mode", "online"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    from physkel.service.recording import read_physkel_recording
    header, frames = read_physkel_recording(out)
    assert header["layout"] == "kinect_v2" and len(frames) == 30
    assert all(np.isfinite(f.bodies[0].joints).all() for f in frames)
    replay = Replay(parse(f"replay:{KINECT_FIXTURE}?speed=100"))
    got = list(replay.frames())
    assert len(got) == 30 and got[1].t == pytest.approx(1 / 30.0)


def run_paired(kinect: Path, vicon: Path, out: Path) -> dict:
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "paired.py"), "--kinect", str(kinect),
                           "--vicon", str(vicon), "--json", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(out.read_text())


def test_paired_benchmark_on_the_shared_pair(shared_data, tmp_path):
    kinect, vicon = shared_data / PAIR[0], shared_data / PAIR[1]
    result = run_paired(kinect, vicon, tmp_path / "p.json")
    assert result["frames"] > 150 and np.isfinite(result["lag_s"]) and abs(result["lag_s"]) < 3.0
    for method in ("raw", "online", "offline"):
        r = result[method]
        assert set(r) == {"mean_mm", "p99_mm", "per_joint_mm"} and len(r["per_joint_mm"]) == 21
        assert 0 < r["mean_mm"] <= r["p99_mm"] and all(np.isfinite(v) for v in r["per_joint_mm"].values())
    assert result["raw"]["mean_mm"] < 150.0
    assert result["registration"]["median_residual_mm"] < 50.0
    # the same take with the Kinect's first 24 frames (0.8 s) cut: the lag moves by 0.8 s, nothing else
    cut = write(tmp_path, "G3-Kinect-cut.txt", kinect.read_text().splitlines()[24:])
    again = run_paired(cut, vicon, tmp_path / "q.json")
    assert again["lag_s"] == pytest.approx(result["lag_s"] - 0.8, abs=0.017)   # half a Kinect frame
    assert again["raw"]["mean_mm"] == pytest.approx(result["raw"]["mean_mm"], abs=5.0)
