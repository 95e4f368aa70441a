"""The MAVLink adapter against a loopback pymavlink autopilot peer (127.0.0.1, ephemeral port)."""

from __future__ import annotations

import contextlib
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flight_helpers import wait_for

pytest.importorskip("pymavlink", reason="the MAVLink vehicle needs the optional extra flowavoid[mavlink]")

from flowavoid.errors import ConfigError, MissingDependencyError, ShapeError, VehicleError, VehicleTimeoutError  # noqa: E402
from flowavoid.testing import textured_image  # noqa: E402
from flowavoid.types import Command, CommandLabel, Frame  # noqa: E402
from flowavoid.vehicles import VEHICLES  # noqa: E402
from flowavoid.vehicles.checker import check_vehicle  # noqa: E402
from flowavoid.vehicles.mavlink import (  # noqa: E402
    VELOCITY_YAW_RATE_TYPE_MASK,
    MavlinkVehicle,
    body_velocity_setpoint,
    obstacle_distance_fields,
)
from flowavoid.vehicles.mavlink_peer import MavlinkPeer  # noqa: E402

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_OFFSET_NED = 9
MAV_FRAME_BODY_FRD = 12

FORWARD = Command(forward_mps=0.5, lateral_mps=-0.25, vertical_mps=0.1, yaw_rate_dps=30.0, label=CommandLabel.FORWARD)


def make_peer(**kwargs: Any) -> MavlinkPeer:
    kwargs.setdefault("heartbeat_hz", 10.0)
    return MavlinkPeer(**kwargs)


def make_vehicle(peer: MavlinkPeer, **overrides: Any) -> MavlinkVehicle:
    settings: dict[str, Any] = dict(connection=peer.connection_string, autopilot=peer.autopilot,
                                    heartbeat_timeout_s=5.0, ack_timeout_s=1.0, ack_retries=2, prestream_s=0.05,
                                    takeoff_altitude_m=0.0, link_timeout_s=2.0, command_timeout_s=1.0)
    settings.update(overrides)
    return MavlinkVehicle(settings)


@pytest.fixture
def peer() -> Iterator[MavlinkPeer]:
    with make_peer() as p:
        yield p


# ------------------------------------------------------------------ pure helpers and settings


def test_body_velocity_setpoint_is_ned_body() -> None:
    assert body_velocity_setpoint(FORWARD) == pytest.approx((0.5, -0.25, -0.1, math.radians(30.0)))
    assert body_velocity_setpoint(Command(vertical_mps=-0.4, label=CommandLabel.DOWN)) == (0.0, 0.0, 0.4, 0.0)
    for label in (CommandLabel.HOVER, CommandLabel.BRAKE, CommandLabel.LAND, CommandLabel.STOP):
        assert body_velocity_setpoint(Command(forward_mps=1.0, label=label)) == (0.0, 0.0, 0.0, 0.0)
    assert VELOCITY_YAW_RATE_TYPE_MASK == 0b0000_0101_1100_0111


def test_obstacle_distance_encoding() -> None:
    distances, increment, increment_f = obstacle_distance_fields([100, math.inf, math.nan, 5, 2000.4], 2.5)
    assert distances[:5] == [100, 1001, 65535, 20, 1000]
    assert distances[5:] == [65535] * 67 and len(distances) == 72
    assert (increment, increment_f) == (2, 2.5)
    with pytest.raises(ShapeError, match="1 to 72"):
        obstacle_distance_fields(np.ones(73), 1.0)
    with pytest.raises(ShapeError, match=">= 0"):
        obstacle_distance_fields([-1.0], 5.0)
    with pytest.raises(ShapeError, match="within 360"):
        obstacle_distance_fields(np.ones(72), 6.0)
    with pytest.raises(ShapeError, match="min_distance_cm"):
        obstacle_distance_fields([1.0], 5.0, min_distance_cm=500, max_distance_cm=100)


def test_registered_real_unarmed_by_default() -> None:
    vehicle = VEHICLES.create("mavlink")
    assert isinstance(vehicle, MavlinkVehicle) and MavlinkVehicle.real is True
    assert vehicle.settings.arm is False and vehicle.settings.autopilot == "px4"
    vehicle.close()  # never opened: nothing to do
    with pytest.raises(ConfigError, match="setpoint_rate_hz"):
        MavlinkVehicle(setpoint_rate_hz=5.0)  # PX4 drops out of OFFBOARD below 2 Hz; we keep >= 10
    with pytest.raises(ConfigError, match="autopilot"):
        MavlinkVehicle(autopilot="betaflight")


def test_missing_pymavlink_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pymavlink", None)
    with pytest.raises(MissingDependencyError, match=r"'pymavlink'.*flowavoid\[mavlink\]"):
        MavlinkVehicle()


