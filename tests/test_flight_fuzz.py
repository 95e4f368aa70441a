"""Seeded, bounded fuzzing of the flight side's inputs (loopback only): the ground station's HTTP,
Tello state packets and video datagrams, MAVLink datagrams.  Fails on any traceback, hang or
unexpected exception; prints the counts the closing note reports (``pytest -s``)."""

from __future__ import annotations

import math
import random
import socket
import time

import pytest

from flowavoid.avoidance.supervisor import EmergencyStop
from flowavoid.errors import FormatError
from flowavoid.groundstation import GroundStation
from flowavoid.vehicles.tello import H264UdpReceiver, parse_tello_state

HTTP_CASES = 160
STATE_CASES = 3000
VIDEO_CASES = 400
MAVLINK_CASES = 400


def _http_case(rng: random.Random, port: int) -> tuple[bytes, bool]:
    """One random request, and whether it is complete (a reply is owed)."""
    method = rng.choice([b"GET", b"POST", b"PUT", b"DELETE", b"HEAD", b"OPTIONS", b"BREW", bytes(rng.randbytes(5))])
    path = rng.choice([b"/", b"/estop", b"/state.json", b"/frame.jpg", b"/app.js", b"/../../etc/passwd",
                       b"/%00", b"/" + b"a" * rng.randrange(1, 9000), b"*", rng.randbytes(12)])
    version = rng.choice([b"HTTP/1.1", b"HTTP/1.0", b"HTTP/2", b"HTTP/9.9", b""])
    headers = []
    if rng.random() < 0.8:
        headers.append(rng.choice([f"Host: 127.0.0.1:{port}".encode(), b"Host: evil.example", b"Host: [::1]",
                                   b"Host: localhost", b"Host: " + rng.randbytes(8)]))
    if rng.random() < 0.5:
        headers.append(b"Content-Length: " + rng.choice([b"0", b"-1", b"5", b"1025", b"99999999999999999999",
                                                         b"abc", b"1e3", b" 3 "]))
    if rng.random() < 0.3:
        headers.append(b"Origin: " + rng.choice([b"null", b"http://attacker.example", f"http://127.0.0.1:{port}".encode()]))
    if rng.random() < 0.3:
        headers.append(b"X-Flowavoid-Token: " + rng.randbytes(rng.randrange(0, 40)).replace(b"\r", b"").replace(b"\n", b""))
    for _ in range(rng.choice([0, 0, 1, 5, 120])):
        headers.append(b"X-" + str(rng.randrange(1000)).encode() + b": " + rng.randbytes(rng.randrange(0, 50)).replace(
            b"\r", b"").replace(b"\n", b""))
    body = rng.randbytes(rng.choice([0, 0, 3, 100, 5000]))
    raw = method + b" " + path + (b" " + version if version else b"") + b"\r\n" + b"\r\n".join(headers) + b"\r\n\r\n" + body
    if rng.random() < 0.2:
        return raw[: rng.randrange(1, max(2, len(raw)))], False
    return raw, True


def test_fuzz_the_ground_station_http(capfd):
    rng = random.Random(13)
    estop = EmergencyStop()
    counts = {"tried": 0, "answered": 0, "closed": 0, "hangs": 0}
    with GroundStation(port=0, estop=estop) as gs:
        for _ in range(HTTP_CASES):
            raw, complete = _http_case(rng, gs.port)
            counts["tried"] += 1
            start = time.monotonic()
            with socket.create_connection(("127.0.0.1", gs.port), timeout=8.0) as sock:
                try:
                    sock.sendall(raw)
                    if not complete:
                        continue  # sent half a request and left
                    sock.shutdown(socket.SHUT_WR)
                    reply = sock.recv(64)
                except TimeoutError:
                    counts["hangs"] += 1
                    continue
                except OSError:  # reset, or closed by the server before our shutdown
                    reply = b""
            if time.monotonic() - start > 6.0:
                counts["hangs"] += 1
            elif reply:
                counts["answered"] += 1  # a status line, or the bare error page an HTTP/0.9-style line gets
            else:
                counts["closed"] += 1  # closed without a reply
        with socket.create_connection(("127.0.0.1", gs.port), timeout=5) as sock:  # still serving
            sock.sendall(f"GET /state.json HTTP/1.1\r\nHost: 127.0.0.1:{gs.port}\r\n\r\n".encode())
            assert sock.recv(12).startswith(b"HTTP/1.1 200")
    err = capfd.readouterr().err
    with capfd.disabled():
        print(f"\nground station: {counts}")
    assert counts["hangs"] == 0 and not estop.triggered  # nothing without the token pressed the e-stop
    assert counts["answered"] > HTTP_CASES // 2
    assert "Traceback" not in err, err[:2000]


