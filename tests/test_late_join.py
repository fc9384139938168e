"""Late joiners: a subscriber joining mid-stream gets the latest frame at once, from the daemon's queryable
physkel/<sensor>/latest, instead of waiting for the next frame. The replay is slowed to one frame every
~0.7 s and each joiner joins just after a frame went out: its first frame must be that frame (the seq an
observer saw last), ahead of the next one of the stream. How long it takes is benchmarks/latency.py's."""
import threading
import time

from physkel.service import transport
from physkel.service.protocol import decode_frame

from service_helpers import FIXTURE, Collector, endpoint, free_port, physkel, session, terminate, wait_alive

SLOW = 0.05     # replay speed: the fixture's 30 Hz frames arrive every ~0.66 s


def test_a_subscriber_joining_mid_stream_first_gets_the_latest_frame():
    port = free_port()
    with physkel("serve", "--source", f"replay:{FIXTURE}?speed={SLOW}&loop=1", "--listen", endpoint(port),
                 "--sensor-id", "late") as proc:
        observer = session(connect=[endpoint(port)])
        try:
            assert wait_alive(observer, "late", timeout=120)   # a first run compiles the kernels
            seen = Collector()
            observer.declare_subscriber("physkel/late/frames", seen)
            assert seen.wait(1, timeout=30)                    # the stream is on
            for _ in range(3):                                 # three joiners, each a fresh session
                joiner = session(connect=[endpoint(port)])
                try:
                    time.sleep(0.3)                            # the session is up and routed
                    n = len(seen.messages)
                    assert seen.wait(n + 1, timeout=10)        # a frame just went out: the next is ~0.6 s away
                    time.sleep(0.05)
                    with seen.lock:
                        last = seen.messages[-1]["seq"]
                    got, arrived = [], threading.Event()

                    def on_frame(payload, got=got, arrived=arrived):
                        got.append(decode_frame(payload))
                        arrived.set()

                    sub = transport.subscribe_frames(joiner, "physkel/late", on_frame)
                    assert arrived.wait(5.0)
                    first = got[0]
                    assert first.seq == last, (first.seq, last)   # the latest, not the stream's next frame
                    assert first.sensor == "late" and len(first.bodies) == 1
                    sub.undeclare()
                finally:
                    joiner.close()
        finally:
            observer.close()
        assert terminate(proc)[0] == 0
