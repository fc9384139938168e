"""Late joiners: a subscriber joining mid-stream has the latest frame at once, from the daemon's queryable
physkel/<sensor>/latest, instead of waiting for the next frame. The replay is slowed to one frame every
~0.7 s so that waiting for the stream alone could not meet the 100 ms the issue asks for."""
import threading
import time

from physkel.service import transport
from physkel.service.protocol import decode_frame

from service_helpers import FIXTURE, endpoint, free_port, physkel, session, terminate, wait_alive

SLOW = 0.05     # replay speed: the fixture's 30 Hz frames arrive every ~0.66 s


def wait_latest(s, sensor: str, timeout: float = 30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        replies = [r.ok for r in s.get(f"physkel/{sensor}/latest", timeout=1.0) if r.ok is not None]
        if replies:
            return replies[0]
        time.sleep(0.1)
    return None


def test_a_subscriber_joining_mid_stream_gets_a_frame_within_100_ms():
    port = free_port()
    with physkel("serve", "--source", f"replay:{FIXTURE}?speed={SLOW}&loop=1", "--listen", endpoint(port),
                 "--sensor-id", "late") as proc:
        s = session(connect=[endpoint(port)])
        try:
            assert wait_alive(s, "late", timeout=120)   # a first run compiles the kernels
            first = wait_latest(s, "late")          # the stream is on: a frame has been published
            assert first is not None and str(first.key_expr) == "physkel/late/latest"
            frame = decode_frame(bytes(first.payload))
            assert frame.sensor == "late" and len(frame.bodies) == 1
        finally:
            s.close()
        took = []
        for _ in range(3):                            # three joiners, each a fresh session
            joiner = session(connect=[endpoint(port)])
            try:
                time.sleep(0.3)                       # the session is up and routed: now it joins
                got, arrived = [], threading.Event()

                def on_frame(payload, got=got, arrived=arrived):
                    got.append((time.monotonic(), decode_frame(payload)))
                    arrived.set()

                t0 = time.monotonic()
                sub = transport.subscribe_frames(joiner, "physkel/late", on_frame)
                assert arrived.wait(5.0)
                took.append(got[0][0] - t0)
                assert got[0][1].sensor == "late" and got[0][1].bodies
                sub.undeclare()
            finally:
                joiner.close()
        print(f"time to first frame after joining: {[round(1e3 * t, 1) for t in took]} ms "
              f"(stream period {1e3 / 30 / SLOW:.0f} ms)")
        assert max(took) < 0.1, took
        assert terminate(proc)[0] == 0
