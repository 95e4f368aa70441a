"""The threat planner: known answers on hand-made threats, hysteresis and rate limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flowavoid.avoidance import PLANNERS, PlannerInput
from flowavoid.avoidance.planner import ThreatPlanner, direction_costs, rate_limit, threat_urgency
from flowavoid.errors import ConfigError
from flowavoid.types import CameraModel, CommandLabel, EgoMotion, Telemetry, Threat

CAMERA = CameraModel(320, 240)
FPS = 30.0


def inp(threats=(), t=0.0, goal=None, ego=None, telemetry=None) -> PlannerInput:
    return PlannerInput(threats=tuple(threats), frame_shape=(240, 320), camera=CAMERA, timestamp_s=t,
                        goal_bearing_deg=goal, ego=ego, telemetry=telemetry)


def threat(bearing=0.0, elevation=0.0, ttc=1.5, corridor=True, confidence=1.0, size=4.0, tid=1) -> Threat:
    return Threat(bearing_deg=bearing, elevation_deg=elevation, ttc_s=ttc, in_corridor=corridor,
                  confidence=confidence, track_id=tid, size_deg=size)


def run(planner, frames, *, start=0.0):
    """frames: list of (threats, kwargs); returns the commands at 30 fps from ``start``."""
    out = []
    for k, (threats, kw) in enumerate(frames):
        out.append(planner.update(inp(threats, start + k / FPS, **kw)))
    return out


def test_registered_as_threat_and_default():
    assert PLANNERS.get("threat") is ThreatPlanner
    assert PLANNERS.get("default") is ThreatPlanner


def test_urgency_known_values():
    assert threat_urgency(threat(ttc=1.0), ttc_horizon_s=4.0, unknown_ttc_urgency=0.3) == pytest.approx(0.75)
    assert threat_urgency(threat(ttc=8.0), ttc_horizon_s=4.0, unknown_ttc_urgency=0.3) == 0.0
    assert threat_urgency(threat(ttc=1.0, confidence=0.5), ttc_horizon_s=4.0, unknown_ttc_urgency=0.3) == pytest.approx(0.375)
    # unknown ttc: only in the corridor
    assert threat_urgency(threat(ttc=math.inf), ttc_horizon_s=4.0, unknown_ttc_urgency=0.3) == pytest.approx(0.3)
    assert threat_urgency(threat(ttc=math.inf, corridor=False), ttc_horizon_s=4.0, unknown_ttc_urgency=0.3) == 0.0


def test_direction_costs_weight_by_angular_proximity():
    t = threat(bearing=-25.0, ttc=0.0, size=0.0, corridor=False)  # urgency 1, sits exactly on "left"
    costs = direction_costs([t], {"left": (-25.0, 0.0), "right": (25.0, 0.0)}, sigma_deg=15.0,
                            ttc_horizon_s=4.0, unknown_ttc_urgency=0.3)
    assert costs["left"] == pytest.approx(1.0)
    assert costs["right"] == pytest.approx(math.exp(-0.5 * (50.0 / 15.0) ** 2))
    # costs add over threats
    two = direction_costs([t, t], {"left": (-25.0, 0.0)}, sigma_deg=15.0, ttc_horizon_s=4.0, unknown_ttc_urgency=0.3)
    assert two["left"] == pytest.approx(2.0)


def test_clear_corridor_goes_forward_toward_the_goal():
    planner = ThreatPlanner()
    cmds = run(planner, [((), {"goal": 20.0})] * 60)
    assert all(c.label is CommandLabel.FORWARD for c in cmds)
    assert all(c.yaw_rate_dps > 0 for c in cmds)  # goal to the right: turn right
    last = cmds[-1]
    s = planner.settings
    assert last.forward_mps == pytest.approx(s.cruise_speed_mps * math.cos(math.radians(20.0)), rel=0.05)
    assert last.yaw_rate_dps == pytest.approx(min(s.max_goal_yaw_rate_dps, 20.0 * s.goal_yaw_gain_dps_per_deg), rel=0.05)
    left_goal = run(ThreatPlanner(), [((), {"goal": -30.0})] * 10)
    assert all(c.yaw_rate_dps < 0 for c in left_goal)
    straight = run(ThreatPlanner(), [((), {})] * 10)
    assert all(c.yaw_rate_dps == 0.0 and c.lateral_mps == 0.0 for c in straight)
    assert "straight" in straight[0].reason


def test_far_threats_and_out_of_corridor_unknown_ttc_leave_it_clear():
    cmds = run(ThreatPlanner(), [([threat(bearing=-40, ttc=math.inf, corridor=False),
                                   threat(bearing=0, ttc=20.0)], {})] * 5)
    assert all(c.label is CommandLabel.FORWARD for c in cmds)


def test_threat_ahead_slightly_left_escapes_right():
    cmds = run(ThreatPlanner(), [([threat(bearing=-3.0, ttc=1.5)], {})] * 30)
    assert all(c.label is CommandLabel.RIGHT for c in cmds)
    assert cmds[-1].lateral_mps > 0 and cmds[-1].yaw_rate_dps > 0
    assert "right" in cmds[0].reason


def test_threat_on_the_right_escapes_left():
    cmds = run(ThreatPlanner(), [([threat(bearing=12.0, ttc=1.5)], {})] * 30)
    assert all(c.label is CommandLabel.LEFT for c in cmds)
    assert cmds[-1].lateral_mps < 0 and cmds[-1].yaw_rate_dps < 0


def test_threat_above_escapes_down_unless_too_low():
    above = run(ThreatPlanner(), [([threat(bearing=0.0, elevation=8.0, ttc=1.5, size=30.0),
                                    threat(bearing=-22.0, ttc=1.2, tid=2), threat(bearing=22.0, ttc=1.2, tid=3)], {})])
    assert above[0].label is CommandLabel.DOWN
    low = Telemetry(height_m=0.3)
    planner = ThreatPlanner()
    cmd = planner.update(inp([threat(bearing=0.0, elevation=8.0, ttc=1.5, size=30.0),
                              threat(bearing=-22.0, ttc=1.2, tid=2), threat(bearing=22.0, ttc=1.2, tid=3)],
                             telemetry=low))
    assert cmd.label is not CommandLabel.DOWN
    assert "down" not in planner.debug["costs"]


def test_both_sides_and_imminent_centre_brakes():
    threats = [threat(bearing=-20, ttc=1.0, tid=1), threat(bearing=20, ttc=1.0, tid=2), threat(bearing=0, ttc=0.5, tid=3)]
    cmds = run(ThreatPlanner(), [(threats, {})] * 5)
    assert all(c.label is CommandLabel.BRAKE for c in cmds)
    assert "ttc 0.50" in cmds[0].reason
    assert all(c.forward_mps == 0 and c.lateral_mps == 0 for c in cmds)


def test_every_direction_blocked_brakes_without_an_imminent_threat():
    ring = [threat(bearing=b, elevation=e, ttc=1.0, tid=k, size=10.0)
            for k, (b, e) in enumerate([(-25, 0), (25, 0), (0, 25), (0, -25), (0, 0)])]
    planner = ThreatPlanner()
    cmd = planner.update(inp(ring))
    assert cmd.label is CommandLabel.BRAKE
    assert "every direction blocked" in cmd.reason
    assert min(planner.debug["costs"].values()) >= planner.settings.blocked_cost


def test_bearing_noise_around_zero_does_not_flip_left_right():
    rng = np.random.default_rng(0)
    frames = [([threat(bearing=float(b), ttc=2.0)], {}) for b in 0.8 * np.where(np.arange(150) % 2, 1.0, -1.0)
              + rng.normal(0, 0.2, 150)]
    cmds = run(ThreatPlanner(), frames)
    labels = [c.label for c in cmds]
    assert set(labels) <= {CommandLabel.LEFT, CommandLabel.RIGHT}
    flips = sum(1 for a, b in zip(labels, labels[1:]) if a != b)
    assert flips == 0
    # Without hysteresis the same input would flip on most frames: the test can fail.
    naive = ThreatPlanner(switch_margin=0.0, min_hold_s=0.0)
    naive_labels = [c.label for c in run(naive, frames)]
    assert sum(1 for a, b in zip(naive_labels, naive_labels[1:]) if a != b) > 50


def test_switches_when_the_other_side_is_clearly_better_after_the_hold():
    planner = ThreatPlanner()
    first = run(planner, [([threat(bearing=-5, ttc=1.5)], {})] * 3)
    assert first[-1].label is CommandLabel.RIGHT
    # the obstacle now sits on the right escape: right is clearly worse (and blocked)
    later = run(planner, [([threat(bearing=22, ttc=1.0, size=10.0)], {})] * 30, start=3 / FPS)
    assert later[-1].label is CommandLabel.LEFT


def test_hold_time_keeps_the_escape_after_the_threat_vanishes():
    planner = ThreatPlanner(min_hold_s=0.5)
    run(planner, [([threat(bearing=-3, ttc=1.5)], {})])
    cmds = run(planner, [((), {})] * 30, start=1 / FPS)
    held = [c.label for c in cmds if c.label is CommandLabel.RIGHT]
    # hold for about 0.5 s of 30 fps frames, then forward
    assert 12 <= len(held) <= 16
    assert cmds[-1].label is CommandLabel.FORWARD


def test_rate_limits_between_consecutive_commands():
    s = ThreatPlanner.Settings()
    planner = ThreatPlanner(s)
    rng = np.random.default_rng(1)
    t = 0.0
    prev = None
    labels = set()
    scenario = []
    for k in range(200):
        kind = (k // 25) % 4
        threats = {0: [], 1: [threat(bearing=-3, ttc=1.5)], 2: [threat(bearing=10, ttc=0.4)],
                   3: [threat(bearing=15, ttc=1.2)]}[kind]
        scenario.append((threats, float(rng.uniform(0.01, 0.08))))
    for threats, dt in scenario:
        t += dt
        cmd = planner.update(inp(threats, t, goal=40.0))
        labels.add(cmd.label)
        if prev is not None:
            p_cmd, p_t = prev
            d = t - p_t
            for name in ("forward_mps", "lateral_mps", "vertical_mps"):
                a, b = getattr(p_cmd, name), getattr(cmd, name)
                limit = (s.max_accel_mps2 if abs(b) > abs(a) and a * b >= 0 else s.max_decel_mps2) * d
                if name == "forward_mps" and "caution" in cmd.reason and b < a:
                    # The caution ceiling near an obstacle is the one exception: slowing is never delayed.
                    assert b <= s.caution_speed_mps + 1e-9
                    continue
                assert abs(b - a) <= limit + 1e-9, (name, a, b, d)
            assert abs(cmd.yaw_rate_dps - p_cmd.yaw_rate_dps) <= s.max_yaw_accel_dps2 * d + 1e-9
        prev = (cmd, t)
    # the scenario went through every kind of decision, so the limits were exercised
    assert {CommandLabel.FORWARD, CommandLabel.RIGHT, CommandLabel.LEFT, CommandLabel.BRAKE} <= labels


def test_rate_limit_function():
    assert rate_limit(0.0, 1.0, 0.1, accel=1.0, decel=3.0) == pytest.approx(0.1)
    assert rate_limit(1.0, 0.0, 0.1, accel=1.0, decel=3.0) == pytest.approx(0.7)
    assert rate_limit(0.1, -1.0, 0.1, accel=1.0, decel=3.0) == pytest.approx(-0.2)
    assert rate_limit(0.5, 0.52, 0.1, accel=1.0, decel=3.0) == pytest.approx(0.52)


def test_same_timestamp_gives_the_same_command_and_a_gap_restarts_from_hover():
    planner = ThreatPlanner()
    cmds = run(planner, [((), {})] * 30)
    again = planner.update(inp((), 29 / FPS))
    assert again.forward_mps == pytest.approx(cmds[-1].forward_mps)
    after_gap = planner.update(inp((), 29 / FPS + 2.0))
    assert after_gap.forward_mps <= planner.settings.max_accel_mps2 / FPS + 1e-9


def test_invalid_ego_slows_down():
    s = ThreatPlanner.Settings()
    trusted = run(ThreatPlanner(), [((), {})] * 90)[-1]
    bad = EgoMotion.invalid("too few points")
    untrusted_cmds = run(ThreatPlanner(), [((), {"ego": bad})] * 90)
    assert untrusted_cmds[-1].forward_mps == pytest.approx(trusted.forward_mps * s.untrusted_speed_factor, rel=0.02)
    assert "ego-motion invalid" in untrusted_cmds[-1].reason


def test_reset_forgets_the_escape_and_speed():
    planner = ThreatPlanner()
    run(planner, [([threat(bearing=-3, ttc=1.5)], {})] * 20)
    assert planner.escape == "right"
    planner.reset()
    assert planner.escape is None
    cmd = planner.update(inp((), 100.0))
    assert cmd.forward_mps <= planner.settings.max_accel_mps2 / FPS + 1e-9


def test_bad_settings_raise_config_error_naming_the_field():
    with pytest.raises(ConfigError, match="brake_ttc_s"):
        ThreatPlanner(brake_ttc_s=5.0, ttc_horizon_s=4.0)
    with pytest.raises(ConfigError, match="max_accel_mps2"):
        ThreatPlanner(max_accel_mps2=-1.0)
    with pytest.raises(ConfigError, match="unknown key"):
        ThreatPlanner(max_accel=1.0)


# --------------------------------------------------------------------------------------------
# Near field (issue 10): close threats, corridor occupancy, the caution ceiling, frame-wide looming


def near_inp(threats=(), t=0.0, occupancy=0.0, looming=None) -> PlannerInput:
    return PlannerInput(threats=tuple(threats), frame_shape=(240, 320), camera=CAMERA, timestamp_s=t,
                        corridor_occupancy=occupancy, looming=looming)


def test_a_hand_split_into_small_unknown_ttc_boxes_is_close_never_clear():
    # Issue 10's case: several small boxes with unknown TTC used to give "clear: forward cost 0.04".
    pieces = [threat(bearing=b, ttc=math.inf, size=6.0, confidence=0.2, tid=i) for i, b in enumerate((-8, 0, 8))]
    planner = ThreatPlanner()
    before = planner.update(near_inp(pieces, 0.0))
    assert before.label is CommandLabel.FORWARD  # the old view: nothing urgent
    planner.reset()
    speeds = []
    for k in range(60):
        cmd = planner.update(near_inp(pieces, k / FPS, occupancy=0.6))
        assert cmd.label is not CommandLabel.FORWARD
        speeds.append(cmd.forward_mps)
    assert max(speeds) == 0.0  # never a forward speed toward it
    assert "occupied" in cmd.reason


def test_occupied_corridor_escapes_sideways_where_a_way_is_free_and_brakes_where_none_is():
    planner = ThreatPlanner()
    big = threat(bearing=-10.0, ttc=math.inf, size=30.0, confidence=1.0)
    big = Threat(**{**big.__dict__, "close": True})
    cmds = [planner.update(near_inp([big], k / FPS, occupancy=0.5)) for k in range(10)]
    assert {c.label for c in cmds} == {CommandLabel.RIGHT}  # away from the obstacle on the left
    assert all(c.forward_mps == 0.0 for c in cmds)
    planner.reset()
    wall = Threat(**{**threat(bearing=0.0, ttc=math.inf, size=120.0).__dict__, "close": True})
    cmd = planner.update(near_inp([wall], 0.0, occupancy=1.0))
    assert cmd.label is CommandLabel.BRAKE


def test_sideways_speed_keeps_the_direction_of_travel_in_view():
    big = Threat(**{**threat(bearing=-10.0, ttc=math.inf, size=30.0, confidence=1.0).__dict__, "close": True})
    free = ThreatPlanner()
    fast = [free.update(near_inp([big], k / FPS, occupancy=0.5)) for k in range(30)][-1]
    assert fast.label is CommandLabel.RIGHT and fast.forward_mps == 0.0 and fast.lateral_mps > 0.4  # a blind slide
    seen = ThreatPlanner(view_margin_deg=10.0, blind_lateral_mps=0.1)
    cmds = [seen.update(near_inp([big], k / FPS, occupancy=0.5)) for k in range(30)]
    assert all(c.label is CommandLabel.RIGHT for c in cmds)
    assert max(c.lateral_mps for c in cmds) == pytest.approx(0.1)  # no forward speed: only the blind allowance
    assert "inside the view" in cmds[-1].reason
    # Moving forward at v, the slide may reach v tan(41.3 - 10 deg) + 0.1 (the Tello's 82.6 deg view).
    from flowavoid.avoidance.planner import view_limited_lateral

    kw = dict(margin_deg=10.0, blind_mps=0.1)
    lateral, why = view_limited_lateral(0.5, 0.5, CAMERA, **kw)
    assert lateral == pytest.approx(0.5 * math.tan(math.radians(CAMERA.hfov_deg / 2 - 10.0)) + 0.1) and why
    assert view_limited_lateral(0.5, -0.2, CAMERA, **kw) == (-0.2, "")
    assert view_limited_lateral(-0.5, -0.5, CAMERA, **kw)[0] == pytest.approx(-0.1)  # backing off: blind
    assert view_limited_lateral(0.0, 0.5, CAMERA, margin_deg=90.0, blind_mps=0.1) == (0.5, "")  # off


def test_close_threats_weigh_more_than_unknown_ones():
    far = threat(ttc=math.inf, size=30.0)
    close = Threat(**{**far.__dict__, "close": True})
    kw = dict(ttc_horizon_s=4.0, unknown_ttc_urgency=0.15)
    assert threat_urgency(far, **kw, close_urgency=0.7) == pytest.approx(0.15)
    assert threat_urgency(close, **kw, close_urgency=0.7) == pytest.approx(0.7)
    assert threat_urgency(close, **kw) == pytest.approx(0.15)  # without the rule: as before
    assert threat_urgency(Threat(**{**close.__dict__, "in_corridor": False}), **kw, close_urgency=0.7) == 0.0


def test_no_forward_faster_than_the_caution_speed_while_a_corridor_threat_is_near():
    s = ThreatPlanner.Settings()
    planner = ThreatPlanner()
    for k in range(60):  # reach cruise speed first
        planner.update(near_inp([], k / FPS))
    assert planner.update(near_inp([], 2.0)).forward_mps == pytest.approx(s.cruise_speed_mps, abs=1e-3)
    # A threat in the corridor at 1.9 s, off to the side so that forward stays the cheapest way.
    side = threat(bearing=14.0, ttc=1.9, size=2.0, confidence=0.2)
    for k in range(30):
        cmd = planner.update(near_inp([side], 2.0 + (k + 1) / FPS))
        assert cmd.forward_mps <= s.caution_speed_mps + 1e-9
        assert "caution" in cmd.reason


def test_a_short_frame_wide_ttc_too_weak_to_be_a_threat_still_caps_the_speed_for_a_while():
    from flowavoid.types import Looming

    assert ThreatPlanner.Settings().looming_caution_confidence == 1.0  # off by default (closed loop: no gain)
    planner = ThreatPlanner(looming_caution_confidence=0.2, caution_hold_s=0.3)
    s = planner.settings
    for k in range(60):  # cruise first
        planner.update(near_inp([], k / FPS))
    weak = Looming(ttc_s=1.4, confidence=0.35, valid=True, region=(0.0, 0.0, 319.0, 239.0), region_frac=0.4)
    assert s.looming_caution_confidence <= 0.35 < s.looming_min_confidence  # no threat, a caution
    cmd = planner.update(near_inp([], 2.0, looming=weak))
    assert cmd.label is CommandLabel.FORWARD and "caution: ttc 1.40 s" in cmd.reason
    assert cmd.forward_mps <= s.caution_speed_mps + 1e-9
    # The next frames read nothing: the cap holds for caution_hold_s, then the drone speeds up again.
    t, held = 2.0, []
    while t < 2.0 + s.caution_hold_s + 0.5:
        t += 1 / FPS
        cmd = planner.update(near_inp([], t))
        held.append((t - 2.0, cmd.forward_mps <= s.caution_speed_mps + 1e-9, "caution" in cmd.reason))
    assert all(capped and why for dt, capped, why in held if dt < s.caution_hold_s - 1e-6)
    assert not any(why for dt, _, why in held if dt > s.caution_hold_s + 1e-6)
    assert cmd.forward_mps > s.caution_speed_mps
    # Below looming_caution_confidence, or with a long TTC, the looming calls for nothing.
    for quiet in (Looming(ttc_s=1.4, confidence=0.1, valid=True), Looming(ttc_s=3.0, confidence=0.9, valid=True),
                  Looming()):
        fresh = ThreatPlanner(looming_caution_confidence=0.2, caution_hold_s=0.3)
        assert "caution" not in fresh.update(near_inp([], 0.0, looming=quiet)).reason
    assert "caution" not in ThreatPlanner().update(near_inp([], 0.0, looming=weak)).reason  # the default


def test_keep_ttc_caution_slows_the_approach_in_proportion_to_the_time_to_contact():
    tel = Telemetry(forward_mps=0.2, lateral_mps=0.0)  # the reported velocity, both components
    near = threat(bearing=14.0, ttc=1.0, size=2.0, confidence=0.2)  # in the corridor, off to the side
    kw = dict(threats=(near,), frame_shape=(240, 320), camera=CAMERA, telemetry=tel)
    plain = ThreatPlanner()
    keep = ThreatPlanner(caution_keep_ttc=True)
    for k in range(90):
        a = plain.update(PlannerInput(timestamp_s=k / FPS, **kw))
        b = keep.update(PlannerInput(timestamp_s=k / FPS, **kw))
    assert a.forward_mps == pytest.approx(plain.settings.caution_speed_mps, abs=1e-4)
    assert b.forward_mps == pytest.approx(0.2 * 1.0 / keep.settings.caution_ttc_s, abs=1e-6)  # v ttc / 2 s
    assert "forward <= 0.10 m/s" in b.reason


def test_an_undeclared_frame_wide_looming_reaches_the_memory_only_when_asked():
    from flowavoid.types import Looming

    # Confident enough to time, not to declare (too few cells explained): 1.5 s at 0.3 m/s is 0.45 m.
    wall = Looming(ttc_s=1.5, confidence=0.3, valid=True, region=(0.0, 0.0, 319.0, 239.0), region_frac=0.5)
    tel = Telemetry(forward_mps=0.3, lateral_mps=0.0, yaw_deg=0.0)
    step = dict(threats=(), frame_shape=(240, 320), camera=CAMERA, looming=wall, telemetry=tel)
    default, low = ThreatPlanner(), ThreatPlanner(memory_looming_confidence=0.2)
    for k in range(3):
        default.update(PlannerInput(timestamp_s=k / FPS, **step))
        low.update(PlannerInput(timestamp_s=k / FPS, **step))
    assert not default.memory.obstacles
    assert len(low.memory.obstacles) == 1 and low.memory.obstacles[0].depth_m == pytest.approx(0.45, abs=0.05)
    # At 0.6 m/s the same reading puts the wall 0.9 m away, beyond memory_looming_max_m (0.6 m): not taken.
    far = ThreatPlanner(memory_looming_confidence=0.2)
    fast = {**step, "telemetry": Telemetry(forward_mps=0.6, lateral_mps=0.0, yaw_deg=0.0)}
    for k in range(3):
        far.update(PlannerInput(timestamp_s=k / FPS, **fast))
    assert not far.memory.obstacles
    # With memory_looming_max_ttc_s 1.2 s, the 1.5 s reading is not taken at any speed.
    capped = ThreatPlanner(memory_looming_confidence=0.2, memory_looming_max_ttc_s=1.2)
    for k in range(3):
        capped.update(PlannerInput(timestamp_s=k / FPS, **step))
    assert not capped.memory.obstacles
    # With memory_looming_frames 3, the reading is taken on the third frame in a row, not before.
    slow = ThreatPlanner(memory_looming_confidence=0.2, memory_looming_frames=3)
    for k in range(2):
        slow.update(PlannerInput(timestamp_s=k / FPS, **step))
    assert not slow.memory.obstacles
    slow.update(PlannerInput(timestamp_s=2 / FPS, **step))
    assert len(slow.memory.obstacles) == 1


def test_frame_wide_looming_is_a_threat_until_a_tracked_one_takes_over():
    from flowavoid.avoidance.planner import looming_threat
    from flowavoid.types import Looming

    wall = Looming(ttc_s=0.6, confidence=0.9, valid=True, region=(0.0, 0.0, 319.0, 239.0), region_frac=1.0,
                   source="frame")
    t = looming_threat(wall, CAMERA, min_confidence=0.6)
    assert t.in_corridor and t.source == "looming" and t.ttc_s == pytest.approx(0.6)
    assert t.size_deg == pytest.approx(float(CAMERA.bearing_deg(319.0) - CAMERA.bearing_deg(0.0)))
    assert looming_threat(Looming(ttc_s=0.6, confidence=0.3, valid=True, region=(0, 0, 9, 9), source="frame"),
                          CAMERA, min_confidence=0.6) is None
    assert looming_threat(Looming(), CAMERA, min_confidence=0.6) is None
    cmd = ThreatPlanner().update(near_inp([], 0.0, looming=wall))
    assert cmd.label is CommandLabel.BRAKE and "brake" in cmd.reason
    # With a tracked looming threat in the corridor, that one counts (not both).
    tracked = Threat(bearing_deg=0.0, elevation_deg=0.0, ttc_s=3.5, in_corridor=True, confidence=1.0,
                     source="looming", track_id=4, size_deg=10.0)
    cmd = ThreatPlanner().update(near_inp([tracked], 0.0, looming=wall))
    assert cmd.label is not CommandLabel.BRAKE


def test_a_wall_with_a_gap_is_two_threats_one_per_side_of_the_gap():
    from flowavoid.avoidance.planner import looming_threats
    from flowavoid.types import Looming

    # Wall columns 0-199 and 280-319 loom at 1.5 s; the gap (200-279, bearings ~ +12..+32 deg) does not.
    wall = Looming(ttc_s=1.5, confidence=0.9, valid=True, region=(0.0, 0.0, 319.0, 239.0), region_frac=0.7,
                   source="frame", columns=((0.0, 199.0), (280.0, 319.0)))
    threats = looming_threats(wall, CAMERA, min_confidence=0.6)
    assert len(threats) == 2 and all(t.source == "looming" for t in threats)
    left, right = sorted(threats, key=lambda t: t.bearing_deg)
    assert left.in_corridor and not right.in_corridor  # the run beyond the gap lies outside the corridor
    assert right.bearing_deg - 0.5 * right.size_deg > float(CAMERA.bearing_deg(279.0)) - 1.0
    assert len(looming_threats(Looming(**{**wall.__dict__, "columns": ()}), CAMERA, min_confidence=0.6)) == 1
    # The tracked looming box that spans the gap gives way to the two runs; no brake in front of the wall.
    tracked = Threat(bearing_deg=0.0, elevation_deg=0.0, ttc_s=1.5, in_corridor=True, confidence=1.0,
                     source="looming", track_id=7, size_deg=80.0, box=(0.0, 0.0, 319.0, 239.0))
    planner = ThreatPlanner()
    cmds = [planner.update(near_inp([tracked], k / FPS, looming=wall)) for k in range(10)]
    assert CommandLabel.BRAKE not in {c.label for c in cmds}
    assert all(c.forward_mps <= ThreatPlanner.Settings().caution_speed_mps + 1e-9 for c in cmds)


WALL_INPUT = dict(threats=(), frame_shape=(240, 320), camera=CAMERA)


def _remembering_a_wall(ttc_s):
    """A planner that took an undeclared frame-wide looming of ``ttc_s`` at 0.3 m/s into its memory."""
    from flowavoid.types import Looming

    wall = Looming(ttc_s=ttc_s, confidence=0.3, valid=True, region=(0.0, 0.0, 319.0, 239.0), region_frac=0.5)
    planner = ThreatPlanner(memory_looming_confidence=0.2)
    for k in range(3):
        planner.update(PlannerInput(timestamp_s=k / FPS, looming=wall,
                                    telemetry=Telemetry(forward_mps=0.3, lateral_mps=0.0, yaw_deg=0.0), **WALL_INPUT))
    assert len(planner.memory.obstacles) == 1
    return planner


def _creep(step_mps, seconds=5.0):
    """A remembered wall 0.45 m ahead, then reports of 0.0 m/s in steps of ``step_mps``: metres crept."""
    planner = _remembering_a_wall(1.5)
    crept, t = 0.0, 3 / FPS
    still = Telemetry(forward_mps=0.0, lateral_mps=0.0, yaw_deg=0.0, velocity_step_mps=step_mps)
    while t < seconds:
        cmd = planner.update(PlannerInput(timestamp_s=t, telemetry=still, **WALL_INPUT))
        crept += max(0.0, cmd.forward_mps) / FPS
        t += 1 / FPS
    return crept


def test_a_drone_creeping_below_its_telemetry_step_still_closes_on_the_remembered_wall():
    # A Tello reports whole dm/s: creeping at a few cm/s toward a wall reads 0.0. Taken as exact,
    # the memory never sees the drone move and lets it creep on (0.4 m standoff, 0.45 m away).
    # (5 s: within the memory's hold_s, 6 s, as the wall had just loomed again.)
    assert _creep(0.0) > 0.2  # the report taken at its word: 5 s at 0.05 m/s, 0.25 m into the 0.45 m
    assert _creep(0.1) < 0.05 + 0.01  # within the step the command counts: it stops at the standoff


def test_a_commanded_retreat_the_report_does_not_show_is_not_believed():
    # A wall taken 0.3 m ahead (1.0 s at 0.3 m/s), inside the 0.4 m standoff: the planner backs off.
    planner = _remembering_a_wall(1.0)
    before = planner.memory.limit(0.5, 0.0)[0]
    still = Telemetry(forward_mps=0.0, lateral_mps=0.0, yaw_deg=0.0, velocity_step_mps=0.1)
    commands = [planner.update(PlannerInput(timestamp_s=(3 + k) / FPS, telemetry=still, **WALL_INPUT))
                for k in range(30)]
    assert min(c.forward_mps for c in commands) < -0.1  # told to back off ...
    assert planner.memory.limit(0.5, 0.0)[0] == pytest.approx(before, abs=1e-6)  # ... but no report of it: as near as before
