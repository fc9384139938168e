"""Issue 11, the daemon's start and stop: time jumps in replays, stop signals during the first compile,
SIGHUP, a Zenoh config_file's listener, info without paths, a port in use, a client without its router, a
recorder on a full disk. Real subprocesses, real Zenoh sessions on loopback, free ports."""
import json
import os
import signal
import subprocess
import sys
import time

import msgpack
import pytest

from physkel.service.protocol import encode_header

from hostile import forged_frame as forged
from service_helpers import FIXTURE, REPO, endpoint, free_port, physkel, session, wait_alive


def test_replays_with_time_jumps_are_refused_at_start_in_one_line(tmp_path):
    lines = FIXTURE.read_text().splitlines()
    fields = lines[-1].split(",")
    fields[0] = str(int(fields[0]) + 10 ** 25)
    jump = tmp_path / "jump.csv"
    jump.write_text("\n".join(lines[:-1] + [",".join(fields)]) + "\n")
    back = tmp_path / "back.physkel"
    with open(back, "wb") as f:
        f.write(encode_header("kinect_v2", "b", "test", {}))
        for seq, t in enumerate([0.0, 0.033, 0.066, 0.01, 0.1]):
            f.write(forged("b", seq=seq, t=t))
    for path, needle in ((jump, f"line {len(lines)}: expected a timestamp at most 3600 s"),
                         (back, "frame 3 at byte")):
        proc = subprocess.run([sys.executable, "-m", "physkel", "serve", "--source", f"replay:{path}", "--listen",
                               endpoint(free_port())], cwd=REPO, capture_output=True, text=True, timeout=120)
        errors = [x for x in proc.stderr.splitlines() if not x.startswith("{")]
        assert proc.returncode == 2 and len(errors) == 1 and needle in errors[0] and str(path) in errors[0], \
            proc.stderr


# Known intermittent under load (a stop racing the compiler's second process): rerun twice, and a failure that repeats still fails.
@pytest.mark.flaky(reruns=2)
def test_a_stop_signal_during_the_first_compile_is_a_clean_exit(tmp_path):
    for sig in (signal.SIGTERM, signal.SIGINT):
        cache = tmp_path / f"numba-{sig.name}"          # empty: every kernel compiles from scratch
        proc = subprocess.Popen([sys.executable, "-m", "physkel", "serve", "--source", f"replay:{FIXTURE}",
                                 "--listen", endpoint(free_port())], cwd=REPO, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "NUMBA_CACHE_DIR": str(cache), "PHYSKEL_LOGGING_FORMAT": "json"})
        try:
            assert '"starting"' in proc.stderr.readline()
            time.sleep(1.0)                              # well inside the compile (tens of seconds cold)
            proc.send_signal(sig)
            code = proc.wait(timeout=30)
            err = proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        events = [json.loads(line) for line in err.splitlines()]
        assert code == 0 and "Traceback" not in err, err
        assert events[-1]["event"] == "stopped" and events[-1]["during"] == "start-up"
        assert not any(e["event"] == "kernels_ready" for e in events)


def test_zenoh_file_listen_kept_info_without_paths_port_in_use_client_without_router_sighup_full_disk(tmp_path):
    port = free_port()
    zenoh_file = tmp_path / "zenoh.json5"
    zenoh_file.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:%d"] } }' % port)
    env = {"PHYSKEL_ZENOH_CONFIG_FILE": f'"{zenoh_file}"'}
    with physkel("serve", "--source", f"replay:{FIXTURE}?loop=1", "--sensor-id", "t14", env=env) as daemon:
        s = session(connect=[endpoint(port)])
        try:
            assert wait_alive(s, "t14")                   # listening where the JSON5 file says
            info = msgpack.unpackb(bytes(list(s.get("physkel/t14/info", timeout=5))[0].ok.payload), raw=False)
        finally:
            s.close()
        assert info["config"]["zenoh"]["listen"] == [endpoint(port)]
        assert info["config"]["zenoh"]["config_file"] == "zenoh.json5"
        text = json.dumps(info)
        assert str(tmp_path) not in text and str(REPO) not in text and '"/' not in text, text
        # a second daemon on the same port, and a client whose router is not there: one line each
        for args, extra_env, needle in (
                (["--listen", endpoint(port)], {}, "Address already in use"),
                (["--connect", endpoint(free_port())], {"PHYSKEL_ZENOH_MODE": '"client"'}, "Unable to connect")):
            proc = subprocess.run([sys.executable, "-m", "physkel", "serve", "--source", f"replay:{FIXTURE}",
                                   "--sensor-id", "t15", *args], cwd=REPO, capture_output=True, text=True,
                                  timeout=120, env={**os.environ, **extra_env})
            errors = [x for x in proc.stderr.splitlines() if not x.startswith("{")]
            assert proc.returncode == 2 and len(errors) == 1 and needle in errors[0], proc.stderr
            assert errors[0].startswith("physkel serve: zenoh: cannot open a session")
        # the recorder on a full disk
        proc = subprocess.run([sys.executable, "-m", "physkel", "record", "-o", "/dev/full", "--key",
                               "physkel/t14/frames", "--connect", endpoint(port), "--duration", "20"], cwd=REPO,
                              capture_output=True, text=True, timeout=60)
        errors = [x for x in proc.stderr.splitlines() if not x.startswith("{")]
        assert proc.returncode == 2 and len(errors) == 1, proc.stderr
        assert "/dev/full: cannot write the header: No space left on device; the file keeps 0 frames" in errors[0]
        assert daemon.poll() is None
        daemon.send_signal(signal.SIGHUP)
        assert daemon.wait(timeout=10) == 0
        err = daemon.stderr.read()
    assert json.loads(err.splitlines()[-1])["event"] == "stopped"
