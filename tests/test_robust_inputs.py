"""Issue 11, files and settings: every case a hostile but fair user tried, as real `physkel` subprocesses on
real files. Each bad case must end in exactly one line on stderr naming the file (or key) and exit 2; each
good one must work. docs/robustness.md lists these cases with what happened before."""
import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest

from physkel.dynamics.online import Pipeline
from physkel.drivers.files import read_recording
from physkel.service.config import CHECKS, ConfigError, load, online_settings
from physkel.service.recording import read_physkel_recording

REPO = Path(__file__).resolve().parents[1]
LABAN = REPO / "tests/fixtures/labanotation/Ges03_drawlines_cut.csv"
BVH = REPO / "tests/fixtures/cmu/cmu_cgspeed_3dsmax_bvh11/131_01_cut.bvh"


def run(*args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "physkel", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=240, env={**os.environ, **(env or {})}, **kw)


def one_line(proc, *needles):
    """Exit 2 and one line of error (besides the JSON log lines and "physkel: " progress lines before it)."""
    lines = [x for x in proc.stderr.strip().splitlines() if not x.startswith(('{"ts"', "physkel: "))]
    assert proc.returncode == 2 and len(lines) == 1, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def bvh_with(tmp_path, name, frames_line=None, time_line=None, motion=None, header=None):
    head, body = BVH.read_text().split("MOTION\n")
    lines = body.splitlines()
    text = (header or head) + "MOTION\n" + (frames_line or lines[0]) + "\n" + (time_line or lines[1]) + "\n"
    text += "\n".join(lines[2:] if motion is None else motion) + "\n"
    path = tmp_path / name
    path.write_text(text)
    return path


def test_bvh_nested_5000_deep_frame_time_inf_and_frames_1e12_are_one_line(tmp_path):
    deep = ("HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation "
            "Xrotation\n" + "".join(f"JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Yrotation Xrotation\n"
                                    for i in range(5000)) + "}\n" * 5001)
    cases = {bvh_with(tmp_path, "deep.bvh", "Frames: 1", "Frame Time: 0.0083333", [" ".join(["0"] * 15006)],
                      header=deep): "at most 1024 joints",
             bvh_with(tmp_path, "inf.bvh", time_line="Frame Time: inf"):
                 "line 187: expected the frame time, found 'inf'",
             bvh_with(tmp_path, "huge.bvh", frames_line="Frames: 1000000000000"): "found end of file"}
    for path, needle in cases.items():
        one_line(run("correct", path, "-o", tmp_path / "x.physkel"), str(path), needle)


def test_a_valid_one_frame_bvh_is_accepted(tmp_path):
    motion = BVH.read_text().split("MOTION\n")[1].splitlines()
    path = bvh_with(tmp_path, "one.bvh", "Frames: 1", motion=[motion[2]])
    proc = run("correct", path, "-o", tmp_path / "one.physkel")
    assert proc.returncode == 0, proc.stderr
    _, frames = read_physkel_recording(tmp_path / "one.physkel")
    assert len(frames) == 1 and np.isfinite(frames[0].bodies[0].joints).all()


def test_absurd_timestamps_are_refused_naming_file_and_line(tmp_path):
    lines = LABAN.read_text().splitlines()
    fields = lines[-1].split(",")
    fields[0] = str(int(fields[0]) + 10 ** 25)
    jump = tmp_path / "jump.csv"
    jump.write_text("\n".join(lines[:-1] + [",".join(fields)]) + "\n")
    one_line(run("correct", jump, "-o", tmp_path / "x.physkel"), f"{jump}: line {len(lines)}",
             "at most 3600 s after the previous one")
    # a physkel recording whose last frame says t = 1e12
    good = tmp_path / "good.physkel"
    assert run("correct", LABAN, "-o", good).returncode == 0
    data = good.read_bytes()
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(data)
    maps = list(unpacker)
    maps[-1]["t"] = 1e12
    bad = tmp_path / "t1e12.physkel"
    bad.write_bytes(b"".join(msgpack.packb(m, use_bin_type=True) for m in maps))
    one_line(run("correct", bad, "-o", tmp_path / "y.physkel"), str(bad), f"frame {len(maps) - 2} at byte",
             "t jumps")


