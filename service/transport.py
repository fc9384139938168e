"""Zenoh set up for this job: the session from our configuration, and the key expressions we use. A
session that cannot open (an endpoint Zenoh refuses, a port in use, a router that does not answer in
client mode, a bad config_file) raises TransportError: one line saying what was asked and Zenoh's reason."""
from __future__ import annotations

import json
import threading
from typing import Callable

import zenoh

from physkel.service.config import zenoh_message


class TransportError(ValueError):
    """A Zenoh session that could not be opened; the message names the endpoints and the reason."""

PRIORITIES = {"real_time": zenoh.Priority.REAL_TIME, "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
              "interactive_low": zenoh.Priority.INTERACTIVE_LOW, "data_high": zenoh.Priority.DATA_HIGH,
              "data": zenoh.Priority.DATA, "data_low": zenoh.Priority.DATA_LOW,
              "background": zenoh.Priority.BACKGROUND}

# Zenoh retries an endpoint it cannot reach after 1 s, doubling to 4 s. A recorder or viewer started just
# before its daemon, or left by a daemon that restarts, then joins up to 4 s after the daemon listens and
# misses those frames. Retrying from 0.1 s, growing to 0.5 s, costs one loopback connect attempt a half
# second. A config_file that sets connect/retry keeps its own.
CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}


def keys(sensor: str) -> dict[str, str]:
    return {"frames": f"physkel/{sensor}/frames", "status": f"physkel/{sensor}/status",
            "info": f"physkel/{sensor}/info", "alive": f"physkel/{sensor}/alive",
            "latest": f"physkel/{sensor}/latest"}


def session_config(zc: dict) -> zenoh.Config:
    """A Zenoh config from our [zenoh] section (a full Zenoh config_file first, if given)."""
    try:
        config = zenoh.Config.from_file(zc["config_file"]) if zc.get("config_file") else zenoh.Config()
    except zenoh.ZError as e:
        raise TransportError(f"zenoh.config_file {zc['config_file']}: {zenoh_message(e)}") from None
    config.insert_json5("mode", json.dumps(zc["mode"]))
    config.insert_json5("scouting/multicast/enabled", json.dumps(bool(zc["multicast_scouting"])))
    if zc["mode"] == "peer":
        config.insert_json5("listen/endpoints", json.dumps(zc["listen"]))
    config.insert_json5("connect/endpoints", json.dumps(zc["connect"]))
    if json.loads(config.get_json("connect/retry")) is None:
        config.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
    return config


def open_session(zc: dict) -> zenoh.Session:
    config = session_config(zc)
    try:
        return zenoh.open(config)
    except zenoh.ZError as e:
        asked = [f"{zc['mode']} mode"]
        if zc["mode"] == "peer" and zc["listen"]:
            asked.append(f"listen {', '.join(zc['listen'])}")
        if zc["connect"]:
            asked.append(f"connect {', '.join(zc['connect'])}")
        raise TransportError(f"zenoh: cannot open a session ({'; '.join(asked)}): {zenoh_message(e)}") from None


def frame_publisher(session: zenoh.Session, sensor: str, pc: dict):
    """Real-time QoS: congestion control DROP (a stalled subscriber must never stall the sensor loop; a
    subscriber that keeps up loses nothing, since only a full transmission queue drops), REAL_TIME
    priority (frames overtake status and bulk traffic), express (no batching delay)."""
    cc = zenoh.CongestionControl.DROP if pc["congestion_control"] == "drop" else zenoh.CongestionControl.BLOCK
    return session.declare_publisher(keys(sensor)["frames"], congestion_control=cc,
                                     priority=PRIORITIES[pc["priority"]], express=pc["express"])


def client_config(zc: dict) -> dict:
    """[zenoh] for a command that joins a daemon's session (record, watch): it listens nowhere and, unless
    told where to connect, connects to where the local daemon listens."""
    return dict(zc, listen=[], connect=zc["connect"] or zc["listen"])


def subscribe_frames(session: zenoh.Session, prefix: str, on_frame: Callable[[bytes], None]):
    """Subscribe to `<prefix>/frames` (prefix `physkel/*` or `physkel/<sensor>`) and ask `<prefix>/latest`
    once, so the first frame of every serving sensor arrives at once rather than at its next frame. The
    answer to the query is dropped for a sensor whose live frames already arrived (never a step back).
    `on_frame` gets protocol-v1 payloads, on Zenoh's threads. Returns the subscriber (undeclare it)."""
    lock = threading.Lock()
    live: set[str] = set()

    def sensor_of(key: str) -> str:
        return key.split("/")[1] if key.count("/") >= 2 else key

    def on_sample(sample) -> None:
        with lock:
            live.add(sensor_of(str(sample.key_expr)))
        on_frame(bytes(sample.payload))

    def on_reply(reply) -> None:
        if reply.ok is None:
            return
        with lock:
            fresh = sensor_of(str(reply.ok.key_expr)) not in live
        if fresh:
            on_frame(bytes(reply.ok.payload))

    subscriber = session.declare_subscriber(f"{prefix}/frames", on_sample)
    session.get(f"{prefix}/latest", on_reply)
    return subscriber