def test_import_is_lazy_and_starts_nothing() -> None:
    code = ("import sys, threading, flowavoid.vehicles.mavlink, flowavoid.vehicles.mavlink_peer; "
            "print(threading.active_count(), 'pymavlink' in sys.modules)")
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60, env=env)
    assert out.stdout.split() == ["1", "False"]


def test_peer_refuses_non_loopback() -> None:
    with pytest.raises(ConfigError, match="loopback"):
        MavlinkPeer(host="10.0.0.1")


# ------------------------------------------------------------------ connection and telemetry


def test_heartbeat_wait_and_our_heartbeat(peer: MavlinkPeer) -> None:
    with make_vehicle(peer) as vehicle:
        obs = vehicle.reset()
        assert obs.info["target_system"] == 1 and obs.info["heartbeat_age_s"] < 1.0
        assert wait_for(lambda: len(peer.heartbeats) >= 1)
        beat = peer.heartbeats[0]
        assert (beat["type"], beat["autopilot"]) == (18, 8)  # onboard controller, not an autopilot


def test_silent_autopilot_times_out() -> None:
    with make_peer() as peer:
        peer.silent = True
        vehicle = make_vehicle(peer, heartbeat_timeout_s=0.3)
        start = time.monotonic()
        with pytest.raises(VehicleTimeoutError, match="no autopilot HEARTBEAT"):
            vehicle.reset()
        assert time.monotonic() - start < 2.0
        vehicle.close()


def _has_every_message(t: Any) -> bool:
    """Position (LOCAL_POSITION_NED), relative altitude (GLOBAL_POSITION_INT) and battery (SYS_STATUS) all in."""
    return t.position_m is not None and math.isfinite(t.battery_pct) and abs(t.height_m - 2.5) < 1e-6


@pytest.mark.parametrize(("autopilot", "mode"), [("px4", "POSCTL"), ("ardupilot", "LOITER")])
def test_telemetry_parsed_exactly(autopilot: str, mode: str) -> None:
    with make_peer(autopilot=autopilot, attitude_rad=(0.1, -0.2, math.pi / 2), position_ned_m=(1.0, 2.0, -3.0),
                   velocity_ned_mps=(0.5, 0.25, -0.1), relative_alt_m=2.5, battery_pct=76) as peer:
        with make_vehicle(peer) as vehicle:
            vehicle.reset()
            # Every message type must have arrived (a loaded machine reads them one by one); a parser that
            # got a field wrong never reaches the peer's values, and the assertions below then fail.
            assert wait_for(lambda: _has_every_message(vehicle.step(Command.hover()).observation.telemetry), 5.0)
            t = vehicle.step(Command.hover()).observation.telemetry
    assert (t.roll_deg, t.pitch_deg, t.yaw_deg) == pytest.approx((math.degrees(0.1), math.degrees(-0.2), 90.0))
    assert t.position_m == pytest.approx((1.0, 2.0, 3.0))
    assert t.height_m == pytest.approx(2.5)
    # Yaw 90 degrees: the nose points east, so east velocity is forward and north is to the left.
    assert (t.forward_mps, t.lateral_mps, t.vertical_mps) == pytest.approx((0.25, -0.5, 0.1), abs=1e-6)
    assert t.battery_pct == 76.0
    assert t.armed is False and t.flying is False and t.mode == mode


# ------------------------------------------------------------------ setpoints


def test_armed_px4_sets_offboard_arms_and_streams_exact_setpoints(peer: MavlinkPeer) -> None:
    with make_vehicle(peer, arm=True) as vehicle:
        obs = vehicle.reset()
        assert obs.telemetry.armed is True and obs.info["streaming"]
        assert peer.mode == "OFFBOARD" and peer.armed
        mode_cmd, arm_cmd = peer.commands_named(MAV_CMD_DO_SET_MODE)[0], peer.commands_named(MAV_CMD_COMPONENT_ARM_DISARM)[0]
        assert (mode_cmd["param1"], mode_cmd["param2"]) == (1.0, 6.0) and arm_cmd["param1"] == 1.0
        # PX4 needs a setpoint stream before it accepts OFFBOARD.
        assert peer.setpoints and peer.setpoints[0].received_s < mode_cmd.received_s
        vehicle.step(FORWARD)
        assert wait_for(lambda: peer.setpoints[-1]["vx"] == 0.5)
        sp = peer.setpoints[-1]
    assert (sp["coordinate_frame"], sp["type_mask"]) == (MAV_FRAME_BODY_OFFSET_NED, 1479)
    assert (sp["target_system"], sp["target_component"]) == (1, 1)
    assert (sp["vx"], sp["vy"], sp["vz"], sp["yaw_rate"]) == pytest.approx((0.5, -0.25, -0.1, math.radians(30.0)))
    assert (sp["x"], sp["y"], sp["z"], sp["afx"], sp["afy"], sp["afz"], sp["yaw"]) == (0.0,) * 7


