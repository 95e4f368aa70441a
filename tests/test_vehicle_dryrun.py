"""The dry-run vehicle: command log, kinematics with exact answers, frames from a source."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from flowavoid.errors import ConfigError, EnvironmentStateError, ShapeError
from flowavoid.frames.base import FrameSource
from flowavoid.testing import textured_image
from flowavoid.types import Command, CommandLabel, Frame
from flowavoid.vehicles import VEHICLES
from flowavoid.vehicles.checker import check_vehicle
from flowavoid.vehicles.dryrun import DryRunVehicle


class _TinySource(FrameSource):
    """``n`` textured 32x24 frames, each shifted one pixel further (restartable)."""

    def __init__(self, n: int = 4) -> None:
        super().__init__()
        self.n = n
        self.base = textured_image(24, 32, seed=3)

    def _frames(self) -> Iterator[tuple[int, float, np.ndarray, str]]:
        for i in range(self.n):
            yield i, i / 30.0, np.roll(self.base, i, axis=1), "bgr"


def test_registered_and_not_real() -> None:
    vehicle = VEHICLES.create("dryrun")
    assert isinstance(vehicle, DryRunVehicle)
    assert DryRunVehicle.real is False
    assert VEHICLES.resolve("dry-run") == "dryrun"


def test_conformance_without_frames() -> None:
    check_vehicle(DryRunVehicle, needs_frames=False)


def test_conformance_with_a_source() -> None:
    check_vehicle(lambda: DryRunVehicle(source=_TinySource(10)), check_determinism=True)


def test_observation_without_source_has_no_frame() -> None:
    with DryRunVehicle() as vehicle:
        obs = vehicle.reset(seed=0)
        assert obs.frame is None and math.isinf(obs.frame_age_s)
        assert obs.telemetry.height_m == pytest.approx(1.0)
        assert obs.telemetry.flying is True and obs.telemetry.mode == "dryrun"


def test_commands_are_logged_in_order_and_cleared_on_reset() -> None:
    commands = [Command(forward_mps=0.5, label=CommandLabel.FORWARD, reason="clear"),
                Command(lateral_mps=-0.3, label=CommandLabel.LEFT), Command.hover("wait")]
    with DryRunVehicle() as vehicle:
        vehicle.reset()
        for c in commands:
            vehicle.step(c)
        assert vehicle.commands == commands
        vehicle.reset()
        assert vehicle.commands == []


def test_forward_integration_exact() -> None:
    with DryRunVehicle(dt_s=0.1) as vehicle:
        vehicle.reset()
        for _ in range(10):
            result = vehicle.step(Command(forward_mps=1.0, label=CommandLabel.FORWARD))
        t = result.observation.telemetry
        assert t.position_m == pytest.approx((1.0, 0.0, 1.0), abs=1e-9)
        assert (t.forward_mps, t.lateral_mps, t.vertical_mps) == (1.0, 0.0, 0.0)
        assert t.timestamp_s == pytest.approx(1.0)


def test_yaw_then_forward_moves_right_in_world() -> None:
    """Clockwise yaw of 90 degrees points the nose along +y (right of the start heading)."""
    with DryRunVehicle(dt_s=0.5) as vehicle:
        vehicle.reset()
        vehicle.step(Command(yaw_rate_dps=90.0, label=CommandLabel.RIGHT))
        vehicle.step(Command(yaw_rate_dps=90.0, label=CommandLabel.RIGHT))
        result = vehicle.step(Command(forward_mps=2.0, label=CommandLabel.FORWARD))
        t = result.observation.telemetry
        assert t.yaw_deg == pytest.approx(90.0)
        x, y, _ = t.position_m
        assert (x, y) == pytest.approx((0.0, 1.0), abs=1e-9)


def test_lateral_and_vertical_with_floor() -> None:
    with DryRunVehicle(dt_s=0.25, takeoff_height_m=0.5) as vehicle:
        vehicle.reset()
        t = vehicle.step(Command(lateral_mps=0.4, label=CommandLabel.RIGHT)).observation.telemetry
        assert t.position_m == pytest.approx((0.0, 0.1, 0.5))
        for _ in range(10):
            t = vehicle.step(Command(vertical_mps=-1.0, label=CommandLabel.DOWN)).observation.telemetry
        assert t.height_m == 0.0 and t.vertical_mps == 0.0


def test_land_descends_then_terminates() -> None:
    with DryRunVehicle(dt_s=0.5, takeoff_height_m=1.0, land_speed_mps=1.0) as vehicle:
        vehicle.reset()
        first = vehicle.step(Command.land("done"))
        assert not first.terminated
        assert first.observation.telemetry.height_m == pytest.approx(0.5)
        # Landing continues whatever is asked next, like an autopilot's LAND mode.
        second = vehicle.step(Command(forward_mps=1.0, label=CommandLabel.FORWARD))
        assert second.terminated and second.info["landed"]
        assert second.observation.telemetry.flying is False
        assert second.observation.telemetry.height_m == 0.0


def test_stop_terminates_at_once() -> None:
    with DryRunVehicle() as vehicle:
        vehicle.reset()
        result = vehicle.step(Command(label=CommandLabel.STOP))
        assert result.terminated and not result.truncated
        assert result.observation.telemetry.armed is False


def test_battery_drain_exact() -> None:
    with DryRunVehicle(dt_s=0.5, battery_pct=50.0, battery_drain_pct_per_s=2.0) as vehicle:
        vehicle.reset()
        for _ in range(4):
            t = vehicle.step(Command.hover()).observation.telemetry
        assert t.battery_pct == pytest.approx(46.0)


def test_frames_follow_the_source_then_truncate() -> None:
    source = _TinySource(3)
    with DryRunVehicle(source=source) as vehicle:
        obs = vehicle.reset()
        assert obs.frame is not None and obs.frame.index == 0 and obs.frame_age_s >= 0.0
        indices = [vehicle.step(Command.hover()).observation.frame.index for _ in range(2)]
        assert indices == [1, 2]
        last = vehicle.step(Command.hover())
        assert last.truncated and not last.terminated
        assert last.observation.frame.index == 2  # the newest frame stays
        assert vehicle.reset().frame.index == 0  # a reset replays the source


def test_max_steps_truncates() -> None:
    with DryRunVehicle(max_steps=3) as vehicle:
        vehicle.reset()
        flags = [vehicle.step(Command.hover()).truncated for _ in range(3)]
        assert flags == [False, False, True]


def test_plain_iterable_of_frames_is_accepted_and_checked() -> None:
    frames = [Frame(textured_image(8, 8, seed=i), float(i), i) for i in range(2)]
    with DryRunVehicle(source=frames) as vehicle:
        assert vehicle.reset().frame is frames[0]
    with DryRunVehicle(source=[np.zeros((4, 4, 3), np.uint8)]) as vehicle:
        with pytest.raises(ShapeError, match="expected the source to yield Frames"):
            vehicle.reset()


def test_bad_arguments() -> None:
    with pytest.raises(ShapeError, match="expected source"):
        DryRunVehicle(source=42)
    with pytest.raises(ConfigError, match="dt_s"):
        DryRunVehicle(dt_s=0.0)
    with pytest.raises(ConfigError, match="unknown key"):
        DryRunVehicle(arm=True)


def test_lifecycle_errors_and_keepalive_parity() -> None:
    vehicle = DryRunVehicle()
    with pytest.raises(EnvironmentStateError):
        vehicle.step(Command.hover())
    vehicle.reset()
    assert vehicle.needs_keepalive() is False
    vehicle.keepalive()
    with pytest.raises(TypeError):
        vehicle.step("hover")  # type: ignore[arg-type]
    vehicle.close()
    with pytest.raises(EnvironmentStateError):
        vehicle.reset()
