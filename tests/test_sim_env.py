"""SimEnv: the shared vehicle interface, collisions, goals, time limits, telemetry, settings."""

from __future__ import annotations

import math

import numpy as np
import pytest

# pybullet is a dependency, not an extra: a missing one is an error here, not a skip.
import pybullet  # noqa: E402, F401

from flowavoid.errors import ConfigError, EnvironmentStateError, UnknownNameError  # noqa: E402
from flowavoid.sim.env import SimEnv  # noqa: E402
from flowavoid.sim.truth import FlowTruth, FrameTruth  # noqa: E402
from flowavoid.types import Command, CommandLabel, Frame, Telemetry  # noqa: E402
from flowavoid.vehicles import VEHICLES  # noqa: E402
from flowavoid.vehicles.checker import check_vehicle  # noqa: E402

SMALL = {"width": 160, "height": 120}


def test_sim_env_passes_the_conformance_check_with_determinism():
    check_vehicle(lambda: VEHICLES.create("sim", scenario="crossing", **SMALL), check_determinism=True)


def test_registered_as_vehicle_and_rejects_bad_settings():
    assert VEHICLES.get("sim") is SimEnv
    with pytest.raises(UnknownNameError, match="park"):
        SimEnv(scenario="moon")
    with pytest.raises(ConfigError, match="fps"):
        SimEnv(fps=0)
    with pytest.raises(ConfigError, match="widht"):
        SimEnv(widht=320)
    env = SimEnv(scenario="open", **SMALL)
    with pytest.raises(ConfigError, match="seed"):
        env.reset(seed=-3)
    env.close()


def test_observation_carries_frame_and_telemetry_and_truth_is_behind_a_call():
    with SimEnv(scenario="park", **SMALL) as env:
        obs = env.reset(seed=2)
        assert isinstance(obs.frame, Frame) and obs.frame.image.shape == (120, 160, 3)
        assert obs.frame_age_s == 0.0 and obs.frame.index == 0
        assert isinstance(env.truth(), FrameTruth) and env.flow_truth() is None
        assert "truth" not in obs.info and "flow_truth" not in obs.info
        assert obs.info["scenario"] == "park" and obs.info["seed"] == 2
        result = env.step(Command(forward_mps=1.0, yaw_rate_dps=20.0, label=CommandLabel.FORWARD))
        o = result.observation
        assert o.frame.index == 1 and o.frame.timestamp_s == pytest.approx(1 / 15)
        flow = env.flow_truth()
        assert isinstance(flow, FlowTruth) and flow.flow.shape == (120, 160, 2) and flow.flow.dtype == np.float32
        assert (flow.from_index, flow.to_index) == (0, 1)
        tel = o.telemetry
        assert isinstance(tel, Telemetry) and tel.height_m == pytest.approx(1.5, abs=1e-6)
        assert tel.forward_mps > 0 and tel.yaw_deg > 0  # turning right
        assert set(result.info) >= {"collided", "goal_reached", "clearance_m", "progress", "min_clearance_m"}
        assert "truth" not in result.info
        assert 0.0 < result.info["progress"] < 0.05
        # The gyro-like rotation: turning right by the yaw rate integrated over the step.
        rot = o.info["rotation_since_previous"]
        turned = math.degrees(math.atan2(rot[0, 2], rot[0, 0]))
        assert np.allclose(rot @ rot.T, np.eye(3)) and turned == pytest.approx(-tel.yaw_deg, abs=1e-6)


def test_reset_without_seed_counts_up_from_the_setting():
    with SimEnv(scenario="forest", seed=5, **SMALL) as env:
        env.reset()
        assert env.seed == 5
        env.reset()
        assert env.seed == 6
        env.reset(seed=1)
        env.reset()
        assert env.seed == 2


