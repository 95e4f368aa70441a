"""Looming only on a collision course (issue 10): a surface that looms surrounds its focus of expansion.

Exact flow fields first (the answer is the geometry), then the generated scenes of
:mod:`flowavoid.evaluation.looming_scenes` through the default pipeline.
"""

import math

import numpy as np
import pytest

from flowavoid.egomotion.looming import LoomingEstimator, open_arc_deg
from flowavoid.errors import ConfigError
from flowavoid.evaluation.looming_scenes import NEGATIVE_KINDS, SCENE_KINDS, SceneObject, make_scene, scene_objects
from flowavoid.types import CameraModel, FlowField, Frame

W, H = 320, 240
CAM = CameraModel(W, H)
GY, GX = np.mgrid[0:H, 0:W].astype(np.float32)
OFF = {"max_open_arc_deg": 360.0, "confirm_frames": 1}  # the release before the collision-course test


def radial(tau_frames, foe):
    return np.dstack([(GX - foe[0]) / tau_frames, (GY - foe[1]) / tau_frames]).astype(np.float32)


def test_open_arc_of_cells_around_a_point():
    t = np.linspace(0, 2 * np.pi, 96, endpoint=False)
    ring = np.concatenate([r * np.column_stack([np.cos(t), np.sin(t)]) for r in (20.0, 40.0)])
    assert open_arc_deg(ring, np.ones(len(ring), bool)) == 0.0
    assert open_arc_deg(ring, ring[:, 1] > 1e-6) == pytest.approx(180.0, abs=30.0)  # only below the point
    assert open_arc_deg(ring, np.zeros(len(ring), bool)) == 360.0
    assert open_arc_deg(np.zeros((0, 2)), np.zeros(0, bool)) == 360.0
    # A blob beside the point: everything in its directions holds, the point is still outside it.
    blob = np.random.default_rng(0).uniform((60, -20), (120, 20), (200, 2))
    assert open_arc_deg(blob, np.ones(len(blob), bool)) >= 270.0
    # The nearest cells decide: the surface around the point, still background beyond it.
    near = np.hypot(ring[:, 0], ring[:, 1]) < 30
    assert open_arc_deg(ring, near, nearest=2) == 0.0
    assert open_arc_deg(ring, ~near, nearest=2) == 360.0


def _object_flow(box, foe, tau_frames):
    """A hovering camera (no background flow) and one object whose flow expands about ``foe``."""
    x0, y0, x1, y1 = box
    flow = np.zeros((H, W, 2), np.float32)
    flow[y0:y1, x0:x1] = radial(tau_frames, foe)[y0:y1, x0:x1]
    return FlowField(flow)


BOX = (140, 80, 220, 160)  # 80 x 80 px right of centre


@pytest.mark.parametrize("foe, approaching", [
    ((180.0, 120.0), True),    # head-on: the FOE at its centre
    ((200.0, 100.0), True),    # on course, off-centre: the FOE still on the object
    ((80.0, 120.0), False),    # passing on its left: the FOE 60 px beside it
    ((180.0, 30.0), False),    # passing below the camera: the FOE above it
    ((300.0, 200.0), False),   # passing diagonally
])
def test_an_object_looms_only_when_its_foe_lies_on_it(foe, approaching):
    flow = _object_flow(BOX, foe, 20.0)
    looming = LoomingEstimator(confirm_frames=1).estimate(flow, CAM, dt_s=1 / 30)
    assert (looming.source == "region") == approaching, looming.why
    if approaching:
        assert looming.ttc_s == pytest.approx(20 / 30, rel=0.2)
        assert looming.foe == pytest.approx(foe, abs=6.0)


def test_passing_objects_loomed_before_the_collision_course_test():
    # The test above can fail: without the collision-course test a pass-by object looms.
    flow = _object_flow(BOX, (180.0, 30.0), 20.0)
    assert LoomingEstimator(**OFF).estimate(flow, CAM, dt_s=1 / 30).source == "region"


def _traffic_flow():
    """A static camera over a road: the lower part of the view expands about the road's vanishing
    point near its top edge (vehicles driving toward the camera, filling the corridor's lower part);
    the road around the vanishing point is still."""
    vp = (CAM.cx, 70.0)  # just above the corridor
    flow = np.zeros((H, W, 2), np.float32)
    flow[82:, 40:280] = radial(30.0, vp)[82:, 40:280]
    return FlowField(flow), vp


