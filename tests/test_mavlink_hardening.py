"""The MAVLink adapter against a spoofer and bad values (loopback only, bounded): it locks onto the
first autopilot (ids and address), rejects non-finite values and speaks MAVLink 2 signing."""

from __future__ import annotations

import math
import socket
import threading
import time
from typing import Any

import pytest
from flight_helpers import wait_for

pytest.importorskip("pymavlink", reason="the MAVLink vehicle needs the optional extra flowavoid[mavlink]")

from flowavoid.errors import ConfigError, VehicleTimeoutError  # noqa: E402
from flowavoid.types import Command  # noqa: E402
from flowavoid.vehicles.mavlink import MavlinkVehicle, open_mavlink  # noqa: E402
from flowavoid.vehicles.mavlink_guard import UdpPeerLock, signing_key_bytes  # noqa: E402
from flowavoid.vehicles.mavlink_peer import MavlinkPeer  # noqa: E402

KEY_HEX = "a1" * 32


def make_vehicle(peer: MavlinkPeer, **overrides: Any) -> MavlinkVehicle:
    settings: dict[str, Any] = dict(connection=peer.connection_string, autopilot=peer.autopilot,  # noqa: C408
                                    heartbeat_timeout_s=1.0, ack_timeout_s=0.3, ack_retries=1, prestream_s=0.05,
                                    takeoff_altitude_m=0.0, link_timeout_s=2.0, command_timeout_s=1.0)
    settings.update(overrides)
    return MavlinkVehicle(settings)


def _spoof_heartbeats(port: int, system_id: int, stop: threading.Event) -> threading.Thread:
    """An impostor autopilot on another local port sending PX4 quadrotor heartbeats to ``port``."""
    conn = open_mavlink(f"udpout:127.0.0.1:{port}", source_system=system_id, source_component=1)
    m = conn.mav

    def run() -> None:
        try:
            while not stop.wait(0.05):
                m.heartbeat_send(2, 12, 0, 0, 4)  # MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, MAV_STATE_ACTIVE
                m.attitude_send(0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0)
        finally:
            conn.close()

    thread = threading.Thread(target=run, name="test-spoofer", daemon=True)
    thread.start()
    return thread


@pytest.mark.parametrize("system_id", [42, 1], ids=["another-sysid", "same-sysid-other-address"])
def test_spoofed_heartbeats_cannot_keep_a_silent_autopilot_alive(system_id: int) -> None:
    stop = threading.Event()
    with MavlinkPeer(heartbeat_hz=10.0, attitude_rad=(0.1, 0.0, 0.0)) as peer, \
            make_vehicle(peer, link_timeout_s=0.4) as vehicle:
        vehicle.reset()
        local_port = vehicle._conn.port.getsockname()[1]
        spoofer = _spoof_heartbeats(local_port, system_id, stop)
        try:
            peer.silent = True  # the real autopilot goes quiet; the impostor goes on
            time.sleep(0.6)
            with pytest.raises(VehicleTimeoutError, match="no autopilot HEARTBEAT"):
                vehicle.step(Command.hover())
            obs = vehicle._observation()
            assert obs.info["target_system"] == 1
            assert obs.telemetry.roll_deg == pytest.approx(math.degrees(0.1), abs=1e-3)  # not the impostor's 1 rad
            if system_id == 1:
                assert obs.info["foreign_datagrams"] > 0
        finally:
            stop.set()
            spoofer.join(2.0)


def test_non_finite_attitude_and_position_are_rejected() -> None:
    with MavlinkPeer(heartbeat_hz=10.0, attitude_rad=(0.1, 0.2, 0.3)) as peer, make_vehicle(peer) as vehicle:
        vehicle.reset()
        assert wait_for(lambda: math.isfinite(vehicle._observation().telemetry.roll_deg))
        peer.attitude_rad = (math.nan, 0.2, 0.3)
        peer.position_ned_m = [math.inf, 0.0, 0.0]
        assert wait_for(lambda: vehicle._observation().info["rejected_messages"] >= 4)
        telemetry = vehicle.step(Command.hover()).observation.telemetry
    assert telemetry.roll_deg == pytest.approx(math.degrees(0.1), abs=1e-3)
    assert telemetry.position_m is None or all(math.isfinite(v) for v in telemetry.position_m)


