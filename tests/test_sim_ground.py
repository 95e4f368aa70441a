"""The ray-cast ground (:mod:`flowavoid.sim.ground`) against TinyRenderer's rasterised tiles:
the same parts everywhere, the same colours on all but texel-boundary pixels, the same depth."""

from __future__ import annotations

import math

import numpy as np
import pytest

import pybullet  # noqa: F401  (a dependency: missing is an error, not a skip)

from flowavoid.errors import ConfigError
from flowavoid.sim.camera import camera_rotation
from flowavoid.sim.env import SimEnv
from flowavoid.sim.scene import Scene
from flowavoid.sim.spec import SceneSpec
from flowavoid.types import CameraModel, Command, CommandLabel


def _flight(scenario: str, seed: int, steps: int) -> tuple[SceneSpec, CameraModel, list]:
    """A short weaving flight's scene and ``(time, camera pose)`` per step."""
    env = SimEnv(scenario=scenario, flow_truth=False, max_time_s=1e6, scenario_settings={"difficulty": 2})
    try:
        env.reset(seed=seed)
        states = []
        for _ in range(steps):
            t = env.state.time_s
            result = env.step(Command(forward_mps=1.5, yaw_rate_dps=30.0 * math.sin(1.3 * t),
                                      vertical_mps=0.3 * math.cos(0.7 * t), label=CommandLabel.FORWARD))
            states.append((env.state.time_s, env._camera_pose(env.state)))
            if result.terminated:
                break
        return env.spec, env.camera, states
    finally:
        env.close()


def _renders(spec: SceneSpec, camera: CameraModel, states: list, ground: str) -> list:
    with Scene(spec, camera, ground=ground) as scene:
        out = []
        for t, (rot, pos) in states:
            scene.set_time(t)
            r = scene.render(rot, pos)
            out.append((r.image, r.part, r.depth_m, r.lod_changed))
        return out


@pytest.mark.parametrize("scenario", ["park", "crossing"])
def test_analytic_ground_matches_the_rasterised_tiles(scenario):
    spec, camera, states = _flight(scenario, 3, 40)
    raster = _renders(spec, camera, states, "raster")
    analytic = _renders(spec, camera, states, "analytic")
    differing, other_part = [], []
    for (img_r, part_r, depth_r, lod_r), (img_a, part_a, depth_a, lod_a) in zip(raster, analytic):
        # Every pixel shows the same object part or ground tile, but for depth ties where an
        # object stands on the ground (TinyRenderer's float32 depth against the exact one).
        other = part_r != part_a
        other_part.append(other.mean())
        assert other.sum() <= 3
        assert np.allclose(depth_r[other], depth_a[other], rtol=1e-3)
        assert np.array_equal(lod_r, lod_a)
        ground = part_a >= 0
        assert np.allclose(depth_r[ground], depth_a[ground], rtol=2e-4, atol=1e-3)
        differing.append(np.any(img_r != img_a, axis=2).mean())
        assert differing[-1] < 0.005  # a few texel-boundary pixels (float rounding of the coordinate)
    assert np.mean(differing) < 0.0005 and np.mean(other_part) < 1e-5
    # The ground is most of the image: the comparison is not vacuous.
    assert np.mean([(p >= len(spec.objects)).mean() for _, p, _, _ in analytic]) > 0.2


def test_analytic_ground_alone_and_from_below():
    """A scene without objects (no bodies at all), and a camera under the ground plane (the
    tiles' back faces: TinyRenderer shows nothing, nor does the ray cast)."""
    spec = SceneSpec("custom", 0, (0.0, 0.0, 1.5), (20.0, 0.0, 1.5), (), ground_texture="grass")
    camera = CameraModel(160, 120)
    states = [(0.0, (camera_rotation(0.3, -0.2), np.array([0.5, 0.2, 1.2]))),
              (0.0, (camera_rotation(-1.0, 0.1), np.array([-3.0, 4.0, 0.4]))),
              (0.0, (camera_rotation(0.0, 0.3), np.array([0.0, 0.0, -0.5])))]
    raster = _renders(spec, camera, states, "raster")
    analytic = _renders(spec, camera, states, "analytic")
    for (img_r, part_r, _, _), (img_a, part_a, _, _) in zip(raster, analytic):
        assert np.array_equal(part_r, part_a)
        assert np.any(img_r != img_a, axis=2).mean() < 0.005
    assert (analytic[0][1] >= 0).mean() > 0.3 and np.all(analytic[2][1] == -1)


