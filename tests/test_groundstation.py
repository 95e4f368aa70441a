"""The ground station: HTTP endpoints on loopback, and the page end to end in headless Chromium.

The browser test drives Debian's ``chromium`` through the DevTools protocol with a tiny stdlib
websocket client (below); it skips when ``/usr/bin/chromium`` is absent.
"""

from __future__ import annotations

import base64
import http.client
import json
import os
import re
import shutil
import socket
import struct
import subprocess
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flowavoid.avoidance.supervisor import EmergencyStop, SafetySupervisor
from flowavoid.errors import ConfigError, ShapeError
from flowavoid.groundstation import GroundStation
from flowavoid.groundstation.server import STATIC_FILES

CHROMIUM = "/usr/bin/chromium"


@pytest.fixture
def station():
    gs = GroundStation(port=0).start()
    try:
        yield gs
    finally:
        gs.close()


def get(url: str, *, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def post(url: str, token: str | None = None, headers: dict[str, str] | None = None) -> tuple[int, Any]:
    """POST with the session token when given (the page sends it from its meta tag)."""
    all_headers = {**({"X-Flowavoid-Token": token} if token else {}), **(headers or {})}
    req = urllib.request.Request(url, data=b"", method="POST", headers=all_headers)
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


# ============================================================================================
# HTTP endpoints
# ============================================================================================


def test_binds_loopback_only_and_refuses_other_hosts():
    with pytest.raises(ConfigError, match="loopback"):
        GroundStation(port=0, host="0.0.0.0")
    with pytest.raises(ConfigError, match="loopback"):
        GroundStation(port=0, host="example.com")
    with GroundStation(port=0, host="localhost") as gs:
        assert gs.host == "127.0.0.1" and gs.url.startswith("http://127.0.0.1:")


def test_page_and_static_files_need_no_network(station):
    status, headers, body = get(station.url)
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    page = body.decode()
    assert 'id="estop"' in page and 'id="label"' in page and 'id="frame-counter"' in page
    for path in STATIC_FILES:
        status, _, body = get(station.url.rstrip("/") + path)
        assert status == 200 and body
        text = body.decode()
        # no external resources: nothing fetched from another host
        assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text), path
        assert "http://" not in text and "https://" not in text, path


def test_state_json_carries_the_published_state_and_estop(station):
    estop = EmergencyStop()
    station.bind_estop(estop)
    station.publish(state={"command": {"label": "FORWARD"}, "telemetry": {"battery_pct": float("nan")}})
    status, headers, body = get(station.url + "state.json")
    state = json.loads(body)
    assert status == 200 and headers["Cache-Control"] == "no-store"
    assert state["command"]["label"] == "FORWARD"
    assert state["telemetry"]["battery_pct"] is None  # NaN is not JSON
    assert state["estop"] == {"triggered": False, "source": None, "reason": ""}
    assert state["frame_version"] == 0


def test_frame_jpeg_before_and_after_publish(station):
    import cv2

    status, _, _ = get(station.url + "frame.jpg")
    assert status == 503
    image = np.zeros((60, 80, 3), np.uint8)
    image[:, 40:] = (0, 0, 255)
    station.publish(image=image)
    status, headers, body = get(station.url + "frame.jpg")
    assert status == 200 and headers["Content-Type"] == "image/jpeg" and headers["X-Frame-Version"] == "1"
    decoded = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (60, 80, 3)
    assert decoded[30, 70, 2] > 200 and decoded[30, 10, 2] < 50
    with pytest.raises(ShapeError):
        station.publish(image=np.zeros((4, 4), np.uint8))


def test_mjpeg_stream_sends_new_pictures(station):
    station.publish(image=np.full((32, 48, 3), 100, np.uint8))
    conn = http.client.HTTPConnection("127.0.0.1", station.port, timeout=5)
    conn.request("GET", "/stream.mjpg")
    resp = conn.getresponse()
    assert resp.status == 200 and "multipart/x-mixed-replace" in resp.getheader("Content-Type")
    first = resp.fp.read(200)
    assert b"--flowavoidframe" in first and b"image/jpeg" in first
    threading.Timer(0.1, station.publish, kwargs={"image": np.full((32, 48, 3), 200, np.uint8)}).start()
    data = b""
    deadline = time.monotonic() + 5
    while data.count(b"--flowavoidframe") < 1 and time.monotonic() < deadline:
        data += resp.fp.read1(4096)
    assert b"--flowavoidframe" in data
    conn.close()


