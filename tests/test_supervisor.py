"""Every rule of the safety supervisor, with an injected clock (no wall-clock timing)."""

from __future__ import annotations

import math
import os
import signal
import threading

import numpy as np
import pytest

from flowavoid.avoidance.supervisor import (
    RULES,
    EmergencyStop,
    SafetySupervisor,
    SupervisorState,
    estop_signal_handlers,
)
from flowavoid.errors import ConfigError
from flowavoid.types import Command, CommandLabel, EgoMotion, Telemetry

FWD = Command(forward_mps=0.5, label=CommandLabel.FORWARD, reason="clear")
FLYING = Telemetry(battery_pct=80.0, height_m=1.0, yaw_deg=0.0, position_m=(0.0, 0.0, 1.0), flying=True)


def sup(**overrides) -> SafetySupervisor:
    s = SafetySupervisor(overrides)
    s.reset()
    return s


def test_fresh_video_passes_the_planner_command_unchanged():
    s = sup()
    out = s.update(FWD, now_s=0.0, frame_age_s=0.05, telemetry=FLYING, ego=EgoMotion.identity())
    assert out.command == FWD
    assert out.interventions == ()
    assert out.state is SupervisorState.NOMINAL
    assert out.to_json() == {"state": "NOMINAL", "rule": None, "reason": None, "original": FWD.to_json(),
                             "interventions": []}


def test_waiting_for_the_first_command_hovers():
    out = sup().update(None, now_s=0.0, frame_age_s=0.0, telemetry=FLYING)
    assert out.command.label is CommandLabel.HOVER
    assert out.rules == ("waiting",)


def test_no_new_command_holds_the_last_one_while_the_video_is_fresh():
    s = sup()
    s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=FLYING)
    out = s.update(None, now_s=0.02, frame_age_s=0.2, telemetry=FLYING)
    assert out.command == FWD
    assert out.original == FWD


def test_stale_video_hovers_then_lands_and_stays_landed():
    s = sup(max_frame_age_s=0.5, land_after_stale_s=2.0)
    s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=FLYING)
    hover = s.update(None, now_s=0.6, frame_age_s=0.6, telemetry=FLYING)
    assert hover.command.label is CommandLabel.HOVER
    assert hover.rules == ("stale_video",)
    assert hover.state is SupervisorState.HOVER
    j = hover.to_json()
    assert j["rule"] == "stale_video" and "0.60 s old" in j["reason"] and j["original"] == FWD.to_json()
    still = s.update(None, now_s=2.4, frame_age_s=2.4, telemetry=FLYING)
    assert still.command.label is CommandLabel.HOVER
    land = s.update(None, now_s=2.5, frame_age_s=2.5, telemetry=FLYING)
    assert land.command.label is CommandLabel.LAND
    assert land.rules == ("stale_video",)
    assert land.state is SupervisorState.LANDING
    # the video comes back: the landing is latched
    back = s.update(FWD, now_s=2.6, frame_age_s=0.0, telemetry=FLYING)
    assert back.command.label is CommandLabel.LAND
    assert back.rules == ("landing",)


def test_missing_video_counts_stale_time_on_the_clock():
    s = sup(land_after_stale_s=1.0)
    first = s.update(FWD, now_s=10.0, frame_age_s=math.inf, telemetry=FLYING)
    assert first.command.label is CommandLabel.HOVER and "no video" in first.command.reason
    assert s.update(None, now_s=10.9, frame_age_s=math.inf).command.label is CommandLabel.HOVER
    assert s.update(None, now_s=11.0, frame_age_s=math.inf).command.label is CommandLabel.LAND


def test_stale_recovers_before_the_landing_deadline():
    s = sup(land_after_stale_s=2.0)
    s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=FLYING)
    assert s.update(None, now_s=1.0, frame_age_s=1.0).command.label is CommandLabel.HOVER
    assert s.update(FWD, now_s=1.1, frame_age_s=0.01, telemetry=FLYING).command == FWD


def test_never_motion_on_stale_video_random_sequences():
    rng = np.random.default_rng(0)
    s = sup(max_frame_age_s=0.5, land_after_stale_s=5.0)
    now = 0.0
    for _ in range(2000):
        now += float(rng.uniform(0.0, 0.1))
        age = float(rng.choice([rng.uniform(0, 0.45), rng.uniform(0.45, 0.55), rng.uniform(0.5, 3.0), math.inf]))
        cmd = None if rng.random() < 0.5 else Command(forward_mps=float(rng.uniform(0, 2)), lateral_mps=float(rng.uniform(-1, 1)),
                                                      label=CommandLabel.RIGHT)
        out = s.update(cmd, now_s=now, frame_age_s=age, telemetry=FLYING,
                       ego=EgoMotion.identity() if rng.random() < 0.8 else EgoMotion.invalid("noise"))
        if age > 0.5:
            assert not out.command.is_motion, (age, out)
        if out.command.label is CommandLabel.LAND:
            s.reset()


