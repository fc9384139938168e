"""The real daemon as a subprocess on a replayed real recording, received by real Zenoh sessions on
loopback: every frame once and in order, status and info, clean SIGTERM, recording and replay, a slow
subscriber, and scale-out through a router that dies and comes back."""
import json
import time

import msgpack
import numpy as np

from physkel.drivers.files import read_recording
from physkel.service.recording import read_physkel_recording
from physkel.service.protocol import decode_frame

from service_helpers import FIXTURE, Collector, endpoint, free_port, physkel, session, terminate, wait_alive

N_FRAMES = len(read_recording(FIXTURE).frames)


def serve_args(port, sensor, speed=2.0, delay=3.0, source=FIXTURE, extra=()):
    return ["serve", "--source", f"replay:{source}?speed={speed}&delay={delay}", "--listen", endpoint(port),
            "--sensor-id", sensor, *extra]


def test_every_frame_once_in_order_status_info_and_sigterm():
    port = free_port()
    with physkel(*serve_args(port, "t1")) as proc:
        s = session(connect=[endpoint(port)])
        try:
            frames, status = Collector(), Collector()   # subscribed before the replay's delay starts running
            subs = [s.declare_subscriber("physkel/t1/frames", frames),
                    s.declare_subscriber("physkel/t1/status", status)]
            assert wait_alive(s, "t1")
            assert frames.wait(N_FRAMES, timeout=30), len(frames.messages)
            time.sleep(0.5)
            assert [m["seq"] for m in frames.messages] == list(range(N_FRAMES))
            ts = [f.t for f in read_recording(FIXTURE).frames]
            np.testing.assert_allclose([m["t"] for m in frames.messages], ts)
            for payload in frames.payloads:
                f = decode_frame(payload)
                assert f.layout == "kinect_v2" and f.sensor == "t1" and len(f.bodies) == 1
                assert np.isfinite(f.bodies[0].joints).all() and np.isfinite(f.bodies[0].torque).all()
            deadline = time.monotonic() + 5          # status comes once a second: wait for one after the frames
            while time.monotonic() < deadline and not (status.messages and status.messages[-1]["frames"] == N_FRAMES):
                time.sleep(0.05)
            st = status.messages[-1]
            assert st["sensor"] == "t1" and st["frames"] == N_FRAMES and st["state"] in ("running", "ended")
            assert st["fps"] > 0 and st["pipeline_ms"]["p50"] > 0 and st["bodies"] == 1
            replies = list(s.get("physkel/t1/info", timeout=5))
            info = msgpack.unpackb(bytes(replies[0].ok.payload), raw=False)
            assert info["layout"] == "kinect_v2" and info["joints"][0] == "SpineBase"
            assert info["config"]["sensor"]["id"] == "t1" and info["bodies"][0]["calibrated"]
            assert 1.0 < info["bodies"][0]["height"] < 2.2
            for sub in subs:
                sub.undeclare()
        finally:
            s.close()
        assert terminate(proc)[0] == 0                  # SIGTERM: a clean exit, saying so with its count
        stopped = [json.loads(line) for line in proc.communicate(timeout=30)[1].splitlines()
                   if '"stopped"' in line]
        assert len(stopped) == 1 and stopped[0]["frames"] == N_FRAMES, stopped


def test_record_while_serving_then_replay_the_recording(tmp_path):
    port, out = free_port(), tmp_path / "session.physkel"
    with physkel(*serve_args(port, "t2", delay=4.0)) as daemon, \
            physkel("record", "-o", out, "--key", "physkel/t2/frames", "--connect", endpoint(port)) as rec:
        s = session(connect=[endpoint(port)])
        try:
            live = Collector()
            sub = s.declare_subscriber("physkel/t2/frames", live)
            assert wait_alive(s, "t2")
            assert live.wait(N_FRAMES, timeout=30)
            time.sleep(0.5)
            sub.undeclare()
        finally:
            s.close()
        assert terminate(rec)[0] == 0
        assert terminate(daemon)[0] == 0
    header, frames = read_physkel_recording(out)
    assert header["sensor"] == "t2" and len(frames) == N_FRAMES
    assert [f.seq for f in frames] == list(range(N_FRAMES))
    # replaying the recording publishes the same messages again
    port2 = free_port()
    with physkel(*serve_args(port2, "t2", speed=4.0, source=out)) as proc:
        s = session(connect=[endpoint(port2)])
        try:
            again = Collector()
            s.declare_subscriber("physkel/t2/frames", again)
            assert wait_alive(s, "t2")
            assert again.wait(N_FRAMES, timeout=30)
        finally:
            s.close()
        terminate(proc)
    for a, b in zip(live.payloads, again.payloads):
        fa, fb = decode_frame(a), decode_frame(b)
        assert (fa.seq, fa.t) == (fb.seq, fb.t)
        np.testing.assert_array_equal(fa.bodies[0].joints, fb.bodies[0].joints)
        np.testing.assert_array_equal(fa.bodies[0].state, fb.bodies[0].state)