def test_fuzz_tello_state_packets(capfd):
    rng = random.Random(7)
    keys = ["pitch", "roll", "yaw", "vgx", "h", "bat", "tof", "baro", "", "x" * 300]
    values = ["1", "-3", "2.5", "nan", "inf", "-inf", "1e400", "0x10", "", "1,2,3", "\xff", "9" * 500]
    counts = {"tried": 0, "parsed": 0, "format_errors": 0}
    for _ in range(STATE_CASES):
        if rng.random() < 0.3:
            packet = rng.randbytes(rng.randrange(0, 200))
        else:
            text = ";".join(f"{rng.choice(keys)}{rng.choice([':', '', '::'])}{rng.choice(values)}"
                            for _ in range(rng.randrange(0, 20)))
            packet = text.encode("utf-8")
        counts["tried"] += 1
        try:
            fields = parse_tello_state(packet)
        except FormatError:
            counts["format_errors"] += 1
            continue
        counts["parsed"] += 1
        assert fields and all(isinstance(v, float) and math.isfinite(v) for v in fields.values())
    with capfd.disabled():
        print(f"\ntello state: {counts}")


def test_fuzz_the_h264_receiver(capfd):
    import av

    from flowavoid.vehicles.tello_emulator import TelloEmulator

    rng = random.Random(3)
    emu = TelloEmulator(width=96, height=64, gop_frames=10)
    encoder = emu.make_encoder()
    genuine = []
    for n in range(20):
        picture = av.VideoFrame.from_ndarray(emu.frame_image(n), format="bgr24").reformat(format="yuv420p")
        picture.pts = n
        genuine.append(b"".join(bytes(p) for p in encoder.encode(picture)))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx = H264UdpReceiver(sock, max_backlog_bytes=10_000)
        for payload in genuine[:10]:
            rx._decode([payload], 0.0)
        clean_before = rx.frames_decoded
        for _ in range(VIDEO_CASES):
            kind = rng.randrange(3)
            if kind == 0:
                data = rng.randbytes(rng.randrange(1, 3000))
            elif kind == 1:
                data = b"\x00\x00\x00\x01" + bytes([rng.randrange(256)]) + rng.randbytes(rng.randrange(0, 1400))
            else:
                data = bytearray(rng.choice(genuine[10:]))
                data[rng.randrange(len(data)):] = rng.randbytes(8)
                data = bytes(data)
            rx._decode([data], 0.0)  # must never raise
    finally:
        sock.close()
    counts = {"tried": VIDEO_CASES, "clean_frames": rx.frames_decoded - clean_before,
              "corrupt_dropped": rx.corrupt_frames, "decode_errors": rx.decode_errors}
    with capfd.disabled():
        print(f"\nh264 receiver: {counts}")
    assert rx.corrupt_frames + rx.decode_errors > 0


@pytest.mark.slow
def test_fuzz_mavlink_datagrams(capfd):
    pytest.importorskip("pymavlink", reason="the MAVLink vehicle needs the optional extra flowavoid[mavlink]")
    from flowavoid.types import Command
    from flowavoid.vehicles.mavlink import MavlinkVehicle
    from flowavoid.vehicles.mavlink_peer import MavlinkPeer

    rng = random.Random(5)
    with MavlinkPeer(heartbeat_hz=10.0) as peer, MavlinkVehicle(
            connection=peer.connection_string, heartbeat_timeout_s=2.0, link_timeout_s=2.0) as vehicle:
        vehicle.reset()
        port = vehicle._conn.port.getsockname()[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            for i in range(MAVLINK_CASES):
                if i % 2:
                    data = rng.randbytes(rng.randrange(1, 300))
                else:  # a MAVLink 2 frame start with random header and payload
                    data = bytes([0xFD, rng.randrange(256), 0, 0, rng.randrange(256), 1, 1]) + rng.randbytes(
                        rng.randrange(3, 280))
                attacker.sendto(data, ("127.0.0.1", port))
                if i % 50 == 0:
                    vehicle.step(Command.hover())
        deadline = time.monotonic() + 5.0  # the receive thread drains what is queued
        while vehicle._peer_lock.foreign_datagrams < MAVLINK_CASES * 0.9 and time.monotonic() < deadline:
            time.sleep(0.05)
        info = vehicle.step(Command.hover()).observation.info
        alive = all(t.is_alive() for t in vehicle._threads)
    err = capfd.readouterr().err
    with capfd.disabled():
        print(f"\nmavlink: tried {MAVLINK_CASES}, foreign dropped {info['foreign_datagrams']}, "
              f"rejected {info['rejected_messages']}, threads alive {alive}")
    assert alive and info["target_system"] == 1
    # Another sender's datagrams are dropped before parsing (the thread may not have drained all of
    # them on a loaded machine, and the socket buffer may have overflowed: at least a quarter).
    assert info["foreign_datagrams"] >= MAVLINK_CASES // 4 and info["rejected_messages"] == 0
    assert "Traceback" not in err, err[:2000]
