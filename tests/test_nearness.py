"""Nearness from motion parallax: exact flows of known scenes, the planner's use of it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flowavoid.avoidance.base import PlannerInput
from flowavoid.avoidance.planner import ThreatPlanner
from flowavoid.egomotion.models import rotation_homography
from flowavoid.egomotion.nearness import NearnessSettings, estimate_nearness, travel_direction
from flowavoid.errors import ShapeError
from flowavoid.types import CameraModel, FlowField, Nearness, Telemetry

CAM = CameraModel(320, 240, 90.0)


def _yaw(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]])


def _wall_flow(side_m: float, velocity: tuple[float, float, float], dt_s: float,
               rotation: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact flow of a camera moving by ``velocity`` (camera frame) past a wall on its right
    (the plane x = ``side_m``; nothing else: far), and the true distance / speed per pixel."""
    ys, xs = np.mgrid[0:CAM.height, 0:CAM.width].astype(np.float64)
    ray = np.stack([(xs - CAM.cx) / CAM.fx, (ys - CAM.cy) / CAM.fy, np.ones_like(xs)], axis=-1)
    on_wall = ray[..., 0] > 1e-6
    scale = np.where(on_wall, side_m / np.maximum(ray[..., 0], 1e-6), 1e6)
    point = ray * scale[..., None] - np.asarray(velocity) * dt_s
    if rotation is not None:
        point = point @ rotation.T
    u = CAM.fx * point[..., 0] / point[..., 2] + CAM.cx - xs
    v = CAM.fy * point[..., 1] / point[..., 2] + CAM.cy - ys
    tau = np.where(on_wall, np.linalg.norm(ray * scale[..., None], axis=-1) / np.linalg.norm(velocity), np.inf)
    return np.stack([u, v], axis=-1).astype(np.float32), tau


def _true_bins(tau: np.ndarray, near: Nearness, band_deg: float = 15.0) -> np.ndarray:
    band = math.tan(math.radians(band_deg)) * CAM.fy
    rows = tau[int(CAM.cy - band):int(CAM.cy + band) + 1]
    cols = np.clip(np.searchsorted(np.linspace(0, CAM.width, near.bins + 1), np.arange(CAM.width), side="right") - 1,
                   0, near.bins - 1)
    return np.array([np.median(rows[:, cols == b]) for b in range(near.bins)])


@pytest.mark.parametrize("velocity", [(0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.5, 0.0, 0.5)],
                         ids=["forward", "sideways", "diagonal"])
