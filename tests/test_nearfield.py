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


def probe_memory(**kw) -> NearFieldMemory:
    """A memory holding a wall 0.5 m ahead (seen once at 0.5 m/s, time to contact 1 s), then 3 s
    of hovering in front of it: quiet long enough to be probed after 2 s."""
    m = memory(**{**dict(still_mps=0.05, probe_after_s=2.0, probe_mps=0.25, probe_min_m=0.25, miss_frames=8,
                         check_speed_mps=0.2, check_ttc_s=2.0, margin_m=0.0), **kw})
    m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
             sightings=[Sighting(-20.0, 20.0, ttc_s=1.0)])
    fly(m, 0.0, 1.5)
    assert m.limit(1.0, 0.0)[0] < 0.25  # not probed yet: (0.5 - standoff) / tau 1 s
    fly(m, 1.5, 1.5)
    return m


def test_a_quiet_segment_is_probed_a_phantom_goes_a_wall_that_looms_again_stays():
    phantom = probe_memory()
    forward, _, why = phantom.limit(1.0, 0.0)
    assert forward == pytest.approx(0.25) and "probing" in why
    fly(phantom, 3.0, 0.7, forward=0.25)  # creeping closer, nothing looms: 8 misses and it is gone
    assert phantom.obstacles == []
    wall = probe_memory()
    fly(wall, 3.0, 0.7, forward=0.25, sightings=[Sighting(-20.0, 20.0, ttc_s=1.0)])  # 0.25 m away, looming
    assert len(wall.obstacles) == 1
    assert wall.obstacles[0].depth_m == pytest.approx(0.25)
    assert wall.limit(1.0, 0.0)[0] < 0.0  # seen again: inside the standoff, it backs off, no probe


def test_with_confirm_factor_only_a_sighting_that_fits_the_distance_confirms_a_segment():
    noise = [Sighting(-20.0, 20.0, ttc_s=20.0)]  # 20 s at 0.25 m/s: 5 m, not the segment 0.45 m away
    kept, refuted = probe_memory(), probe_memory(confirm_factor=2.0)
    for m in (kept, refuted):
        fly(m, 3.0, 0.7, forward=0.25, sightings=noise)
    assert len(kept.obstacles) == 1  # any sighting in its direction confirms it
    assert refuted.obstacles == []
    hovering = probe_memory(confirm_factor=2.0)
    fly(hovering, 3.0, 5.0, sightings=[Sighting(-20.0, 20.0, ttc_s=1.0)])  # no closing speed: no confirmation
    assert hovering.obstacles[0].quiet_s == pytest.approx(8.0)
    wall = probe_memory(confirm_factor=2.0)
    fly(wall, 3.0, 0.7, forward=0.25, sightings=[Sighting(-20.0, 20.0, ttc_s=1.2)])  # 0.3 m: it fits
    assert len(wall.obstacles) == 1 and wall.obstacles[0].quiet_s == 0.0


def test_a_probe_stops_at_probe_min_m_and_is_off_by_default():
    m = probe_memory(standoff_m=0.6, check_speed_mps=5.0)  # no miss check: the segment stays
    assert m.limit(1.0, 0.0)[0] == pytest.approx(0.25)  # 0.5 m away: inside the standoff, probed all the same
    fly(m, 3.0, 1.2, forward=0.25)  # 0.3 m closer: 0.2 m from it, below probe_min_m
    assert len(m.obstacles) == 1
    assert m.limit(1.0, 0.0)[0] == pytest.approx(-0.2)  # no probe there: it backs off at retreat_mps
    off = memory(still_mps=0.05, margin_m=0.0)
    off.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
               sightings=[Sighting(-20.0, 20.0, ttc_s=1.0)])
    fly(off, 0.0, 30.0)
    assert off.limit(1.0, 0.0)[0] == pytest.approx(0.1)  # never probed: waits in front of it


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


