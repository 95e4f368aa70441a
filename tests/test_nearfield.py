"""Near-field memory (issue 10): looming obstacles kept in a dead-reckoned frame, known answers."""

from __future__ import annotations

import math

import pytest

from flowavoid.avoidance import PlannerInput
from flowavoid.avoidance.nearfield import NearFieldMemory, NearFieldSettings, Sighting
from flowavoid.avoidance.planner import ThreatPlanner
from flowavoid.types import CameraModel, CommandLabel, Looming, Telemetry, Threat

CAMERA = CameraModel(320, 240)
FPS = 15.0


def memory(**kw) -> NearFieldMemory:
    return NearFieldMemory(NearFieldSettings(**kw))


def fly(m: NearFieldMemory, t0: float, seconds: float, *, forward=0.0, lateral=0.0, yaw_deg=0.0, sightings=()):
    """Feed ``seconds`` of frames at FPS with a constant velocity; returns the time reached."""
    n = int(round(seconds * FPS))
    for k in range(1, n + 1):
        m.update(t0 + k / FPS, forward_mps=forward, lateral_mps=lateral, yaw_deg=yaw_deg, yaw_rate_dps=0.0,
                 sightings=sightings)
    return t0 + n / FPS


def test_distance_is_ttc_times_closing_speed_and_moves_with_the_drone():
    m = memory(margin_m=0.0)
    m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
             sightings=[Sighting(-20.0, 20.0, ttc_s=1.6)])
    (a, b), = m.body_segments()
    assert a[0] == pytest.approx(0.8) and b[0] == pytest.approx(0.8)
    assert a[1] == pytest.approx(-0.8 * math.tan(math.radians(20.0)))
    fly(m, 0.0, 2.0, forward=0.15)  # 0.3 m closer; nothing looms now (too slow to expect it: no check)
    (a, b), = m.body_segments()
    assert a[0] == pytest.approx(0.5, abs=1e-6)


def test_reported_yaw_turns_the_segment_in_the_body_frame():
    m = memory(margin_m=0.0)
    m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
             sightings=[Sighting(-15.0, 15.0, ttc_s=2.0)])  # 1 m ahead
    m.update(0.1, forward_mps=0.0, lateral_mps=0.0, yaw_deg=90.0, yaw_rate_dps=0.0, sightings=[])
    (a, b), = m.body_segments()
    # Turned 90 degrees clockwise (right): what was ahead is now on the left.
    assert a[1] == pytest.approx(-1.0, abs=1e-6) and b[1] == pytest.approx(-1.0, abs=1e-6)
    assert sorted((a[0], b[0])) == pytest.approx([-math.tan(math.radians(15.0)), math.tan(math.radians(15.0))], abs=1e-6)


def test_no_distance_without_closing_speed_or_beyond_the_limits():
    m = memory()
    for sighting, forward in ((Sighting(-15, 15, ttc_s=2.0), 0.05),   # hovering: ttc x 0.05 says nothing
                              (Sighting(-15, 15, ttc_s=6.0), 0.5),    # beyond max_ttc_s
                              (Sighting(-15, 15, ttc_s=3.0), 0.5),    # 1.5 m: beyond max_depth_m
                              (Sighting(-15, 15, ttc_s=math.inf), 0.5),
                              (Sighting(-5, 5, ttc_s=1.0), 0.5)):     # 10 degrees: narrower than min_width_deg
        m.update(0.0, forward_mps=forward, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0, sightings=[sighting])
    assert m.obstacles == []


def test_limit_caps_the_approach_leaves_sliding_free_and_backs_off_inside_the_standoff():
    m = memory(standoff_m=0.4, approach_tau_s=1.0, retreat_mps=0.2, margin_m=0.0)
    m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
             sightings=[Sighting(-30.0, 30.0, ttc_s=1.2)])  # 0.6 m ahead
    f, r, why = m.limit(1.0, 0.0)
    assert f == pytest.approx(0.2) and r == 0.0 and "0.60 m" in why
    f, r, _ = m.limit(0.0, 0.5)
    assert (f, r) == (0.0, 0.5)
    fly(m, 0.0, 2.0, forward=0.15)  # 0.3 m ahead now: inside the standoff
    f, _, _ = m.limit(0.5, 0.0)
    assert f == pytest.approx(-0.1, abs=1e-6)  # (0.3 - 0.4) / 1 s


def test_a_phantom_flown_through_is_forgotten_a_real_wall_is_kept():
    cfg = dict(miss_frames=4, check_speed_mps=0.2, check_ttc_s=2.0, margin_m=0.0)
    phantom, wall = memory(**cfg), memory(**cfg)
    for m in (phantom, wall):
        m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
                 sightings=[Sighting(-12.0, 12.0, ttc_s=2.0)])
    fly(phantom, 0.0, 0.5, forward=0.5)  # flying on toward it, nothing looms there
    fly(wall, 0.0, 0.5, forward=0.5, sightings=[Sighting(-15.0, 15.0, ttc_s=1.5)])
    assert phantom.obstacles == []
    assert len(wall.obstacles) == 1