def test_a_wall_beside_the_path_is_timed_by_its_parallax(velocity):
    flow, tau = _wall_flow(0.6, velocity, dt_s=1 / 15)
    speed = float(np.linalg.norm(velocity))
    near = estimate_nearness(FlowField(flow), CAM, dt_s=1 / 15, direction=np.asarray(velocity) / speed)
    truth = _true_bins(tau, near)
    ok = (truth < 4.0) & np.isfinite(near.tau_s)  # farther, a bin's few sampled columns see a steep gradient
    assert ok.sum() >= 6  # near the direction of travel the parallax is under its floor: far
    np.testing.assert_allclose(near.tau_s[ok], truth[ok], rtol=0.1)
    assert not np.isfinite(near.tau_s[: near.bins // 2 - 1]).any()  # the left half is far


def test_the_gyros_rotation_is_taken_out():
    velocity = (0.0, 0.0, 1.0)
    plain, _ = _wall_flow(0.6, velocity, dt_s=1 / 15)
    rotation = _yaw(2.0)  # 30 deg/s of yaw: 9 px per frame at the centre, more than most of the parallax
    turned, _ = _wall_flow(0.6, velocity, dt_s=1 / 15, rotation=rotation)
    a = estimate_nearness(FlowField(plain), CAM, dt_s=1 / 15, direction=velocity)
    b = estimate_nearness(FlowField(turned), CAM, dt_s=1 / 15, direction=velocity,
                          derotation=rotation_homography(rotation, CAM))
    c = estimate_nearness(FlowField(turned), CAM, dt_s=1 / 15, direction=velocity)
    both = np.isfinite(a.tau_s)
    assert both.sum() >= 8
    np.testing.assert_allclose(b.tau_s[both], a.tau_s[both], rtol=0.05)
    assert not np.allclose(np.where(np.isfinite(c.tau_s), c.tau_s, 0), np.where(both, a.tau_s, 0), rtol=0.05)


def test_motion_against_the_parallax_is_not_near():
    flow = np.zeros((CAM.height, CAM.width, 2), np.float32)
    flow[..., 0] = 6.0  # everything moves right while the drone sidesteps right: a moving scene, not a near one
    near = estimate_nearness(FlowField(flow), CAM, dt_s=0.1, direction=(1.0, 0.0, 0.0))
    assert near.valid and not np.isfinite(near.tau_s).any()


def test_noise_under_the_parallax_floor_reads_far():
    rng = np.random.default_rng(3)
    flow = rng.normal(0.0, 0.3, (CAM.height, CAM.width, 2)).astype(np.float32)
    near = estimate_nearness(FlowField(flow), CAM, dt_s=0.1, direction=(0.0, 0.0, 1.0),
                             settings=NearnessSettings(min_parallax_px=1.0))
    assert not np.isfinite(near.tau_s).any()


def test_no_direction_of_travel_measures_nothing():
    flow = np.full((CAM.height, CAM.width, 2), -4.0, np.float32)
    near = estimate_nearness(FlowField(flow), CAM, dt_s=0.1, direction=None)
    assert not near.valid and "direction" in near.why and not np.isfinite(near.tau_s).any()
    assert travel_direction(Telemetry(forward_mps=0.05, lateral_mps=0.0, vertical_mps=0.0), min_speed_mps=0.1) is None
    assert travel_direction(None, min_speed_mps=0.1) is None
    assert travel_direction(Telemetry(forward_mps=0.0, lateral_mps=0.0, vertical_mps=0.5),
                            min_speed_mps=0.1) == pytest.approx((0.0, -1.0, 0.0))


def test_a_flow_of_another_size_is_refused():
    with pytest.raises(ShapeError, match="320x240"):
        estimate_nearness(FlowField(np.zeros((120, 160, 2), np.float32)), CAM, dt_s=0.1, direction=(0, 0, 1))


# ---------------------------------------------------------------------------- the planner
def _near_right(tau_s: float) -> Nearness:
    edges = np.linspace(-45.0, 45.0, 9)
    tau = np.full(8, np.inf)
    tau[6:] = tau_s  # 22.5 to 45 deg right
    return Nearness(tau, edges)


def _step(planner: ThreatPlanner, t: float, nearness: Nearness | None, lateral: float = 0.5):
    tel = Telemetry(timestamp_s=t, yaw_deg=0.0, forward_mps=0.0, lateral_mps=lateral, vertical_mps=0.0)
    return planner.update(PlannerInput(threats=(), frame_shape=(240, 320), camera=CAM, timestamp_s=t,
                                       telemetry=tel, nearness=nearness))


def test_a_near_run_seen_twice_holds_the_drone_off_it():
    planner = ThreatPlanner()
    _step(planner, 0.0, _near_right(1.0))  # 0.5 m at 0.5 m/s: once is not enough
    assert planner.memory.obstacles == []
    _step(planner, 0.1, _near_right(1.0))
    assert len(planner.memory.obstacles) == 1
    (a, b), = planner.memory.body_segments()
    assert 0.0 < min(a[1], b[1]) and max(a[0], b[0]) < 0.5  # to the right, within reach
    # A sidestep right toward it at 0.5 m/s is cut to an approach of (distance - standoff) / tau.
    forward, lateral, why = planner.memory.limit(0.0, 0.5)
    assert why.startswith("near field")
    pts = np.linspace(np.asarray(a), np.asarray(b), 501)
    q = pts[np.argmin(np.hypot(pts[:, 0], pts[:, 1]))]
    dist = float(np.hypot(*q))
    cfg = planner.memory.settings
    approach = (forward * q[0] + lateral * q[1]) / dist
    assert approach == pytest.approx((dist - cfg.standoff_m) / cfg.approach_tau_s, abs=0.02)
    assert approach < 0.5 * q[1] / dist - 0.05  # less than the sidestep would have closed


def test_a_single_frame_of_near_parallax_is_not_remembered():
    planner = ThreatPlanner()
    for i, near in enumerate([_near_right(1.0), None, _near_right(1.0), _near_right(9.0)]):
        _step(planner, 0.1 * i, near)
    assert planner.memory.obstacles == []
    off = ThreatPlanner(nearness_max_m=0.0)
    for i in range(3):
        _step(off, 0.1 * i, _near_right(1.0))
    assert off.memory.obstacles == []


def test_the_pipeline_measures_nearness_only_when_asked():
    from flowavoid.pipeline import Pipeline
    from flowavoid.testing import textured_image, shift_image
    from flowavoid.types import Frame

    img = textured_image(240, 320, seed=1)
    frames = [Frame(shift_image(img, -3.0 * i, 0.0), i / 15, i) for i in range(3)]
    tel = Telemetry(timestamp_s=0.0, yaw_deg=0.0, forward_mps=0.0, lateral_mps=0.5, vertical_mps=0.0)
    for enabled in (False, True):
        p = Pipeline.from_preset("default", {"nearness": {"enabled": enabled}})
        out = [p.process(f, tel) for f in frames][-1]
        assert (out.nearness is not None) is enabled
        if enabled:  # 3 px per frame at 15 fps sideways at 0.5 m/s: f = 160 px, so about 3.6 s (1.8 m) away
            assert out.nearness.valid
            mid = out.nearness.tau_s[out.nearness.bins // 2 - 2: out.nearness.bins // 2 + 2]
            np.testing.assert_allclose(mid, 160 / 3 / 15, rtol=0.2)
        event = out.to_event()  # the events file carries it
        if enabled:
            assert event["nearness"]["valid"] and len(event["nearness"]["tau_s"]) == out.nearness.bins
            assert event["nearness"]["tau_s"][out.nearness.bins // 2] == pytest.approx(160 / 3 / 15, rel=0.2)
        else:
            assert event["nearness"] is None


def test_a_moving_objects_bins_can_be_left_out():
    from flowavoid.types import Threat

    walker = Threat(bearing_deg=33.75, elevation_deg=0.0, ttc_s=math.inf, in_corridor=False, confidence=1.0,
                    source="track", track_id=7, box=(float(CAM.width) * 0.75, 100.0, float(CAM.width) - 1.0, 140.0),
                    size_deg=20.0)

    def fly(**settings):
        planner = ThreatPlanner(**settings)
        for i in range(3):
            tel = Telemetry(timestamp_s=0.1 * i, yaw_deg=0.0, forward_mps=0.0, lateral_mps=0.5, vertical_mps=0.0)
            planner.update(PlannerInput(threats=(walker,), frame_shape=(240, 320), camera=CAM, timestamp_s=0.1 * i,
                                        telemetry=tel, nearness=_near_right(1.0)))
        return planner.memory.obstacles

    assert len(fly()) == 1  # by default a near run is a near run
    assert fly(nearness_skip_moving=True) == []  # inside the walker's box: its own motion, not its distance


# ---------------------------------------------------------------------------- reach and the memory's check
def test_reach_is_where_a_static_point_moves_by_the_parallax_floor():
    flow, _ = _wall_flow(0.6, (1.0, 0.0, 0.0), dt_s=1 / 15)
    near = estimate_nearness(FlowField(flow), CAM, dt_s=1 / 15, direction=(1.0, 0.0, 0.0))
    # Sideways travel: straight ahead alpha = 90 deg, so the reach is dt x f / 1 px (f = 160 px).
    mid = near.reach_s[near.bins // 2 - 1: near.bins // 2 + 1]
    np.testing.assert_allclose(mid, 160 / 15, rtol=0.05)
    # Forward travel: no reach within min_alpha_deg of the axis, then growing outwards.
    ahead = estimate_nearness(FlowField(flow), CAM, dt_s=1 / 15, direction=(0.0, 0.0, 1.0))
    assert ahead.reach_s[near.bins // 2] == 0.0 and ahead.reach_s[0] > ahead.reach_s[near.bins // 2 - 4] > 0.0


def _memory_with_wall_ahead(depth_m: float = 0.6, **settings):
    from flowavoid.avoidance.nearfield import NearFieldMemory, NearFieldSettings, Sighting

    memory = NearFieldMemory(NearFieldSettings(parallax_check=True, **settings))
    memory.update(0.0, forward_mps=0.0, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
                  sightings=[Sighting(-30.0, 30.0, math.nan, depth_m=depth_m)])
    assert len(memory.obstacles) == 1
    return memory


def _parallax(tau_of_bearing, reach_s: float = 10.0) -> Nearness:
    edges = np.linspace(-45.0, 45.0, 19)
    mids = np.radians(0.5 * (edges[:-1] + edges[1:]))
    return Nearness(np.array([tau_of_bearing(m) for m in mids], np.float64), edges, reach_s=np.full(18, reach_s))


def _sidestep(memory, near: Nearness, frames: int, t0: float = 0.1, speed: float = 0.3) -> None:
    for i in range(frames):  # sliding right along the segment: its distance stays 0.6 m
        memory.update(t0 + 0.1 * i, forward_mps=0.0, lateral_mps=speed, yaw_deg=0.0, yaw_rate_dps=0.0,
                      sightings=[], nearness=near, speed_mps=speed)


def test_a_segment_the_parallax_sees_through_is_forgotten():
    memory = _memory_with_wall_ahead()
    clear = _parallax(lambda m: math.inf)  # 0.6 m at 0.3 m/s is 2 s, well within a 10 s reach
    _sidestep(memory, clear, 2)
    assert len(memory.obstacles) == 1 and memory.obstacles[0].parallax_misses == 2
    _sidestep(memory, clear, 1, t0=0.3)
    assert memory.obstacles == []


def test_a_segment_the_parallax_sees_is_kept_and_ages_as_before():
    memory = _memory_with_wall_ahead()
    wall = _parallax(lambda m: 0.6 / math.cos(m) / 0.3 if abs(math.degrees(m)) < 40 else math.inf)
    clear = _parallax(lambda m: math.inf)
    _sidestep(memory, clear, 2)
    _sidestep(memory, wall, 1, t0=0.3)  # agreeing restarts the count
    _sidestep(memory, clear, 2, t0=0.4)
    assert len(memory.obstacles) == 1 and memory.obstacles[0].parallax_misses == 2
    assert memory.obstacles[0].unseen_s == pytest.approx(0.5)  # its age is the sightings' business


def test_no_verdict_beyond_the_parallaxs_reach_or_without_the_check():
    memory = _memory_with_wall_ahead()
    _sidestep(memory, _parallax(lambda m: math.inf, reach_s=4.0), 6)  # 2 s x margin 3 > 4 s: could not see it
    assert len(memory.obstacles) == 1 and memory.obstacles[0].parallax_misses == 0
    off = _memory_with_wall_ahead()
    off.settings = off.settings.model_copy(update={"parallax_check": False})
    _sidestep(off, _parallax(lambda m: math.inf), 6)
    assert len(off.obstacles) == 1


def test_only_the_bins_over_the_segment_count():
    memory = _memory_with_wall_ahead()  # -30 to +30 deg
    inside = _parallax(lambda m: 2.0 / math.cos(m) if abs(math.degrees(m)) < 30 else math.inf)
    _sidestep(memory, inside, 6)
    assert len(memory.obstacles) == 1
    outside = _parallax(lambda m: 2.0 if abs(math.degrees(m)) > 35 else math.inf)
    _sidestep(memory, outside, 3, t0=1.0)
    assert memory.obstacles == []


def test_a_moving_objects_bins_say_nothing_about_a_segment():
    from flowavoid.types import Threat

    walker = Threat(bearing_deg=0.0, elevation_deg=0.0, ttc_s=math.inf, in_corridor=True, confidence=1.0,
                    source="track", track_id=3, box=(40.0, 80.0, 280.0, 160.0), size_deg=60.0)
    def remembered(threats):
        planner = ThreatPlanner(near_field={"parallax_check": True})
        planner.memory = _memory_with_wall_ahead()
        for i in range(5):
            t = 0.1 * (i + 1)
            tel = Telemetry(timestamp_s=t, yaw_deg=0.0, forward_mps=0.0, lateral_mps=0.3, vertical_mps=0.0)
            planner.update(PlannerInput(threats=threats, frame_shape=(240, 320), camera=CAM, timestamp_s=t,
                                        telemetry=tel, nearness=_parallax(lambda m: math.inf)))
        return planner.memory.obstacles

    assert remembered(()) == []  # the planner's own check: the parallax sees through the segment
    assert len(remembered((walker,))) == 1  # the walker fills its bins, which read far: its own motion
