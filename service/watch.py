"""`physkel watch`: a live terminal view for the person setting up the sensor: per sensor, frame rate,
bodies, repaired joints per body, and latency from the daemon to here.

A daemon's liveliness token (physkel/<sensor>/alive) says whether it runs: when the token goes, the sensor
is shown as stopped at the next refresh (twice a second). What is on screen comes only from messages that
pass the protocol's checks and name the sensor of the key they arrived on; anything else is one log line
per sensor every few seconds at most, never a traceback. A sensor without a token (not a daemon: a test
publisher, or a forged name) is forgotten FORGET seconds after its last valid message, a stopped one
STOPPED_SHOWN seconds after it stopped, and at most MAX_SENSORS are tracked at once.
"""
from __future__ import annotations

import logging
import math
import signal
import sys
import threading
import time
from collections import deque

import msgpack
import numpy as np
import zenoh

from physkel.dynamics.frames import REPAIRED
from physkel.service import transport
from physkel.service.logs import RateLimited
from physkel.service.protocol import ProtocolError, parse_frame

log = logging.getLogger("physkel.watch")
REFRESH = 0.5          # s between screen updates
FORGET = 5.0           # s of silence after which a sensor without a liveliness token is forgotten
STOPPED_SHOWN = 60.0   # s a stopped daemon stays on screen
MAX_SENSORS = 64
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


class _Seen:
    def __init__(self):
        self.times: deque[float] = deque(maxlen=120)
        self.latency: deque[float] = deque(maxlen=100)
        self.bodies: list[tuple[int, int]] = []
        self.state, self.daemon_fps = "?", 0.0
        self.alive: bool | None = None        # None: no liveliness token seen
        self.last = time.monotonic()          # last valid message or token change


class Board:
    """What watch knows, fed by Zenoh's threads, read by the screen loop."""

    def __init__(self):
        self.lock = threading.Lock()
        self.seen: dict[str, _Seen] = {}
        self.warn = RateLimited(log)

    def _entry(self, name: str) -> _Seen | None:
        s = self.seen.get(name)
        if s is None:
            if len(self.seen) >= MAX_SENSORS:
                self.warn.warning("*", "sensor %s ignored: already watching %d sensors", name, MAX_SENSORS,
                                  event="ignored")
                return None
            s = self.seen[name] = _Seen()
        return s

    def on_frame(self, sample) -> None:
        key = str(sample.key_expr)
        name = _sensor(key)
        try:
            m = msgpack.unpackb(bytes(sample.payload), raw=False)
            frame, _ = parse_frame(m)
        except (ProtocolError, ValueError, TypeError, msgpack.UnpackException) as e:
            self.warn.warning(f"frames:{name}", "frame on %s ignored: %s", key, _one_line(e), event="bad_message")
            return
        if frame.sensor != name:
            self.warn.warning(f"frames:{name}", "frame on %s ignored: it names sensor %r", key, frame.sensor,
                              event="bad_message")
            return
        now, wall = time.time(), m.get("wall")
        with self.lock:
            s = self._entry(name)
            if s is None:
                return
            s.last = time.monotonic()
            s.times.append(s.last)
            if isinstance(wall, float) and math.isfinite(wall) and abs(now - wall) < 3600:
                s.latency.append((now - wall) * 1e3)
            s.bodies = [(b.id, int((b.state == REPAIRED).sum())) for b in frame.bodies]

    def on_status(self, sample) -> None:
        key = str(sample.key_expr)
        name = _sensor(key)
        try:
            m = msgpack.unpackb(bytes(sample.payload), raw=False)
            state, fps = _status_fields(m, name)
        except (ValueError, TypeError, msgpack.UnpackException) as e:
            self.warn.warning(f"status:{name}", "status on %s ignored: %s", key, _one_line(e), event="bad_message")
            return
        with self.lock:
            s = self._entry(name)
            if s is not None:
                s.state, s.daemon_fps, s.last = state, fps, time.monotonic()

    def on_alive(self, sample) -> None:
        name = _sensor(str(sample.key_expr))
        with self.lock:
            s = self._entry(name)
            if s is not None:
                s.alive, s.last = sample.kind == zenoh.SampleKind.PUT, time.monotonic()

    def lines(self) -> list[str]:
        now = time.monotonic()
        with self.lock:
            for name in [n for n, s in self.seen.items()
                         if (s.alive is None and now - s.last > FORGET) or
                            (s.alive is False and now - s.last > STOPPED_SHOWN)]:
                del self.seen[name]
            return [_line(name, s, now) for name, s in sorted(self.seen.items())]


def _sensor(key: str) -> str:
    parts = key.split("/")
    return parts[-2] if len(parts) >= 2 else key


def _one_line(e: Exception) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _status_fields(m, name: str) -> tuple[str, float]:
    """The state and fps of a status message, checked (ValueError names what is wrong)."""
    if not isinstance(m, dict):
        raise ValueError(f"expected a map, got {type(m).__name__}")
    if m.get("sensor") != name:
        raise ValueError(f"it names sensor {m.get('sensor')!r}")
    state, fps = m.get("state"), m.get("fps")
    if not isinstance(state, str) or not 0 < len(state) <= 32 or not state.isprintable():
        raise ValueError(f"state: expected a short text, got {type(state).__name__}")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 <= fps < 1e6:
        raise ValueError(f"fps: expected a number, got {type(fps).__name__}")
    return state, float(fps)


def _line(name: str, s: _Seen, now: float) -> str:
    if s.alive is False:
        return f"{name}: stopped ({now - s.last:.0f} s ago; its liveliness token is gone)"
    recent = [t for t in s.times if now - t < 2.0]
    fps = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 2 else 0.0
    bodies = ", ".join(f"{bid}: {rep} repaired" for bid, rep in s.bodies) or "no bodies"
    latency = f"latency p50 {np.percentile(list(s.latency), 50):.2f} ms" if s.latency else "latency n/a"
    token = "" if s.alive else " [no liveliness token]"
    return (f"{name}: {s.state}, {fps:5.1f} fps here ({s.daemon_fps:.1f} at the daemon); {bodies}; "
            f"{latency}{token}")


def watch(config: dict, prefix: str, duration: float | None) -> int:
    stop = threading.Event()
    for sig in STOP_SIGNALS:
        signal.signal(sig, lambda *_: stop.set())
    board = Board()
    session = transport.open_session(transport.client_config(config["zenoh"]))
    try:
        subs = [session.declare_subscriber(f"{prefix}/frames", board.on_frame),
                session.declare_subscriber(f"{prefix}/status", board.on_status),
                session.liveliness().declare_subscriber(f"{prefix}/alive", board.on_alive, history=True)]
        end = time.monotonic() + duration if duration else float("inf")
        while not stop.wait(REFRESH) and time.monotonic() < end:
            lines = board.lines() or ["waiting for physkel daemons..."]
            sys.stdout.write("\x1b[2J\x1b[H" if sys.stdout.isatty() else "")
            print("\n".join(lines), flush=True)
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    log.info("watched", extra={"event": "watched", "ignored": board.warn.total})
    return 0
