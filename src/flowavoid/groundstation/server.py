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
* ``POST /estop`` -- triggers the bound :class:`~flowavoid.avoidance.supervisor.EmergencyStop`;
  only with this session's token (``X-Flowavoid-Token``, embedded in the page) and from the
  page's own origin, so no other web page can press it.

The server binds a loopback address only and answers only requests whose ``Host`` header names
the loopback interface (a web page elsewhere cannot reach it through DNS rebinding).  It cannot
starve the flight loop: it accepts at most :data:`MAX_ACCEPTS_PER_S` connections per second
(the rest wait in the kernel's backlog), :data:`WORKERS` threads serve at most :data:`MAX_PENDING`
queued connections (more are closed at once), one request per connection, every socket with a
:data:`SOCKET_TIMEOUT_S` read / write timeout, bodies of at most :data:`MAX_BODY_BYTES`, and client
errors logged as one debug line each.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import logging
import math
import queue
import secrets
import select
import sys
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, HTTPServer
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
#: Worker threads serving requests (the most threads any number of clients can cost).
WORKERS = 4
#: Accepted connections waiting for a worker; more are closed at once.
MAX_PENDING = 16
#: MJPEG streams at once (each holds a worker while it lasts).
MAX_STREAMS = 2
#: Read / write timeout of every client socket: a half-open connection cannot hold a worker longer.
SOCKET_TIMEOUT_S = 2.0
#: Connections accepted per second at most (the page needs about 10), and the burst allowed.
MAX_ACCEPTS_PER_S = 60.0
ACCEPT_BURST = 30
ACCEPT_POLL_S = 0.1
#: Largest request body accepted (the e-stop's is empty).
MAX_BODY_BYTES = 1024
#: The header carrying the per-session token that state-changing requests need.
TOKEN_HEADER = "X-Flowavoid-Token"
#: Content-Security-Policy of every answer: own files only, never inside another page's frame.
PAGE_POLICY = "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'; form-action 'none'"
#: Replaced in index.html by the session's token.
TOKEN_PLACEHOLDER = b"{{FLOWAVOID_TOKEN}}"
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


class _Server(HTTPServer):
    """An HTTP server with a fixed pool of worker threads, a bounded queue and a bounded accept rate.

    One thread accepts at most :data:`MAX_ACCEPTS_PER_S` connections per second (bursts of
    :data:`ACCEPT_BURST`); beyond that the connections wait in the kernel's backlog (and are
    refused by the kernel when it is full), costing this process nothing.  A connection that
    finds the queue full is closed at once (counted in ``refused``), so no number of clients can
    start more threads than :data:`WORKERS` or hold more than :data:`MAX_PENDING` sockets; every
    socket has a read / write timeout.
    """

    allow_reuse_address = True
    request_queue_size = 64

    def __init__(self, address: tuple[str, int], station: GroundStation) -> None:
        self.station = station
        self.refused = 0
        self.client_errors = 0
        self.accepted = 0
        self._pending: queue.Queue[Any] = queue.Queue(maxsize=MAX_PENDING)
        self._workers: list[threading.Thread] = []
        self._stopping = threading.Event()
        self.streams = threading.BoundedSemaphore(MAX_STREAMS)
        super().__init__(address, _Handler)

    def start_workers(self) -> None:
        for i in range(WORKERS):
            thread = threading.Thread(target=self._work, name=f"flowavoid-groundstation-{i}", daemon=True)
            thread.start()
            self._workers.append(thread)

    def accept_loop(self) -> None:
        """Accept connections at a bounded rate until :meth:`stop_accepting` (the server thread)."""
        tokens, last = float(ACCEPT_BURST), time.monotonic()
        while not self._stopping.is_set():
            now = time.monotonic()
            tokens = min(float(ACCEPT_BURST), tokens + (now - last) * MAX_ACCEPTS_PER_S)
            last = now
            if tokens < 1.0:
                self._stopping.wait((1.0 - tokens) / MAX_ACCEPTS_PER_S)
                continue
            try:
                if not select.select([self.socket], [], [], ACCEPT_POLL_S)[0]:
                    continue
                request, client_address = self.socket.accept()
            except OSError as exc:
                if self._stopping.is_set():
                    return
                log.debug("groundstation: accept failed: %s", exc)
                continue
            tokens -= 1.0
            self.accepted += 1
            self.process_request(request, client_address)

    def stop_accepting(self) -> None:
        self._stopping.set()

    def process_request(self, request: Any, client_address: Any) -> None:
        try:
            self._pending.put_nowait((request, client_address))
        except queue.Full:
            self.refused += 1
            self.shutdown_request(request)

    def _work(self) -> None:
        while True:
            item = self._pending.get()
            if item is None:
                return
            request, client_address = item
            try:
                self.finish_request(request, client_address)
            except (OSError, ValueError) as exc:  # a client that left, timed out or sent garbage
                self.client_errors += 1
                log.debug("groundstation: client %s: %s: %s", client_address[0], type(exc).__name__, exc)
            finally:
                self.shutdown_request(request)

    def stop_workers(self) -> None:
        while True:  # drop what is still queued: those clients get a closed socket
            try:
                item = self._pending.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                self.shutdown_request(item[0])
        for _ in self._workers:
            self._pending.put(None)
        for thread in self._workers:
            thread.join(2.0)
        self._workers.clear()

    def handle_error(self, request: Any, client_address: Any) -> None:
        self.client_errors += 1
        log.debug("groundstation: client %s: %s", client_address[0], sys.exc_info()[1])


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.1"
    timeout = SOCKET_TIMEOUT_S  # read and write timeout of every client socket

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib signature
        log.debug("groundstation %s: " + format, self.address_string(), *args)

    def log_error(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib signature
        self.server.client_errors += 1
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

    def _origin_ok(self) -> bool:
        """A browser's request names its page's origin: it must be this station's own."""
        origin = self.headers.get("Origin")
        if origin is None:
            # Not sent by non-browser clients; a browser that leaves it out still says where from.
            return (self.headers.get("Sec-Fetch-Site") or "same-origin") in ("same-origin", "none")
        port = self.server.server_address[1]
        return origin in (f"http://127.0.0.1:{port}", f"http://localhost:{port}", f"http://{self.server.station.host}:{port}")

    def _send(self, status: int, body: bytes, content_type: str, *, extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")  # one request per connection: no idle sockets hold a worker
        self.send_header("X-Content-Type-Options", "nosniff")
        # No other page may frame this one (a framed e-stop button could be clicked for you) and the
        # page loads nothing but its own files.
        self.send_header("X-Frame-Options", "DENY")
        self.send_header("Content-Security-Policy", PAGE_POLICY)
        for key, value in (extra or {}).items():
            self.send_header(key, value)
        self.end_headers()
        self.close_connection = True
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
            if not self.server.streams.acquire(blocking=False):
                self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"error": f"at most {MAX_STREAMS} streams at once"})
                return
            try:
                self._stream()
            finally:
                self.server.streams.release()
        else:
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no such path {path!r}"})

    def _body_length(self) -> int | None:
        raw = self.headers.get("Content-Length") or "0"
        try:
            length = int(raw)
        except ValueError:
            length = -1
        if not 0 <= length <= MAX_BODY_BYTES:
            self._json(HTTPStatus.REQUEST_ENTITY_TOO_LARGE if length > MAX_BODY_BYTES else HTTPStatus.BAD_REQUEST,
                       {"error": f"expected a Content-Length of 0..{MAX_BODY_BYTES}, got {raw[:20]!r}"})
            return None
        return length

    def do_POST(self) -> None:  # noqa: N802 - stdlib name
        if not self._host_ok():
            self._json(HTTPStatus.FORBIDDEN, {"error": "loopback only"})
            return
        length = self._body_length()
        if length is None:
            return
        if length:
            self.rfile.read(length)
        path = self.path.split("?", 1)[0]
        if path != "/estop":
            self._json(HTTPStatus.NOT_FOUND, {"error": f"no such path {path!r}"})
            return
        station = self.server.station
        if not self._origin_ok():
            station.refused_posts += 1
            self._json(HTTPStatus.FORBIDDEN, {"estop": False, "error": "cross-origin request refused"})
            return
        if not station.token_ok(self.headers.get(TOKEN_HEADER)):
            station.refused_posts += 1
            self._json(HTTPStatus.FORBIDDEN, {"estop": False, "error": f"missing or wrong {TOKEN_HEADER} token "
                                                                      f"(it is in the page)"})
            return
        first = station.trigger_estop()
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
        except (OSError, ValueError):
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
        #: State-changing requests refused (cross-origin, or without the session's token).
        self.refused_posts = 0
        #: The per-session token embedded in the page; POST /estop must carry it.
        self.token = secrets.token_urlsafe(24)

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
        self._server.start_workers()
        self._thread = threading.Thread(target=self._server.accept_loop, name="flowavoid-groundstation", daemon=True)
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
            server.stop_accepting()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        if server is not None:
            server.stop_workers()
            server.server_close()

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
        """A page file; ``index.html`` carries this session's token."""
        if name not in self._static:
            data = resources.files("flowavoid.groundstation").joinpath(name).read_bytes()
            self._static[name] = data.replace(TOKEN_PLACEHOLDER, self.token.encode())
        return self._static[name]

    def token_ok(self, token: str | None) -> bool:
        """Whether ``token`` is this session's (compared in constant time)."""
        return token is not None and hmac.compare_digest(token.encode(), self.token.encode())

    @property
    def stats(self) -> dict[str, int]:
        """Connections refused (queue full), client errors and refused state-changing requests."""
        server = self._server
        return {"accepted_connections": server.accepted if server else 0,
                "refused_connections": server.refused if server else 0,
                "client_errors": server.client_errors if server else 0, "refused_posts": self.refused_posts}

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