def test_traffic_filling_the_corridor_below_its_vanishing_point_is_not_a_wall():
    flow, vp = _traffic_flow()
    old = LoomingEstimator(**OFF).estimate(flow, CAM, dt_s=1 / 25)
    assert old.source == "frame" and old.ttc_s == pytest.approx(30 / 25, rel=0.1)  # the false alarm it was
    est = LoomingEstimator(confirm_frames=1)
    new = est.estimate(flow, CAM, dt_s=1 / 25)
    assert new.source == "", new.why
    assert est.debug["open_arc_deg"] >= 180.0
    assert "not a collision course" in new.why
    assert new.ttc_s == pytest.approx(old.ttc_s)  # still reported, with its FOE
    assert new.foe == pytest.approx(vp, abs=5.0)


@pytest.mark.parametrize("foe", [(CAM.cx, CAM.cy), (100.0, 80.0), (250.0, 170.0)])
def test_a_wall_ahead_still_looms_wherever_its_foe_is_in_view(foe):
    looming = LoomingEstimator(confirm_frames=1).estimate(FlowField(radial(20.0, foe)), CAM, dt_s=1 / 30)
    assert looming.source == "frame" and looming.ttc_s == pytest.approx(20 / 30, rel=0.02)
    est = LoomingEstimator(confirm_frames=1)
    est.estimate(FlowField(radial(20.0, foe)), CAM, dt_s=1 / 30)
    assert est.debug["open_arc_deg"] == 0.0


def test_a_wall_with_a_gap_beside_the_foe_still_looms():
    flow = radial(20.0, (CAM.cx, CAM.cy))
    flow[:, 175:215] = radial(400.0, (CAM.cx, CAM.cy))[:, 175:215]  # the gap starts 15 px right of the FOE
    looming = LoomingEstimator(confirm_frames=1).estimate(FlowField(flow), CAM, dt_s=1 / 30)
    assert looming.source == "frame" and len(looming.columns) == 2


def test_a_looming_is_declared_once_two_frames_agree_and_reported_from_the_first():
    est, centre, dt = LoomingEstimator(), (CAM.cx, CAM.cy), 1 / 30
    first = est.estimate(FlowField(radial(30.0, centre)), CAM, dt_s=dt)
    assert first.source == "" and "to be confirmed (1 of 2 frames)" in first.why
    assert first.ttc_s == pytest.approx(1.0, rel=0.01)  # the TTC from the first frame
    second = est.estimate(FlowField(radial(29.0, centre)), CAM, dt_s=dt)  # one frame closer
    assert second.source == "frame" and second.ttc_s == pytest.approx(29 / 30, rel=0.01)
    # A frame that does not loom, or a TTC that does not follow, starts over; so does reset().
    assert est.estimate(FlowField(np.zeros((H, W, 2), np.float32)), CAM, dt_s=dt).source == ""
    assert est.estimate(FlowField(radial(28.0, centre)), CAM, dt_s=dt).source == ""
    assert est.estimate(FlowField(radial(27.0, centre)), CAM, dt_s=dt).source == "frame"
    assert est.estimate(FlowField(radial(70.0, centre)), CAM, dt_s=dt).source == ""  # 0.9 s -> 2.3 s
    est.reset()
    assert est.estimate(FlowField(radial(20.0, centre)), CAM, dt_s=dt).source == ""
    assert LoomingEstimator(confirm_frames=1).estimate(FlowField(radial(20.0, centre)), CAM, dt_s=dt).source == "frame"


def test_the_setting_is_validated():
    with pytest.raises(ConfigError, match="max_open_arc_deg"):
        LoomingEstimator(max_open_arc_deg=10.0)


# --------------------------------------------------------------------------------------------
# Generated scenes: the answer by construction


def test_scene_objects_know_whether_they_are_on_a_collision_course():
    head_on = SceneObject((1.0, 0.5, 5.0), (-0.5, -0.25, -2.5), 1.0)  # reaches (0, 0, 0) at 2 s
    assert head_on.on_collision_course() and head_on.ttc_s(1.0) == pytest.approx(1.0)
    beside = SceneObject((1.0, 0.0, 5.0), (0.0, 0.0, -2.5), 1.0)  # passes 1 m to the right
    assert not beside.on_collision_course() and beside.on_collision_course(body_radius_m=0.6)
    crossing = SceneObject((-2.0, 0.0, 3.0), (2.0, 0.0, 0.0), 1.0)
    assert not crossing.on_collision_course() and math.isinf(crossing.ttc_s(0.5))


