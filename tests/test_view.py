"""`physkel view` end to end: a real daemon replaying the bundled real recording, the viewer subprocess,
and a real headless Chromium driven over its DevTools protocol (with the websockets client physkel
already depends on). The page must draw the skeleton (non-background pixels at every joint it placed),
change over time, log no console error, and load nothing from off the machine. A screenshot is kept in
tests/artifacts/view.png (ignored by git). Skipped when Chromium is not installed (Debian: `chromium`).
Forged frames on the frames key never reach the page (a WebSocket client stands in for it)."""
import base64
import io
import itertools
import json
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from websockets.sync.client import connect

from service_helpers import REPO, endpoint, free_port, physkel, session, terminate, wait_alive, wait_listening

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
SAMPLE = REPO / "service/samples/Ges01_wavehand.csv"
BACKGROUND = np.array([0x10, 0x14, 0x18])
ARTIFACTS = REPO / "tests/artifacts"

needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="needs Chromium (Debian package `chromium`)")


class DevTools:
    """A minimal DevTools protocol client over one flattened session to one page: commands, and every
    event kept."""

    def __init__(self, ws):
        self.ws = ws
        self.ids = itertools.count(1)
        self.events: list[dict] = []
        self.session = None

    def call(self, method: str, timeout: float = 30.0, **params):
        n = next(self.ids)
        message = {"id": n, "method": method, "params": params}
        if self.session:
            message["sessionId"] = self.session
        self.ws.send(json.dumps(message))
        end = time.monotonic() + timeout
        while True:
            m = json.loads(self.ws.recv(timeout=max(end - time.monotonic(), 0.01)))
            if m.get("id") == n:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m.get("result", {})
            if "method" in m:
                self.events.append(m)

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def screenshot(self) -> np.ndarray:
        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")), png



