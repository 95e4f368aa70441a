"""``fly --goal``: the goal bearing from the reported position, or by dead reckoning without one."""

from __future__ import annotations

import math

import pytest

from flowavoid.errors import ConfigError
from flowavoid.fly import GoalBearing, fly, goal_bearing_toward
from flowavoid.types import Command, CommandLabel, Telemetry
from sim_fakes import Result


def test_goal_bearing_toward_a_point_in_the_take_off_frame():
    bearing = goal_bearing_toward((10.0, 0.0))
    assert bearing(Telemetry(position_m=(0.0, 0.0, 1.0), yaw_deg=0.0)) == pytest.approx(0.0)
    assert bearing(Telemetry(position_m=(0.0, 0.0, 1.0), yaw_deg=90.0)) == pytest.approx(-90.0)  # goal on the left
    assert bearing(Telemetry(position_m=(10.0, -5.0, 1.0), yaw_deg=0.0)) == pytest.approx(90.0)  # goal on the right
    assert bearing(Telemetry(position_m=(20.0, 0.0, 1.0), yaw_deg=10.0)) == pytest.approx(170.0)
    assert bearing.source == "position"
    with pytest.raises(ConfigError):
        goal_bearing_toward((float("nan"), 0.0))


def test_without_a_position_and_without_a_velocity_there_is_no_bearing():
    bearing = goal_bearing_toward((10.0, 0.0))
    assert bearing(Telemetry(yaw_deg=0.0)) is None  # no position, no velocity, no timestamp
    assert bearing(Telemetry(timestamp_s=0.0, yaw_deg=0.0, forward_mps=float("nan"), lateral_mps=0.0)) is None
    assert bearing.source is None


def test_dead_reckoning_of_the_reported_velocity_gives_the_bearing():
    bearing = GoalBearing((10.0, 0.0))
    # 0.5 m/s to the right for 4 s (yaw 0): 2 m right of the line, 10 m short of the goal.
    for i in range(41):
        b = bearing(Telemetry(timestamp_s=0.1 * i, yaw_deg=0.0, forward_mps=0.0, lateral_mps=0.5))
    assert bearing.source == "dead reckoning"
    assert b == pytest.approx(-math.degrees(math.atan2(2.0, 10.0)), abs=1e-6)  # the goal is to the left
    bearing.reset()
    assert bearing(Telemetry(timestamp_s=9.0, yaw_deg=0.0, forward_mps=0.0, lateral_mps=0.0)) == pytest.approx(0.0)


def test_dead_reckoning_takes_the_first_yaw_as_the_take_off_heading():
    """A Tello's yaw counts from where it was switched on: 'forward at take-off' is its first yaw."""
    bearing = GoalBearing((10.0, 0.0))
    for i in range(21):  # 1 m/s forward for 2 s, nose at 90 degrees since power-on
        b = bearing(Telemetry(timestamp_s=0.1 * i, yaw_deg=90.0, forward_mps=1.0, lateral_mps=0.0))
    assert b == pytest.approx(0.0, abs=1e-9)
    assert bearing(Telemetry(timestamp_s=2.1, yaw_deg=120.0, forward_mps=0.0, lateral_mps=0.0)) == pytest.approx(-30.0)


class _GoalKeeper:
    """Forward at 1 m/s, steering toward the goal bearing it is given; keeps every bearing and
    the true one (from the simulator's state, which the pipeline never sees)."""

    config = None

    def __init__(self, env, goal_m) -> None:
        self.env, self.goal_m = env, goal_m
        self.bearings: list[tuple[float | None, float]] = []

    def reset(self) -> None:
        self.bearings = []

    def process(self, frame, telemetry=None, *, rotation=None, goal_bearing_deg=None):
        from flowavoid.sim.env import telemetry_position
        from flowavoid.sim.navigation import bearing_deg

        if telemetry is None:  # the warm-up's frames, before take-off
            return Result(Command.hover())
        state = self.env.state
        true = bearing_deg(telemetry_position(state.position_m)[:2], state.yaw_deg, self.goal_m)
        self.bearings.append((goal_bearing_deg, true))
        yaw = 0.0 if goal_bearing_deg is None else 1.5 * goal_bearing_deg
        return Result(Command(forward_mps=1.0, yaw_rate_dps=yaw, label=CommandLabel.FORWARD, reason="goal"))


def test_fly_sim_under_tello_sensors_steers_by_dead_reckoning():
    """No position under the tello profile, velocity in whole dm/s and 100 ms old: the dead-reckoned
    bearing of a goal ahead and a little to the right stays within a few degrees of the true one
    while the drone turns toward it."""
    from flowavoid.avoidance.supervisor import SafetySupervisor
    from flowavoid.vehicles.base import VEHICLES

    env = VEHICLES.create("sim", scenario="open", width=96, height=72, fps=15, max_time_s=3.0, flow_truth=False,
                          sensors="tello")
    pilot = _GoalKeeper(env, (30.0, 6.0))
    goal = goal_bearing_toward((30.0, 6.0))
    telemetry = []
    fly(env, pilot, SafetySupervisor(geofence_radius_m=None), goal_bearing_deg=goal, control_rate_hz=None,
        handle_signals=False, max_time_s=60, on_step=lambda s: telemetry.append(s.step.observation.telemetry))
    assert all(t.position_m is None for t in telemetry)  # the tello profile reports no position
    assert goal.source == "dead reckoning" and len(pilot.bearings) >= 20
    assert pilot.bearings[0][0] == pytest.approx(math.degrees(math.atan2(6.0, 30.0)), abs=1.0)
    assert all(b is not None and abs(b - true) < 3.0 for b, true in pilot.bearings)
    assert abs(pilot.bearings[-1][1]) < 0.5 * abs(pilot.bearings[0][1])  # it turned toward the goal
    assert goal.nav.position_m[0] > 1.0  # it integrated the flight forward