def test_untrusted_perception_caps_speed_then_hovers():
    s = sup(untrusted_max_speed_mps=0.2, max_untrusted_s=1.0)
    bad = EgoMotion.invalid("too few background points")
    fast = Command(forward_mps=0.6, lateral_mps=0.8, label=CommandLabel.RIGHT)
    out = s.update(fast, now_s=0.0, frame_age_s=0.0, telemetry=FLYING, ego=bad)
    assert out.rules == ("untrusted",)
    assert out.state is SupervisorState.LIMITED
    assert math.hypot(out.command.forward_mps, out.command.lateral_mps) == pytest.approx(0.2)
    assert out.command.forward_mps / out.command.lateral_mps == pytest.approx(0.6 / 0.8)  # direction kept
    assert "too few background points" in out.interventions[0].reason
    mid = s.update(fast, now_s=0.9, frame_age_s=0.0, telemetry=FLYING, ego=bad)
    assert mid.command.is_motion
    hover = s.update(fast, now_s=1.0, frame_age_s=0.0, telemetry=FLYING, ego=bad)
    assert hover.command.label is CommandLabel.HOVER and hover.rules == ("untrusted",)
    # no new perception (command None) keeps the untrusted state: still hovering
    assert s.update(None, now_s=1.1, frame_age_s=0.05, telemetry=FLYING).command.label is CommandLabel.HOVER
    # trusted again: the command passes
    ok = s.update(fast, now_s=1.2, frame_age_s=0.0, telemetry=FLYING, ego=EgoMotion.identity())
    assert ok.command.lateral_mps == pytest.approx(0.8)


def test_detector_state_counts_as_untrusted():
    s = sup(max_untrusted_s=0.5)
    out = s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=FLYING, ego=EgoMotion.identity(),
                   detector_state="frame-wide residual (80% of the frame)")
    assert out.rules == ("untrusted",) and out.command.forward_mps == pytest.approx(0.2)
    out = s.update(FWD, now_s=0.6, frame_age_s=0.0, telemetry=FLYING, ego=EgoMotion.identity(),
                   detector_state="frame-wide residual (80% of the frame)")
    assert out.command.label is CommandLabel.HOVER


def test_low_battery_lands_and_latches():
    s = sup(battery_land_pct=15.0)
    low = Telemetry(battery_pct=14.0, height_m=1.0, flying=True)
    out = s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=low)
    assert out.command.label is CommandLabel.LAND and out.rules == ("battery",)
    assert "14%" in out.command.reason
    assert s.update(FWD, now_s=0.1, frame_age_s=0.0, telemetry=FLYING).command.label is CommandLabel.LAND
    # unknown battery: no rule
    s2 = sup()
    assert s2.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=Telemetry(height_m=1.0)).command == FWD


def test_altitude_floor_and_ceiling():
    s = sup(min_height_m=0.5, max_height_m=3.0, altitude_return_mps=0.3)
    down = Command(forward_mps=0.2, vertical_mps=-0.4, label=CommandLabel.DOWN)
    out = s.update(down, now_s=0.0, frame_age_s=0.0, telemetry=Telemetry(height_m=0.4, flying=True))
    assert out.command.vertical_mps == pytest.approx(0.3) and out.rules == ("altitude_floor",)
    assert out.command.forward_mps == pytest.approx(0.2)
    up = Command(vertical_mps=0.4, label=CommandLabel.UP)
    out = s.update(up, now_s=0.1, frame_age_s=0.0, telemetry=Telemetry(height_m=3.2, flying=True))
    assert out.command.vertical_mps == pytest.approx(-0.3) and out.rules == ("altitude_ceiling",)
    inside = s.update(up, now_s=0.2, frame_age_s=0.0, telemetry=Telemetry(height_m=2.0, flying=True))
    assert inside.command.vertical_mps == pytest.approx(0.4) and inside.rules == ()
    # a drone on the ground is not lifted by the floor rule
    ground = s.update(FWD, now_s=0.3, frame_age_s=0.0, telemetry=Telemetry(height_m=0.0, flying=False))
    assert ground.command.vertical_mps == 0.0


