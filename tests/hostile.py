"""A hostile Zenoh peer for tests and benchmarks/soak.py: from its own session it sends garbage, forged and
oversized messages on every physkel key of a sensor (frames, status, info, latest, alive) and of forged
sensors, queries the daemon's info and latest with junk, answers info queries itself with garbage and
holds a liveliness token of a sensor that does not exist. Everything it sends is a valid Zenoh message:
the attack is on physkel."""
from __future__ import annotations

import os
import threading

import msgpack
import numpy as np

from physkel.dynamics.frames import CorrectedBody, CorrectedFrame
from physkel.service.protocol import encode_frame


FORGED_SEQ = 10_000_000     # the seq of the forged frames on a real sensor's key


def forged_frame(sensor: str, layout: str = "kinect_v2", seq: int = FORGED_SEQ, t: float = 1.0) -> bytes:
    """A valid protocol-v1 frame that no daemon published."""
    n = 25 if layout == "kinect_v2" else 20
    body = CorrectedBody(7, np.ones((n, 3), np.float32), np.ones((n, 3), np.float32), np.zeros(n, np.uint8),
                         np.zeros(n, np.float32))
    return encode_frame(CorrectedFrame(seq, t, layout, sensor, (body,)))


def _nan_frame(sensor: str) -> bytes:
    m = msgpack.unpackb(forged_frame(sensor), raw=False)
    m["bodies"][0]["joints"] = np.full((25, 3), np.nan, "<f4").tobytes()
    return msgpack.packb(m, use_bin_type=True)


def payloads(sensor: str, oversized: int = 10 << 20) -> list[tuple[str, bytes]]:
    """(key suffix, payload) pairs, each a different way to be wrong about `sensor`."""
    real = forged_frame(sensor)
    junk = [b"", b"\xc1", msgpack.packb(5), msgpack.packb([1, 2, 3]), b"\x91" * 100_000 + b"\x01",
            b"\xdd\xff\xff\xff\xff", real[:-9], os.urandom(2000)]
    out = [(key, p) for key in ("frames", "status", "info", "latest") for p in junk]
    out += [("alive", b"\xc1")]
    out += [("frames", forged_frame("someone-else")), ("frames", forged_frame(sensor, "kinect_v1")),
            ("frames", _nan_frame(sensor)),
            ("status", msgpack.packb({"v": 1, "sensor": sensor, "state": {"x": 1}, "fps": "fast"})),
            ("status", msgpack.packb({"v": 1, "sensor": sensor, "state": "running", "fps": float("nan")}))]
    if oversized:
        out += [("frames", os.urandom(oversized)), ("status", os.urandom(oversized))]
    return out


class Hostile:
    """Floods `sensor`'s keys and FORGED sensors' keys from `session` in a thread until stop()."""

    FORGED = 100

    def __init__(self, session, sensor: str, rate: float = 200.0, oversized_every: int = 50):
        self.session, self.sensor, self.rate, self.oversized_every = session, sensor, rate, oversized_every
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="hostile")
        self._token = session.liveliness().declare_token("physkel/ghost/alive")
        self._queryable = session.declare_queryable(f"physkel/{sensor}/info",
                                                    lambda q: q.reply(f"physkel/{sensor}/info", b"\xc1junk"))

    def start(self) -> Hostile:
        self._thread.start()
        return self

    def _run(self) -> None:
        small = payloads(self.sensor, oversized=0)
        big = payloads(self.sensor)[-2:]
        rounds = 0
        while not self._stop.is_set():
            for suffix, payload in small:
                self.session.put(f"physkel/{self.sensor}/{suffix}", payload)
                self.sent += 1
            k = rounds % self.FORGED
            self.session.put(f"physkel/forged{k}/frames", forged_frame(f"forged{k}", seq=rounds))
            self.session.put(f"physkel/forged{k}/status", msgpack.packb({"v": 1, "sensor": f"forged{k}",
                                                                         "state": "running", "fps": 30.0}))
            self.sent += 2
            if self.oversized_every and rounds % self.oversized_every == 0:
                for suffix, payload in big:
                    self.session.put(f"physkel/{self.sensor}/{suffix}", payload)
                    self.sent += 1
            for key in ("info", "latest"):
                list(self.session.get(f"physkel/{self.sensor}/{key}?junk=\x7f%ff;;", timeout=0.2))
            rounds += 1
            self._stop.wait(len(small) / self.rate)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._queryable.undeclare()
        self._token.undeclare()


def main() -> None:
    """Run the hostile peer as its own process (so its load is not the observer's): prints what it sent."""
    import argparse
    import json
    import signal
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from service_helpers import session

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("--listen", required=True)
    p.add_argument("--connect", required=True)
    p.add_argument("--sensor", required=True)
    p.add_argument("--rate", type=float, default=200.0)
    args = p.parse_args()
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    s = session(listen=[args.listen], connect=[args.connect])
    hostile = Hostile(s, args.sensor, rate=args.rate).start()
    print(json.dumps({"event": "hostile_started"}), flush=True)
    done.wait()
    hostile.stop()
    s.close()
    print(json.dumps({"event": "hostile_stopped", "sent": hostile.sent}), flush=True)


if __name__ == "__main__":
    main()
