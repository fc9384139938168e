"""A live source that cannot be opened stops `physkel serve` with one line and exit 2, never a traceback: a
Kinect v1 libfreenect does not see, libfreenect itself missing, NiTE2 not installed or not loadable. Each
case is a real `python -m physkel` process with the real libraries (Debian's libfreenect0.5 and
libopenni2-0); no Kinect is plugged in here, so the absent sensor is real, not mocked."""
import json
import os
import subprocess
import sys

import pytest

from physkel.drivers import DriverError, freenect, openni2

from service_helpers import REPO

NO_LIBRARY = "/nonexistent/libfreenect.so.0.5"


def run(*args, env=None, unset=()):
    """`python -m physkel ARGS` with JSON logs; (exit code, stderr lines). A command that keeps running
    means a sensor is there after all: the test skips."""
    environ = {k: v for k, v in os.environ.items() if k not in unset}
    environ.update({"PHYSKEL_LOGGING_FORMAT": "json", **(env or {})})
    try:
        out = subprocess.run([sys.executable, "-m", "physkel", *args], cwd=REPO, capture_output=True, text=True,
                             timeout=90, env=environ)
    except subprocess.TimeoutExpired:
        pytest.skip(f"physkel {' '.join(args)} kept running: a live sensor is attached here")
    return out.returncode, out.stderr.splitlines()


def one_line(code: int, lines: list[str]) -> str:
    """The single `physkel serve:` line of a refused start; every other stderr line is a JSON log record."""
    text = "\n".join(lines)
    assert code == 2, text
    assert "Traceback" not in text, text
    said = [line for line in lines if line.startswith("physkel serve: ")]
    assert len(said) == 1, text
    for line in lines:
        if line is not said[0]:
            json.loads(line)
    return said[0]


def test_the_drivers_errors_are_one_family_the_cli_reports():
    for cls in (freenect.FreenectError, openni2.OpenNI2Error, openni2.OpenNI2NotFound, openni2.NiTE2Error,
                openni2.NiTE2NotFound):
        assert issubclass(cls, DriverError) and issubclass(cls, OSError)


@pytest.mark.skipif(not os.path.exists(f"/usr/lib/x86_64-linux-gnu/{freenect.SONAME}"),
                    reason="Debian's libfreenect0.5 is not installed")
def test_freenect_without_a_kinect_is_one_line():
    """The real libfreenect (the linker path without fakenect): it sees no Kinect v1."""
    code, lines = run("serve", "--source", "freenect", env={"LD_LIBRARY_PATH": ""})
    line = one_line(code, lines)
    assert line.startswith("physkel serve: freenect:0: libfreenect sees 0 Kinect v1 device(s)"), line


def test_freenect_without_libfreenect_is_one_line_naming_the_package():
    code, lines = run("serve", "--source", "freenect:0", env={freenect.ENV_LIB: NO_LIBRARY})
    line = one_line(code, lines)
    assert "libfreenect not found" in line and f"apt-get install {freenect.APT_PACKAGES}" in line, line


def test_devices_without_libfreenect_still_lists_the_rest():
    out = subprocess.run([sys.executable, "-m", "physkel", "devices"], cwd=REPO, capture_output=True, text=True,
                         timeout=90, env={**os.environ, freenect.ENV_LIB: NO_LIBRARY})
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    lines = out.stdout.splitlines()
    assert any(l.startswith("libfreenect: libfreenect not found") for l in lines), out.stdout
    assert any(l.startswith(("webcam /dev/video", "webcams: none")) for l in lines), out.stdout


def test_openni2_without_nite2_is_one_line():
    code, lines = run("serve", "--source", "openni2:", unset=(openni2.ENV_NITE2_DIR,))
    line = one_line(code, lines)
    assert "NiTE2 not found: it is proprietary" in line and "PHYSKEL_NITE2_DIR is not set" in line, line


def test_openni2_with_an_unloadable_nite2_is_one_line(tmp_path):
    """A NiTE folder whose libNiTE2.so is no library, on OpenNI2's Dummy device (no hardware needed)."""
    try:
        openni2.find_library()
    except openni2.OpenNI2NotFound as e:
        pytest.skip(str(e))
    (tmp_path / "NiTE2").mkdir()
    (tmp_path / "NiTE.ini").write_text("")
    (tmp_path / "libNiTE2.so").write_bytes(b"not an ELF file")
    code, lines = run("serve", "--source", "openni2:Dummy", env={openni2.ENV_NITE2_DIR: str(tmp_path)})
    line = one_line(code, lines)
    assert f"cannot load {tmp_path / 'libNiTE2.so'}" in line, line
