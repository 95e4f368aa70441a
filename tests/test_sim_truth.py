"""Rendering geometry and exact ground truth: the pixel convention, depth, flow (warp checks),
the focus of expansion, occlusions, moving-object masks and boxes, time to contact."""

from __future__ import annotations

import math

import numpy as np
import pytest

# pybullet is a dependency, not an extra: a missing one is an error here, not a skip.
import pybullet  # noqa: E402, F401

from flowavoid.sim.camera import camera_rotation, pixel_rays, projection_matrix  # noqa: E402
from flowavoid.sim.env import SimEnv  # noqa: E402
from flowavoid.sim.geometry import Box, Sphere  # noqa: E402
from flowavoid.sim.scenarios import wall_segment  # noqa: E402
from flowavoid.sim.scene import Scene  # noqa: E402
from flowavoid.sim.spec import ObjectSpec, PartSpec, SceneSpec  # noqa: E402
from flowavoid.sim.trajectories import Linear, Static  # noqa: E402
from flowavoid.sim.truth import compute_flow  # noqa: E402
from flowavoid.testing import warp_backward  # noqa: E402
from flowavoid.types import CameraModel, Command  # noqa: E402


def _spec(*objects: ObjectSpec, ground: str = "concrete") -> SceneSpec:
    return SceneSpec("custom", 0, (0.0, 0.0, 1.5), (20.0, 0.0, 1.5), objects, ground_texture=ground)


