"""`physkel record`: every sensor whose frames match the key expression (default all, physkel/*/frames),
each into a physkel recording of its own, message by message as received, flushed per frame.

One file per sensor, so that each file is an ordinary recording (one sensor, one layout) that `serve
--source replay:`, `correct` and `analyze` read as they are. `-o PATH` names them: PATH with `{sensor}`
replaced by the sensor's name if PATH holds `{sensor}`; else PATH itself when the key expression names one
key (no wildcard); else PATH with `.<sensor>` before its suffix (session.physkel -> session.kinect0.physkel).

What a message belongs to is the key it arrived on (physkel/<sensor>/frames), never what it says: a
message that is not a valid protocol-v1 frame, or whose `sensor` is not its key's, is skipped and counted
(one log line per sensor every few seconds at most), and nothing in it changes what is kept of others.
A sensor's header takes its layout and configuration from the daemon itself (its physkel/<sensor>/info
queryable, every reply read since a junk reply may come first); frames that arrive before the answer wait
in memory (up to MAX_PENDING), then are written in order. If no daemon answers within INFO_PATIENCE, the
header has the layout most of the waiting frames have and an empty config (logged). A valid frame in another layout than its
sensor's goes to PATH with `.<layout>` added instead of being dropped. Sensor names are
percent-encoded where a file name could not hold them.
"""
from __future__ import annotations

import logging
import queue
from collections import deque
import signal
import threading
import time
from pathlib import Path
from urllib.parse import quote

import msgpack
import zenoh

from physkel.dynamics.layouts import LAYOUTS
from physkel.service import transport
from physkel.service.logs import RateLimited
from physkel.service.protocol import ProtocolError, decode_frame
from physkel.service.recording import RecordingWriter

log = logging.getLogger("physkel.record")
INFO_TIMEOUT = 2.0      # s to wait for the replies to one info query
INFO_PATIENCE = 30.0    # s of asking before writing a sensor's frames without its daemon's info: a daemon
                        # still starting (loading or compiling its kernels) answers late, and a header
                        # guessed from the first frames could take a forged frame's layout
MAX_PENDING = 3000      # frames of one sensor kept in memory while its info is awaited (100 s at 30 Hz)
MAX_SENSORS = 64        # files one recorder opens at most (sensor names come from the network)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def output_path(template: str, sensor: str, single_key: bool, layout_suffix: str = "") -> Path:
    """The file for `sensor` (rules in the module docstring); `layout_suffix` marks a second layout."""
    name = quote(sensor, safe="-_.@+=,")
    name = "%2E" + name[1:] if name.startswith(".") else name
    if "{sensor}" in template:
        path = Path(template.replace("{sensor}", name))
    elif single_key:
        path = Path(template)
    else:
        path = Path(template)
        path = path.with_name(f"{path.stem}.{name}{path.suffix}")
    return path.with_name(f"{path.stem}.{layout_suffix}{path.suffix}") if layout_suffix else path


def sensor_of(key: str) -> str | None:
    """The sensor a frames key belongs to: the chunk before the final `frames`."""
    parts = key.split("/")
    return parts[-2] if len(parts) >= 2 and parts[-1] == "frames" and parts[-2] else None


class _Sensor:
    """What the recorder keeps for one sensor: its files (by layout), frames awaiting its info, counts."""

    def __init__(self, name: str):
        self.name = name
        self.writers: dict[str, RecordingWriter] = {}
        self.pending: deque[tuple[bytes, object]] = deque()
        self.info: dict | None = None
        self.resolved = False          # the info answered, or will not
        self.primary: str | None = None
        self.skipped = 0