def test_blend_zero_and_every_out_of_range_value_is_refused_naming_the_key(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[repair]\nblend = 0.0\n")
    one_line(run("correct", LABAN, "-o", tmp_path / "x.physkel", "--config", cfg), str(cfg), "repair.blend")
    for section, keys in CHECKS.items():
        for key in keys:
            with pytest.raises(ConfigError, match=rf"{section}\.{key}: expected"):
                load(None, {section: {key: -1e9}})


@pytest.mark.parametrize("bound", ["low", "high"])
def test_every_accepted_value_runs_without_a_failed_step(caplog, bound):
    """The online pipeline at each end of every numeric range of [detector] and [repair]: no step fails
    and every published joint is finite (blend = 0 failed every step)."""
    ranges = {("detector", "online_alpha"): (0.5, 20.0), ("detector", "window"): (1.0, 60.0),
              ("repair", "horizon"): (0.0, 10.0), ("repair", "damping"): (0.005, 10.0),
              ("repair", "blend"): (0.001, 5.0), ("repair", "max_speed"): (0.1, 100.0)}
    rec = read_recording(LABAN)
    for (section, key), (low, high) in ranges.items():
        value = low if bound == "low" else high
        config = load(None, {section: {key: value}})
        with pytest.raises(ConfigError):
            load(None, {section: {key: low - 1e-4 if bound == "low" else high * 1.01}})
        caplog.clear()
        frames = Pipeline(online_settings(config), rec.layout).run(rec)
        assert not [r for r in caplog.records if "step failed" in r.getMessage()], (section, key, value)
        assert all(np.isfinite(b.joints).all() for f in frames for b in f.bodies)


def test_binary_toml_and_a_directory_name_the_file(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    one_line(run("correct", LABAN, "-o", tmp_path / "x.physkel", "--config", binary), str(binary),
             "not valid TOML")
    one_line(run("serve", "--source", f"replay:{tmp_path}"), str(tmp_path), "is a directory")


@pytest.mark.parametrize("endpoint,needle", [("tcp/127.0.0.1:99999", "port in 0-65535"),
                                             ("tcp/garbage", "expected tcp/HOST:PORT")])
def test_bad_endpoints_are_one_line(endpoint, needle):
    one_line(run("serve", "--source", f"replay:{LABAN}", "--listen", endpoint), "zenoh.listen", needle)
    one_line(run("record", "-o", "/tmp/never.physkel", "--connect", endpoint), "zenoh.connect", needle)


def test_missing_or_invalid_zenoh_config_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text("{ listen: [ }")
    for path, needle in ((tmp_path / "missing.json5", "No such file"), (bad, "expected array")):
        one_line(run("serve", "--source", f"replay:{LABAN}", env={"PHYSKEL_ZENOH_CONFIG_FILE": f'"{path}"'}),
                 f"zenoh.config_file {path}", needle)


def test_correct_honours_physkel_environment(tmp_path):
    out = tmp_path / "x.physkel"
    proc = run("correct", LABAN, "-o", out, env={"PHYSKEL_DETECTOR_ALPHA": "4.5"})
    assert proc.returncode == 0, proc.stderr
    header, _ = read_physkel_recording(out)
    assert header["config"]["detector"]["alpha"] == 4.5
    one_line(run("analyze", LABAN, "-o", tmp_path / "r.html", env={"PHYSKEL_DETECTOR_ALPHA": "99"}),
             "environment: detector.alpha")


def test_all_joints_identical_is_refused_and_a_few_such_frames_are_not_tracked(tmp_path):
    lines = LABAN.read_text().splitlines()

    def collapse(line):
        f = line.rstrip(",").split(",")
        return ",".join([f[0]] + [v for j in range(25) for v in (f[1], f[2], f[3], f[4 * j + 4])]) + ","

    same = tmp_path / "same.csv"
    same.write_text("\n".join(map(collapse, lines)) + "\n")
    one_line(run("correct", same, "-o", tmp_path / "x.physkel"), f"{same}: line 1", "every tracked joint at one")
    some = tmp_path / "some.csv"
    some.write_text("\n".join(lines[:10] + [collapse(x) for x in lines[10:15]] + lines[15:]) + "\n")
    rec = read_recording(some)
    assert all((f.bodies[0].state == 0).all() for f in rec.frames[10:15])
    assert all((f.bodies[0].state != 0).any() for f in rec.frames[:10] + rec.frames[15:])
    proc = run("correct", some, "-o", tmp_path / "y.physkel")
    assert proc.returncode == 0 and "5 of 40 bodies have every tracked joint at one point" in proc.stderr
    _, frames = read_physkel_recording(tmp_path / "y.physkel")
    repaired = sum(int((b.state == 2).sum()) for f in frames for b in f.bodies) / (40 * 25)
    assert repaired < 0.35           # before: 60-75 % of all joints "repaired", without a word


def test_a_full_disk_names_the_file_and_the_frames_kept(tmp_path):
    one_line(run("correct", LABAN, "-o", "/dev/full"), "/dev/full: cannot write the header",
             "No space left on device", "keeps 0 frames")
    out = tmp_path / "cut.physkel"

    def small_files():       # the file-size limit stands in for a disk that fills up mid-recording
        resource.setrlimit(resource.RLIMIT_FSIZE, (30_000, 30_000))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    line = one_line(run("correct", LABAN, "-o", out, preexec_fn=small_files), f"{out}: cannot write frame",
                    "File too large")
    kept = int(line.split("keeps ")[1].split()[0])
    _, frames = read_physkel_recording(out)
    assert 0 < kept == len(frames) < 40


def test_numpy_warnings_stay_json_lines():
    code = ("from physkel.service.logs import setup; setup(); import numpy as np; import logging; "
            "np.log(np.zeros(3)); np.array([1.0]) / np.zeros(1); logging.getLogger('x').info('after')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 0 and len(lines) == 3, proc.stderr
    entries = [json.loads(line) for line in lines]
    assert [e["logger"] for e in entries] == ["py.warnings", "py.warnings", "x"]
    assert "RuntimeWarning" in entries[0]["msg"]
