"""Issue 11, processes: the daemon, `physkel record` and `physkel watch` as real subprocesses on loopback,
real Zenoh peers (one of them hostile: a peer the recorder and watch also connect to, as any peer on a
network could be), free ports. docs/robustness.md lists these cases with what happened before."""
import json
import os
import signal
import subprocess
import sys
import threading
import time

import msgpack
import zenoh

from physkel.service.recording import read_physkel_recording

from hostile import FORGED_SEQ, forged_frame as forged
from service_helpers import FIXTURE, REPO, endpoint, free_port, physkel, session, terminate, wait_alive

N_FRAMES = 40


def put(session, key, payload):
    """A hostile message that is never dropped on the way (congestion control BLOCK): the tests count them."""
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def serve(port, sensor, delay=4.0, loop=False, extra=()):
    """A daemon with congestion control BLOCK: DROP may lose a frame in the transport on a loaded machine
    (by design); these tests are about what physkel keeps of what arrives."""
    source = f"replay:{FIXTURE}?speed=2&delay={delay}" + ("&loop=1" if loop else "")
    return physkel("serve", "--source", source, "--listen", endpoint(port), "--sensor-id", sensor, *extra,
                   env={"PHYSKEL_PUBLISH_CONGESTION_CONTROL": '"block"'})


