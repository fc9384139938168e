"""The command line as users run it: real subprocesses, real files."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from physkel.drivers.files import read_recording
from physkel.service.recording import read_physkel_recording

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests/fixtures/labanotation/Ges03_drawlines_cut.csv"


def physkel(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "physkel", *map(str, args)], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_model_writes_a_urdf_pinocchio_loads(tmp_path):
    out = tmp_path / "body.urdf"
    proc = physkel("model", "--layout", "kinect_v2", "--height", "1.75", "--mass", "70", "-o", out)
    assert "nq=47" in proc.stderr
    pm = pin.buildModelFromUrdf(str(out), pin.JointModelFreeFlyer())
    assert pm.nq == 47 and sum(i.mass for i in pm.inertias) == pytest.approx(70.0)


def test_correct_offline_writes_every_frame_and_reprocesses_its_own_output(tmp_path):
    out = tmp_path / "corrected.physkel"
    proc = physkel("correct", FIXTURE, "-o", out, "--mode", "offline", "--mass", "80")
    assert "repaired intervals" in proc.stderr and "frames/s" in proc.stderr
    header, frames = read_physkel_recording(out)
    source = read_recording(FIXTURE)
    assert header["layout"] == "kinect_v2" and header["config"]["body"]["mass"] == 80.0
    assert len(frames) == len(source.frames)
    assert [f.seq for f in frames] == list(range(len(frames)))
    np.testing.assert_allclose([f.t for f in frames], [f.t for f in source.frames])
    for f, s in zip(frames, source.frames):
        body = f.bodies[0]
        assert np.isfinite(body.joints).all() and np.isfinite(body.torque).all()
        np.testing.assert_array_equal(body.raw, s.bodies[0].positions.astype(np.float32))
    again = tmp_path / "again.physkel"
    physkel("correct", out, "-o", again)
    _, frames2 = read_physkel_recording(again)
    assert len(frames2) == len(frames)
    np.testing.assert_array_equal(frames2[10].bodies[0].raw, frames[10].bodies[0].raw)


def test_bad_input_gets_one_clear_line(tmp_path):
    bad = tmp_path / "broken.csv"
    bad.write_text(FIXTURE.read_text()[:5000] + "garbage,1,2\n")
    proc = physkel("correct", bad, "-o", tmp_path / "x.physkel", check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "line" in lines[0]
    proc = physkel("correct", tmp_path / "missing.skeleton", "-o", tmp_path / "x.physkel", check=False)
    assert proc.returncode == 2 and "missing.skeleton" in proc.stderr
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[detector]\nalfa = 3\n")
    proc = physkel("correct", FIXTURE, "-o", tmp_path / "x.physkel", "--config", cfg, check=False)
    assert proc.returncode == 2 and "unknown key detector.alfa" in proc.stderr