def test_forgotten_after_hold_s_and_when_left_behind():
    m = memory(hold_s=2.0)
    m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
             sightings=[Sighting(-15.0, 15.0, ttc_s=1.0)])
    fly(m, 0.0, 1.9)
    assert len(m.obstacles) == 1
    fly(m, 1.9, 0.2)
    assert m.obstacles == []  # the default: hovering ages it too


def test_with_still_mps_only_flight_ages_a_segment():
    m = memory(hold_s=2.0, still_mps=0.05)
    m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
             sightings=[Sighting(-15.0, 15.0, ttc_s=1.0)])
    t = fly(m, 0.0, 30.0)  # hovering in front of it: nothing drifts, the wall is still there
    assert len(m.obstacles) == 1
    t = fly(m, t, 1.9, lateral=0.1)  # drifting along it, unseen
    assert len(m.obstacles) == 1
    fly(m, t, 0.2, lateral=0.1)
    assert m.obstacles == []
    m.reset()
    m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
             sightings=[Sighting(-15.0, 15.0, ttc_s=1.0)])
    fly(m, 0.0, 1.0, lateral=1.0)  # 1 m to the right: the segment is beside, not ahead
    fly(m, 1.0, 1.0, forward=1.0)  # and then passed
    assert m.obstacles == []


def test_disabled_memory_remembers_nothing():
    m = memory(enabled=False)
    m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
             sightings=[Sighting(-15.0, 15.0, ttc_s=1.0)])
    assert m.obstacles == [] and m.limit(1.0, 0.0)[:2] == (1.0, 0.0)


# --------------------------------------------------------------------------------------------
# In the planner: a wall that stops looming once the drone has slowed still holds it back


def _wall(ttc: float) -> Looming:
    """The frame-wide looming of a wall filling the corridor."""
    return Looming(ttc_s=ttc, confidence=0.9, valid=True, region=(60.0, 40.0, 260.0, 200.0), region_frac=0.4,
                   source="frame")


def _inp(looming, t, forward, threats=()):
    return PlannerInput(threats=tuple(threats), frame_shape=(240, 320), camera=CAMERA, timestamp_s=t, looming=looming,
                        telemetry=Telemetry(timestamp_s=t, yaw_deg=0.0, forward_mps=forward, lateral_mps=0.0))


@pytest.mark.parametrize("enabled", [True, False])
def test_planner_does_not_creep_into_a_wall_that_stopped_looming(enabled):
    planner = ThreatPlanner(near_field={"enabled": enabled})
    planner.update(_inp(_wall(1.6), 0.0, 0.5))  # 0.8 m ahead at 0.5 m/s
    # The drone braked; now hovering, the wall shows nothing and the planner sees a clear corridor.
    t, forward, ahead, speeds = 0.0, 0.0, 0.8, []
    for k in range(1, 46):
        t = k / FPS
        cmd = planner.update(_inp(None, t, forward))
        ahead -= cmd.forward_mps / FPS
        forward = cmd.forward_mps
        speeds.append(cmd.forward_mps)
    assert cmd.label is CommandLabel.FORWARD
    if enabled:
        # It closes to the standoff (0.4 m) and no further.
        assert ahead >= 0.4 - 0.02 and "near field" in cmd.reason
    else:
        assert ahead < 0.0  # the old behaviour: straight through where the wall is


def test_a_small_tracked_looming_box_is_not_remembered_a_wide_one_is():
    # A small tracked box looming at 1 s while flying 0.5 m/s is often a moving object (a kite):
    # ttc x own speed is no distance to it, and the tracker holds it itself.
    kite = Threat(bearing_deg=0.0, elevation_deg=0.0, ttc_s=1.0, in_corridor=True, confidence=1.0, source="looming",
                  track_id=7, box=(150.0, 110.0, 170.0, 130.0), size_deg=5.0)
    trunk = Threat(bearing_deg=0.0, elevation_deg=0.0, ttc_s=1.0, in_corridor=True, confidence=1.0, source="looming",
                   track_id=8, box=(120.0, 20.0, 200.0, 220.0), size_deg=25.0)
    planner = ThreatPlanner()
    planner.update(_inp(None, 0.0, 0.5, threats=[kite]))
    assert planner.memory.obstacles == []
    planner.update(_inp(None, 0.1, 0.5, threats=[trunk]))  # a wide one close ahead is kept
    assert len(planner.memory.obstacles) == 1
