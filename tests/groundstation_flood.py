"""A bounded loopback flood of the ground station, run as its own process by the hardening tests.

``python groundstation_flood.py PORT CLIENTS SECONDS [--no-post]`` starts CLIENTS threads for SECONDS: a
fifth each poll ``/state.json`` and ``/frame.jpg`` as fast as they can, open half-open
connections (a partial request, then silence), watch the MJPEG stream, send malformed requests (negative and huge
Content-Length, garbage, a disconnect mid-request; ``--no-post``: GETs only, which a server
without a token check would not take for the e-stop).  Prints one JSON line of counts.
"""

from __future__ import annotations

import json
import socket
import sys
import threading
import time


def _request(port: int, raw: bytes, *, read: bool = True) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=2.0) as sock:
            sock.sendall(raw)
            if read:
                sock.recv(65536)
        return True
    except OSError:
        return False


def _poller(port: int, path: str, deadline: float, counts: dict[str, int]) -> None:
    raw = f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode()
    while time.monotonic() < deadline:
        counts["ok" if _request(port, raw) else "failed"] += 1


def _half_open(port: int, deadline: float, counts: dict[str, int]) -> None:
    while time.monotonic() < deadline:
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
            sock.sendall(b"GET /state.json HTTP/1.1\r\nHost: 127")  # and never the rest
            counts["half_open"] += 1
            time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
            sock.close()
        except OSError:
            counts["failed"] += 1


def _streamer(port: int, deadline: float, counts: dict[str, int]) -> None:
    """Watch the MJPEG stream (each viewer costs the server a JPEG write per picture)."""
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=2.0) as sock:
                sock.sendall(f"GET /stream.mjpg HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
                while time.monotonic() < deadline and sock.recv(65536):
                    counts["stream_reads"] += 1
        except OSError:
            counts["failed"] += 1


def _malformed(port: int, deadline: float, counts: dict[str, int], posts: bool = True) -> None:
    host = f"Host: 127.0.0.1:{port}\r\n"
    bad = [b"\x00\xff garbage \r\n\r\n", b"GET /" + b"a" * 70000 + b" HTTP/1.1\r\n\r\n",
           f"GET /state.json HTTP/1.1\r\n{host}Content-Length: -5\r\n\r\n".encode()]
    if posts:
        bad += [f"POST /estop HTTP/1.1\r\n{host}Content-Length: -5\r\n\r\n".encode(),
                f"POST /estop HTTP/1.1\r\n{host}Content-Length: 99999999999\r\n\r\nxx".encode(),
                f"POST /estop HTTP/1.1\r\n{host}Content-Length: abc\r\n\r\n".encode()]
    i = 0
    while time.monotonic() < deadline:
        _request(port, bad[i % len(bad)])
        _request(port, b"GET /state.json HTTP/1.1\r\n", read=False)  # gone mid-request
        counts["malformed"] += 2
        i += 1


def main() -> int:
    port, clients, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    posts = "--no-post" not in sys.argv[4:]
    deadline = time.monotonic() + seconds
    counts = {"ok": 0, "failed": 0, "half_open": 0, "malformed": 0, "stream_reads": 0}
    kinds = [lambda: _poller(port, "/state.json", deadline, counts), lambda: _poller(port, "/frame.jpg", deadline, counts),
             lambda: _half_open(port, deadline, counts), lambda: _malformed(port, deadline, counts, posts),
             lambda: _streamer(port, deadline, counts)]
    threads = [threading.Thread(target=kinds[i % len(kinds)], daemon=True) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(seconds + 5.0)
    print(json.dumps(counts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
