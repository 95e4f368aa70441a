"""A small HTTP ground station on the loopback interface (stdlib only).

::

    with GroundStation(port=0, estop=estop) as gs:      # starts a server thread
        print(gs.url)                                     # http://127.0.0.1:PORT/
        gs.publish(image=annotated_bgr, state={...})     # from the flight loop, any rate

Endpoints:

* ``GET /`` -- the page (``index.html``, ``app.js``, ``style.css`` from this package; no
  external resources).  It polls ``/state.json`` and refreshes the picture from ``/frame.jpg``.
* ``GET /state.json`` -- the latest published state, plus ``estop`` and ``frame_version``.
* ``GET /frame.jpg`` -- the latest picture as JPEG (503 before the first one).
* ``GET /stream.mjpg`` -- the pictures as an MJPEG stream (``multipart/x-mixed-replace``).
* ``POST /estop`` -- triggers the bound :class:`~flowavoid.avoidance.supervisor.EmergencyStop`.

The server binds a loopback address only and answers only requests whose ``Host`` header names
the loopback interface (a web page elsewhere cannot reach it through DNS rebinding).
"""

from __future__ import annotations

import ipaddress
import json
import logging
import math
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError, ShapeError

log = logging.getLogger(__name__)

__all__ = ["GroundStation", "DEFAULT_PORT", "STATIC_FILES"]

DEFAULT_PORT = 8765
#: Page files served from this package, by URL path.
STATIC_FILES = {"/": ("index.html", "text/html; charset=utf-8"),
                "/index.html": ("index.html", "text/html; charset=utf-8"),
                "/app.js": ("app.js", "text/javascript; charset=utf-8"),
                "/style.css": ("style.css", "text/css; charset=utf-8")}
MJPEG_BOUNDARY = "flowavoidframe"
#: How long an MJPEG stream waits for a new picture before checking whether to stop.
STREAM_POLL_S = 0.25
_LOOPBACK_NAMES = ("localhost",)


def _check_loopback(host: str) -> str:
    if host in _LOOPBACK_NAMES:
        return "127.0.0.1"
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        raise ConfigError(f"GroundStation host: expected a loopback IP address, got {host!r}", key="host") from None
    if not loopback:
        raise ConfigError(f"GroundStation host: expected a loopback address (127.0.0.1), got {host!r}; "
                          f"the ground station never listens on other interfaces", key="host")
    return host


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], station: GroundStation) -> None:
        self.station = station
        super().__init__(address, _Handler)


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib signature
        log.debug("groundstation %s: " + format, self.address_string(), *args)

    # ------------------------------------------------------------------------------------
    def _host_ok(self) -> bool:
        host = (self.headers.get("Host") or "").strip()
        if host.startswith("["):
            name = host[1:].split("]", 1)[0]
        else:
            name = host.rsplit(":", 1)[0] if host.count(":") == 1 else host
        if name in _LOOPBACK_NAMES:
            return True
        try:
            return ipaddress.ip_address(name).is_loopback
        except ValueError:
            return False

    def _send(self, status: int, body: bytes, content_type: str, *, extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for key, value in (extra or {}).items():
            self.send_header(key, value)
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, data: Any) -> None:
        self._send(status, json.dumps(data, allow_nan=False).encode(), "application/json")

    def do_GET(self) -> None:  # noqa: N802 - stdlib name
        if not self._host_ok():
            self._json(HTTPStatus.FORBIDDEN, {"error": "loopback only"})
            return
        path = self.path.split("?", 1)[0]
        station = self.server.station
        if path in STATIC_FILES:
            name, content_type = STATIC_FILES[path]
            self._send(HTTPStatus.OK, station.static(name), content_type)
        elif path == "/state.json":
            self._json(HTTPStatus.OK, station.state())
        elif path == "/frame.jpg":
            jpeg, version = station.jpeg()
            if jpeg is None:
                self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"error": "no frame yet"})
            else:
                self._send(HTTPStatus.OK, jpeg, "image/jpeg", extra={"X-Frame-Version": str(version)})
        elif path == "/stream.mjpg":
            self._stream()
        else:
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no such path {path!r}"})

    def do_POST(self) -> None:  # noqa: N802 - stdlib name
        if not self._host_ok():
            self._json(HTTPStatus.FORBIDDEN, {"error": "loopback only"})
            return
        length = int(self.headers.get("Content-Length") or 0)
        if length:
            self.rfile.read(min(length, 65536))
        path = self.path.split("?", 1)[0]
        if path != "/estop":
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no such path {path!r}"})
            return
        first = self.server.station.trigger_estop()
        if first is None:
            self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"estop": False, "error": "no emergency stop bound"})
        else:
            self._json(HTTPStatus.OK, {"estop": True, "first": first})

    def _stream(self) -> None:
        station = self.server.station
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={MJPEG_BOUNDARY}")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        version = -1
        try:
            while not station.closing:
                jpeg, version = station.wait_jpeg(version, STREAM_POLL_S)
                if jpeg is None:
                    continue
                self.wfile.write(f"--{MJPEG_BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                                 .encode() + jpeg + b"\r\n")
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError):
            log.debug("groundstation: MJPEG client left")


