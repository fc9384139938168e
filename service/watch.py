"""`physkel watch`: a live terminal view for the person setting up the sensor: per sensor, frame rate,
bodies, repaired joints per body, and latency from the daemon to here."""
from __future__ import annotations

import signal
import sys
import threading
import time

import msgpack
import numpy as np

from physkel.dynamics.frames import REPAIRED
from physkel.service import transport


def watch(config: dict, prefix: str, duration: float | None) -> int:
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    lock = threading.Lock()
    seen: dict[str, dict] = {}

    def on_frame(sample) -> None:
        m = msgpack.unpackb(bytes(sample.payload), raw=False)
        now = time.time()
        with lock:
            s = seen.setdefault(m["sensor"], {"times": [], "latency": [], "status": {}})
            s["times"] = [t for t in s["times"] if now - t < 2.0] + [now]
            if "wall" in m:
                s["latency"] = (s["latency"] + [(now - m["wall"]) * 1e3])[-100:]
            s["bodies"] = [(b["id"], int((np.frombuffer(b["state"], np.uint8) == REPAIRED).sum())) for b in m["bodies"]]

    def on_status(sample) -> None:
        m = msgpack.unpackb(bytes(sample.payload), raw=False)
        with lock:
            seen.setdefault(m["sensor"], {"times": [], "latency": [], "bodies": []})["status"] = m

    session = transport.open_session(transport.client_config(config["zenoh"]))
    try:
        subs = [session.declare_subscriber(f"{prefix}/frames", on_frame),
                session.declare_subscriber(f"{prefix}/status", on_status)]
        end = time.monotonic() + duration if duration else float("inf")
        while not stop.wait(1.0) and time.monotonic() < end:
            with lock:
                lines = [_line(name, s) for name, s in sorted(seen.items())] or ["waiting for physkel daemons..."]
            sys.stdout.write("\x1b[2J\x1b[H" if sys.stdout.isatty() else "")
            print("\n".join(lines), flush=True)
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    return 0


def _line(name: str, s: dict) -> str:
    times, lat, st = s.get("times", []), s.get("latency", []), s.get("status", {})
    fps = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 else 0.0
    bodies = ", ".join(f"{bid}: {rep} repaired" for bid, rep in s.get("bodies", [])) or "no bodies"
    latency = f"latency p50 {np.percentile(lat, 50):.2f} ms" if lat else "latency n/a"
    return (f"{name}: {st.get('state', '?')}, {fps:5.1f} fps here ({st.get('fps', 0):.1f} at the daemon); "
            f"{bodies}; {latency}")
