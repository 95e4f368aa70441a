"""Sensor and link models: ideal is exact, tello degrades what the drone reports; truth stays behind a door."""

from __future__ import annotations

import math

import numpy as np
import pytest

# pybullet is a dependency, not an extra: a missing one is an error here, not a skip.
import pybullet  # noqa: F401

from flowavoid.errors import ConfigError
from flowavoid.sim.closed_loop import run_episode
from flowavoid.sim.env import SimEnv, telemetry_position
from flowavoid.sim.navigation import DeadReckoning
from flowavoid.sim.sensors import SENSOR_PROFILES, H264Link, SensorSettings, sensor_settings
from flowavoid.types import Command, CommandLabel, Frame, Telemetry

from sim_fakes import Spy

SMALL = {"width": 96, "height": 72}


def _fly(env: SimEnv, command: Command, steps: int) -> list:
    out = [env.reset(seed=1000)]
    for _ in range(steps):
        out.append(env.step(command).observation)
    return out


def test_profiles_and_errors():
    assert set(SENSOR_PROFILES) >= {"ideal", "tello"}
    assert sensor_settings("ideal") == SensorSettings()
    tello = sensor_settings("tello")
    assert not tello.position and tello.velocity_step_mps == pytest.approx(0.1) and tello.latency_s > 0
    assert sensor_settings("tello", {"latency_s": 0.3}).latency_s == 0.3
    with pytest.raises(ConfigError, match="ideal"):
        sensor_settings("gopro")
    with pytest.raises(ConfigError):
        SimEnv(sensors="gopro")


def test_ideal_sensors_report_the_exact_state_and_every_frame():
    forward = Command(forward_mps=1.2, yaw_rate_dps=15.0, label=CommandLabel.FORWARD)
    with SimEnv(scenario="pole", **SMALL) as env:
        env.reset(seed=1000)
        for _ in range(6):
            obs = env.step(forward).observation
            state = env.state
            tel = obs.telemetry
            assert obs.frame.index == env.truth().index and obs.frame_age_s == 0.0
            assert tel.forward_mps == pytest.approx(state.velocity_body_mps[0], abs=1e-12)
            assert tel.position_m == pytest.approx(telemetry_position(state.position_m), abs=1e-12)
            assert tel.yaw_deg == pytest.approx(state.yaw_deg, abs=1e-12)


def test_tello_telemetry_is_coarse_delayed_and_has_no_position():
    forward = Command(forward_mps=1.23, label=CommandLabel.FORWARD)
    with SimEnv(scenario="open", sensors="tello", **SMALL) as env:
        observations = _fly(env, forward, 20)
        for obs in observations:
            tel = obs.telemetry
            assert tel.position_m is None
            assert tel.forward_mps / 0.1 == pytest.approx(round(tel.forward_mps / 0.1), abs=1e-9)
            assert tel.yaw_deg == round(tel.yaw_deg)
        # 100 ms old: the report lags the true speed while accelerating.
        assert observations[3].telemetry.forward_mps < env.state.velocity_body_mps[0]
        later = observations[4:]  # once the first frame after take-off has come through the link
        assert min(o.frame_age_s for o in later) >= 0.15 - 1e-9  # the latency
        assert all(o.frame.timestamp_s <= o.telemetry.timestamp_s - 0.15 + 1e-9 for o in later)


def test_latency_delivers_the_frame_captured_that_long_ago():
    settings = {"latency_s": 0.2}
    with SimEnv(scenario="open", sensors="ideal", sensor_settings=settings, fps=10.0, **SMALL) as env:
        obs = _fly(env, Command.hover(), 8)
    indices = [o.frame.index for o in obs]
    assert indices == [0, 0, 0, 1, 2, 3, 4, 5, 6]  # 2 steps of 0.1 s behind, the first frame at once
    assert obs[-1].frame_age_s == pytest.approx(0.2)


