"""`physkel correct` on a folder: real shared recordings of four formats plus one bad file, two worker
processes; every good file written and complete, the bad one named on one line and skipped, exit 1, and
the end summary counts what was done."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

from physkel.drivers.files import read_recording
from physkel.service.recording import read_physkel_recording

from service_helpers import REPO, read_pty

DATA = REPO.parent / "shared" / "data"
SHARED = ["kinect_v2/labanotation/Ges01_wavehand.csv", "kinect_v2/labanotation/Ges02_balancinghands.csv",
          "kinect_v1/precog/Seq2_1.csv", "kinect_v1/msraction3d/a13_s01_e01_skeleton3D.txt",
          "kinect_v2/ntu/S003C001P015R001A034.skeleton"]    # research-only files: read in place, not copied


def test_a_folder_in_parallel_with_a_bad_file_reported_and_skipped(tmp_path):
    if not all((DATA / name).exists() for name in SHARED):
        pytest.skip(f"shared recordings not found under {DATA}")
    folder = tmp_path / "in"
    folder.mkdir()
    for name in SHARED:
        (folder / Path(name).name).symlink_to(DATA / name)
    bad = folder / "broken.csv"
    bad.write_text((DATA / SHARED[0]).read_text()[:4000] + "garbage,1,2\n")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "physkel", "correct", folder, "-o", out, "--jobs", "2"],
                          cwd=REPO, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    skipped = [line for line in lines if "skipped" in line and str(bad) in line]
    assert len(skipped) == 1 and "line" in skipped[0], proc.stderr      # names the file and the line
    assert not (out / "broken.physkel").exists()
    frames = 0
    for name in SHARED:
        source = read_recording(DATA / name)
        header, written = read_physkel_recording(out / f"{Path(name).stem}.physkel")
        assert header["layout"] == source.layout and len(written) == len(source.frames)
        frames += len(written)
    summary = re.search(r"corrected (\d+) of (\d+) files: ([\d,]+) frames, (\d+) repaired intervals", lines[-1])
    assert summary, lines[-1]
    assert (int(summary[1]), int(summary[2])) == (len(SHARED), len(SHARED) + 1)
    assert int(summary[3].replace(",", "")) == frames
    assert "1 skipped" in lines[-1] and "2 jobs" in lines[-1]
    assert "\r" not in proc.stderr                     # stderr is not a terminal: no progress bar


def test_one_file_keeps_its_single_file_behaviour_and_jobs_must_be_positive(tmp_path):
    fixture = REPO / "tests/fixtures/precog/Seq1_1_cut.csv"
    out = tmp_path / "one.physkel"
    proc = subprocess.run([sys.executable, "-m", "physkel", "correct", fixture, "-o", out], cwd=REPO,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0 and out.is_file(), proc.stderr
    proc = subprocess.run([sys.executable, "-m", "physkel", "correct", fixture, fixture, "-o", tmp_path / "d",
                           "--jobs", "0"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0 and "--jobs 0" in proc.stderr


def test_a_terminal_gets_a_progress_bar_and_equal_names_do_not_overwrite(tmp_path):
    import os
    import pty

    fixture = REPO / "tests/fixtures/precog/Seq1_1_cut.csv"
    master, slave = pty.openpty()
    proc = subprocess.run([sys.executable, "-m", "physkel", "correct", fixture, fixture, "-o", tmp_path / "d",
                           "--jobs", "1"], cwd=REPO, stderr=slave, timeout=240)
    os.close(slave)
    text = read_pty(master).decode()
    assert proc.returncode == 0, text
    assert "\r\x1b[K[" in text and "2/2 files" in text and "corrected 2 of 2 files" in text
    assert (tmp_path / "d/Seq1_1_cut.physkel").is_file() and (tmp_path / "d/Seq1_1_cut-2.physkel").is_file()


def children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def test_a_worker_killed_mid_batch_skips_the_rest_on_one_line_each(tmp_path):
    """SIGKILL one worker process while a larger batch runs (as the OOM killer would): no traceback, every
    file not done named once, nothing half-written left, exit 1."""
    import os
    import signal
    import time

    folder, out = tmp_path / "in", tmp_path / "out"
    folder.mkdir()
    sample = REPO / "service/samples/Ges01_wavehand.csv"
    names = [f"take{i:02d}.csv" for i in range(12)]
    for name in names:
        (folder / name).symlink_to(sample)
    proc = subprocess.Popen([sys.executable, "-m", "physkel", "correct", folder, "-o", out, "--jobs", "2"],
                            cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while len(children(proc.pid)) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        workers = children(proc.pid)
        assert len(workers) >= 2, "two workers started"
        os.kill(workers[0], signal.SIGKILL)
        stderr = proc.communicate(timeout=180)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    died = [line for line in lines if "a worker process died" in line]
    assert died and all(line.startswith("physkel correct: skipped ") for line in died), stderr
    written = sorted(p.stem for p in out.glob("*.physkel"))
    skipped = sorted(Path(re.search(r"skipped (\S+): not corrected", line)[1]).stem for line in died)
    assert sorted(written + skipped) == sorted(Path(n).stem for n in names)     # each file once, either way
    for stem in written:                                   # what was written is complete
        assert len(read_physkel_recording(out / f"{stem}.physkel")[1]) == len(read_recording(sample).frames)
    summary = re.search(r"corrected (\d+) of (\d+) files", lines[-1])
    assert summary and (int(summary[1]), int(summary[2])) == (len(written), len(names)), lines[-1]
