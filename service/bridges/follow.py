"""What every bridge shares: the Zenoh subscription to physkel/<sensor>/frames, the choice of the body to
follow, and the life cycle (runs until SIGTERM/SIGINT, then exit 0; keeps its session while the daemon
restarts, since Zenoh reconnects on its own).

The followed body is sent as published: its repaired and held joints are the physically valid pose. A body
that vanishes (absent from a frame, or no frames for SILENCE seconds: the daemon stopped) is reported to
the bridge once (`lost`) and no longer sent; with `--body nearest` the nearest body still seen is followed
instead. Every change of the followed body is logged."""
from __future__ import annotations

import logging
import signal
import threading
import time

import numpy as np

from physkel.dynamics.frames import CorrectedBody, CorrectedFrame
from physkel.dynamics.layouts import get_layout
from physkel.service import transport
from physkel.service.protocol import ProtocolError, decode_frame

log = logging.getLogger("physkel.bridge")
SILENCE = 1.0     # s without frames after which the followed body counts as gone


def parse_target(text: str) -> tuple[str, int]:
    """HOST:PORT -> (host, port); a clear ValueError otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--to {text!r}: expected HOST:PORT (port 1-65535)")
    return host, int(port)


class Follow:
    """Which body to follow: `nearest` (nearest the sensor when chosen, kept while it is seen) or an id."""

    def __init__(self, spec: str):
        spec = str(spec)
        if spec != "nearest" and not spec.isdigit():
            raise ValueError(f"--body {spec!r}: expected nearest or a body id (a non-negative integer)")
        self.wanted = None if spec == "nearest" else int(spec)
        self.current: int | None = None

    def choose(self, frame: CorrectedFrame) -> CorrectedBody | None:
        bodies = [b for b in frame.bodies if b.orient is not None]
        pick = next((b for b in bodies if b.id == (self.wanted if self.wanted is not None else self.current)), None)
        if pick is None and self.wanted is None and bodies:
            root = get_layout(frame.layout).root
            pick = min(bodies, key=lambda b: float(np.linalg.norm(b.joints[root])))
        if pick is not None and pick.id != self.current:
            log.info("following body %d", pick.id, extra={"event": "following", "body": pick.id,
                                                          "how": "nearest" if self.wanted is None else "id"})
        self.current = None if pick is None else pick.id
        return pick


def run(config: dict, args) -> int:
    from physkel.service.bridges import module

    bridge = module(args.bridge).make(args)
    follow = Follow(args.body)
    key = transport.keys(config["sensor"]["id"])["frames"]
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    lock = threading.Lock()
    last = {"at": time.monotonic(), "t": 0.0, "warned": False}

    def on_frame(sample) -> None:
        try:
            frame = decode_frame(bytes(sample.payload))
        except ProtocolError as e:
            log.warning("frame skipped: %s", e, extra={"event": "skipped"})
            return
        with lock:
            last["at"], last["t"] = time.monotonic(), frame.t
            if frame.bodies and all(b.orient is None for b in frame.bodies) and not last["warned"]:
                last["warned"] = True
                log.warning("frames carry no orient (a daemon older than this bridge?): nothing to send",
                            extra={"event": "no_orient"})
            was = follow.current
            body = follow.choose(frame)
            if body is not None:
                bridge.send(frame, body)
            elif was is not None:
                log.info("body %d gone", was, extra={"event": "gone", "body": was})
                bridge.lost(frame.t)

    session = transport.open_session(transport.client_config(config["zenoh"]))
    try:
        sub = session.declare_subscriber(key, on_frame)
        log.info("bridge running", extra={"event": "bridge", "kind": args.bridge, "key": key,
                                          "to": getattr(bridge, "target", None), "body": args.body})
        while not stop.wait(0.1):
            with lock:
                if follow.current is not None and time.monotonic() - last["at"] > SILENCE:
                    log.info("body %d gone: no frames for %.1f s", follow.current, SILENCE,
                             extra={"event": "gone", "body": follow.current})
                    follow.current = None
                    bridge.lost(last["t"])
        sub.undeclare()
    finally:
        session.close()
    log.info("bridge stopped", extra={"event": "stopped"})
    return 0