def test_frames_stamped_on_arrival_carry_the_arrival_time_and_age():
    settings = {"latency_s": 0.2, "latency_jitter_s": 0.05}
    ages = {}
    for stamps in ("capture", "arrival"):
        with SimEnv(scenario="open", sensors="ideal", sensor_settings={**settings, "frame_timestamps": stamps},
                    fps=10.0, **SMALL) as env:
            obs = _fly(env, Command.hover(), 30)
        later = [o for o in obs[5:] if o.frame.index > 0]
        if stamps == "capture":
            assert all(o.frame.timestamp_s == pytest.approx(o.frame.index * 0.1) for o in later)
            captured = {o.frame.index: o for o in later}
        else:  # the same frames (the draws do not depend on the stamps), later by the latency and its jitter
            for o in later:
                late = o.frame.timestamp_s - o.frame.index * 0.1
                assert 0.2 - 1e-9 <= late <= 0.2 + 0.05 * 5 and o.frame.index in captured
            assert len({round(o.frame.timestamp_s - o.frame.index * 0.1, 6) for o in later}) > 3  # jitter shows
        ages[stamps] = [o.frame_age_s for o in later]
    # The age a receiver can know from arrival stamps is the time since the frame arrived: shorter.
    assert all(a <= c + 1e-9 for a, c in zip(ages["arrival"], ages["capture"]))
    assert max(ages["arrival"]) < 0.1 + 1e-9 < min(ages["capture"])


def test_dropped_frames_never_arrive_and_the_gyro_spans_the_gap():
    with SimEnv(scenario="open", sensor_settings={"frame_drop_prob": 0.4}, **SMALL) as env:
        obs = _fly(env, Command(yaw_rate_dps=30.0, label=CommandLabel.RIGHT), 40)
        dropped = env.sensors.frames_dropped
    new = [o for prev, o in zip(obs, obs[1:]) if o.frame.index != prev.frame.index]
    assert 8 <= dropped <= 24 and len(new) == 40 - dropped
    for prev, o in zip(new, new[1:]):
        gap = o.frame.index - prev.frame.index
        rot = o.info["rotation_since_previous"]
        turned = math.degrees(math.atan2(rot[0, 2], rot[0, 0]))
        # the whole turn between the two frames the pipeline got, not just the last step's
        assert abs(turned) == pytest.approx(abs(o.telemetry.yaw_deg - prev.telemetry.yaw_deg), abs=1e-6)
        assert gap >= 1


def test_gyro_bias_and_noise_make_the_rotation_inexact():
    with SimEnv(scenario="open", sensor_settings={"gyro_bias_dps": 2.0}, **SMALL) as env:
        obs = _fly(env, Command.hover(), 10)
    angles = [math.degrees(math.acos(np.clip((np.trace(o.info["rotation_since_previous"]) - 1) / 2, -1, 1)))
              for o in obs[1:]]
    # hovering, the true rotation is zero: what is left is the bias, the same every frame
    assert min(angles) > 0.001 and np.ptp(angles) < 1e-6


def test_h264_link_is_lossy_but_close():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:72, 0:96]
    image = np.stack([(xx * 2) % 256, (yy * 3) % 256, ((xx + yy) * 2) % 256], -1).astype(np.uint8)
    image = np.clip(image + rng.normal(0, 8, image.shape), 0, 255).astype(np.uint8)
    link = H264Link(96, 72, 15.0, bitrate_kbps=60.0)
    out = None
    for _ in range(5):
        out = link.transmit(image)
    assert out is not None and out.shape == image.shape and out.dtype == np.uint8
    mse = float(np.mean((out.astype(np.float64) - image) ** 2))
    psnr = 10 * math.log10(255 ** 2 / mse)
    assert 18.0 < psnr < 50.0  # compressed, not a copy and not garbage
    odd = H264Link(95, 71, 15.0, bitrate_kbps=60.0).transmit(image[:71, :95])
    assert odd is not None and odd.shape == (71, 95, 3)


def test_motion_blur_smears_along_the_rotation():
    def sharpness(exposure_s: float) -> float:
        with SimEnv(scenario="forest", sensor_settings={"exposure_s": exposure_s}, velocity_tau_s=0.0,
                    yaw_tau_s=0.0, **SMALL) as env:
            env.reset(seed=1000)
            image = env.step(Command(yaw_rate_dps=90.0, label=CommandLabel.RIGHT)).observation.frame.image
        return float(np.abs(np.diff(image.astype(np.float64), axis=1)).mean())

    assert sharpness(0.04) < 0.8 * sharpness(0.0)


