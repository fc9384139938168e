"""Log format: text when stderr is a terminal (a real pseudo-terminal here), JSON lines otherwise, and the
configured format wins over the guess."""
import json
import os
import pty
import subprocess
import sys

from service_helpers import REPO, read_pty

SNIPPET = ("import logging; from physkel.service.logs import setup; setup('info', {fmt!r}); "
           "logging.getLogger('physkel.test').info('serving %s', 'kinect0', extra={{'event': 'serving', 'fps': 30}})")


def run(fmt: str, terminal: bool) -> str:
    """stderr of a process that logs one line, with stderr on a pty (a terminal) or a pipe."""
    if terminal:
        master, slave = pty.openpty()
        proc = subprocess.run([sys.executable, "-c", SNIPPET.format(fmt=fmt)], cwd=REPO, stderr=slave,
                              timeout=60)
        os.close(slave)
        out = read_pty(master)
        assert proc.returncode == 0
        return out.decode()
    proc = subprocess.run([sys.executable, "-c", SNIPPET.format(fmt=fmt)], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return proc.stderr


def test_auto_is_text_on_a_terminal_and_json_in_a_pipe():
    text = run("auto", terminal=True).strip()
    assert "INFO" in text and "physkel.test: serving kinect0 (fps=30)" in text
    assert not text.startswith("{")
    entry = json.loads(run("auto", terminal=False))
    assert entry["msg"] == "serving kinect0" and entry["event"] == "serving" and entry["fps"] == 30


def test_configured_format_overrides_the_terminal_guess():
    assert json.loads(run("json", terminal=True).strip())["level"] == "info"
    line = run("text", terminal=False).strip()
    assert line.endswith("physkel.test: serving kinect0 (fps=30)")