def test_body_ned_frame_option(peer: MavlinkPeer) -> None:
    with make_vehicle(peer, arm=True, body_frame="body_ned") as vehicle:
        vehicle.reset()
        assert wait_for(lambda: len(peer.setpoints) > 0)
        assert peer.setpoints[-1]["coordinate_frame"] == MAV_FRAME_BODY_NED


def test_stream_rate_is_at_least_10_hz(peer: MavlinkPeer) -> None:
    with make_vehicle(peer, arm=True, setpoint_rate_hz=20.0) as vehicle:
        vehicle.reset()
        start = time.monotonic()
        while time.monotonic() - start < 1.3:
            vehicle.step(FORWARD)
            time.sleep(0.1)  # slower than the stream: the thread repeats the latest setpoint
        times = peer.setpoint_times()
    window = [t for t in times if start + 0.2 <= t < start + 1.2]
    assert 10 <= len(window) <= 30, len(window)


def test_streaming_stops_on_close_and_lands(peer: MavlinkPeer) -> None:
    vehicle = make_vehicle(peer, arm=True, takeoff_altitude_m=0.3, takeoff_speed_mps=2.0)
    vehicle.reset()
    vehicle.step(FORWARD)
    assert wait_for(lambda: len(peer.setpoints) > 3)
    vehicle.close()
    closed_s = time.monotonic()
    time.sleep(0.3)
    assert max(peer.setpoint_times()) <= closed_s + 0.1
    assert len(peer.commands_named(MAV_CMD_NAV_LAND)) == 1


def test_stale_commands_stop_the_stream_and_a_new_one_resumes(peer: MavlinkPeer) -> None:
    with make_vehicle(peer, arm=True, command_timeout_s=0.3) as vehicle:
        vehicle.reset()
        vehicle.step(FORWARD)
        last_command_s = time.monotonic()
        time.sleep(0.7)
        assert max(peer.setpoint_times()) <= last_command_s + 0.3 + 0.1
        assert not vehicle.streaming
        count = len(peer.setpoints)
        obs = vehicle.step(Command.hover()).observation
        assert obs.info["streaming"] and not obs.info["stale"]
        assert wait_for(lambda: len(peer.setpoints) > count)
        assert peer.setpoints[-1]["vx"] == 0.0


def test_unarmed_sends_no_setpoints_and_no_commands(peer: MavlinkPeer) -> None:
    with make_vehicle(peer, takeoff_altitude_m=1.0) as vehicle:
        vehicle.reset()
        for command in (FORWARD, Command(vertical_mps=1.0, label=CommandLabel.UP), Command.hover()):
            assert vehicle.step(command).observation.info["streaming"] is False
        assert vehicle.step(Command(label=CommandLabel.STOP)).terminated
        assert vehicle.step(Command.land()).terminated
        time.sleep(0.2)
    assert peer.setpoints == [] and peer.commands == []
    assert not peer.armed and len(peer.heartbeats) >= 1  # it did talk: heartbeats only


def test_land_label_stops_the_stream_for_the_episode(peer: MavlinkPeer) -> None:
    with make_vehicle(peer, arm=True) as vehicle:
        vehicle.reset()
        vehicle.step(FORWARD)
        result = vehicle.step(Command.land())
        assert result.terminated
        landed_s = time.monotonic()
        vehicle.step(FORWARD)  # ignored until the next reset
        time.sleep(0.3)
        assert max(peer.setpoint_times()) <= landed_s + 0.1
        assert peer.mode == "LAND"  # pymavlink's name for PX4 AUTO.LAND
    assert len(peer.commands_named(MAV_CMD_NAV_LAND)) == 1  # close does not land twice


def test_stop_kill_force_disarms(peer: MavlinkPeer) -> None:
    with make_vehicle(peer, arm=True, stop_action="kill") as vehicle:
        vehicle.reset()
        assert vehicle.step(Command(label=CommandLabel.STOP)).terminated
    kill = peer.commands_named(MAV_CMD_COMPONENT_ARM_DISARM)[-1]
    assert (kill["param1"], kill["param2"]) == (0.0, 21196.0) and not peer.armed