class GroundStation:
    """The ground-station server (module docstring).

    Parameters
    ----------
    port:
        TCP port; 0 picks a free one (read :attr:`port` after :meth:`start`).
    host:
        A loopback address (``127.0.0.1``); anything else raises ConfigError.
    estop:
        The emergency stop the page's button triggers (or bind one later, :meth:`bind_estop`).
    jpeg_quality:
        0-100 for the pictures.
    """

    def __init__(self, port: int = DEFAULT_PORT, host: str = "127.0.0.1", *, estop: Any = None,
                 jpeg_quality: int = 80) -> None:
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ConfigError(f"GroundStation port: expected 0..65535, got {port!r}", key="port")
        if not (isinstance(jpeg_quality, int) and 1 <= jpeg_quality <= 100):
            raise ConfigError(f"GroundStation jpeg_quality: expected 1..100, got {jpeg_quality!r}", key="jpeg_quality")
        self.host = _check_loopback(host)
        self._requested_port = port
        self.jpeg_quality = jpeg_quality
        self._estop = estop
        self._cond = threading.Condition()
        self._state: dict[str, Any] = {}
        self._image: np.ndarray | None = None
        self._jpeg: bytes | None = None
        self._version = 0
        self._jpeg_version = -1
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None
        self._static: dict[str, bytes] = {}
        self.closing = False
        self.estop_requests = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> GroundStation:
        """Bind and serve in a daemon thread; returns self."""
        if self._server is not None:
            return self
        self.closing = False
        try:
            self._server = _Server((self.host, self._requested_port), self)
        except OSError as exc:
            raise ConfigError(f"GroundStation: cannot listen on {self.host}:{self._requested_port} "
                              f"({exc.strerror or exc}); choose another --port (0 = any free port)", key="port") from None
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="flowavoid-groundstation", daemon=True)
        self._thread.start()
        log.info("ground station at %s", self.url)
        return self

    def close(self) -> None:
        """Stop serving and release the port (idempotent)."""
        server, self._server = self._server, None
        self.closing = True
        with self._cond:
            self._cond.notify_all()
        if server is not None:
            server.shutdown()
            server.server_close()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None

    def __enter__(self) -> GroundStation:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def port(self) -> int:
        if self._server is None:
            raise ConfigError("GroundStation: not started; call start() first")
        return int(self._server.server_address[1])

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    @property
    def running(self) -> bool:
        return self._server is not None

    # ------------------------------------------------------------------ flight loop side
    def bind_estop(self, estop: Any) -> None:
        """The emergency stop that ``POST /estop`` triggers (anything with ``trigger(source, reason)``)."""
        self._estop = estop

    def publish(self, image: np.ndarray | None = None, state: dict[str, Any] | None = None) -> None:
        """Hand over the newest picture (``(H, W, 3)`` uint8 BGR, not copied: do not modify it
        afterwards) and/or state (a JSON-able dict, replacing the previous one)."""
        if image is not None and not (isinstance(image, np.ndarray) and image.dtype == np.uint8
                                      and image.ndim == 3 and image.shape[2] == 3):
            got = f"{image.dtype} {image.shape}" if isinstance(image, np.ndarray) else type(image).__name__
            raise ShapeError(f"GroundStation.publish: expected an (H, W, 3) uint8 BGR image, got {got}")
        with self._cond:
            if state is not None:
                self._state = dict(state)
            if image is not None:
                self._image = image
                self._version += 1
            self._cond.notify_all()

    @property
    def frames_published(self) -> int:
        return self._version

    # ------------------------------------------------------------------ server side
    def state(self) -> dict[str, Any]:
        """What ``/state.json`` returns."""
        with self._cond:
            out = _json_safe(dict(self._state))
            out["frame_version"] = self._version
        estop = self._estop
        out["estop"] = estop.to_json() if estop is not None and hasattr(estop, "to_json") else (
            {"triggered": bool(getattr(estop, "triggered", False))} if estop is not None else None)
        return out

    def trigger_estop(self) -> bool | None:
        """Trigger the bound e-stop: True the first time, False if already triggered, None if none is bound."""
        self.estop_requests += 1
        estop = self._estop
        if estop is None:
            log.error("ground station: e-stop pressed but no emergency stop is bound")
            return None
        return bool(estop.trigger("groundstation", "e-stop button on the ground station"))

    def jpeg(self) -> tuple[bytes | None, int]:
        """The latest picture as JPEG (encoded once per picture) and its version."""
        with self._cond:
            image, version = self._image, self._version
            if image is None:
                return None, version
            if self._jpeg_version == version and self._jpeg is not None:
                return self._jpeg, version
        import cv2

        ok, buf = cv2.imencode(".jpg", image, [int(cv2.IMWRITE_JPEG_QUALITY), self.jpeg_quality])
        if not ok:
            raise ShapeError("GroundStation: JPEG encoding failed")
        data = buf.tobytes()
        with self._cond:
            if version >= self._jpeg_version:
                self._jpeg, self._jpeg_version = data, version
        return data, version

    def wait_jpeg(self, after_version: int, timeout_s: float) -> tuple[bytes | None, int]:
        """The picture newer than ``after_version``, waiting up to ``timeout_s``; (None, after) if none came."""
        with self._cond:
            if self._version <= after_version or self._image is None:
                self._cond.wait_for(lambda: self.closing or (self._image is not None and self._version > after_version),
                                    timeout_s)
            if self.closing or self._image is None or self._version <= after_version:
                return None, after_version
        return self.jpeg()

    def static(self, name: str) -> bytes:
        if name not in self._static:
            self._static[name] = resources.files("flowavoid.groundstation").joinpath(name).read_bytes()
        return self._static[name]

    def __repr__(self) -> str:
        where = self.url if self.running else "not started"
        return f"GroundStation({where}, frames={self._version})"


def _json_safe(value: Any) -> Any:
    """Non-finite floats become None so the JSON stays standard (browsers reject NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value