def test_estop_post_triggers_once(station):
    status, reply = post(station.url + "estop", station.token)
    assert status == 503 and reply["estop"] is False  # nothing bound yet
    estop = EmergencyStop()
    station.bind_estop(estop)
    status, reply = post(station.url + "estop", station.token)
    assert status == 200 and reply == {"estop": True, "first": True}
    assert estop.triggered and estop.source == "groundstation"
    status, reply = post(station.url + "estop", station.token)
    assert reply == {"estop": True, "first": False}
    assert station.estop_requests == 3


def test_unknown_paths_and_foreign_host_headers(station):
    assert get(station.url + "nope")[0] == 404
    assert post(station.url + "nope")[0] == 404
    # DNS rebinding: a page served by another name must not reach the station
    assert get(station.url + "state.json", headers={"Host": "attacker.example:8765"})[0] == 403
    assert get(station.url + "state.json", headers={"Host": f"localhost:{station.port}"})[0] == 200


def test_close_releases_the_port():
    gs = GroundStation(port=0).start()
    port = gs.port
    gs.close()
    gs.close()  # idempotent
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
    with pytest.raises(ConfigError, match="not started"):
        _ = gs.port


def test_a_busy_port_is_a_clear_error():
    with GroundStation(port=0) as gs:
        with pytest.raises(ConfigError, match="cannot listen"):
            GroundStation(port=gs.port).start()


# ============================================================================================
# End to end: flight + ground station + headless Chromium
# ============================================================================================


class _WebSocket:
    """The smallest websocket client the DevTools protocol needs (text frames, client masking)."""

    def __init__(self, url: str, timeout_s: float = 10.0) -> None:
        m = re.match(r"ws://([^/:]+):(\d+)(/.*)", url)
        assert m, url
        host, port, path = m.group(1), int(m.group(2)), m.group(3)
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET {path} HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            assert chunk, "websocket handshake: connection closed"
            head += chunk
        assert head.split(b"\r\n", 1)[0].split()[1] == b"101", head[:100]
        self._buf = head.split(b"\r\n\r\n", 1)[1]
        self._next_id = 0

    def _recv_exact(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(65536)
            assert chunk, "websocket closed"
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def send_text(self, text: str) -> None:
        payload = text.encode()
        header = bytearray([0x81])
        n = len(payload)
        if n < 126:
            header.append(0x80 | n)
        elif n < 65536:
            header += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            header += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        self.sock.sendall(bytes(header) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))

    def recv_text(self) -> str:
        message = b""
        while True:
            b0, b1 = self._recv_exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._recv_exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._recv_exact(8))[0]
            data = self._recv_exact(n)
            opcode = b0 & 0x0F
            if opcode == 0x8:
                raise ConnectionError("websocket closed by the browser")
            if opcode in (0x9, 0xA):  # ping / pong: ignore
                continue
            message += data
            if b0 & 0x80:
                return message.decode()

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self._next_id += 1
        mid = self._next_id
        self.send_text(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            reply = json.loads(self.recv_text())
            if reply.get("id") == mid:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def evaluate(self, expression: str) -> Any:
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"page exception: {result['exceptionDetails']}")
        return result["result"].get("value")

    def close(self) -> None:
        self.sock.close()