def start_chromium(profile: Path):
    proc = subprocess.Popen([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                             "--no-first-run", "--disable-background-networking", "--disable-component-update",
                             "--disable-sync", "--disable-extensions", "--window-size=1280,800",
                             f"--user-data-dir={profile}", "--remote-debugging-port=0", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 60
    for line in proc.stderr:                         # "DevTools listening on ws://127.0.0.1:PORT/devtools/browser/..."
        found = re.search(r"DevTools listening on (ws://\S+)", line)
        if found:
            return proc, found.group(1)
        if time.monotonic() > end:
            break
    proc.kill()
    raise RuntimeError("Chromium did not announce its DevTools endpoint")


def frozen(dt: DevTools):
    """A screenshot with the picture paused (as the space bar does), so that the joints read after it are
    where it drew them."""
    dt.evaluate("window.physkelView.paused = true")
    time.sleep(0.2)
    shot = dt.screenshot()
    return shot


def joints_and_canvas(dt: DevTools):
    return dt.evaluate("""(() => { const r = document.getElementById('scene').getBoundingClientRect();
        return {frames: window.physkelView.frames, joints: window.physkelView.joints, raw: window.physkelView.raw,
                left: r.left, top: r.top, ratio: window.devicePixelRatio,
                status: document.getElementById('status').textContent}; })()""")


@needs_chromium
def test_the_page_draws_live_skeletons_from_the_daemon_with_nothing_from_off_the_machine(tmp_path):
    zport, hport = free_port(), free_port()
    origin = f"127.0.0.1:{hport}"
    with physkel("serve", "--source", f"replay:{SAMPLE}?loop=1", "--listen", endpoint(zport),
                 "--sensor-id", "viewtest") as daemon, \
            physkel("view", "--connect", endpoint(zport), "--http", origin) as viewer:
        s = session(connect=[endpoint(zport)])
        try:
            assert wait_alive(s, "viewtest", timeout=120)   # a first run compiles the kernels
            assert wait_listening(hport)
        finally:
            s.close()
        browser, devtools_url = start_chromium(tmp_path / "profile")
        try:
            with connect(devtools_url, max_size=None, open_timeout=20) as ws:
                dt = DevTools(ws)
                messages, first, second, image1, image2, png = drive(dt, origin)
        finally:
            browser.kill()
            browser.wait(10)
        ARTIFACTS.mkdir(exist_ok=True)
        (tmp_path / "view.png").write_bytes(png)
        (ARTIFACTS / "view.png").write_bytes(png)
        print(f"screenshot: {ARTIFACTS / 'view.png'}; status line: {first['status']}")
        assert terminate(viewer)[0] == 0
        assert terminate(daemon)[0] == 0
    check(messages, first, second, image1, image2, origin)


def drive(dt: DevTools, origin: str):
    """Open the page with every domain watched from the start; two samples 1.5 s apart."""
    page = next(t for t in dt.call("Target.getTargets")["targetInfos"] if t["type"] == "page")
    dt.session = dt.call("Target.attachToTarget", targetId=page["targetId"], flatten=True)["sessionId"]
    for domain in ("Network", "Runtime", "Log", "Page"):
        dt.call(f"{domain}.enable")
    deadline = time.monotonic() + 30               # the viewer's port may open a moment after start
    while True:
        dt.call("Page.navigate", url=f"http://{origin}/")
        time.sleep(1.0)
        if dt.evaluate("typeof window.physkelView") == "object" or time.monotonic() > deadline:
            break
    deadline = time.monotonic() + 45
    first = joints_and_canvas(dt)
    while first["frames"] < 30 or not first["joints"]:
        assert time.monotonic() < deadline, first
        time.sleep(0.2)
        first = joints_and_canvas(dt)
    image1, png = frozen(dt)
    first = joints_and_canvas(dt)
    dt.evaluate("window.physkelView.paused = false")
    time.sleep(1.5)
    image2, _ = frozen(dt)
    second = joints_and_canvas(dt)
    dt.evaluate("window.physkelView.paused = false")
    return list(dt.events), first, second, image1, image2, png


def check(messages, first, second, image1, image2, origin):
    """What the issue asks of the page, on what drive() saw."""
    # the skeleton is drawn: every joint the page placed is on a non-background pixel (25 corrected + 25 raw)
    assert len(first["joints"]) == 25 and len(first["raw"]) == 25
    ratio = first["ratio"]
    for x, y in first["joints"] + first["raw"]:
        px, py = int(round((first["left"] + x) * ratio)), int(round((first["top"] + y) * ratio))
        assert 0 <= px < image1.shape[1] and 0 <= py < image1.shape[0], (x, y)
        assert np.abs(image1[py, px].astype(int) - BACKGROUND).max() > 40, (x, y, image1[py, px])
    # it changes over time: the joints moved on screen, and so did the pixels
    moved = np.abs(np.array(second["joints"]) - np.array(first["joints"])).max()
    assert second["frames"] > first["frames"] + 20 and moved > 1.0
    assert (np.abs(image2.astype(int) - image1.astype(int)).max(axis=2) > 40).sum() > 100
    assert "fps at the daemon" in first["status"] and "1 body" in first["status"]

    # no console errors, no exceptions
    errors = [e for e in messages if e["method"] == "Runtime.exceptionThrown"
              or (e["method"] == "Runtime.consoleAPICalled" and e["params"]["type"] in ("error", "assert"))
              or (e["method"] == "Log.entryAdded" and e["params"]["entry"]["level"] == "error")]
    assert not errors, errors
    # everything the page asked for came from the viewer on loopback
    urls = [e["params"]["request"]["url"] for e in messages if e["method"] == "Network.requestWillBeSent"]
    urls += [e["params"]["url"] for e in messages if e["method"] == "Network.webSocketCreated"]
    assert any(u.endswith("/vendor/msgpack.min.js") for u in urls) and any(u.startswith("ws://") for u in urls)
    off = [u for u in urls if not re.match(rf"(http|ws)://{re.escape(origin)}/", u) and not u.startswith("data:")]
    assert not off, off


def test_forged_frames_never_reach_the_page_and_valid_ones_keep_coming():
    """Someone on the Zenoh network puts garbage and well-formed but invalid frames on the frames key (one
    of them claiming another sensor, so no valid frame replaces it) and garbage on the status key: the
    viewer forwards no invalid frame and no text the page's JSON.parse would refuse, says so in its log,
    and keeps forwarding the daemon's frames and statuses."""
    import msgpack

    from physkel.service.protocol import decode_frame

    zport, fport, hport = free_port(), free_port(), free_port()
    s = session(listen=[endpoint(fport)])                 # the forger, a peer the viewer also reaches
    with physkel("serve", "--source", f"replay:{SAMPLE}?loop=1", "--listen", endpoint(zport),
                 "--sensor-id", "forge") as daemon, \
            physkel("view", "--connect", endpoint(zport), "--connect", endpoint(fport),
                    "--http", f"127.0.0.1:{hport}") as viewer:
        try:
            assert wait_alive(s, "forge", timeout=120)   # a first run compiles the kernels
            joints = np.zeros((25, 3), np.float32).tobytes()
            forged = [b"\xc1 not msgpack", msgpack.packb([1, 2, 3]),
                      msgpack.packb({"v": 1, "seq": 1, "t": 0.0, "layout": "kinect_v2", "sensor": "elsewhere",
                                     "bodies": [{"id": 1, "joints": joints[:-4], "raw": joints,
                                                 "state": bytes(25), "torque": bytes(100)}]}),
                      msgpack.packb({"v": 1, "seq": 2, "t": float("nan"), "layout": "kinect_v2",
                                     "sensor": "elsewhere", "bodies": []})]
            bad_statuses = [b"\xc1", msgpack.packb([1]), msgpack.packb({"state": b"\x00bytes"}),
                            msgpack.packb({"state": "running", "fps": float("nan")})]
            binary: list[bytes] = []
            texts: list[str] = []
            assert wait_listening(hport)                  # the viewer's HTTP server may start after the daemon
            with connect(f"ws://127.0.0.1:{hport}/ws", open_timeout=20) as ws:
                def take(seconds):
                    end = time.monotonic() + seconds
                    while time.monotonic() < end:
                        try:
                            m = ws.recv(timeout=0.2)
                        except TimeoutError:
                            continue
                        if isinstance(m, bytes):
                            binary.append(m)
                        else:
                            texts.append(m)
                take(2.0)
                before, texts_before = len(binary), len(texts)
                for payload in forged:
                    s.put("physkel/forge/frames", payload)
                for payload in bad_statuses:
                    s.put("physkel/forge/status", payload)
                take(3.0)
        finally:
            s.close()
        assert terminate(viewer)[0] == 0
        assert terminate(daemon)[0] == 0
        log = viewer.communicate()[1]
    frames = [decode_frame(b) for b in binary]            # every message the page got is a valid frame
    assert {f.sensor for f in frames} == {"forge"}
    assert before >= 10 and len(frames) - before >= 30    # the daemon's frames went on after the forgeries

    def strict(constant):
        raise AssertionError(f"{constant} in a text sent to the page")
    parsed = [json.loads(t, parse_constant=strict) for t in texts]
    after = [m for m in parsed[texts_before:] if m["kind"] == "status"]
    assert after and all(m["sensor"] == "forge" and m["state"] == "running" for m in after), after
    refused = [json.loads(line) for line in log.splitlines() if '"refused"' in line]
    assert refused and refused[0]["event"] == "refused", log[-2000:]