class Lines:
    """stdout (or another stream) of a subprocess, line by line with arrival times, read by a thread."""

    def __init__(self, proc, stream=None):
        self.lines: list[tuple[float, str]] = []
        self.thread = threading.Thread(target=self._read, args=(stream or proc.stdout,), daemon=True)
        self.thread.start()

    def _read(self, stream):
        for line in stream:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def first(self, text, after=0.0, timeout=20.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for t, line in list(self.lines):
                if t >= after and text in line:
                    return t
            time.sleep(0.05)
        return None


def test_record_keeps_every_sensor_whatever_comes_first(tmp_path):
    """Two daemons, one recorder connected to both and to a hostile peer that speaks first: msgpack `5`,
    a frame from a forged sensor, a frame on a real key naming the other sensor, one in another layout."""
    ports, hostile_port = [free_port(), free_port()], free_port()
    hostile = session(listen=[endpoint(hostile_port)])
    out = tmp_path / "session.physkel"
    try:
        # the replays start after their delay: time for the recorder to start on a loaded machine
        with serve(ports[0], "t11", delay=8.0) as a, serve(ports[1], "t12", delay=8.0) as b, \
                physkel("record", "-o", out, *[x for p in ports + [hostile_port] for x in ("--connect", endpoint(p))]) \
                as rec:
            logs = Lines(rec, rec.stderr)
            watcher = session(connect=[endpoint(p) for p in ports])
            assert wait_alive(watcher, "t11") and wait_alive(watcher, "t12")
            # the hostile peer speaks once the recorder is subscribed (and so connected to the daemons too)
            assert logs.first('"event": "recording"', timeout=30) is not None, logs.lines
            put(hostile, "physkel/t11/frames", msgpack.packb(5))
            put(hostile, "physkel/evil/frames", forged("evil"))
            put(hostile, "physkel/t11/frames", forged("t12"))
            put(hostile, "physkel/t11/frames", forged("t11", "kinect_v1"))
            statuses = {}
            sub = watcher.declare_subscriber("physkel/*/status", lambda s: statuses.__setitem__(
                str(s.key_expr), msgpack.unpackb(bytes(s.payload))))
            deadline = time.monotonic() + 40
            while time.monotonic() < deadline and not all(
                    statuses.get(f"physkel/{x}/status", {}).get("frames") == N_FRAMES for x in ("t11", "t12")):
                time.sleep(0.1)
            time.sleep(1.0)
            sub.undeclare()
            watcher.close()
            code, _ = terminate(rec)
            logs.thread.join(timeout=10)
            err = "\n".join(line for _, line in logs.lines)
            assert code == 0 and "Traceback" not in err, err
            terminate(a), terminate(b)
    finally:
        hostile.close()
    for sensor in ("t11", "t12"):
        header, frames = read_physkel_recording(tmp_path / f"session.{sensor}.physkel")
        assert [f.seq for f in frames] == list(range(N_FRAMES)), sensor       # every real frame, in order
        assert header["sensor"] == sensor and header["layout"] == "kinect_v2"
        assert header["config"]["sensor"]["id"] == sensor                      # the daemon's own config
        assert header["config"]["sensor"]["source"].startswith("replay:Ges03_drawlines_cut.csv")
    _, evil = read_physkel_recording(tmp_path / "session.evil.physkel")      # its own file, harmless
    _, other = read_physkel_recording(tmp_path / "session.t11.kinect_v1.physkel")
    assert len(evil) == 1 and len(other) == 1 and other[0].seq == FORGED_SEQ
    events = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    skipped = [e for e in events if e.get("event") == "skipped"]
    assert {"message on physkel/t11/frames skipped: message: expected a map, got int"} <= {e["msg"] for e in skipped}


def test_watch_survives_bad_status_and_frames_forgets_forged_sensors_and_shows_a_stopped_daemon():
    port, hostile_port = free_port(), free_port()
    hostile = session(listen=[endpoint(hostile_port)])
    env = {**os.environ, "PHYSKEL_LOGGING_FORMAT": "json", "PYTHONUNBUFFERED": "1"}
    watch = subprocess.Popen([sys.executable, "-m", "physkel", "watch", "--connect", endpoint(port), "--connect",
                              endpoint(hostile_port)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env=env)
    out = Lines(watch)
    try:
        with serve(port, "t13", delay=0.5, loop=True) as daemon:
            s = session(connect=[endpoint(port)])
            assert wait_alive(s, "t13")
            s.close()
            assert out.first("t13: running", timeout=30)
            bad_status = [{"v": 1, "sensor": "t13", "state": {"x": 1}, "fps": "fast"}, {"sensor": "t13", "fps": None},
                          [1, 2, 3], 5, {"v": 1, "sensor": "t13", "state": "running", "fps": float("nan")}]
            for _ in range(20):
                for m in bad_status:
                    put(hostile, "physkel/t13/status", msgpack.packb(m))
                put(hostile, "physkel/t13/status", b"\xc1garbage")
                put(hostile, "physkel/t13/frames", b"\x91" * 100_000 + b"\x01")
                put(hostile, "physkel/t13/frames", forged("t13")[:-7])
            for k in range(30):
                put(hostile, f"physkel/forged{k}/frames", forged(f"forged{k}"))
            seen_forged = out.first("forged29:", timeout=10)
            assert seen_forged
            time.sleep(6.5)                     # FORGET = 5 s after their last message
            t = time.monotonic()
            time.sleep(0.6)
            block = [line for when, line in out.lines if when > t]
            assert any(line.startswith("t13: running") for line in block), block
            assert not any("forged" in line for line in block), block
            assert watch.poll() is None
            code, _ = terminate(daemon)
            stopped_at = time.monotonic()
            assert code == 0
        shown = out.first("t13: stopped", after=stopped_at, timeout=10)
        assert shown is not None and shown - stopped_at < 2.0, shown and shown - stopped_at
        assert watch.poll() is None
    finally:
        hostile.close()
        watch.send_signal(signal.SIGTERM)
        _, err = watch.communicate(timeout=10)
    assert watch.returncode == 0 and "Traceback" not in err, err
    bad = [json.loads(line) for line in err.splitlines() if '"bad_message"' in line]
    assert bad and len(bad) <= 10           # rate-limited: one line per sensor and kind every 5 s
    summary = json.loads(err.splitlines()[-1])
    assert summary["event"] == "watched" and summary["ignored"] >= 20 * 8, summary