def test_signed_link_works_and_unsigned_or_wrong_keys_are_rejected() -> None:
    key = bytes.fromhex(KEY_HEX)
    with MavlinkPeer(heartbeat_hz=10.0, signing_key=key) as peer:
        with make_vehicle(peer, signing_key=KEY_HEX) as vehicle:
            obs = vehicle.reset()
            assert obs.info["signing"] is True and obs.info["target_system"] == 1
            assert wait_for(lambda: len(peer.heartbeats) > 0)  # the peer accepts only signed messages
    # A second adapter on a peer whose first one closed missed the peer's messages in CI: a fresh peer.
    with MavlinkPeer(heartbeat_hz=10.0, signing_key=key) as peer:
        wrong = make_vehicle(peer, signing_key="b2" * 32, heartbeat_timeout_s=1.0)
        with pytest.raises(VehicleTimeoutError):
            wrong.reset()
        # The peer's signed heartbeats go on arriving; a loaded machine may not have read one yet.
        assert wait_for(lambda: wrong._observation().info["rejected_messages"] > 0)
        wrong.close()
    with MavlinkPeer(heartbeat_hz=10.0) as unsigned_peer:
        vehicle = make_vehicle(unsigned_peer, signing_key=KEY_HEX, heartbeat_timeout_s=0.5)
        with pytest.raises(VehicleTimeoutError):
            vehicle.reset()  # unsigned heartbeats are not trusted
        vehicle.close()


def test_signing_key_validation(monkeypatch: pytest.MonkeyPatch) -> None:
    assert signing_key_bytes(KEY_HEX) == bytes.fromhex(KEY_HEX)
    monkeypatch.setenv("FLOWAVOID_TEST_KEY", KEY_HEX)
    assert signing_key_bytes("env:FLOWAVOID_TEST_KEY") == bytes.fromhex(KEY_HEX)
    for bad in ("abc", "g" * 64, "env:FLOWAVOID_NOT_SET_ANYWHERE"):
        with pytest.raises(ConfigError, match="64 hex digits"):
            signing_key_bytes(bad)
    with pytest.raises(ConfigError, match="64 hex digits"):
        MavlinkVehicle(signing_key="secret")


def test_udp_peer_lock_drops_other_senders_and_replies_only_to_the_locked_address() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    conn = open_mavlink(f"udpin:127.0.0.1:{port}")
    lock = UdpPeerLock.install(conn)
    assert lock is not None
    a, b = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    try:
        for s in (a, b):
            s.bind(("127.0.0.1", 0))
            s.settimeout(0.3)
        a.sendto(b"first", ("127.0.0.1", port))
        assert wait_for(lambda: conn.recv() == b"first")
        lock.lock()
        assert lock.address == a.getsockname()
        b.sendto(b"spoofed", ("127.0.0.1", port))
        deadline = time.monotonic() + 2.0
        while lock.foreign_datagrams == 0 and time.monotonic() < deadline:
            assert conn.recv() in ("", b"")  # the spoofed datagram never comes out
        assert lock.foreign_datagrams == 1
        conn.write(b"reply")
        assert a.recv(100) == b"reply"
        with pytest.raises(TimeoutError):
            b.recv(100)  # the spoofer gets nothing
    finally:
        a.close()
        b.close()
        conn.close()


def test_a_datagram_from_another_sender_cannot_redirect_a_listening_adapters_replies() -> None:
    """udpin: pymavlink alone would answer every address it heard from; the lock answers the autopilot only."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    with MavlinkPeer(heartbeat_hz=10.0, send_to=port) as peer, MavlinkVehicle(
            connection=f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=2.0, heartbeat_interval_s=0.1) as vehicle:
        vehicle.reset()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as spoofer:
            spoofer.bind(("127.0.0.1", 0))
            spoofer.settimeout(0.5)
            impostor = open_mavlink(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
            try:
                impostor.mav.heartbeat_send(2, 12, 0, 0, 4)  # from the impostor's own socket
            finally:
                impostor.close()
            spoofer.sendto(b"\xfd\x09\x00\x00\x00\x01\x01" + bytes(12), ("127.0.0.1", port))
            before = len(peer.heartbeats)
            assert wait_for(lambda: len(peer.heartbeats) >= before + 3)  # the autopilot still hears us
            with pytest.raises(TimeoutError):
                spoofer.recv(1000)  # and the other sender hears nothing
        info = vehicle.step(Command.hover()).observation.info
    assert info["foreign_datagrams"] >= 2