def test_passing_says_how_far_to_slide_round_what_holds_the_way_ahead():
    m = memory(margin_m=0.0)
    assert m.passing(1.0, 0.15) is None  # nothing remembered
    # 0.5 m ahead (ttc 1 s at 0.5 m/s), from 0.3 m left to 0.1 m right of the axis.
    left_deg, right_deg = -math.degrees(math.atan(0.6)), math.degrees(math.atan(0.2))
    m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
             sightings=[Sighting(left_deg, right_deg, ttc_s=1.0)])
    left, right = m.passing(1.0, 0.15)
    depth = 0.5 * math.cos(math.radians((left_deg + right_deg) / 2))  # the closing speed on the sighting's middle
    assert left == pytest.approx(0.6 * depth + 0.4) and right == pytest.approx(0.2 * depth + 0.4)  # each end + the standoff
    # 0.9 m ahead a cruise-speed command is only slowed (to 0.5 m/s), not held: nothing to pass.
    far = memory(margin_m=0.0)
    far.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
               sightings=[Sighting(left_deg, right_deg, ttc_s=1.8)])
    assert far.passing(1.0, 0.15) is None


def _hover_in_front_of(planner, left_deg, right_deg, seconds, goal):
    """A wall remembered 0.5 m ahead (seen looming at 1 s while flying 0.5 m/s), then frames with
    nothing looming, the goal ``goal`` degrees off the axis; the drone moves as commanded
    (telemetry = the last command, no heading). Returns the commands and the sideways offsets."""
    planner.memory.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
                          sightings=[Sighting(left_deg, right_deg, ttc_s=1.0)])
    cmds, offsets, fwd, lat, y = [], [], 0.0, 0.0, 0.0
    for k in range(1, int(seconds * FPS) + 1):
        t = k / FPS
        cmd = planner.update(PlannerInput(threats=(), frame_shape=(240, 320), camera=CAMERA, timestamp_s=t,
                                          goal_bearing_deg=goal,
                                          telemetry=Telemetry(timestamp_s=t, yaw_deg=math.nan, forward_mps=fwd,
                                                              lateral_mps=lat)))
        fwd, lat = cmd.forward_mps, cmd.lateral_mps
        y += lat / FPS
        cmds.append(cmd)
        offsets.append(y)
    return cmds, offsets


#: No turning (toward the goal, or with a slide): the body frame stays the wall's frame.
NO_YAW = {"max_goal_yaw_rate_dps": 0.0, "slide_yaw_deg": 0.0}


def test_a_drone_held_by_a_remembered_wall_slides_toward_the_goal_and_goes_on_past_its_end():
    # Without the slide the drone waits in front of the wall for good (the old behaviour).
    cmds, offsets = _hover_in_front_of(ThreatPlanner(**NO_YAW), -30.0, 30.0, 4.0, goal=20.0)
    assert max(abs(y) for y in offsets) < 0.01 and cmds[-1].forward_mps < 0.15
    # With it: toward the goal's side (right), along the wall, then forward past its end.
    cmds, offsets = _hover_in_front_of(ThreatPlanner(memory_slide=True, **NO_YAW), -30.0, 30.0, 6.0, goal=20.0)
    first = next(c for c in cmds if c.reason.startswith("slide"))
    assert first.label is CommandLabel.RIGHT and first.lateral_mps > 0.0
    end = 0.5 * math.tan(math.radians(30.0)) + 0.4  # the segment's right end plus the standoff
    assert offsets[-1] > end - 0.05
    assert cmds[-1].label is CommandLabel.FORWARD and cmds[-1].forward_mps > 0.5
    # The goal on the left: to the left; with slide_yaw_deg the slide also turns toward its side.
    cmds, _ = _hover_in_front_of(ThreatPlanner(memory_slide=True), -30.0, 30.0, 1.0, goal=-20.0)
    first = next(c for c in cmds if c.reason.startswith("slide"))
    assert first.label is CommandLabel.LEFT and first.lateral_mps < 0.0 and first.yaw_rate_dps < 0.0


def test_a_slide_turns_back_after_its_leg_and_the_next_leg_is_twice_as_long():
    # A wall far wider than the leg: right for 0.6 m, then left (it would go 1.2 m).
    planner = ThreatPlanner(memory_slide=True, slide_leg_m=0.6, **NO_YAW)
    cmds, offsets = _hover_in_front_of(planner, -80.0, 80.0, 12.0, goal=20.0)
    slides = [(c.lateral_mps, y) for c, y in zip(cmds, offsets) if c.reason.startswith("slide")]
    turn = next(i for i, (lat, _) in enumerate(slides) if i > 0 and lat < 0.0 < slides[i - 1][0])
    assert slides[turn][1] == pytest.approx(0.6, abs=0.1)
    assert min(y for _, y in slides[turn:]) < -0.3  # well past where it started, to the left