def test_ardupilot_guided_takeoff() -> None:
    with make_peer(autopilot="ardupilot") as peer:
        with make_vehicle(peer, arm=True, takeoff_altitude_m=1.0) as vehicle:
            obs = vehicle.reset()
            assert obs.telemetry.height_m >= 0.9
            assert peer.mode == "GUIDED"
            assert peer.commands_named(MAV_CMD_DO_SET_MODE)[0]["param2"] == 4.0
            assert peer.commands_named(MAV_CMD_NAV_TAKEOFF)[0]["param7"] == pytest.approx(1.0)
            # No setpoint interrupted the climb.
            first_sp = min(peer.setpoint_times(), default=math.inf)
            assert first_sp >= peer.commands_named(MAV_CMD_NAV_TAKEOFF)[0].received_s


def test_px4_offboard_takeoff_climbs_with_velocity() -> None:
    with make_peer(autopilot="px4") as peer:
        with make_vehicle(peer, arm=True, takeoff_altitude_m=0.5, takeoff_speed_mps=2.0) as vehicle:
            assert vehicle.reset().telemetry.height_m >= 0.45
            assert any(sp["vz"] == pytest.approx(-2.0) for sp in peer.setpoints)
            assert wait_for(lambda: peer.setpoints[-1]["vz"] == 0.0)  # then it holds


def test_refused_and_unanswered_commands() -> None:
    with make_peer(deny=(MAV_CMD_COMPONENT_ARM_DISARM,)) as peer:
        vehicle = make_vehicle(peer, arm=True)
        with pytest.raises(VehicleError, match="refused MAV_CMD_COMPONENT_ARM_DISARM: MAV_RESULT_DENIED"):
            vehicle.reset()
        vehicle.close()
        assert not peer.armed
    with make_peer(ack=False) as peer:
        vehicle = make_vehicle(peer, arm=True, ack_timeout_s=0.1, ack_retries=1)
        with pytest.raises(VehicleTimeoutError, match="no COMMAND_ACK for MAV_CMD_DO_SET_MODE after 2 attempts"):
            vehicle.reset()
        vehicle.close()
        assert len(peer.commands_named(MAV_CMD_DO_SET_MODE)) == 2


def test_link_loss_raises_in_step(peer: MavlinkPeer) -> None:
    with make_vehicle(peer, link_timeout_s=0.3) as vehicle:
        vehicle.reset()
        peer.silent = True
        time.sleep(0.45)
        with pytest.raises(VehicleTimeoutError, match="no autopilot HEARTBEAT for"):
            vehicle.step(Command.hover())


# ------------------------------------------------------------------ obstacle distances


def test_publish_obstacle_distance_fields(peer: MavlinkPeer) -> None:
    vehicle = make_vehicle(peer)
    with pytest.raises(VehicleError, match="not connected"):
        vehicle.publish_obstacle_distance([100.0], 5.0)
    with vehicle:
        vehicle.reset()
        vehicle.publish_obstacle_distance([100, math.inf, math.nan, 5, 2000], 5.0, angle_offset_deg=-40.0,
                                          min_distance_cm=20, max_distance_cm=1000)
        assert wait_for(lambda: len(peer.obstacle_distances) == 1)
    msg = peer.obstacle_distances[0]
    assert list(msg["distances"][:5]) == [100, 1001, 65535, 20, 1000] and len(msg["distances"]) == 72
    assert set(msg["distances"][5:]) == {65535}
    assert (msg["increment"], msg["increment_f"], msg["angle_offset"]) == (5, 5.0, -40.0)
    assert (msg["min_distance"], msg["max_distance"], msg["frame"], msg["sensor_type"]) == (20, 1000, MAV_FRAME_BODY_FRD, 4)


# ------------------------------------------------------------------ conformance


def _one_peer_each(stack: contextlib.ExitStack, make: Callable[[MavlinkPeer], MavlinkVehicle]) -> Callable[[], MavlinkVehicle]:
    """A vehicle factory that gives every adapter an autopilot of its own, as on a real link (check_vehicle
    builds several; a second adapter on one peer, after the first closed, missed its heartbeats in CI)."""
    return lambda: make(stack.enter_context(make_peer()))


def test_check_vehicle_unarmed() -> None:
    with contextlib.ExitStack() as stack:
        check_vehicle(_one_peer_each(stack, make_vehicle), steps=3, needs_frames=False)


def test_check_vehicle_armed() -> None:
    with contextlib.ExitStack() as stack:
        check_vehicle(_one_peer_each(stack, lambda peer: make_vehicle(peer, arm=True)), steps=3, needs_frames=False)


def test_check_vehicle_with_a_frame_source() -> None:
    frames = [Frame(textured_image(16, 16, seed=i), i / 30.0, i) for i in range(20)]
    with contextlib.ExitStack() as stack:
        check_vehicle(_one_peer_each(stack, lambda peer: MavlinkVehicle(connection=peer.connection_string,
                                                                        heartbeat_timeout_s=5.0, source=frames)),
                      steps=3)