class Recorder:
    def __init__(self, session, config: dict, template: str, key: str):
        self.session, self.config, self.template, self.key = session, config, template, key
        self.single_key = "*" not in key and "$" not in key
        self.sensors: dict[str, _Sensor] = {}
        self.inbox: queue.Queue = queue.Queue()
        self.warn = RateLimited(log)
        self.skipped = 0
        self.failed = False            # a file could not be written on: stop, keep what was written

    # -- called from Zenoh's threads
    def on_sample(self, sample) -> None:
        self.inbox.put(("frame", str(sample.key_expr), bytes(sample.payload)))

    def _ask_info(self, name: str) -> None:
        """Every reply to physkel/<name>/info (none consolidated away: one may be junk), asked again for
        up to INFO_PATIENCE seconds; the first valid one goes to the inbox, or None."""
        info, give_up = None, time.monotonic() + INFO_PATIENCE
        while time.monotonic() < give_up:
            try:
                for reply in self.session.get(transport.keys(name)["info"], timeout=INFO_TIMEOUT,
                                              target=zenoh.QueryTarget.ALL,
                                              consolidation=zenoh.ConsolidationMode.NONE):
                    info = info or _valid_info(reply, name)
            except Exception as e:   # noqa: BLE001 - a failed query only costs the header its config
                log.warning("info of %s not available: %s", name, e, extra={"event": "info_unavailable"})
            if info is not None:
                break
            time.sleep(INFO_TIMEOUT / 4)
        self.inbox.put(("info", name, info))

    # -- the recorder's own thread
    def handle(self, item) -> None:
        kind, what, data = item
        if kind == "info":
            sensor = self.sensors[what]
            sensor.info, sensor.resolved = data, True
            if data is None:
                log.warning("no info from physkel/%s/info: its header gets the layout of its first frame and "
                            "no config", what, extra={"event": "info_unavailable", "sensor": what})
            self._flush(sensor)
            return
        name = sensor_of(what)
        if name is None:
            self._skip(what, f"{what}: not a frames key (expected .../<sensor>/frames)")
            return
        try:
            frame = decode_frame(data)
        except ProtocolError as e:
            self._skip(name, f"message on {what} skipped: {e}")
            return
        if frame.sensor != name:
            self._skip(name, f"message on {what} skipped: it names sensor {frame.sensor!r}")
            return
        sensor = self.sensors.get(name)
        if sensor is None:
            if len(self.sensors) >= MAX_SENSORS:
                self._skip("*", f"message on {what} skipped: already recording {MAX_SENSORS} sensors")
                return
            sensor = self.sensors[name] = _Sensor(name)
            threading.Thread(target=self._ask_info, args=(name,), daemon=True, name=f"info-{name}").start()
        sensor.pending.append((data, frame))
        if sensor.resolved or len(sensor.pending) > MAX_PENDING:
            self._flush(sensor)

    def _skip(self, topic: str, text: str) -> None:
        self.skipped += 1
        sensor = self.sensors.get(topic)
        if sensor is not None:
            sensor.skipped += 1
        self.warn.warning(topic, text, event="skipped", skipped=self.skipped)

    def _flush(self, sensor: _Sensor) -> None:
        """Write the sensor's waiting frames in order, opening its files as needed."""
        while sensor.pending:
            payload, frame = sensor.pending[0]
            if sensor.primary is None:
                sensor.primary = sensor.info["layout"] if sensor.info else _most_common_layout(sensor.pending)
            try:
                writer = sensor.writers.get(frame.layout) or self._open(sensor, frame.layout)
                writer.write_message(payload, frame)
            except OSError:
                self.failed = True
                raise
            sensor.pending.popleft()

    def _open(self, sensor: _Sensor, layout: str) -> RecordingWriter:
        path = output_path(self.template, sensor.name, self.single_key,
                           "" if layout == sensor.primary else layout)
        config = sensor.info["config"] if sensor.info else {}
        writer = RecordingWriter(path, layout, sensor.name, f"zenoh:{transport.keys(sensor.name)['frames']}",
                                 config)
        sensor.writers[layout] = writer
        log.info("recording %s to %s", sensor.name, path,
                 extra={"event": "recording_sensor", "sensor": sensor.name, "layout": layout, "output": str(path),
                        "config_from": "info" if sensor.info else "unavailable"})
        return writer

    def finish(self) -> dict[str, int]:
        """Write what still waits (no info came in time), close every file; frames per file."""
        counts = {}
        try:
            while True:
                try:
                    item = self.inbox.get_nowait()
                except queue.Empty:
                    break
                if item[0] == "frame" and not self.failed:
                    self.handle(item)
            for sensor in self.sensors.values():
                if not self.failed:
                    self._flush(sensor)
        finally:
            for sensor in self.sensors.values():
                for writer in sensor.writers.values():
                    counts[str(writer.path)] = writer.frames
                    writer.close()
        return counts


def _most_common_layout(pending) -> str:
    layouts = [frame.layout for _, frame in pending]
    return max(set(layouts), key=layouts.count)


def _valid_info(reply, name: str) -> dict | None:
    """The info map of a reply if it is one for `name` with a known layout and a config map, else None."""
    sample = reply.ok
    if sample is None:
        return None
    try:
        info = msgpack.unpackb(bytes(sample.payload), raw=False)
    except (ValueError, TypeError, msgpack.UnpackException):
        return None
    if (isinstance(info, dict) and info.get("sensor") == name and info.get("layout") in LAYOUTS
            and isinstance(info.get("config"), dict)):
        return info
    return None


def record(config: dict, output: str, key: str, duration: float | None) -> int:
    stop = threading.Event()
    for sig in STOP_SIGNALS:
        signal.signal(sig, lambda *_: stop.set())
    session = transport.open_session(transport.client_config(config["zenoh"]))
    recorder = Recorder(session, config, output, key)
    counts: dict[str, int] = {}
    try:
        sub = session.declare_subscriber(key, recorder.on_sample)
        log.info("recording", extra={"event": "recording", "key": key, "output": output})
        end = time.monotonic() + duration if duration else float("inf")
        try:
            while not stop.is_set() and time.monotonic() < end:
                try:
                    item = recorder.inbox.get(timeout=0.05)
                except queue.Empty:
                    continue
                recorder.handle(item)
        finally:
            sub.undeclare()
            counts = recorder.finish()
    finally:
        session.close()
    log.info("recorded", extra={"event": "recorded", "frames": sum(counts.values()), "files": counts,
                                "skipped": recorder.skipped, "output": output})
    return 0
