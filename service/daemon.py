"""`physkel serve`: the sensor thread reads each frame from its source, corrects it and publishes it as
a protocol-v1 message on physkel/<sensor>/frames at once (no hand-over between threads on the way: that
would add a thread wake-up to every frame's latency); the main thread publishes status at ~1 Hz and
waits for SIGTERM, SIGINT or SIGHUP, the only things that stop the daemon (SIGHUP stops it too: there is
no reload; a supervisor restarts it with the new configuration). `serve` takes those signals before
anything else, in a thread of their own, so a stop during the first start-up (opening the source,
compiling the kernels) is a prompt exit 0 with the "stopped" log too. A liveliness token and an info queryable say who is serving what; both
show paths by their names only. A replay that fails ends the stream: only a live sensor is reopened."""
from __future__ import annotations

import logging
import os
import shutil
import signal
import threading
import time
from collections import deque

import msgpack
import numpy as np

from physkel.dynamics.frames import REPAIRED, CorrectedFrame
from physkel.service.replay import Replay
from physkel.dynamics import warm
from physkel.dynamics.online import Pipeline
from physkel.service import transport
from physkel.service.config import online_settings, public_config
from physkel.service.progress import KernelProgress
from physkel.service.protocol import ProtocolError, encode_frame

log = logging.getLogger("physkel.serve")
JOIN_TIMEOUT = 0.5    # s to wait for the sensor thread at shutdown (a wedged driver must not hold us)
RETRY = (0.5, 5.0)    # s: first and longest wait before reopening a lost sensor (doubling in between)
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def serve(config: dict, helper=None) -> int:
    """The daemon from the command line: stop signals taken at once, then start-up, then `run`.

    The signals are blocked in every thread and taken by one thread of their own (sigwait), because a
    Python handler runs only between bytecodes of the main thread, and the first start-up spends tens of
    seconds inside LLVM compiling kernels: a stop then would wait for the compiler. During start-up the
    signal thread logs "stopped" and ends the process at once (exit 0); afterwards it sets the stop event.
    `helper`: the warm-up's second process started already (dynamics.warm.begin)."""
    started: list[Daemon] = []

    def take_signals() -> None:
        while True:
            signum = signal.sigwait(STOP_SIGNALS)
            if not started:
                log.info("stopped", extra={"event": "stopped", "frames": 0, "signal": signal.Signals(signum).name,
                                           "during": "start-up"})
                for handler in logging.getLogger().handlers:
                    handler.flush()
                if helper is not None:      # it would stop by itself after its unit: not seconds later
                    helper[1].kill()
                    shutil.rmtree(helper[0], ignore_errors=True)
                os._exit(0)
            started[0].stop_event.set()

    signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    threading.Thread(target=take_signals, name="signals", daemon=True).start()
    log.info("starting", extra={"event": "starting", "sensor": config["sensor"]["id"],
                                "source": public_config(config)["sensor"]["source"]})
    started.append(Daemon(config, helper))
    return started[0].run()


def open_source(spec: str):
    """The driver for a source spec: replay:PATH, openni2:[URI] (OpenNI2 + NiTE2 skeletons), freenect[:INDEX],
    webcam[:/dev/videoN], video:PATH[?fps=F&loop=1] (the image tracker), or auto (the first usable live
    sensor, saying which it chose and why the others were skipped)."""
    if spec.startswith("replay:"):
        from physkel.service.replay import parse

        return Replay(parse(spec))
    if spec.startswith("openni2:"):
        from physkel.drivers.openni2 import NiteSource

        return NiteSource(spec[len("openni2:"):] or None)
    if spec.split(":", 1)[0] in ("freenect", "webcam", "video"):
        from physkel.drivers.vision.sources import open_vision_source

        return open_vision_source(spec)
    if spec == "auto":
        from physkel.drivers.auto import open_auto

        return open_auto()
    raise ValueError(f"source {spec!r}: unknown; expected auto, openni2:[URI], freenect[:INDEX], "
                     f"webcam[:/dev/videoN], video:PATH[?fps=F&loop=1] or replay:PATH[?speed=S&loop=1&delay=D]")