def test_maximum_speeds_are_clamped():
    s = sup(max_horizontal_speed_mps=1.0, max_vertical_speed_mps=0.5, max_yaw_rate_dps=30.0)
    wild = Command(forward_mps=3.0, lateral_mps=-4.0, vertical_mps=2.0, yaw_rate_dps=-90.0, label=CommandLabel.LEFT)
    out = s.update(wild, now_s=0.0, frame_age_s=0.0, telemetry=FLYING)
    c = out.command
    assert math.hypot(c.forward_mps, c.lateral_mps) == pytest.approx(1.0)
    assert (c.forward_mps, c.lateral_mps) == pytest.approx((0.6, -0.8))
    assert c.vertical_mps == pytest.approx(0.5) and c.yaw_rate_dps == pytest.approx(-30.0)
    assert out.rules == ("max_speed",) and out.state is SupervisorState.LIMITED
    assert c.label is CommandLabel.LEFT


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -60.0])  # all point away from home
def test_geofence_returns_toward_the_take_off_point(yaw_deg):
    s = sup(geofence_radius_m=5.0, return_speed_mps=0.3)
    s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=FLYING)  # home = (0, 0)
    far = Telemetry(height_m=1.0, yaw_deg=yaw_deg, position_m=(6.0, 2.0, 1.0), flying=True, battery_pct=90.0)
    # forward along the heading: outward unless the heading points home
    out = s.update(FWD, now_s=0.1, frame_age_s=0.0, telemetry=far)
    yaw = math.radians(yaw_deg)
    vx = out.command.forward_mps * math.cos(yaw) - out.command.lateral_mps * math.sin(yaw)
    vy = out.command.forward_mps * math.sin(yaw) + out.command.lateral_mps * math.cos(yaw)
    home_dir = np.array([-6.0, -2.0]) / math.hypot(6.0, 2.0)
    assert out.rules == ("geofence",)
    assert np.allclose([vx, vy], 0.3 * home_dir, atol=1e-9)


def test_geofence_lets_commands_that_head_back_pass():
    s = sup(geofence_radius_m=5.0)
    s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=FLYING)
    facing_home = Telemetry(height_m=1.0, yaw_deg=180.0, position_m=(6.0, 0.0, 1.0), flying=True)
    out = s.update(FWD, now_s=0.1, frame_age_s=0.0, telemetry=facing_home)
    assert out.command == FWD and out.rules == ()
    # inside the fence anything goes
    inside = Telemetry(height_m=1.0, yaw_deg=0.0, position_m=(4.0, 0.0, 1.0), flying=True)
    assert s.update(FWD, now_s=0.2, frame_age_s=0.0, telemetry=inside).command == FWD


def test_geofence_hovers_without_heading_or_when_configured():
    s = sup(geofence_radius_m=5.0)
    s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=FLYING)
    no_yaw = Telemetry(height_m=1.0, position_m=(8.0, 0.0, 1.0), flying=True)
    out = s.update(FWD, now_s=0.1, frame_age_s=0.0, telemetry=no_yaw)
    assert out.command.label is CommandLabel.HOVER and "heading unknown" in out.command.reason
    h = sup(geofence_radius_m=5.0, geofence_action="hover")
    h.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=FLYING)
    far = Telemetry(height_m=1.0, yaw_deg=0.0, position_m=(8.0, 0.0, 1.0), flying=True)
    assert h.update(FWD, now_s=0.1, frame_age_s=0.0, telemetry=far).command.label is CommandLabel.HOVER


def test_geofence_home_is_the_first_position_or_given():
    s = SafetySupervisor(geofence_radius_m=5.0)
    s.reset(home_m=(100.0, 100.0, 0.0))
    at_home = Telemetry(height_m=1.0, yaw_deg=0.0, position_m=(101.0, 100.0, 1.0), flying=True)
    assert s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=at_home).command == FWD
    s.reset()
    s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=at_home)
    assert s.home_m == (101.0, 100.0)


def test_brake_is_never_replaced_by_the_geofence():
    s = sup(geofence_radius_m=5.0)
    s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=FLYING)
    brake = Command(forward_mps=0.3, label=CommandLabel.BRAKE, reason="imminent")
    far = Telemetry(height_m=1.0, yaw_deg=0.0, position_m=(8.0, 0.0, 1.0), flying=True)
    assert s.update(brake, now_s=0.1, frame_age_s=0.0, telemetry=far).command == brake


