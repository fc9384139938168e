"""End-to-end latency at 30 Hz: a sensor frame reaching the daemon to the subscriber's callback, for 1
and 6 bodies, next to a bare Zenoh put -> callback of the same payload size between two processes in
the same run; what an avatar bridge (`physkel bridge vmc`) adds: the sensor frame to its OSC datagram
arriving over UDP, next to a bare subscriber of the same daemon in the same run; the rates the avatar
bridges send at (VMC, VRChat, VMT) beside the daemon's frame rate; how long a late joiner waits for its
first frame (physkel/<sensor>/latest) beside the stream's period; and start-up to the first published
frame with a warm kernel cache.

    python benchmarks/latency.py [--seconds 10]

The daemon stamps each message with `wall` (Unix time the frame left the source, i.e. reached the daemon);
both ends are on this machine, so they share the clock.
"""
from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import msgpack
import numpy as np

sys.path[0] = str(Path(__file__).resolve().parents[1])   # the checkout, for the benchmarks.* helpers

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "service/samples/Ges01_wavehand.csv"
sys.path.insert(0, str(REPO / "tests"))
from service_helpers import endpoint, free_port, session   # noqa: E402

BARE_PUBLISHER = textwrap.dedent("""
    import json, sys, time, msgpack, zenoh
    port, size, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"'); c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    with zenoh.open(c) as s:
        pub = s.declare_publisher("bench/bare", congestion_control=zenoh.CongestionControl.DROP,
                                  priority=zenoh.Priority.REAL_TIME, express=True)
        time.sleep(1.0)
        pad = b"x" * max(size - 20, 0)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            pub.put(msgpack.packb({"wall": time.time(), "pad": pad}))
            time.sleep(1 / 30)
""")


def ntu_file(path: Path, bodies: int) -> None:
    """The bundled Kinect v2 sample as an NTU .skeleton file with `bodies` people side by side."""
    from physkel.drivers.files import read_recording
    rec = read_recording(SAMPLE)
    lines = [str(len(rec.frames))]
    for f in rec.frames:
        lines.append(str(bodies))
        for b in range(bodies):
            lines.append(f"{72057594037927936 + b} 0 0 0 0 0 0 0 0 2")
            lines.append("25")
            for p, s in zip(f.bodies[0].positions, f.bodies[0].state):
                x, y, z = (p if np.isfinite(p).all() else np.zeros(3)) + [0.9 * b, 0, 0]
                lines.append(f"{x:.6f} {y:.6f} {z:.6f} 0 0 0 0 0 0 0 0 {int(s)}")
    path.write_text("\n".join(lines) + "\n")


def collect(port: int, key: str, seconds: float) -> tuple[list[float], int]:
    lat: list[float] = []
    sizes = []
    with session(listen=[endpoint(port)]) as s:
        def on(sample):
            now = time.time()
            payload = bytes(sample.payload)
            lat.append((now - msgpack.unpackb(payload, raw=False)["wall"]) * 1e3)
            sizes.append(len(payload))
        s.declare_subscriber(key, on)
        time.sleep(seconds)
    return lat[30:], int(np.median(sizes)) if sizes else 0   # skip the first second


def daemon_latency(source: Path, seconds: float) -> tuple[list[float], int]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "physkel", "serve", "--source", f"replay:{source}?loop=1",
                             "--sensor-id", "bench", "--listen", endpoint(free_port()), "--connect", endpoint(port)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        return collect(port, "physkel/bench/frames", seconds)
    finally:
        proc.terminate()
        proc.wait(10)


