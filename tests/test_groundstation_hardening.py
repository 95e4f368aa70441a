"""The ground station under attack and abuse (loopback only, bounded): it refuses what it must and
cannot starve the flight loop."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from flight_helpers import SpyDryRun, make_pipeline
from flowavoid.avoidance.supervisor import EmergencyStop, SafetySupervisor
from flowavoid.fly import fly
from flowavoid.frames.base import SOURCES
from flowavoid.groundstation import GroundStation
from flowavoid.groundstation.server import MAX_PENDING, SOCKET_TIMEOUT_S, WORKERS

FLOOD_SCRIPT = Path(__file__).with_name("groundstation_flood.py")


@pytest.fixture
def station():
    estop = EmergencyStop()
    with GroundStation(port=0, estop=estop) as gs:
        yield gs, estop


def post(url: str, headers: dict[str, str]) -> int:
    req = urllib.request.Request(url, data=b"", method="POST", headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


def raw(port: int, data: bytes, timeout_s: float = 5.0) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as sock:
        sock.sendall(data)
        chunks = []
        while True:
            chunk = sock.recv(65536)
            if not chunk:
                return b"".join(chunks)
            chunks.append(chunk)


def test_the_page_carries_the_session_token(station):
    gs, _ = station
    with urllib.request.urlopen(gs.url, timeout=5) as r:
        page = r.read().decode()
    assert f'content="{gs.token}"' in page and len(gs.token) >= 24
    assert GroundStation(port=0).token != gs.token  # one per session


def test_tokenless_wrong_token_and_cross_origin_posts_are_refused(station):
    gs, estop = station
    url = gs.url + "estop"
    same_origin = f"http://127.0.0.1:{gs.port}"
    assert post(url, {}) == 403
    assert post(url, {"X-Flowavoid-Token": "guess"}) == 403
    assert post(url, {"X-Flowavoid-Token": gs.token, "Origin": "http://attacker.example"}) == 403
    assert post(url, {"X-Flowavoid-Token": gs.token, "Origin": "null"}) == 403
    assert post(url, {"X-Flowavoid-Token": gs.token, "Sec-Fetch-Site": "cross-site"}) == 403
    assert not estop.triggered and gs.refused_posts == 5 and gs.estop_requests == 0
    assert post(url, {"X-Flowavoid-Token": gs.token, "Origin": same_origin}) == 200
    assert estop.triggered and estop.source == "groundstation"


@pytest.mark.parametrize(("length", "status"), [("-5", b"400"), ("99999999999", b"413"), ("abc", b"400"),
                                                ("2000", b"413")])
def test_bad_content_lengths_get_an_answer_not_a_blocked_handler(station, length, status):
    gs, estop = station
    start = time.monotonic()
    reply = raw(gs.port, f"POST /estop HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Flowavoid-Token: {gs.token}\r\n"
                         f"Content-Length: {length}\r\n\r\n".encode())
    assert reply.split(b" ")[1] == status, reply[:80]
    assert time.monotonic() - start < SOCKET_TIMEOUT_S  # answered at once, not after a read timeout
    assert not estop.triggered


def test_half_open_connections_cannot_pile_up_threads(station):
    gs, _ = station
    before = threading.active_count()
    socks = []
    try:
        for _ in range(60):
            s = socket.create_connection(("127.0.0.1", gs.port), timeout=5)
            s.sendall(b"GET /state.json HTTP/1.1\r\nHost: 127")  # and never the rest
            socks.append(s)
        time.sleep(0.3)
        assert threading.active_count() <= before  # a fixed pool: no thread per connection
        stats = gs.stats  # held by the station at most: the workers' and the queue's; the rest wait in the kernel
        assert stats["accepted_connections"] - stats["refused_connections"] <= WORKERS + MAX_PENDING
    finally:
        for s in socks:
            s.close()
    deadline = time.monotonic() + 4 * SOCKET_TIMEOUT_S + 5
    while True:  # the read timeout frees the workers: a normal request is served again
        try:
            with urllib.request.urlopen(gs.url + "state.json", timeout=5) as r:
                assert r.status == 200
                break
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            assert time.monotonic() < deadline, "the station never recovered from half-open connections"
            time.sleep(0.2)


def test_clients_that_leave_print_no_traceback(station, capfd):
    gs, _ = station
    gs.publish(image=__import__("numpy").zeros((16, 16, 3), "uint8"))
    for data in (b"GET /state.json HTTP/1.1\r\n", b"GET /stream.mjpg HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n",
                 b"\x16\x03\x01\x00\xa5\x01\x00\x00\xa1\x03\x03", b"GET /" + b"a" * 70000 + b" HTTP/1.1\r\n\r\n"):
        with socket.create_connection(("127.0.0.1", gs.port), timeout=5) as s:
            s.sendall(data)
            if data.endswith(b"\r\n\r\n"):
                s.recv(10)  # part of the answer, then gone (else: gone mid-request)
    time.sleep(0.5)
    with urllib.request.urlopen(gs.url + "state.json", timeout=5) as r:
        assert r.status == 200
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Exception" not in err, err[:2000]


def _flight(gs: GroundStation, seconds: float) -> tuple[float, float, Any]:
    """A dry-run flight at 30 Hz with the station: (steps per second of flight, worst gap between commands)."""
    vehicle = SpyDryRun(source=SOURCES.create("demo", frames=5000, width=160, height=120))
    summary = fly(vehicle, make_pipeline(), SafetySupervisor(), groundstation=gs, control_rate_hz=30.0,
                  handle_signals=False, max_time_s=seconds)
    times = [t for t, _, _ in vehicle.spy_sent]
    gaps = [b - a for a, b in zip(times, times[1:])]
    flying = times[-1] - times[0]
    return (len(times) - 1) / flying, max(gaps), summary


@pytest.mark.slow
def test_a_flood_of_the_page_server_does_not_starve_the_flight_loop(capfd):
    """Loop rate and worst command age with and without 48 flooding clients (own process, 3 s)."""
    with GroundStation(port=0) as gs:
        _flight(gs, 1.0)  # warm-up: the first frame's lazy imports would stall either flight
        rate_quiet, gap_quiet, _ = _flight(gs, 3.0)
        flood = subprocess.Popen([sys.executable, str(FLOOD_SCRIPT), str(gs.port), "48", "4"],
                                 stdout=subprocess.PIPE, text=True)
        try:
            time.sleep(0.5)  # the flood is on before the flight starts
            rate_flood, gap_flood, summary = _flight(gs, 3.0)
        finally:
            out, _ = flood.communicate(timeout=30)
        counts = json.loads(out)
        stats = gs.stats
    err = capfd.readouterr().err
    with capfd.disabled():  # the numbers the closing note reports (pytest -s shows them)
        print(f"\nloop rate {rate_quiet:.1f} -> {rate_flood:.1f} steps/s; worst command age {gap_quiet * 1e3:.0f} -> "
              f"{gap_flood * 1e3:.0f} ms; flood {counts}; station {stats}")
    assert counts["ok"] > 50 and counts["half_open"] > 0 and counts["malformed"] > 50  # the flood really ran
    assert summary.steps > 0 and summary.end_reason.startswith("vehicle terminated")
    assert rate_flood >= 0.7 * rate_quiet
    assert gap_flood < max(0.1, 2.0 * gap_quiet)
    assert "Traceback" not in err, err[:2000]


def test_the_page_cannot_be_framed_by_another_site(station):
    gs, _ = station
    with urllib.request.urlopen(gs.url, timeout=5) as r:
        headers = r.headers
    assert headers["X-Frame-Options"] == "DENY"
    assert "frame-ancestors 'none'" in headers["Content-Security-Policy"]
    assert "default-src 'self'" in headers["Content-Security-Policy"]