# ---------------------------------------------------------------------------------- rendering
@pytest.mark.parametrize("size", [(320, 240), (160, 120), (201, 151)])
def test_rendered_pixels_follow_the_camera_model(size):
    """Sweep a wall edge by fractions of a pixel: pixel i is covered exactly when its centre
    (CameraModel convention, cx = (W - 1) / 2) lies beyond the projected edge."""
    cam = CameraModel(*size)
    z = 5.0
    speed = 1.0
    # The wall's left edge sits at camera X = 0 at t = 0 and moves right (world -y) at 1 m/s.
    sweep_x = ObjectSpec("wall", "wall", (PartSpec(Box((0.05, 10.0, 10.0)), texture="concrete"),),
                         Linear((z + 0.05, -10.0, 1.5), (0.0, -speed, 0.0), yaw_rad=0.0))
    with Scene(_spec(sweep_x), cam) as scene:
        for s in (0.1, 0.35, 0.6, 0.9, 1.4):
            x_edge = s * z / cam.fx  # camera X of an edge at u = cx + s
            scene.set_time(x_edge / speed)
            out = scene.render(camera_rotation(0.0), np.array([0.0, 0.0, 1.5]))
            row = out.part[cam.height // 2]
            assert int(np.argmax(row == 0)) == math.ceil(cam.cx + s)
    # The same vertically: the wall's top edge sinks (world -z) from the optical axis.
    sweep_y = ObjectSpec("wall", "wall", (PartSpec(Box((0.05, 10.0, 10.0)), texture="concrete"),),
                         Linear((z + 0.05, 0.0, 1.5 - 10.0), (0.0, 0.0, -speed), yaw_rad=0.0))
    with Scene(_spec(sweep_y), cam) as scene:
        for s in (0.1, 0.35, 0.6, 0.9, 1.4):
            scene.set_time(s * z / cam.fy / speed)
            out = scene.render(camera_rotation(0.0), np.array([0.0, 0.0, 1.5]))
            col = out.part[:, cam.width // 2]
            assert int(np.argmax(col == 0)) == math.ceil(cam.cy + s)


def test_depth_is_metric_z_along_the_optical_axis():
    cam = CameraModel(320, 240)
    with Scene(_spec(), cam) as scene:
        out = scene.render(camera_rotation(0.4), np.array([0.3, -0.2, 1.5]))
    ry = pixel_rays(cam)[:, 0, 1]
    rows = np.arange(130, 240, 10)
    expected = 1.5 / ry[rows]  # the ground plane seen by a level camera 1.5 m up
    assert np.allclose(out.depth_m[rows].mean(axis=1), expected, rtol=2e-4)
    assert np.all(np.isinf(out.depth_m[:100])) and np.all(out.part[:100] == -1)  # sky above the horizon
    assert out.image.shape == (240, 320, 3) and out.image.dtype == np.uint8


def test_projection_matrix_validation():
    with pytest.raises(ValueError):
        projection_matrix(CameraModel(320, 240), 1.0, 0.5)


# ---------------------------------------------------------------------------------- flow truth
def test_compute_flow_of_a_translating_camera_over_a_plane():
    """No renderer: a fronto-parallel plane 4 m away, the camera moves 0.2 m right."""
    cam = CameraModel(64, 48)
    rays = pixel_rays(cam)
    depth = np.full((48, 64), 4.0, np.float32)
    part = np.zeros((48, 64), np.int32)
    r = camera_rotation(0.0)
    c0 = np.array([0.0, 0.0, 1.5])
    c1 = c0 + 0.2 * r[:, 0]  # along the camera's x (right)
    ft = compute_flow(depth, part, (r, c0), (r, c1), depth, part, cam, rays)
    assert np.allclose(ft.flow[..., 0][~ft.occluded], -cam.fx * 0.2 / 4.0, atol=1e-4)
    assert np.allclose(ft.flow[..., 1], 0.0, atol=1e-5)
    # The columns that leave the image on the left are marked.
    shift = cam.fx * 0.2 / 4.0
    assert ft.out_of_frame[:, : int(shift) - 1].all() and not ft.out_of_frame[:, int(shift) + 1:].any()


def _warp_errors(env: SimEnv, command: Command, steps: int = 6, moving_only: bool = False) -> np.ndarray:
    """Mean |frame_t - warp(frame_t+1, flow)| over photometrically valid pixels (depth < 12 m),
    with the true flow, the flow shifted by 1 px and zero flow; averaged from step 2 on."""
    obs = env.reset(seed=0)
    prev, prev_truth = obs.frame.image.astype(np.float32), env.truth()
    rows = []
    for i in range(steps):
        result = env.step(command)
        ft = env.flow_truth()
        cur = result.observation.frame.image.astype(np.float32)
        sel = ft.photometric_valid & (prev_truth.depth_m < 12.0)
        if moving_only:
            sel &= prev_truth.moving_labels > 0
        assert sel.sum() > 200
        true = np.abs(warp_backward(cur, ft.flow) - prev).mean(axis=2)[sel].mean()
        shifted = np.abs(warp_backward(cur, ft.flow + np.float32([1.0, 0.0])) - prev).mean(axis=2)[sel].mean()
        zero = np.abs(cur - prev).mean(axis=2)[sel].mean()
        if i >= 2:
            rows.append((true, shifted, zero))
        prev, prev_truth = cur, env.truth()
    return np.mean(rows, axis=0)


@pytest.mark.parametrize("command", [Command(forward_mps=1.0, lateral_mps=1.0), Command(yaw_rate_dps=30.0)],
                         ids=["translating", "yawing"])
def test_warping_the_next_frame_by_the_true_flow_reproduces_the_frame(command):
    env = SimEnv(scenario="wall", scenario_settings={"distance_m": 5.0})
    true, shifted, zero = _warp_errors(env, command)
    env.close()
    assert true < 2.0  # grey levels, out of 255
    assert true < 0.7 * shifted and true < 0.5 * zero


def test_warp_check_on_an_independently_moving_object():
    box = ObjectSpec("box", "box", (PartSpec(Box((0.5, 0.5, 0.5)), texture="noise", tile_m=2.0),),
                     Linear((4.0, 0.0, 1.5), (0.0, -1.5, 0.0), yaw_rad=0.0))
    env = SimEnv(scene_factory=lambda seed: _spec(wall_segment("wall", 8.0, -10.0, 10.0), box))
    true, shifted, zero = _warp_errors(env, Command.hover(), moving_only=True)
    env.close()
    assert true < 2.0 and true < 0.7 * shifted and true < 0.5 * zero


def test_forward_flight_flow_radiates_from_the_image_centre():
    env = SimEnv(scenario="open", velocity_tau_s=0.0)
    env.reset(seed=0)
    env.step(Command(forward_mps=2.0))
    env.step(Command(forward_mps=2.0))
    ft = env.flow_truth()
    env.close()
    cam = env.camera
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    radial = np.stack([u - cam.cx, v - cam.cy], axis=-1)
    flow = ft.flow.astype(np.float64)
    mag = np.linalg.norm(flow, axis=-1)
    sel = (mag > 0.2) & ~ft.occluded
    assert sel.sum() > 5000
    cos = (flow * radial).sum(-1)[sel] / (mag[sel] * np.linalg.norm(radial, axis=-1)[sel])
    assert np.quantile(cos, 0.01) > 0.999  # outward from the focus of expansion at (cx, cy)
    sky = ~np.isfinite(env._render.depth_m)
    assert np.abs(ft.flow[sky]).max() < 1e-3  # no rotation: the sky at infinity does not move


def test_occlusions_mark_the_background_a_moving_object_covers():
    ball = ObjectSpec("ball", "ball", (PartSpec(Sphere(0.5), texture="ball", tile_m=1.0),),
                      Linear((4.0, 1.0, 1.5), (0.0, -3.0, 0.0)))  # moving right in the image
    env = SimEnv(scene_factory=lambda seed: _spec(wall_segment("wall", 8.0, -10.0, 10.0), ball))
    env.reset(seed=0)
    m0 = env.truth().moving_labels > 0
    env.step(Command.hover())
    env.close()
    m1 = env.truth().moving_labels > 0
    ft = env.flow_truth()
    covered = m1 & ~m0  # background at t that the ball hides at t+1
    assert covered.sum() > 50
    assert ft.occluded[covered].mean() > 0.9
    assert ft.occluded[m0].mean() < 0.1  # the ball itself stays visible
    flow_on_ball = ft.flow[m0 & ~ft.occluded].mean(axis=0)
    expected_dx = env.camera.fx * 3.0 * env.dt_s / 4.0
    assert flow_on_ball[0] == pytest.approx(expected_dx, rel=0.1) and abs(flow_on_ball[1]) < 0.3


# ---------------------------------------------------------------------------------- masks, boxes, TTC
def test_moving_object_mask_and_box_match_its_projection():
    radius, x, y = 0.4, 5.0, -1.0
    ball = ObjectSpec("ball", "ball", (PartSpec(Sphere(radius), texture="ball", tile_m=1.0, segments=16),),
                      Linear((x, y, 1.5), (0.0, 0.0, 0.0)))
    post = ObjectSpec("post", "pole", (PartSpec(Box((0.1, 0.1, 1.5)), texture="paint"),), Static((6.0, 2.0, 1.5)))
    env = SimEnv(scene_factory=lambda seed: _spec(ball, post))
    env.reset(seed=0)
    truth = env.truth()
    env.close()
    cam = env.camera
    u = cam.cx + cam.fx * (-y) / x  # right of the axis
    v = cam.cy
    objs = {o.name: o for o in truth.objects}
    assert objs["ball"].moving and objs["ball"].label == 1
    assert not objs["post"].moving and objs["post"].label == 0
    mask = truth.moving_labels == 1
    assert set(np.unique(truth.moving_labels)) == {0, 1}
    ys, xs = np.nonzero(mask)
    assert xs.mean() == pytest.approx(u, abs=1.0) and ys.mean() == pytest.approx(v, abs=1.0)
    x0, y0, x1, y1 = objs["ball"].box
    half = cam.fx * radius / math.sqrt(x * x + y * y - radius * radius)
    assert (x0 + x1) / 2 == pytest.approx(u, abs=1.0) and (x1 - x0) / 2 == pytest.approx(half, abs=1.5)
    assert (x1 - x0) == pytest.approx(xs.max() - xs.min() + 1.0)  # pixel-edge convention
    assert truth.moving_boxes.shape == (1, 4)
    assert objs["post"].box is not None and truth.segmentation[int(v), int(round(u))] == objs["ball"].object_id


def test_time_to_contact_flying_straight_at_a_wall():
    env = SimEnv(scenario="wall", scenario_settings={"distance_m": 8.0}, velocity_tau_s=0.0)
    env.reset(seed=0)
    speed = 2.0
    for _ in range(5):
        result = env.step(Command(forward_mps=speed))
    env.close()
    truth = env.truth()
    wall = truth.objects[0]
    x = truth.drone_position_m[0]
    assert wall.distance_m == pytest.approx(8.0 - x - env.kinematics.limits.radius_m, abs=1e-6)
    assert wall.ttc_s == pytest.approx(wall.distance_m / speed, rel=1e-3)
    assert result.info["clearance_m"] == pytest.approx(wall.distance_m)


def test_time_to_contact_of_an_approaching_object_and_of_a_hovering_drone():
    ball = ObjectSpec("ball", "ball", (PartSpec(Sphere(0.2), texture="ball"),), Linear((10.0, 0.0, 1.5), (-4.0, 0.0, 0.0)))
    aside = ObjectSpec("aside", "ball", (PartSpec(Sphere(0.2), texture="ball"),), Linear((10.0, 3.0, 1.5), (-4.0, 0.0, 0.0)))
    env = SimEnv(scene_factory=lambda seed: _spec(ball, aside))
    env.reset(seed=0)
    truth = env.truth()
    env.close()
    head_on, passing = truth.objects
    gap = 10.0 - 0.2 - env.kinematics.limits.radius_m
    assert head_on.distance_m == pytest.approx(gap) and head_on.ttc_s == pytest.approx(gap / 4.0, rel=1e-3)
    assert math.isinf(passing.ttc_s)  # passes 3 m to the side
    assert np.allclose(head_on.velocity_mps, (-4.0, 0.0, 0.0))
