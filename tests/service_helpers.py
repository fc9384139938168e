"""Running the real daemon and real Zenoh sessions in tests: free loopback ports, subprocesses that are
always stopped, subscribers that collect messages."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import msgpack
import zenoh

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests/fixtures/labanotation/Ges03_drawlines_cut.csv"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def session(mode="peer", listen=(), connect=()) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # a daemon started with the test listens a few seconds later: retry every 0.1-0.5 s instead of Zenoh's
    # 1 s doubling to 4 s, or the connection can land after a short replay has already been published
    c.insert_json5("connect/retry", '{"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}')
    return zenoh.open(c)


@contextmanager
def physkel(*args, env=None):
    """A physkel subprocess (stdout/stderr kept), SIGKILLed at the end if still running."""
    proc = subprocess.Popen([sys.executable, "-m", "physkel", *map(str, args)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PHYSKEL_LOGGING_FORMAT": "json", **(env or {})})
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)


def terminate(proc, timeout=2.0) -> tuple[int, float]:
    """SIGTERM, then (exit code, seconds it took)."""
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(timeout=timeout + 5)
    return code, time.monotonic() - t0


class Collector:
    """Subscriber callback collecting decoded messages (thread-safe)."""

    def __init__(self, sleep: float = 0.0):
        self.messages: list[dict] = []
        self.payloads: list[bytes] = []
        self.sleep = sleep
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        payload = bytes(sample.payload)
        with self.lock:
            self.payloads.append(payload)
            self.messages.append(msgpack.unpackb(payload, raw=False))
        if self.sleep:
            time.sleep(self.sleep)

    def wait(self, n: int, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self.lock:
                if len(self.messages) >= n:
                    return True
            time.sleep(0.02)
        return False


def wait_listening(port: int, timeout: float = 60.0) -> bool:
    """True once something accepts TCP connections on 127.0.0.1:port (a subprocess's server is up)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return True
        except OSError:
            time.sleep(0.05)
    return False


def wait_alive(s: zenoh.Session, sensor: str, timeout: float = 30.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if list(s.liveliness().get(f"physkel/{sensor}/alive", timeout=0.5)):
            return True
        time.sleep(0.1)
    return False


@contextmanager
def collecting_frames(port: int, sensor: str, timeout: float = 120.0):
    """A session connected to the daemon at `port`, once `sensor` is alive (a first run compiles the
    kernels), with a Collector on its frames that has had its first frame; yields the Collector; the
    subscriber is undeclared and the session closed when the block ends."""
    s = session(connect=[endpoint(port)])
    try:
        assert wait_alive(s, sensor, timeout=timeout)
        frames = Collector()
        sub = s.declare_subscriber(f"physkel/{sensor}/frames", frames)
        assert frames.wait(1, timeout=30)
        yield frames
        sub.undeclare()
    finally:
        s.close()


def read_pty(master: int) -> bytes:
    """Everything written to a pty's slave side until its process is gone (EIO); closes `master`."""
    seen = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:          # EIO: the process is gone and everything was read
            break
        if not chunk:
            break
        seen += chunk
    os.close(master)
    return seen
