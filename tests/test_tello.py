"""The Tello adapter against its loopback emulator (and a fake djitellopy object).

Everything runs on 127.0.0.1 with ephemeral ports; timeouts are short so failure paths stay fast.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flight_helpers import wait_for

from flowavoid.errors import ConfigError, FormatError, ShapeError, VehicleError, VehicleTimeoutError
from flowavoid.types import Command, CommandLabel
from flowavoid.vehicles import VEHICLES
from flowavoid.vehicles.checker import check_vehicle
from flowavoid.vehicles.tello import (
    TELLO_HOST,
    TELLO_STATE_PORT,
    TELLO_VIDEO_PORT,
    TelloVehicle,
    parse_tello_state,
    rc_from_command,
    telemetry_from_state,
)
from flowavoid.vehicles.tello_emulator import TelloEmulator, draw_marker, read_marker

KNOWN_PACKET = ("pitch:-2;roll:3;yaw:-45;vgx:5;vgy:-4;vgz:-3;templ:60;temph:63;tof:95;h:80;bat:76;"
                "baro:123.45;time:12;agx:-1.00;agy:2.50;agz:-998.00;\r\n")


def make_vehicle(emulator: TelloEmulator, **overrides: Any) -> TelloVehicle:
    settings: dict[str, Any] = dict(
        host="127.0.0.1", command_port=emulator.command_port, local_host="127.0.0.1", state_port=0, video_port=0,
        command_timeout_s=0.25, motion_timeout_s=0.5, retries=1, state_timeout_s=2.0, video_timeout_s=4.0,
        link_timeout_s=2.0)
    settings.update(overrides)
    return TelloVehicle(settings)


@pytest.fixture
def emulator() -> Iterator[TelloEmulator]:
    with TelloEmulator(seed=0) as emu:
        yield emu


FORWARD = Command(forward_mps=0.5, lateral_mps=-0.25, vertical_mps=0.1, yaw_rate_dps=30.0, label=CommandLabel.FORWARD)


# ------------------------------------------------------------------ pure helpers


def test_parse_known_state_packet_exactly() -> None:
    fields = parse_tello_state(KNOWN_PACKET.encode("ascii"))
    assert fields == {"pitch": -2, "roll": 3, "yaw": -45, "vgx": 5, "vgy": -4, "vgz": -3, "templ": 60, "temph": 63,
                      "tof": 95, "h": 80, "bat": 76, "baro": 123.45, "time": 12, "agx": -1.0, "agy": 2.5,
                      "agz": -998.0}
    t = telemetry_from_state(fields, timestamp_s=7.0)
    assert (t.pitch_deg, t.roll_deg, t.yaw_deg) == (-2.0, 3.0, -45.0)
    assert t.height_m == pytest.approx(0.8)
    assert (t.forward_mps, t.lateral_mps, t.vertical_mps) == pytest.approx((0.5, -0.4, 0.3))
    assert t.battery_pct == 76.0 and t.timestamp_s == 7.0
    assert t.flying is True  # inferred from h > 0 when the caller does not say


def test_parse_tolerates_missing_and_extra_fields() -> None:
    fields = parse_tello_state("mid:-1;x:0;mpry:0,0,0;pitch:4;bat:50;novalue;:7;\r\n")
    assert fields == {"mid": -1.0, "x": 0.0, "pitch": 4.0, "bat": 50.0}
    t = telemetry_from_state(fields, timestamp_s=0.0, flying=False, velocity_signs=(1.0, 1.0, 1.0))
    assert t.pitch_deg == 4.0 and t.battery_pct == 50.0
    assert math.isnan(t.height_m) and math.isnan(t.forward_mps) and math.isnan(t.roll_deg)
    assert t.flying is False


@pytest.mark.parametrize("packet", [b"", b"\xff\xfe\x00", b"garbage", b"pitch:;roll:x;", "just words"])
def test_malformed_state_packets_raise_format_error(packet: bytes | str) -> None:
    with pytest.raises(FormatError, match="Tello state"):
        parse_tello_state(packet)


@pytest.mark.parametrize(
    ("command", "kwargs", "expected"),
    [
        (FORWARD, {}, (-25, 50, 10, 30)),
        (FORWARD, {"max_speed_mps": 0.5, "max_yaw_rate_dps": 60.0}, (-50, 100, 20, 50)),
        (Command(forward_mps=5.0, lateral_mps=-3.0, yaw_rate_dps=-400.0, label=CommandLabel.FORWARD), {},
         (-100, 100, 0, -100)),
        (Command(forward_mps=0.004, vertical_mps=-0.006, label=CommandLabel.DOWN), {}, (0, 0, -1, 0)),
        (Command(forward_mps=1.0, label=CommandLabel.HOVER), {}, (0, 0, 0, 0)),
        (Command(forward_mps=1.0, label=CommandLabel.BRAKE), {}, (0, 0, 0, 0)),
        (Command(lateral_mps=0.7, label=CommandLabel.RIGHT), {}, (70, 0, 0, 0)),
    ],
)
def test_rc_mapping_exact(command: Command, kwargs: dict[str, float], expected: tuple[int, int, int, int]) -> None:
    assert rc_from_command(command, **kwargs) == expected


def test_rc_mapping_rejects_bad_input() -> None:
    with pytest.raises(TypeError, match="expected a Command"):
        rc_from_command("forward")  # type: ignore[arg-type]
    with pytest.raises(ShapeError, match="positive full-scale"):
        rc_from_command(FORWARD, max_speed_mps=0.0)


def test_marker_round_trip() -> None:
    image = np.full((240, 320, 3), 90, np.uint8)
    for value in (0, 1, 12345, 65535):
        assert read_marker(draw_marker(image, value)) == value
    assert image.max() == 90  # draw_marker copies


# ------------------------------------------------------------------ construction and safety defaults


def test_defaults_are_the_real_tello_and_unarmed() -> None:
    vehicle = VEHICLES.create("tello")
    assert isinstance(vehicle, TelloVehicle) and TelloVehicle.real is True
    s = vehicle.settings
    assert (s.host, s.command_port, s.state_port, s.video_port) == (TELLO_HOST, 8889, TELLO_STATE_PORT, TELLO_VIDEO_PORT)
    assert s.arm is False and vehicle.armed is False
    assert vehicle.state_port == 0  # nothing bound before reset
    vehicle.close()  # closing an unopened vehicle sends nothing and is fine


def test_bad_settings_raise_config_error() -> None:
    with pytest.raises(ConfigError, match="max_speed_mps"):
        TelloVehicle(max_speed_mps=0.0)
    with pytest.raises(ConfigError, match="keepalive_interval_s"):
        TelloVehicle(keepalive_interval_s=20.0)  # the Tello would auto-land first
    with pytest.raises(ConfigError, match="unknown key"):
        TelloVehicle(speed=1)


def test_emulator_refuses_non_loopback_and_bad_rates() -> None:
    with pytest.raises(ConfigError, match="loopback"):
        TelloEmulator(host="192.168.10.1")
    with pytest.raises(ConfigError, match="drop_rate"):
        TelloEmulator(drop_rate=1.5)


def test_imports_start_no_threads() -> None:
    code = ("import threading, flowavoid.vehicles.tello, flowavoid.vehicles.tello_emulator, "
            "flowavoid.vehicles.dryrun; print(threading.active_count())")
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60, env=env)
    assert out.stdout.strip() == "1"


# ------------------------------------------------------------------ handshake and streams


def test_unarmed_handshake_state_and_video(emulator: TelloEmulator) -> None:
    with make_vehicle(emulator) as vehicle:
        obs = vehicle.reset(seed=0)
        assert emulator.commands == ["command", f"port {vehicle.state_port} {vehicle.video_port}", "streamon"]
        assert (emulator.state_port, emulator.video_port) == (vehicle.state_port, vehicle.video_port)
        assert emulator.sdk_mode and emulator.video_on and not emulator.flying
        assert obs.frame is not None and obs.frame.size == (320, 240) and obs.frame.image.dtype == np.uint8
        assert 0.0 <= obs.frame_age_s < 4.0
        assert obs.telemetry.battery_pct == 87.0 and obs.telemetry.height_m == 0.0
        assert obs.telemetry.flying is False and obs.telemetry.mode == "sdk"
        assert obs.info["armed"] is False and obs.info["state_packets"] >= 1
    assert emulator.commands[-1] == "streamoff"
    assert "takeoff" not in emulator.commands and "land" not in emulator.commands


def test_state_values_parsed_exactly_and_malformed_ignored(emulator: TelloEmulator) -> None:
    with make_vehicle(emulator, video=False) as vehicle:
        vehicle.reset()
        assert emulator.commands == ["command", f"port {vehicle.state_port} {TELLO_VIDEO_PORT}"]
        emulator.state_overrides = {"pitch": "-2", "roll": "3", "yaw": "-45", "vgx": "5", "vgy": "-4", "vgz": "-3",
                                    "h": "80", "bat": "76", "tof": "95"}
        assert wait_for(lambda: vehicle.step(Command.hover()).observation.telemetry.battery_pct == 76.0)
        t = vehicle.step(Command.hover()).observation
        tel = t.telemetry
        assert (tel.pitch_deg, tel.roll_deg, tel.yaw_deg, tel.height_m) == (-2.0, 3.0, -45.0, 0.8)
        assert (tel.forward_mps, tel.lateral_mps, tel.vertical_mps) == pytest.approx((0.5, -0.4, 0.3))
        assert t.info["tof_m"] == pytest.approx(0.95)
        assert t.frame is None and math.isinf(t.frame_age_s)
        before = t.info["malformed_state_packets"]
        emulator.send_state_packet(b"\xff\xfenot a state packet")
        emulator.send_state_packet(b"pitch:;roll:;")
        assert wait_for(lambda: vehicle.step(Command.hover()).observation.info["malformed_state_packets"] == before + 2)
        assert vehicle.step(Command.hover()).observation.telemetry.battery_pct == 76.0


def test_video_frames_are_decoded_in_order(emulator: TelloEmulator) -> None:
    with make_vehicle(emulator) as vehicle:
        obs = vehicle.reset()
        first = obs.frame
        assert first is not None
        # The emulator draws its frame number into each picture: decoded index and content agree.
        assert read_marker(first.image) == first.index
        assert obs.info["decode_errors"] == 0
        assert wait_for(lambda: vehicle.step(Command.hover()).observation.frame.index >= first.index + 5)
        frame = vehicle.step(Command.hover()).observation.frame
        assert read_marker(frame.image) == frame.index
        assert frame.timestamp_s > first.timestamp_s


def test_newest_frame_is_handed_over_and_age_grows_after_the_cut(emulator: TelloEmulator) -> None:
    with make_vehicle(emulator) as vehicle:
        vehicle.reset()
        time.sleep(0.5)  # a slow consumer: frames must be dropped, not queued
        obs = vehicle.step(Command.hover()).observation
        newest = read_marker(obs.frame.image)
        assert newest >= emulator.frames_sent - 4, (newest, emulator.frames_sent)
        assert obs.frame_age_s < 0.3
        emulator.stop_video()
        time.sleep(0.2)
        stalled = vehicle.step(Command.hover()).observation
        time.sleep(0.3)
        later = vehicle.step(Command.hover()).observation
        assert later.frame.index == stalled.frame.index
        assert later.frame_age_s >= stalled.frame_age_s + 0.25
        assert later.frame_age_s >= 0.4


# ------------------------------------------------------------------ safety: unarmed and armed


def test_unarmed_never_takes_off_nor_sends_rc(emulator: TelloEmulator) -> None:
    with make_vehicle(emulator, video=False) as vehicle:
        vehicle.reset()
        for command in (FORWARD, Command(vertical_mps=1.0, label=CommandLabel.UP), Command.hover()):
            result = vehicle.step(command)
            assert result.info["sent"] is None
        assert result.observation.info["last_rc_sent"] is None
        assert vehicle.step(FORWARD).info["rc"] == (-25, 50, 10, 30)  # computed, not sent
        assert vehicle.step(Command(label=CommandLabel.STOP)).terminated
        assert vehicle.step(Command.land()).terminated
        vehicle.reset()
    time.sleep(0.05)
    assert emulator.rc_history == []
    assert not any(c.startswith("rc") for c in emulator.commands)
    for forbidden in ("takeoff", "land", "emergency"):
        assert forbidden not in emulator.commands
    assert not emulator.flying


def test_armed_takes_off_sends_rc_and_lands_on_close(emulator: TelloEmulator) -> None:
    with make_vehicle(emulator, arm=True, video=False) as vehicle:
        obs = vehicle.reset()
        assert emulator.commands[-1] == "takeoff" and emulator.flying
        assert obs.info["sent"] == "takeoff" and vehicle.flying
        result = vehicle.step(FORWARD)
        assert result.info["sent"] == "rc -25 50 10 30"
        assert wait_for(lambda: emulator.last_rc == (-25, 50, 10, 30))
        vehicle.step(Command(forward_mps=1.0, label=CommandLabel.BRAKE))
        assert wait_for(lambda: emulator.last_rc == (0, 0, 0, 0))
        assert wait_for(lambda: vehicle.step(Command.hover()).observation.telemetry.flying is True)
    assert emulator.commands[-1] == "land"  # no video here, so no streamoff after it
    assert not emulator.flying


def test_armed_land_and_stop_labels(emulator: TelloEmulator) -> None:
    with make_vehicle(emulator, arm=True, video=False) as vehicle:
        vehicle.reset()
        result = vehicle.step(Command.land("done"))
        assert result.terminated and result.info["sent"] == "land" and not emulator.flying
        vehicle.reset()  # a new episode takes off again
        assert emulator.commands.count("takeoff") == 2 and emulator.flying
        result = vehicle.step(Command(label=CommandLabel.STOP))
        assert result.terminated and result.info["sent"] == "emergency" and not emulator.flying
    # Landed by the STOP: close has nothing to land.
    assert emulator.commands.count("land") == 1


def test_keepalive_schedule_and_content(emulator: TelloEmulator) -> None:
    with make_vehicle(emulator, video=False, keepalive_interval_s=0.1) as vehicle:
        assert vehicle.needs_keepalive() is False  # not connected yet
        vehicle.reset()
        now = time.monotonic()
        assert vehicle.needs_keepalive(now) is False
        assert vehicle.needs_keepalive(now + 0.1) is True
        time.sleep(0.12)
        assert vehicle.step(Command.hover()).info["sent"] == "keepalive"
        assert emulator.commands[-1] == "battery?"
        assert vehicle.needs_keepalive() is False
    with make_vehicle(emulator, video=False, arm=True) as vehicle:
        vehicle.reset()
        vehicle.keepalive()
        assert wait_for(lambda: emulator.commands[-1] == "rc 0 0 0 0")


# ------------------------------------------------------------------ replies, timeouts, loss


def test_error_replies_raise_vehicle_error() -> None:
    with TelloEmulator(refuse={"takeoff"}) as emu:
        vehicle = make_vehicle(emu, arm=True, video=False)
        with pytest.raises(VehicleError, match="refused 'takeoff'"):
            vehicle.reset()
        vehicle.close()
        assert not emu.flying
    with TelloEmulator(refuse={"port"}) as emu:
        vehicle = make_vehicle(emu, video=False)
        with pytest.raises(VehicleError, match="SDK 3.0"):
            vehicle.reset()
        vehicle.close()
    with TelloEmulator(refuse={"battery?"}) as emu:
        with make_vehicle(emu, video=False) as vehicle:
            vehicle.reset()
            with pytest.raises(VehicleError, match="refused 'battery\\?'"):
                vehicle.keepalive()


def test_takeoff_without_reply_still_lands_on_close() -> None:
    """A lost 'ok' may hide a drone that did take off: close() must try to land it."""
    with TelloEmulator(mute={"takeoff"}) as emu:
        vehicle = make_vehicle(emu, arm=True, video=False, motion_timeout_s=0.1, retries=0)
        with pytest.raises(VehicleTimeoutError, match="'takeoff'"):
            vehicle.reset()
        assert emu.flying
        vehicle.close()
        assert emu.commands[-1] == "land" and not emu.flying


def test_silent_tello_times_out_after_the_retries() -> None:
    with TelloEmulator(silent=True) as emu:
        vehicle = make_vehicle(emu, command_timeout_s=0.1, retries=2)
        start = time.monotonic()
        with pytest.raises(VehicleTimeoutError, match="no reply to 'command'.*3 attempts"):
            vehicle.reset()
        assert time.monotonic() - start < 2.0
        vehicle.close()
        assert emu.commands == ["command"] * 3


def test_reply_delay_within_and_beyond_the_timeout() -> None:
    with TelloEmulator(reply_delay_s=0.1) as emu:
        with make_vehicle(emu, video=False, command_timeout_s=0.4, retries=0) as vehicle:
            vehicle.reset()
            vehicle.keepalive()
    with TelloEmulator(reply_delay_s=0.5) as emu:
        vehicle = make_vehicle(emu, video=False, command_timeout_s=0.1, retries=1)
        with pytest.raises(VehicleTimeoutError):
            vehicle.reset()
        vehicle.close()


def test_thirty_percent_packet_loss_is_survived_with_retries() -> None:
    with TelloEmulator(drop_rate=0.3, seed=7) as emu:
        with make_vehicle(emu, command_timeout_s=0.1, retries=10, arm=True) as vehicle:
            obs = vehicle.reset()
            assert obs.frame is not None and emu.flying
            for _ in range(8):
                vehicle.keepalive()
                vehicle.step(FORWARD)
        assert not emu.flying  # the landing on close got through too
        attempts = [c for c in vehicle.sent if not c.startswith("rc")]
        assert {"command", "streamon", "takeoff", "land"} <= set(emu.commands)
        assert len(attempts) > len(set(attempts))  # losses were real: some commands needed a retry


def test_link_loss_raises_timeout_in_step(emulator: TelloEmulator) -> None:
    with make_vehicle(emulator, video=False, link_timeout_s=0.3) as vehicle:
        vehicle.reset()
        emulator.pause_state()
        time.sleep(0.45)
        with pytest.raises(VehicleTimeoutError, match="no state packet"):
            vehicle.step(Command.hover())


def test_close_releases_the_sockets_even_when_landing_fails(emulator: TelloEmulator) -> None:
    vehicle = make_vehicle(emulator, arm=True, video=False, motion_timeout_s=0.1, retries=0)
    vehicle.reset()
    port = vehicle.state_port
    emulator.silent = True
    with pytest.raises(VehicleTimeoutError, match="'land'"):
        vehicle.close()
    assert vehicle.is_closed
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(("127.0.0.1", port))  # free again
    finally:
        probe.close()


def test_a_dead_receiver_thread_is_raised_not_hidden(emulator: TelloEmulator, monkeypatch: pytest.MonkeyPatch) -> None:
    from flowavoid.vehicles.tello import H264UdpReceiver

    def broken(self: H264UdpReceiver) -> None:
        raise RuntimeError("decoder exploded")

    monkeypatch.setattr(H264UdpReceiver, "_run", broken)
    vehicle = make_vehicle(emulator)
    start = time.monotonic()
    with pytest.raises(VehicleError, match="tello-video receiver stopped: decoder exploded"):
        vehicle.reset()
    assert time.monotonic() - start < 2.0  # not the 4 s video timeout
    vehicle.close()


# ------------------------------------------------------------------ conformance


def test_check_vehicle_unarmed(emulator: TelloEmulator) -> None:
    check_vehicle(lambda: make_vehicle(emulator), steps=3)


def test_check_vehicle_armed(emulator: TelloEmulator) -> None:
    check_vehicle(lambda: make_vehicle(emulator, arm=True), steps=3)
    assert not emulator.flying
    assert emulator.commands.count("takeoff") == emulator.commands.count("land") == 2


# ------------------------------------------------------------------ djitellopy objects


class FakeFrameRead:
    def __init__(self) -> None:
        self.frame: np.ndarray | None = None


class FakeTello:
    """Records calls like a djitellopy Tello; frames are RGB like its BackgroundFrameRead."""

    def __init__(self, fail: str = "") -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.reader = FakeFrameRead()
        self.fail = fail

    def _record(self, *call: Any) -> None:
        self.calls.append(call)
        if call[0] == self.fail:
            raise RuntimeError(f"Command '{call[0]}' was unsuccessful")

    def connect(self) -> None:
        self._record("connect")

    def streamon(self) -> None:
        self._record("streamon")
        rgb = np.zeros((48, 64, 3), np.uint8)
        rgb[..., 0] = 200  # red in RGB order
        self.reader.frame = rgb

    def streamoff(self) -> None:
        self._record("streamoff")

    def get_frame_read(self) -> FakeFrameRead:
        self._record("get_frame_read")
        return self.reader

    def takeoff(self) -> None:
        self._record("takeoff")

    def land(self) -> None:
        self._record("land")

    def emergency(self) -> None:
        self._record("emergency")

    def send_rc_control(self, a: int, b: int, c: int, d: int) -> None:
        self._record("send_rc_control", a, b, c, d)

    def query_battery(self) -> int:
        self._record("query_battery")
        return 66

    def get_battery(self) -> int:
        return 66

    def get_height(self) -> int:
        return 120

    def get_pitch(self) -> int:
        return 1

    def get_roll(self) -> int:
        return -2

    def get_yaw(self) -> int:
        return 30

    def get_speed_x(self) -> int:
        return 4

    def get_speed_y(self) -> int:
        return 0

    def get_speed_z(self) -> int:
        return 2

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]


def test_djitellopy_unarmed_never_moves() -> None:
    fake = FakeTello()
    with TelloVehicle.from_djitellopy(fake) as vehicle:
        obs = vehicle.reset()
        assert fake.names() == ["connect", "streamon", "get_frame_read"]
        assert obs.frame is not None and obs.frame.size == (64, 48)
        assert tuple(obs.frame.image[0, 0]) == (0, 0, 200)  # RGB red became BGR red
        t = obs.telemetry
        assert (t.battery_pct, t.height_m, t.pitch_deg, t.roll_deg, t.yaw_deg) == (66.0, 1.2, 1.0, -2.0, 30.0)
        assert (t.forward_mps, t.lateral_mps, t.vertical_mps) == pytest.approx((0.4, 0.0, -0.2))
        for command in (FORWARD, Command(label=CommandLabel.STOP), Command.land()):
            vehicle.step(command)
    assert fake.names() == ["connect", "streamon", "get_frame_read", "streamoff"]


def test_djitellopy_armed_flight() -> None:
    fake = FakeTello()
    with TelloVehicle.from_djitellopy(fake, arm=True, keepalive_interval_s=1.0) as vehicle:
        first = vehicle.reset()
        assert fake.names()[-1] == "takeoff"
        vehicle.step(FORWARD)
        assert fake.calls[-1] == ("send_rc_control", -25, 50, 10, 30)
        fake.reader.frame = np.full((48, 64, 3), 10, np.uint8)  # a new frame object arrives
        obs = vehicle.step(Command.hover()).observation
        assert fake.calls[-1] == ("send_rc_control", 0, 0, 0, 0)
        assert obs.frame.index == first.frame.index + 1
        time.sleep(0.05)
        assert vehicle.step(Command.hover()).observation.frame_age_s >= 0.05  # same frame object: it ages
    assert fake.names()[-2:] == ["land", "streamoff"]


def test_djitellopy_stop_and_errors() -> None:
    fake = FakeTello()
    with TelloVehicle.from_djitellopy(fake, arm=True) as vehicle:
        vehicle.reset()
        assert vehicle.step(Command(label=CommandLabel.STOP)).terminated
    assert "emergency" in fake.names() and "land" not in fake.names()
    with pytest.raises(TypeError, match="djitellopy Tello"):
        TelloVehicle.from_djitellopy(object())
    failing = FakeTello(fail="takeoff")
    vehicle = TelloVehicle.from_djitellopy(failing, arm=True)
    with pytest.raises(VehicleError, match="takeoff\\(\\) failed"):
        vehicle.reset()
    vehicle.close()


def test_djitellopy_bgr_option_and_conformance() -> None:
    fake = FakeTello()
    with TelloVehicle.from_djitellopy(fake, djitellopy_channel_order="bgr") as vehicle:
        assert tuple(vehicle.reset().frame.image[0, 0]) == (200, 0, 0)
    check_vehicle(lambda: TelloVehicle.from_djitellopy(FakeTello()), steps=3)


# ------------------------------------------------------------------ the decoder on its own


def test_last_sps_offset() -> None:
    from flowavoid.vehicles.tello import annexb_last_sps

    stream = b"\x00\x00\x00\x01\x67AAA\x00\x00\x01\x68BB\x00\x00\x00\x01\x65CCC\x00\x00\x00\x01\x67DD\x00\x00\x01\x41E"
    assert annexb_last_sps(stream) == stream.rindex(b"\x00\x00\x00\x01\x67")
    assert annexb_last_sps(b"\x00\x00\x01\x41\x00\x00\x01\x65") == -1
    assert annexb_last_sps(b"\x00\x00\x01") == -1


def test_decoder_skips_a_backlog_to_the_newest_key_frame() -> None:
    """A burst far larger than max_backlog_bytes: old frames are thrown away, the newest shown."""
    import av

    from flowavoid.vehicles.tello import H264UdpReceiver

    emu = TelloEmulator(width=160, height=96, gop_frames=10)  # used only as an encoder, never started
    encoder = emu.make_encoder()
    chunks = []
    n_frames = 30
    for n in range(n_frames):
        picture = av.VideoFrame.from_ndarray(emu.frame_image(n), format="bgr24").reformat(format="yuv420p")
        picture.pts = n
        payload = b"".join(bytes(p) for p in encoder.encode(picture))
        chunks += [payload[i:i + 1460] for i in range(0, len(payload), 1460)]
    receiver_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    receiver_sock.bind(("127.0.0.1", 0))
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for chunk in chunks:  # all waiting before the receiver starts: a decoder that fell behind
        sender.sendto(chunk, receiver_sock.getsockname())
    total = sum(len(c) for c in chunks)
    receiver = H264UdpReceiver(receiver_sock, max_backlog_bytes=10_000)
    assert total > 10_000
    try:
        receiver.start()
        assert receiver.wait(3.0)
        # The parser holds back a picture until the next one starts: send two more frames (the
        # first a key frame, so the backlog rule may also jump straight to it).
        for n in (n_frames, n_frames + 1):
            picture = av.VideoFrame.from_ndarray(emu.frame_image(n), format="bgr24").reformat(format="yuv420p")
            picture.pts = n
            for packet in encoder.encode(picture):
                payload = bytes(packet)
                for i in range(0, len(payload), 1460):
                    sender.sendto(payload[i:i + 1460], receiver_sock.getsockname())
        assert wait_for(lambda: read_marker(receiver.latest()[0].image) >= n_frames - 1)
        assert receiver.bytes_discarded > 0
        assert receiver.frames_decoded < n_frames  # frames before a later key frame were never decoded
    finally:
        receiver.close()
        receiver_sock.close()
        sender.close()
