"""`physkel record`: subscribe to frame messages and write them, byte for byte, to a physkel recording
(header from the first message, then one flushed frame per message)."""
from __future__ import annotations

import logging
import queue
import signal
import threading
import time

import msgpack

from physkel.service.recording import RecordingWriter
from physkel.service import transport

log = logging.getLogger("physkel.record")


def record(config: dict, output: str, key: str, duration: float | None) -> int:
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    messages: queue.Queue = queue.Queue()
    session = transport.open_session(transport.client_config(config["zenoh"]))
    writer = None
    count = 0
    try:
        sub = session.declare_subscriber(key, lambda sample: messages.put(bytes(sample.payload)))
        log.info("recording", extra={"event": "recording", "key": key, "output": output})
        end = time.monotonic() + duration if duration else float("inf")
        while not stop.is_set() and time.monotonic() < end:
            try:
                payload = messages.get(timeout=0.05)
            except queue.Empty:
                continue
            if writer is None:
                first = msgpack.unpackb(payload, raw=False)
                writer = RecordingWriter(output, first["layout"], first["sensor"], f"zenoh:{key}", config)
            try:
                writer.write_message(payload)
                count += 1
            except ValueError as e:
                log.warning("message skipped: %s", e, extra={"event": "skipped"})
        sub.undeclare()
    finally:
        if writer is not None:
            writer.close()
        session.close()
    log.info("recorded", extra={"event": "recorded", "frames": count, "output": output})
    return 0