def test_a_slow_subscriber_does_not_slow_the_daemon():
    port = free_port()
    looped = f"{FIXTURE}?loop=1"      # 40 frames: loop them for a few seconds at 30 Hz
    with physkel("serve", "--source", f"replay:{looped}&delay=2", "--listen", endpoint(port), "--sensor-id", "t3") \
            as proc:
        s = session(connect=[endpoint(port)])
        try:
            assert wait_alive(s, "t3")
            slow, status = Collector(sleep=0.2), Collector()   # 5 messages/s at most
            s.declare_subscriber("physkel/t3/frames", slow)
            s.declare_subscriber("physkel/t3/status", status)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not (status.messages and status.messages[-1]["frames"] >= 90):
                time.sleep(0.1)
            last = status.messages[-1]
            assert last["frames"] >= 90, last
            assert len(slow.messages) < 0.5 * last["frames"]   # the daemon went on without waiting for it
        finally:
            s.close()
        assert terminate(proc)[0] == 0


def test_scale_out_through_a_router_that_dies_and_returns():
    router_port = free_port()
    router = session("router", listen=[endpoint(router_port)])
    looped = f"replay:{FIXTURE}?loop=1&delay=0"
    with physkel("serve", "--source", looped, "--sensor-id", "t4", "--listen", endpoint(free_port()),
                 "--connect", endpoint(router_port)) as proc:
        sub_session = session("client", connect=[endpoint(router_port)])
        try:
            got = Collector()
            sub_session.declare_subscriber("physkel/t4/frames", got)
            assert got.wait(20, timeout=30), "no frames through the router"
            router.close()
            time.sleep(1.0)
            stalled = len(got.messages)
            time.sleep(1.0)
            assert len(got.messages) - stalled <= 1                   # delivery interrupted
            assert proc.poll() is None                                # the daemon is not
            router = session("router", listen=[endpoint(router_port)])
            assert got.wait(stalled + 20, timeout=30), "frames did not flow again"
        finally:
            sub_session.close()
            router.close()
        assert proc.poll() is None
        assert terminate(proc)[0] == 0


def test_the_example_subscriber_needs_no_physkel():
    """examples/subscriber.py imports only zenoh, msgpack and numpy (and the standard library), and
    prints the frames of a running daemon."""
    import ast
    import subprocess
    import sys

    from service_helpers import REPO
    example = REPO / "examples/subscriber.py"
    imported = {alias.name.split(".")[0] for node in ast.walk(ast.parse(example.read_text()))
                if isinstance(node, (ast.Import, ast.ImportFrom)) for alias in
                (node.names if isinstance(node, ast.Import) else [ast.alias(node.module or "")])}
    assert imported <= {"argparse", "json", "time", "msgpack", "numpy", "zenoh"}, imported
    port = free_port()
    with physkel("serve", "--source", f"replay:{FIXTURE}?loop=1", "--listen", endpoint(port), "--sensor-id",
                 "t5") as proc:
        s = session(connect=[endpoint(port)])
        try:
            assert wait_alive(s, "t5")                # a client-mode session needs its peer up
        finally:
            s.close()
        sub = subprocess.Popen([sys.executable, str(example), "--connect", endpoint(port), "--sensor", "t5"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd="/",
                               env={**__import__("os").environ, "PYTHONUNBUFFERED": "1"})
        try:
            time.sleep(5.0)
        finally:
            sub.terminate()
            out, err = sub.communicate(timeout=10)
        terminate(proc)
    lines = [line for line in out.splitlines() if line.startswith("t5 #")]
    assert len(lines) >= 20, (out, err)
    assert "head at" in lines[0] and "ms after the sensor" in lines[0]