class Stats:
    """Rolling numbers for the status message."""

    def __init__(self):
        self.arrivals: deque[float] = deque(maxlen=300)
        self.pipeline_ms: deque[float] = deque(maxlen=300)
        self.publish_ms: deque[float] = deque(maxlen=300)
        self.frames = self.refused = 0
        self.bodies = 0
        self.repaired = deque(maxlen=300)

    def fps(self, now: float) -> float:
        recent = [t for t in self.arrivals if now - t <= 2.0]
        return (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 2 else 0.0

    @staticmethod
    def pct(values, q: float) -> float:
        return float(np.percentile(values, q)) if values else 0.0


class Daemon:
    def __init__(self, config: dict, helper=None):
        self.config = config
        self.public = public_config(config)          # what info and status show (no local paths)
        self.sensor = config["sensor"]["id"]
        self.keys = transport.keys(self.sensor)
        self.stop_event = threading.Event()
        self.stats = Stats()
        self.state = "starting"
        self.started = time.time()
        self.latest: bytes | None = None      # the last published message (one reference swap per frame)
        # on a first run the second compiling process runs (or starts) while the source opens
        warming = warm.begin(helper=helper)
        try:
            self.source = open_source(config["sensor"]["source"])
            self.pipeline = Pipeline(online_settings(config), self.source.layout, self.sensor)
        except BaseException:
            warming.cancel()
            raise
        took = warming.finish(KernelProgress(log), layout=self.source.layout, library=False)
        log.info("kernels ready", extra={"event": "kernels_ready", "seconds": round(took, 2),
                                         "note": "loaded from the cache" if warming.cached else "compiled (first run)"})

    # -- the sensor thread
    def _sense(self, publisher) -> None:
        """Read, correct, publish, frame after frame. A replay ends; a live sensor that fails is reported
        as sensor_lost and reopened with a doubling wait, its bodies' state kept meanwhile."""
        wait = RETRY[0]
        while not self.stop_event.is_set():
            if self.source is None:                        # lost: reopen, waiting longer each time
                try:
                    self.source = open_source(self.config["sensor"]["source"])
                except Exception as e:   # noqa: BLE001 - the daemon survives its sensor
                    log.warning("sensor not back: %s", e, extra={"event": "sensor_lost"})
                    if self.stop_event.wait(wait):
                        return
                    wait = min(2 * wait, RETRY[1])
                    continue
            try:
                for frame in self.source.frames():
                    if self.stop_event.is_set():
                        return
                    if self.state != "running":
                        log.info("sensor back", extra={"event": "sensor_back"})
                        self.state, wait = "running", RETRY[0]
                    self._publish(publisher, frame, time.time())
                if isinstance(self.source, Replay) or getattr(self.source, "ends", False):
                    self.state = "ended"
                    return
                raise RuntimeError("the sensor stopped delivering frames")
            except Exception as e:   # noqa: BLE001 - the daemon survives its sensor
                if isinstance(self.source, Replay):       # a file does not come back: never replay it again
                    self.state = "source_failed"
                    log.error("replay failed: %s", e, extra={"event": "replay_failed"})
                    return
                self.latest = None        # a late joiner must not take the last pose for the current one
                self.state = "sensor_lost"
                log.warning("sensor lost: %s", e, extra={"event": "sensor_lost"})
                _stop(self.source)
                self.source = None
                if self.stop_event.wait(wait):
                    return

    def _info(self, query) -> None:
        lay = self.pipeline.layout
        bodies = []
        for bid, state in list(self.pipeline.bodies.items()):
            m = state.model
            bodies.append({"id": bid, "calibrated": m is not None,
                           **({"height": m.height, "mass": m.mass, "sex": m.sex, "inertia": m.inertia,
                               "bone_lengths": {lay.names[k]: float(m.bone_length[k]) for k in range(lay.n_joints)
                                                if np.isfinite(m.bone_length[k])}} if m is not None else {})})
        info = {"v": 1, "sensor": self.sensor, "layout": lay.name, "joints": list(lay.names),
                "parents": list(lay.parents), "modelled": list(lay.modelled), "bodies": bodies,
                "config": self.public, "source": self.public["sensor"]["source"]}
        query.reply(self.keys["info"], msgpack.packb(info, use_bin_type=True))

    def _latest(self, query) -> None:
        payload = self.latest
        if payload is not None:           # before the first frame: no reply, the query just ends
            query.reply(self.keys["latest"], payload)

    def _status(self, now: float) -> bytes:
        s = self.stats
        return msgpack.packb({
            "v": 1, "sensor": self.sensor, "state": self.state, "source": self.public["sensor"]["source"],
            "fps": round(s.fps(time.monotonic()), 2), "frames": s.frames, "refused": s.refused,
            "bodies": s.bodies, "repaired_share": float(np.mean(s.repaired)) if s.repaired else 0.0,
            "pipeline_ms": {"p50": s.pct(s.pipeline_ms, 50), "p99": s.pct(s.pipeline_ms, 99)},
            "publish_ms": {"p50": s.pct(s.publish_ms, 50), "p99": s.pct(s.publish_ms, 99)},
            "uptime": now - self.started}, use_bin_type=True)

    # -- main loop
    def run(self) -> int:
        if threading.current_thread() is threading.main_thread():   # embedded runs stop via stop_event
            for sig in STOP_SIGNALS:
                signal.signal(sig, lambda *_: self.stop_event.set())
        session = transport.open_session(self.config["zenoh"])
        try:
            publisher = transport.frame_publisher(session, self.sensor, self.config["publish"])
            status = session.declare_publisher(self.keys["status"])
            token = session.liveliness().declare_token(self.keys["alive"])
            queryable = session.declare_queryable(self.keys["info"], self._info)
            latest = session.declare_queryable(self.keys["latest"], self._latest)
            sensor = threading.Thread(target=self._sense, args=(publisher,), name="sensor", daemon=True)
            self.state = "running"
            sensor.start()
            log.info("serving", extra={"event": "serving", "sensor": self.sensor, "keys": self.keys,
                                       "source": self.config["sensor"]["source"],
                                       "listen": self.config["zenoh"]["listen"],
                                       "connect": self.config["zenoh"]["connect"]})
            period = self.config["publish"]["status_period"]
            while True:
                status.put(self._status(time.time()))
                if self.stop_event.wait(period):
                    break
            source = self.source                  # the sensor thread may be swapping it
            if source is not None:
                _stop(source)
            sensor.join(JOIN_TIMEOUT)
            queryable.undeclare()
            latest.undeclare()
            token.undeclare()
            log.info("stopped", extra={"event": "stopped", "frames": self.stats.frames})
            return 0
        finally:
            session.close()

    def _publish(self, publisher, frame, wall: float) -> None:
        t0 = time.perf_counter()
        s = self.stats
        measured = _sensor_gravity(self.source)
        if measured is not None:
            self.pipeline.sensor_gravity = measured
        if isinstance(frame, CorrectedFrame):       # a physkel recording: its messages as recorded
            out = CorrectedFrame(frame.seq, frame.t, frame.layout, self.sensor, frame.bodies)
        else:
            out = self.pipeline.step(frame)
        t1 = time.perf_counter()
        try:
            payload = encode_frame(out, wall=wall)
        except ProtocolError as e:   # never publish what the protocol refuses (NaN, say); keep going
            s.refused += 1
            log.error("frame %s not published: %s", out.seq, e, extra={"event": "frame_refused"})
            return
        publisher.put(payload)
        self.latest = payload
        t2 = time.perf_counter()
        s.arrivals.append(time.monotonic())
        s.pipeline_ms.append((t1 - t0) * 1e3)
        s.publish_ms.append((t2 - t1) * 1e3)
        s.frames += 1
        s.bodies = len(out.bodies)
        joints = sum(len(b.state) for b in out.bodies)
        s.repaired.append(sum(int((b.state == REPAIRED).sum()) for b in out.bodies) / joints if joints else 0.0)


def _sensor_gravity(source):
    """Gravity the sensor measures: a Kinect v1's accelerometer, else NiTE's floor plane, else None."""
    monitor = getattr(source, "accelerometer", None)
    if monitor is not None and monitor.gravity is not None:
        return monitor.gravity
    return getattr(source, "gravity", None)


def _stop(source) -> None:
    source.stop()
    monitor = getattr(source, "accelerometer", None)
    if monitor is not None:
        monitor.stop()
