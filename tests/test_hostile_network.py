"""A hostile network (issue 11): while a real daemon serves and a real recorder and watch listen, a hostile
peer sends garbage, forged and oversized (10 MB) messages on every physkel key, queries info with junk,
answers info itself with garbage and holds a ghost liveliness token. The daemon never stops publishing
(every seq reaches a plain subscriber), the recorder keeps every real frame, watch keeps running."""
import json
import os
import signal
import subprocess
import sys
import time


import threading

from physkel.service.protocol import ProtocolError, decode_frame
from physkel.service.recording import read_physkel_recording

from hostile import FORGED_SEQ
from service_helpers import FIXTURE, REPO, endpoint, session, free_port, terminate, wait_alive


class Published:
    """The daemon's own frames as a plain subscriber sees them: valid, its sensor and layout, and not the
    hostile peer's forged seq (a valid frame forged on a real key cannot be told apart without Zenoh access
    control: docs/robustness.md)."""

    def __init__(self, sensor):
        self.sensor, self.seqs, self.lock = sensor, [], threading.Lock()

    def __call__(self, sample):
        try:
            f = decode_frame(bytes(sample.payload))
        except ProtocolError:
            return
        if f.sensor == self.sensor and f.layout == "kinect_v2" and f.seq != FORGED_SEQ:
            with self.lock:
                self.seqs.append(f.seq)


def test_daemon_recorder_and_watch_under_a_hostile_peer(tmp_path):
    port, hostile_port = free_port(), free_port()
    env = {**os.environ, "PHYSKEL_LOGGING_FORMAT": "json", "PYTHONUNBUFFERED": "1"}
    # congestion control BLOCK: on a loaded machine DROP may lose a frame in the transport (by design, see
    # benchmarks/soak.py); what is under test here is that physkel itself never loses or refuses one
    daemon_env = {**env, "PHYSKEL_PUBLISH_CONGESTION_CONTROL": '"block"'}
    peers = ["--connect", endpoint(port), "--connect", endpoint(hostile_port)]

    def start(*args, env=env):
        return subprocess.Popen([sys.executable, "-m", "physkel", *map(str, args)], cwd=REPO, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    # the replay starts 12 s after serving: the recorder and watch start beside the daemon (their sessions
    # connect once it listens) and must have subscribed by then, even on a loaded machine
    daemon = start("serve", "--source", f"replay:{FIXTURE}?loop=1&speed=3&delay=12", "--listen", endpoint(port),
                   "--sensor-id", "t20", env=daemon_env)
    rec = start("record", "-o", tmp_path / "h.physkel", *peers)
    watch = start("watch", *peers)
    procs = [daemon, rec, watch]
    try:
        probe = session(connect=[endpoint(port)])
        assert wait_alive(probe, "t20")
        reference = Published("t20")
        probe.declare_subscriber("physkel/t20/frames", reference)
        assert '"recording"' in rec.stderr.readline()    # subscribed
        assert watch.stdout.readline()
        bad = subprocess.Popen([sys.executable, str(REPO / "tests/hostile.py"), "--listen", endpoint(hostile_port),
                                "--connect", endpoint(port), "--sensor", "t20"], cwd=REPO, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(bad)
        assert "hostile_started" in bad.stdout.readline()
        time.sleep(12.0)
        deadline = time.monotonic() + 30      # and until the daemon has published a few laps under attack
        while len(reference.seqs) < 250 and time.monotonic() < deadline:
            time.sleep(0.1)
        bad.send_signal(signal.SIGTERM)
        sent = json.loads(bad.communicate(timeout=20)[0].splitlines()[-1])["sent"]
        assert daemon.poll() is None and rec.poll() is None and watch.poll() is None
        code, _ = terminate(daemon)
        daemon_err = daemon.communicate(timeout=10)[1]
        time.sleep(1.0)
        for p in (rec, watch):                # read while they stop: a full pipe would block them
            p.send_signal(signal.SIGTERM)
        rec_err = rec.communicate(timeout=10)[1]
        watch_out, watch_err = watch.communicate(timeout=10)
        assert code == 0 and rec.returncode == 0 and watch.returncode == 0
        probe.close()
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate(timeout=10)
    published = json.loads(daemon_err.splitlines()[-1])
    assert published["event"] == "stopped" and published["frames"] > 200, published
    n = published["frames"]
    assert sent > 2000
    # the daemon never stopped publishing: every seq reached the plain subscriber, in order
    assert reference.seqs == list(range(n))
    # the recorder kept every real frame, and its header has the daemon's config
    header, frames = read_physkel_recording(tmp_path / "h.t20.physkel")
    assert [f.seq for f in frames if f.seq != FORGED_SEQ] == list(range(n))
    assert header["config"]["sensor"]["id"] == "t20" and header["layout"] == "kinect_v2"
    for blob in (daemon_err, rec_err, watch_err):
        assert "Traceback" not in blob
        for line in blob.splitlines():
            json.loads(line)                              # every log line is one JSON object
    # watch kept showing the real daemon, and rate-limited its complaints: about half of what the peer sends
    # lands on the frames/status keys watch follows (the rest is info, latest, alive); a loaded machine's
    # transport may drop some of it, so at least a quarter must have been heard and ignored
    assert watch_out.count("t20: running") > 10
    ignored = json.loads(watch_err.splitlines()[-1])["ignored"]
    assert len(watch_err.splitlines()) < 200 and ignored > 0.25 * sent, (ignored, sent)