def test_generated_objects_miss_the_camera_or_hit_it_as_their_kind_says():
    for seed in range(300):
        for obj in scene_objects("head_on", seed=seed):
            assert obj.on_collision_course(), seed
        for kind in ("crossing", "passing", "traffic", "hover"):
            for obj in scene_objects(kind, seed=seed):
                # missing by more than a small drone's body (0.2 m) beyond the object's outline
                assert not obj.on_collision_course(body_radius_m=0.2), (kind, seed)
        (obj,) = scene_objects("passing", seed=seed)  # its focus of expansion lies beside its image
        x, y, z = obj.start_m
        vx, vy, vz = obj.velocity_mps
        off_x, off_y = abs(vx / vz - x / z), abs(vy / vz - y / z)  # FOE minus centre, in units of the focal length
        assert off_x > obj.size_m / 2 / z or off_y > obj.aspect * obj.size_m / 2 / z, seed
    assert scene_objects("foliage", seed=0) == ()


@pytest.mark.parametrize("seed", range(3))
def test_generated_scenes_hold_their_answer(seed):
    for kind in SCENE_KINDS:
        scene = make_scene(kind, seed=seed, n_frames=2)
        assert scene.approaching == (kind == "head_on"), (kind, seed)
        assert len(scene.frames) == 2 and scene.frames[0].shape == (H, W, 3) and scene.frames[0].dtype == np.uint8
    scene = make_scene("head_on", seed=seed, n_frames=10)
    visible = np.isfinite(scene.boxes).all(axis=1)
    assert visible.any()
    assert np.all(np.diff(scene.ttc_s[visible]) == pytest.approx(-1 / scene.fps))  # exact, 1 s per s
    again = make_scene("head_on", seed=seed, n_frames=10)
    assert all(np.array_equal(x, y) for x, y in zip(scene.frames, again.frames))  # deterministic


def test_make_scene_names_the_kinds_on_a_bad_one():
    with pytest.raises(ConfigError, match="head_on"):
        make_scene("tornado", seed=0)
    with pytest.raises(ConfigError, match="n_frames"):
        make_scene("hover", seed=0, n_frames=1)


def _run(scene, looming_params=None):
    from flowavoid.pipeline import Pipeline

    pipeline = Pipeline.from_preset("default", {"looming": {"params": looming_params}} if looming_params else None)
    out = {}
    for i, image in enumerate(scene.frames):
        result = pipeline.process(Frame(image, i / scene.fps, i))
        if result is not None:
            out[i] = result
    return out


@pytest.mark.slow
@pytest.mark.parametrize("kind", NEGATIVE_KINDS)
def test_nothing_on_a_collision_course_never_looms_through_the_default_pipeline(kind):
    scene = make_scene(kind, seed=7, n_frames=24)
    fired = [i for i, r in _run(scene).items() if "looming" in r.detections.kinds]
    assert not fired, (kind, fired)


@pytest.mark.slow
def test_traffic_passing_below_the_camera_loomed_before_and_no_longer_does():
    scene = make_scene("traffic", seed=6, n_frames=26)  # a seed where the release before this test fired
    old = [i for i, r in _run(scene, OFF).items() if "looming" in r.detections.kinds]
    new = _run(scene)
    assert len(old) >= 3, old
    assert not [i for i, r in new.items() if "looming" in r.detections.kinds]


@pytest.mark.slow
def test_an_object_on_a_collision_course_is_seen_with_its_time_to_contact():
    scene = make_scene("head_on", seed=7, n_frames=40)
    results = _run(scene)
    seen = total = 0
    for i, r in results.items():
        box = scene.boxes[i]
        if not (scene.ttc_s[i] < 2.0 and np.isfinite(box).all()):
            continue
        total += 1
        dets = r.detections
        ttc = dets.ttc_s if dets.ttc_s is not None else np.full(len(dets), np.inf)
        seen += any(float(ttc[j]) < 3.0 and dets.xyxy[j][0] <= box[2] and dets.xyxy[j][2] >= box[0]
                    and dets.xyxy[j][1] <= box[3] and dets.xyxy[j][3] >= box[1] for j in range(len(dets)))
    assert total >= 10 and seen >= 0.6 * total, (seen, total)