def _wait(predicate, timeout_s: float, what: str, interval_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(interval_s)


@pytest.fixture
def chromium(tmp_path):
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} not found: install Debian's chromium package (apt-get install -y chromium)")
    profile = tmp_path / "chromium-profile"
    profile.mkdir()
    proc = subprocess.Popen(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run", "--no-default-browser-check",
         "--disable-extensions", f"--user-data-dir={profile}", "--remote-debugging-address=127.0.0.1",
         "--remote-debugging-port=0", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        port_file = profile / "DevToolsActivePort"
        _wait(lambda: port_file.exists() and port_file.read_text().strip(), 20.0, "Chromium's DevTools port")
        port = int(port_file.read_text().split()[0])

        def page_ws():
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                pages = [t for t in json.loads(r.read()) if t.get("type") == "page"]
            return pages[0]["webSocketDebuggerUrl"] if pages else None

        ws = _WebSocket(_wait(page_ws, 10.0, "a page target"))
        try:
            yield ws
        finally:
            ws.close()
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        shutil.rmtree(profile, ignore_errors=True)


def test_page_shows_live_state_and_its_button_lands_the_flight(chromium):
    from flight_helpers import make_pipeline
    from flowavoid.fly import fly
    from flowavoid.frames.base import SOURCES
    from flowavoid.types import CommandLabel
    from flowavoid.vehicles.dryrun import DryRunVehicle

    vehicle = DryRunVehicle(source=SOURCES.create("demo", frames=5000, width=160, height=120),
                            takeoff_height_m=0.5, land_speed_mps=3.0)
    supervisor = SafetySupervisor()
    steps = []
    out: dict[str, Any] = {}

    with GroundStation(port=0) as gs:
        def run() -> None:
            try:
                out["summary"] = fly(vehicle, make_pipeline(), supervisor, groundstation=gs, control_rate_hz=20.0,
                                     handle_signals=False, max_time_s=25.0, on_step=steps.append)
            except BaseException as exc:  # reported by the assertions below
                out["error"] = exc

        flight = threading.Thread(target=run, name="test-flight", daemon=True)
        flight.start()
        try:
            chromium.call("Page.enable")
            chromium.call("Page.navigate", url=gs.url)
            _wait(lambda: chromium.evaluate("document.readyState") == "complete", 10.0, "the page to load")
            counter = "Number(document.getElementById('frame-counter').textContent)"
            first = _wait(lambda: chromium.evaluate(counter), 10.0, "a first picture on the page")
            _wait(lambda: chromium.evaluate(counter) >= first + 5, 10.0, "the picture counter to increase")
            label = chromium.evaluate("document.getElementById('label').textContent")
            assert label in {lab.value for lab in CommandLabel}
            assert chromium.evaluate("document.getElementById('mode').textContent").startswith("DRY RUN")
            estop_text = chromium.evaluate("document.getElementById('estop-status').textContent")
            assert "armed" not in estop_text and "dry run" in estop_text, estop_text
            _wait(lambda: chromium.evaluate("document.getElementById('view').naturalWidth") > 0, 10.0,
                  "the picture to load")
            assert chromium.evaluate("document.getElementById('view').naturalWidth") == 160
            step_text = "Number(document.getElementById('step').textContent)"
            s1 = chromium.evaluate(step_text)
            _wait(lambda: chromium.evaluate(step_text) > s1, 5.0, "the step counter to increase")
            assert "error" not in out and flight.is_alive()

            chromium.evaluate("document.getElementById('estop').click()")
            flight.join(15.0)
            assert not flight.is_alive(), "the flight did not end after the e-stop"
            _wait(lambda: "E-STOP triggered" in chromium.evaluate("document.getElementById('estop-status').textContent"),
                  5.0, "the page to show the e-stop")
            assert chromium.evaluate("document.getElementById('supervisor-state').textContent") == "ESTOP"
        finally:
            supervisor.estop.trigger("test", "cleanup")
            flight.join(15.0)
    assert "error" not in out, out.get("error")
    summary = out["summary"]
    assert summary.estop["source"] == "groundstation"
    assert gs.estop_requests == 1
    estop_steps = [s for s in steps if s.supervised.state.value == "ESTOP"]
    assert estop_steps and all(s.supervised.command.label is CommandLabel.LAND for s in estop_steps)
    first_estop = steps.index(estop_steps[0])
    assert all(s.supervised.command.label is CommandLabel.LAND for s in steps[first_estop:])
    assert vehicle.commands[-1].label is CommandLabel.LAND
