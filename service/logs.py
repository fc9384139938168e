"""Structured logs on stderr: human-readable text for a person at a terminal, one JSON object per line
(with any `extra` fields) for everything else (journald, Docker, a file, a test harness). Python warnings
(numpy's RuntimeWarnings, say) go through the same handler, so every line stays one JSON object;
RateLimited keeps a flood of bad input to one line per topic every few seconds."""
from __future__ import annotations

import json
import logging
import sys
import time

_STANDARD = set(vars(logging.makeLogRecord({}))) | {"message", "asctime"}


def _extras(record: logging.LogRecord) -> dict:
    return {k: v for k, v in vars(record).items() if k not in _STANDARD}


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        entry = {"ts": round(time.time(), 3), "level": record.levelname.lower(), "logger": record.name,
                 "msg": record.getMessage()}
        entry.update(_extras(record))
        if record.exc_info:
            entry["error"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


class TextFormatter(logging.Formatter):
    """`HH:MM:SS level logger: message (key=value ...)`: the extra fields stay visible, on the same line."""

    def __init__(self):
        super().__init__("%(asctime)s %(levelname)-7s %(name)s: %(message)s", datefmt="%H:%M:%S")

    def format(self, record: logging.LogRecord) -> str:
        line = super().format(record)
        extras = {k: v for k, v in _extras(record).items() if k != "event"}
        if extras:
            line += " (" + " ".join(f"{k}={v}" for k, v in extras.items()) + ")"
        return line


def resolve(fmt: str, stream=None) -> str:
    """"json" or "text" for a configured format: "auto" is text when the stream is a terminal."""
    if fmt != "auto":
        return fmt
    stream = sys.stderr if stream is None else stream
    return "text" if getattr(stream, "isatty", lambda: False)() else "json"


def setup(level: str = "info", fmt: str = "auto") -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter() if resolve(fmt) == "json" else TextFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    logging.captureWarnings(True)


class RateLimited:
    """At most one line per `period` seconds and topic (a flood of bad messages must not flood the log);
    the next line says how many were suppressed meanwhile."""

    def __init__(self, logger: logging.Logger, period: float = 5.0):
        self.logger, self.period = logger, period
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self.total = 0                     # every call, logged or not

    def warning(self, topic: str, msg: str, *args, **extra) -> None:
        now = time.monotonic()
        self.total += 1
        if now - self._last.get(topic, -self.period) < self.period:
            self._suppressed[topic] = self._suppressed.get(topic, 0) + 1
            return
        if len(self._last) > 1024:              # topics named by the network must not grow without bound
            self._last.clear()
            self._suppressed.clear()
        self._last[topic] = now
        self.logger.warning(msg, *args, extra={**extra, "suppressed": self._suppressed.pop(topic, 0)})