def test_flying_into_a_pole_is_a_collision_that_ends_the_episode():
    with SimEnv(scenario="pole", **SMALL) as env:
        env.reset(seed=0)
        pole_x = env.spec.objects[0].trajectory.pose(0).position[0]
        for _ in range(400):
            result = env.step(Command(forward_mps=1.0, label=CommandLabel.FORWARD))
            if result.terminated or result.truncated:
                break
        assert result.terminated and not result.truncated
        assert result.info["collided"] and result.info["collided_with"] == "pole_0"
        assert not result.info["goal_reached"]
        # Stopped at first contact: the sphere touches the pole's surface (within a sweep step).
        x = result.observation.telemetry.position_m[0]
        assert x == pytest.approx(pole_x - 0.12 - env.kinematics.limits.radius_m, abs=0.05)
        assert result.info["min_clearance_m"] <= 0.0 + 1e-9
        with pytest.raises(EnvironmentStateError, match="pole_0"):
            env.step(Command.hover())


def test_fast_thin_contacts_are_not_missed():
    """At 3 m/s and 5 fps the drone jumps 0.6 m per step, far more than the pole is wide."""
    with SimEnv(scenario="pole", scenario_settings={"radius_m": 0.03}, fps=5.0, velocity_tau_s=0.0, **SMALL) as env:
        env.reset(seed=0)
        for _ in range(20):
            result = env.step(Command(forward_mps=3.0))
            if result.terminated:
                break
        assert result.info["collided"]


def test_descending_into_the_ground_is_a_collision():
    with SimEnv(scenario="open", **SMALL) as env:
        env.reset(seed=0)
        for _ in range(200):
            result = env.step(Command(vertical_mps=-1.0, label=CommandLabel.DOWN))
            if result.terminated:
                break
        assert result.info["collided_with"] == "ground"


def test_hovering_is_safe_makes_no_progress_and_times_out():
    with SimEnv(scenario="pole", max_time_s=2.0, **SMALL) as env:
        env.reset(seed=0)
        steps = 0
        while True:
            result = env.step(Command.hover())
            steps += 1
            if result.terminated or result.truncated:
                break
        assert result.truncated and not result.terminated
        assert steps == 30 and not result.info["collided"]
        assert result.info["progress"] == 0.0
        assert result.info["clearance_m"] > 4.0


def test_reaching_the_goal_terminates_the_episode():
    with SimEnv(scenario="open", scenario_settings={"course_length_m": 4.0}, velocity_tau_s=0.0, **SMALL) as env:
        env.reset(seed=0)
        for _ in range(100):
            result = env.step(Command(forward_mps=2.0))
            if result.terminated:
                break
        assert result.info["goal_reached"] and not result.info["collided"]
        assert result.info["progress"] == 1.0
        assert math.isinf(result.info["clearance_m"])  # nothing in the open field


def test_step_before_reset_and_after_close():
    env = SimEnv(scenario="open", **SMALL)
    with pytest.raises(EnvironmentStateError):
        env.step(Command.hover())
    env.reset(seed=0)
    env.close()
    with pytest.raises(EnvironmentStateError):
        env.step(Command.hover())
    with pytest.raises(EnvironmentStateError):
        env.reset(seed=0)


def test_truth_is_built_on_demand_and_is_the_same_whenever_it_is_asked_for():
    """The truth of a frame is computed when asked (a closed loop never asks): asking every step,
    once at the end, or after close gives the same truth and changes nothing else."""

    def fly(ask_every_step: bool):
        env = SimEnv(scenario="crossing", width=64, height=48, flow_truth=False, max_time_s=2.0)
        env.reset(seed=1000)
        infos, truths = [], []
        for i in range(12):
            r = env.step(Command(forward_mps=1.5, yaw_rate_dps=20.0 * math.sin(i), label=CommandLabel.FORWARD))
            infos.append(r.info)
            if ask_every_step:
                truths.append(env.truth())
        env.close()
        return infos, truths, env.truth()

    infos_a, truths, last_a = fly(True)
    infos_b, _, last_b = fly(False)  # built after close, from the last frame
    assert infos_a == infos_b
    assert last_a is truths[-1]  # asked twice for one frame: built once
    assert last_a.index == last_b.index == 12 and last_a.to_json() == last_b.to_json()
    assert np.array_equal(last_a.depth_m, last_b.depth_m) and np.array_equal(last_a.segmentation, last_b.segmentation)
    assert min(o.distance_m for o in last_b.objects) == pytest.approx(infos_b[-1]["clearance_m"])