def test_estop_lands_at_once_and_stays():
    estop = EmergencyStop()
    s = SafetySupervisor(estop=estop)
    s.reset(armed=True)
    assert s.update(FWD, now_s=0.0, frame_age_s=0.0, telemetry=FLYING).command == FWD
    assert estop.trigger("test", "button") is True
    assert estop.trigger("other") is False and estop.source == "test"
    out = s.update(FWD, now_s=0.1, frame_age_s=0.0, telemetry=FLYING)
    assert out.command.label is CommandLabel.LAND
    assert out.state is SupervisorState.ESTOP and out.rules == ("estop",)
    assert out.to_json()["rule"] == "estop" and out.to_json()["original"] == FWD.to_json()
    # also without a new command
    assert s.update(None, now_s=0.2, frame_age_s=0.0).command.label is CommandLabel.LAND


def test_estop_stop_only_when_configured_and_armed():
    for armed, want in ((True, CommandLabel.STOP), (False, CommandLabel.LAND)):
        estop = EmergencyStop()
        s = SafetySupervisor(estop=estop, estop_action="stop")
        s.reset(armed=armed)
        estop.trigger("test")
        assert s.update(FWD, now_s=0.0, frame_age_s=0.0).command.label is want


def test_estop_outranks_a_stale_video_hover():
    estop = EmergencyStop()
    s = SafetySupervisor(estop=estop)
    estop.trigger("test")
    assert s.update(None, now_s=0.0, frame_age_s=5.0).command.label is CommandLabel.LAND


def test_estop_from_another_thread_wakes_a_waiter():
    estop = EmergencyStop()
    threading.Timer(0.05, estop.trigger, args=("thread",)).start()
    assert estop.wait(5.0) is True
    estop.reset()
    assert not estop.triggered and estop.source is None


def test_signal_handlers_trigger_the_estop_and_are_restored():
    estop = EmergencyStop()
    before = signal.getsignal(signal.SIGINT)
    with estop_signal_handlers(estop) as installed:
        assert installed
        os.kill(os.getpid(), signal.SIGINT)
        assert estop.wait(2.0)
        assert estop.source == "signal" and "SIGINT" in estop.reason
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            estop.wait(2.0)  # the handler runs here at the latest
    assert signal.getsignal(signal.SIGINT) is before


def test_signal_handlers_are_skipped_off_the_main_thread():
    result = []

    def run() -> None:
        with estop_signal_handlers(EmergencyStop()) as installed:
            result.append(installed)

    t = threading.Thread(target=run)
    t.start()
    t.join()
    assert result == [False]


def test_land_from_the_flight_loop_passes_and_latches():
    s = sup()
    out = s.update(Command.land("flight time limit"), now_s=0.0, frame_age_s=0.0, telemetry=FLYING)
    assert out.command.label is CommandLabel.LAND and out.state is SupervisorState.LANDING
    assert s.update(FWD, now_s=0.1, frame_age_s=0.0, telemetry=FLYING).command.label is CommandLabel.LAND


def test_rule_order_battery_before_stale():
    s = sup()
    low = Telemetry(battery_pct=5.0)
    assert s.update(None, now_s=0.0, frame_age_s=2.0, telemetry=low).rules == ("battery",)
    assert list(RULES[:4]) == ["estop", "landing", "battery", "stale_video"]


def test_settings_and_inputs_are_validated():
    with pytest.raises(ConfigError, match="max_frame_age_s"):
        SafetySupervisor({"max_frame_age_s": -1})
    with pytest.raises(ConfigError, match="min_height_m"):
        SafetySupervisor(min_height_m=3.0, max_height_m=2.0)
    with pytest.raises(ConfigError, match="unknown key"):
        SafetySupervisor({"max_age": 1.0})
    s = sup()
    with pytest.raises(TypeError, match="Command"):
        s.update("FORWARD", now_s=0.0, frame_age_s=0.0)  # type: ignore[arg-type]
    from flowavoid.errors import ShapeError

    with pytest.raises(ShapeError, match="frame_age_s"):
        s.update(FWD, now_s=0.0, frame_age_s=-1.0)
    with pytest.raises(ShapeError, match="now_s"):
        s.update(FWD, now_s=math.nan, frame_age_s=0.0)


def test_reads_the_config_supervisor_section():
    from flowavoid.config import SupervisorConfig

    cfg = SupervisorConfig(params={"max_frame_age_s": 0.25, "battery_land_pct": 30})
    s = SafetySupervisor(cfg.params)
    assert s.settings.max_frame_age_s == 0.25 and s.settings.battery_land_pct == 30
    assert s.update(None, now_s=0.0, frame_age_s=0.3).command.label is CommandLabel.HOVER