def bridge_latency(seconds: float) -> tuple[list[float], list[float]]:
    """(subscriber, bridge) latencies in ms of the same frames of one daemon: to a bare Zenoh subscriber
    here, and through a `physkel bridge vmc` process to a UDP socket here (matched by the bundle's
    /VMC/Ext/T, the frame's time)."""
    from pythonosc.osc_packet import OscPacket

    port = free_port()
    daemon = subprocess.Popen([sys.executable, "-m", "physkel", "serve", "--source", f"replay:{SAMPLE}?loop=1",
                               "--sensor-id", "bench", "--listen", endpoint(port)],
                              cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(0.2)
    bridge = subprocess.Popen([sys.executable, "-m", "physkel", "bridge", "vmc", "--connect", endpoint(port),
                               "--sensor-id", "bench", "--to", f"127.0.0.1:{udp.getsockname()[1]}"],
                              cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    walls: dict[float, float] = {}
    sub_lat: dict[float, float] = {}
    arrivals: list[tuple[float, bytes]] = []
    try:
        with session(connect=[endpoint(port)]) as s:
            def on(sample):
                now = time.time()
                m = msgpack.unpackb(bytes(sample.payload), raw=False)
                t = float(np.float32(m["t"]))
                walls[t], sub_lat[t] = m["wall"], (now - m["wall"]) * 1e3
            s.declare_subscriber("physkel/bench/frames", on)
            end = time.monotonic() + 120                 # the bridge's first datagram, then `seconds` of them
            while time.monotonic() < end:
                try:
                    data = udp.recv(65536)
                except socket.timeout:
                    continue
                if not arrivals:
                    end = time.monotonic() + seconds + 1
                arrivals.append((time.time(), data))
    finally:
        for proc in (bridge, daemon):
            proc.terminate()
            proc.wait(10)
        udp.close()
    sub, lat = [], []       # the same frames, both ways
    for now, data in arrivals:
        t = next((m.message.params[0] for m in OscPacket(data).messages if m.message.address == "/VMC/Ext/T"), None)
        if t in walls:
            sub.append(sub_lat[t])
            lat.append((now - walls[t]) * 1e3)
    return sub[30:], lat[30:]


def bridge_rates(seconds: float) -> tuple[float, dict[str, float]]:
    """Frames a second the daemon publishes and datagrams a second each avatar bridge sends (VMC, VRChat,
    VMT following the same daemon), counted over the same `seconds`."""
    port = free_port()
    procs = [subprocess.Popen([sys.executable, "-m", "physkel", "serve", "--source", f"replay:{SAMPLE}?loop=1",
                               "--sensor-id", "rates", "--listen", endpoint(port)],
                              cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    sockets = {}
    for kind in ("vmc", "vrchat", "vmt"):
        udp = sockets[kind] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        udp.bind(("127.0.0.1", 0))
        udp.setblocking(False)
        procs.append(subprocess.Popen([sys.executable, "-m", "physkel", "bridge", kind, "--connect", endpoint(port),
                                       "--sensor-id", "rates", "--to", f"127.0.0.1:{udp.getsockname()[1]}"],
                                      cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    counts = dict.fromkeys(sockets, 0)
    frames = [0]
    try:
        with session(connect=[endpoint(port)]) as s:
            s.declare_subscriber("physkel/rates/frames", lambda _: frames.__setitem__(0, frames[0] + 1))
            end = time.monotonic() + 120                  # until every bridge sends, then `seconds` of it
            while time.monotonic() < end and not all(_drain(u) for u in sockets.values()):
                time.sleep(0.05)
            frames[0] = 0
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                for kind, udp in sockets.items():
                    counts[kind] += _drain(udp)
                time.sleep(0.01)
            took = time.monotonic() - t0
            published = frames[0] / took
    finally:
        for proc in reversed(procs):
            proc.terminate()
            proc.wait(10)
        for udp in sockets.values():
            udp.close()
    return published, {kind: n / took for kind, n in counts.items()}


def _drain(udp: socket.socket) -> int:
    n = 0
    while True:
        try:
            udp.recv(65536)
        except BlockingIOError:
            return n
        n += 1


def late_joiners(n: int = 20, speed: float = 0.05) -> tuple[list[float], float]:
    """ms from subscribing (physkel's subscribe_frames, which asks physkel/<sensor>/latest) to the first
    frame, for `n` fresh sessions joining a daemon whose replay is slowed to `speed` (a frame every
    1/(30 speed) s, so that the stream alone could not answer fast); and that stream period in ms."""
    import threading

    from physkel.service import transport

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "physkel", "serve", "--source",
                             f"replay:{SAMPLE}?loop=1&speed={speed}", "--sensor-id", "late", "--listen", endpoint(port)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    took: list[float] = []
    try:
        with session(connect=[endpoint(port)]) as s:        # wait for the stream
            first = threading.Event()
            s.declare_subscriber("physkel/late/frames", lambda _: first.set())
            first.wait(120)
        for _ in range(n):
            with session(connect=[endpoint(port)]) as joiner:
                time.sleep(0.3)                               # up and routed
                arrived: list[float] = []
                t0 = time.monotonic()
                sub = transport.subscribe_frames(joiner, "physkel/late",
                                                 lambda _: arrived or arrived.append(time.monotonic()))
                while not arrived and time.monotonic() - t0 < 5:
                    time.sleep(0.001)
                sub.undeclare()
                if arrived:
                    took.append((arrived[0] - t0) * 1e3)
    finally:
        proc.terminate()
        proc.wait(10)
    return took, 1e3 / (30 * speed)


def bare_latency(size: int, seconds: float) -> list[float]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", BARE_PUBLISHER, str(port), str(size), str(seconds + 2)])
    try:
        return collect(port, "bench/bare", seconds + 1.5)[0]
    finally:
        proc.wait(30)


def startup() -> float:
    """Seconds from spawning the daemon to receiving its first frame (kernel cache already warm)."""
    port = free_port()
    with session(listen=[endpoint(port)]) as s:
        first: list[float] = []
        s.declare_subscriber("physkel/boot/frames", lambda _: first or first.append(time.monotonic()))
        t0 = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-m", "physkel", "serve", "--source", f"replay:{SAMPLE}",
                                 "--sensor-id", "boot", "--listen", endpoint(free_port()), "--connect", endpoint(port)],
                                cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while not first and time.monotonic() - t0 < 30:
            time.sleep(0.005)
        proc.terminate()
        proc.wait(10)
        return first[0] - t0 if first else float("nan")


def paced_step_cost() -> tuple[float, float]:
    """p50 microseconds of one frame's pipeline step + encoding, back to back and paced at 30 Hz in
    this process: the difference is what idling between frames costs on this machine (cold caches)."""
    from physkel.drivers.files import read_recording
    from physkel.dynamics.online import OnlineSettings, Pipeline
    from physkel.service.protocol import encode_frame
    rec = read_recording(SAMPLE)
    out = []
    for pace in (0.0, 1 / 30):
        pipe, costs = Pipeline(OnlineSettings(), rec.layout), []
        for i, f in enumerate(rec.frames * 2):
            t0 = time.perf_counter()
            encode_frame(pipe.step(type(f)(i / 30, f.bodies)))
            costs.append(time.perf_counter() - t0)
            if pace:
                time.sleep(pace)
        out.append(float(np.median(costs[60:])) * 1e6)
    return out[0], out[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    startup()                                      # warm the cache (a compile, if the kernels changed)
    with tempfile.TemporaryDirectory() as tmp:
        for bodies in (1, 6):
            source = SAMPLE if bodies == 1 else Path(tmp) / "six.skeleton"
            if bodies > 1:
                ntu_file(source, bodies)
            lat, size = daemon_latency(source, args.seconds)
            bare = bare_latency(size, args.seconds)
            p50, p99, b50, b99 = (np.percentile(x, q) for x in (lat, bare) for q in (50, 99))
            print(f"{bodies} bod{'y' if bodies == 1 else 'ies'} ({size} B, {len(lat)} frames): physkel p50 "
                  f"{p50 * 1e3:.0f} us, p99 {p99 * 1e3:.0f} us; bare zenoh p50 {b50 * 1e3:.0f} us, p99 "
                  f"{b99 * 1e3:.0f} us; physkel adds {(p50 - b50) * 1e3:.0f} us at p50 (target <= 150)")
    sub, osc = bridge_latency(args.seconds)
    (s50, s99), (o50, o99), (a50, a99) = (np.percentile(x, (50, 99)) for x in (sub, osc, np.subtract(osc, sub)))
    print(f"bridge vmc, 1 body ({len(osc)} frames): sensor frame to UDP datagram p50 {o50 * 1e3:.0f} us, p99 "
          f"{o99 * 1e3:.0f} us; the same frames to a bare subscriber of the same daemon p50 {s50 * 1e3:.0f} us, "
          f"p99 {s99 * 1e3:.0f} us; the bridge adds p50 {a50 * 1e3:.0f} us, p99 {a99 * 1e3:.0f} us per frame")
    published, rates = bridge_rates(args.seconds)
    print(f"bridge rates over {args.seconds:.0f} s: the daemon publishes {published:.1f} frames/s; VMC sends "
          f"{rates['vmc']:.1f}/s, VRChat {rates['vrchat']:.1f}/s (capped at 60 Hz of sensor time), VMT "
          f"{rates['vmt']:.1f}/s (ratios to the daemon: {rates['vmc'] / published:.2f}, "
          f"{rates['vrchat'] / published:.2f}, {rates['vmt'] / published:.2f})")
    joins, period = late_joiners()
    if joins:
        j50, j99 = np.percentile(joins, (50, 99))
        print(f"late joiner, time to first frame ({len(joins)} joins): p50 {j50:.1f} ms, p99 {j99:.1f} ms; the "
              f"stream's period {period:.0f} ms (target <= 100 ms); stream latency p50 {s50:.2f} ms above")
    hot, paced = paced_step_cost()
    print(f"pipeline step + encode of one 1-body frame in-process: {hot:.0f} us back to back, {paced:.0f} us "
          f"paced at 30 Hz (idle between frames leaves caches cold)")
    boot = [startup() for _ in range(3)]
    print(f"start-up to first published frame, warm cache: {min(boot):.2f} s best, {max(boot):.2f} s worst of 3 "
          f"(target <= 1.5 s)")


if __name__ == "__main__":
    main()
