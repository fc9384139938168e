"""Sessions from our [zenoh] section: a client started before its daemon joins it within half a second of
the daemon listening (Zenoh's own schedule retries after 1, 2 and 4 s), and a config_file's own retry
schedule is kept."""
import json
import threading
import time

import zenoh

from physkel.service import transport
from physkel.service.config import DEFAULTS

from service_helpers import endpoint, free_port, session

PERIOD = 0.05     # one message every 50 ms from the moment the peer listens


def _zenoh(**over) -> dict:
    return dict(DEFAULTS["zenoh"], **over)


def test_a_client_started_first_misses_at_most_half_a_second_of_a_late_peer():
    port = free_port()
    client = transport.open_session(transport.client_config(_zenoh(listen=[endpoint(port)])))
    got, lock = [], threading.Lock()

    def on_sample(sample):
        with lock:
            got.append(int(bytes(sample.payload)))

    sub = client.declare_subscriber("physkel/early/count", on_sample)
    try:
        time.sleep(1.1)                    # the client's first tries found nobody; Zenoh's next would be at 3 s
        peer = session(listen=[endpoint(port)])
        try:
            pub = peer.declare_publisher("physkel/early/count")
            for i in range(60):            # 3 s of messages
                pub.put(str(i))
                time.sleep(PERIOD)
        finally:
            peer.close()
    finally:
        sub.undeclare()
        client.close()
    assert got, "the client never joined"
    # the first message the client saw: 0.5 s of retry period plus the handshake and routing, at most 1 s
    assert got[0] <= 20, got[:3]
    assert got == list(range(got[0], 60))


def test_a_config_file_keeps_its_own_retry_schedule(tmp_path):
    own = {"period_init_ms": 2000, "period_max_ms": 8000, "period_increase_factor": 2.0}
    path = tmp_path / "zenoh.json5"
    path.write_text(json.dumps({"connect": {"retry": own}}))
    kept = transport.session_config(_zenoh(config_file=str(path)))
    assert json.loads(kept.get_json("connect/retry")) == own
    ours = transport.session_config(_zenoh())
    assert json.loads(ours.get_json("connect/retry")) == transport.CONNECT_RETRY
    assert isinstance(ours, zenoh.Config)