def test_unknown_ground_mode_is_refused():
    spec = SceneSpec("custom", 0, (0.0, 0.0, 1.5), (20.0, 0.0, 1.5), ())
    with pytest.raises(ConfigError):
        Scene(spec, CameraModel(32, 24), ground="mesh")


def _reference_rotation(heading_rad: float, pitch_rad: float) -> np.ndarray:
    """``camera_rotation`` as it was written before (np.cross and np.stack)."""
    ch, sh = math.cos(heading_rad), math.sin(heading_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    forward = np.array([ch * cp, sh * cp, sp])
    right = np.array([sh, -ch, 0.0])
    return np.stack([right, np.cross(forward, right), forward], axis=1)


def test_camera_rotation_has_the_bits_of_the_cross_product_form():
    rng = np.random.default_rng(7)
    angles = [(0.0, 0.0), (-0.0, -0.0), (math.pi, 0.0), (math.pi / 2, -math.pi / 3)]
    angles += list(zip(rng.uniform(-10.0, 10.0, 500), rng.uniform(-1.5, 1.5, 500)))
    for heading, pitch in angles:
        assert camera_rotation(heading, pitch).tobytes() == _reference_rotation(heading, pitch).tobytes()


def test_every_ground_point_falls_in_the_tile_named_for_it():
    with Scene(SceneSpec("custom", 0, (0.0, 0.0, 1.5), (20.0, 5.0, 1.5), ()), CameraModel(32, 24)) as scene:
        ground = scene._analytic
        tiles = scene._tiles
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-80.0, 80.0, 50_000), rng.uniform(-80.0, 80.0, 50_000)
    rect = tiles[ground.tile_at(x, y)]
    assert np.all((x >= rect[:, 0]) & (x <= rect[:, 1]) & (y >= rect[:, 2]) & (y <= rect[:, 3]))
    assert len(np.unique(ground.tile_at(x, y))) == len(tiles)  # every tile is reachable


def test_sky_drawn_in_rgba_words_matches_the_three_channel_remap():
    """The sky is remapped from an RGBA copy of the panorama and copied as one word a pixel;
    OpenCV's bilinear remap gives each channel the same value as from the BGR panorama."""
    import cv2

    from flowavoid.sim.textures import sky_panorama

    sky = sky_panorama(seed=4)
    rng = np.random.default_rng(5)
    h, w = sky.shape[:2]
    mx = rng.uniform(-3.0, w + 3.0, (60, 320)).astype(np.float32)
    my = rng.uniform(0.0, h - 1.0, (60, 320)).astype(np.float32)
    bgr = cv2.remap(sky, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    rgba = cv2.remap(cv2.cvtColor(sky, cv2.COLOR_BGR2RGBA), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    assert np.array_equal(cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR), bgr)
    # And in a render: sky pixels are the panorama looked up along each pixel's ray.
    spec = SceneSpec("custom", 0, (0.0, 0.0, 1.5), (20.0, 0.0, 1.5), ())
    with Scene(spec, CameraModel(160, 120)) as scene:
        rolled = camera_rotation(0.7, 0.3) @ np.array([[1.0, 0.0, 0.0], [0.0, 0.9, -0.43589], [0.0, 0.43589, 0.9]])
        out = scene.render(rolled, np.array([0.0, 0.0, 1.5]))
        expected = cv2.remap(scene._sky, *scene._sky_lookup(rolled), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    sky_px = out.part < 0
    assert sky_px.mean() > 0.3 and np.array_equal(out.image[sky_px], expected[sky_px])


def test_sim_env_ground_setting():
    """``SimEnv(ground=...)`` picks the drawing; both fly the same world with the same parts."""
    parts = {}
    for ground in ("analytic", "raster"):
        with SimEnv(scenario="park", ground=ground, width=96, height=72, flow_truth=False) as env:
            env.reset(seed=1)
            env.step(Command(forward_mps=1.0, label=CommandLabel.FORWARD))
            parts[ground] = env.truth().segmentation
    assert (parts["analytic"] != parts["raster"]).sum() <= 3
    with pytest.raises(Exception, match="ground"):
        SimEnv(scenario="park", ground="mesh")