def test_tello_readings_are_deterministic_per_seed():
    forward = Command(forward_mps=1.0, yaw_rate_dps=10.0, label=CommandLabel.FORWARD)
    runs = []
    for _ in range(2):
        with SimEnv(scenario="park", sensors="tello", **SMALL) as env:
            runs.append([(o.frame.index, o.frame.image.copy(), o.telemetry.forward_mps) for o in _fly(env, forward, 8)])
    for a, b in zip(*runs):
        assert a[0] == b[0] and np.array_equal(a[1], b[1]) and a[2] == b[2]


def test_dead_reckoning_follows_the_reported_velocity():
    nav = DeadReckoning()
    for i in range(11):  # 1 m/s to the right of a drone heading 90 degrees (east): it moves south (-x)
        nav.update(Telemetry(timestamp_s=i * 0.1, yaw_deg=90.0, forward_mps=0.0, lateral_mps=1.0))
    assert nav.position_m == pytest.approx([-1.0, 0.0], abs=1e-9) and not nav.measured
    nav.update(Telemetry(timestamp_s=2.0, position_m=(3.0, 4.0, 1.5), yaw_deg=0.0))
    assert nav.position_m == pytest.approx([3.0, 4.0]) and nav.measured


def test_tello_closed_loop_steers_by_dead_reckoning():
    spy = Spy()
    r = run_episode("open", 1000, spy, max_time_s=6.0, sensors="tello",
                    env_settings={**SMALL, "scenario_settings": {"course_length_m": 5.0}})
    assert r.sensors == "tello" and r.success and r.frames_delivered < r.steps + 1
    assert all(tel.position_m is None for _f, tel, _r, _b in spy.calls)
    assert all(b is not None and abs(b) < 10.0 for _f, _t, _r, b in spy.calls)


_TRUTH_TYPES = ("FrameTruth", "FlowTruth", "SimEnv", "Scene", "SceneSpec", "DroneState", "SensorModel")


def _reachable(obj: object, depth: int = 0, seen: set | None = None) -> list[str]:
    """Names of the types reachable from ``obj`` through attributes, mappings and sequences."""
    seen = set() if seen is None else seen
    if id(obj) in seen or depth > 5 or obj is None or isinstance(obj, (str, bytes, int, float, bool)):
        return []
    seen.add(id(obj))
    found = [type(obj).__name__]
    if isinstance(obj, np.ndarray):
        return found
    children: list = []
    if isinstance(obj, dict):
        children = list(obj.values())
    elif isinstance(obj, (list, tuple, set)):
        children = list(obj)
    elif hasattr(obj, "__dict__"):
        children = list(vars(obj).values())
    elif hasattr(obj, "__slots__"):
        children = [getattr(obj, s, None) for s in obj.__slots__]
    for child in children:
        found += _reachable(child, depth + 1, seen)
    return found


@pytest.mark.parametrize("sensors", ["ideal", "tello"])
def test_a_pipeline_run_cannot_reach_the_truth(sensors):
    spy = Spy()
    run_episode("park", 1000, spy, max_time_s=1.0, sensors=sensors, env_settings=SMALL)
    assert spy.calls
    reachable = set()
    for call in spy.calls:
        reachable |= set(_reachable(call))
        frame, telemetry, rotation, bearing = call
        assert isinstance(frame, Frame) and isinstance(telemetry, Telemetry)
        assert rotation.shape == (3, 3) and isinstance(bearing, float)
    assert reachable.isdisjoint(_TRUTH_TYPES), reachable & set(_TRUTH_TYPES)
    # and the observation the loop reads holds nothing but sensor data and the mission
    with SimEnv(scenario="park", sensors=sensors, **SMALL) as env:
        obs = env.reset(seed=1000)
        assert set(obs.info) == {"rotation_since_previous", "goal_m", "time_s", "scenario", "seed"}
        assert set(_reachable(obs)).isdisjoint(_TRUTH_TYPES)
