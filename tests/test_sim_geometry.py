"""Simulator pieces that need no renderer: shapes, distances, ray casts, trajectories,
kinematics, scenarios, textures, lazy imports."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from flowavoid.errors import ConfigError, ShapeError, UnknownNameError
from flowavoid.sim.drone import DroneKinematics, DroneLimits, DroneState
from flowavoid.sim.geometry import (Box, Cylinder, Pose, ShapeSet, Sphere, quat_xyzw, rot_axes, rot_axis, rot_z,
                                    sphere_sweep_distance)
from flowavoid.sim.scenarios import SCENARIOS, build_scene, parse_seeds
from flowavoid.sim.spec import ObjectSpec, PartPoser, PartSpec, SceneSpec, part_poses
from flowavoid.sim.textures import TEXTURES, make_texture, texture_level
from flowavoid.sim.trajectories import Drift, Linear, Static, Swing, Waypoints, velocity
from flowavoid.types import Command


# ---------------------------------------------------------------------------------- geometry
def test_rotations_are_orthonormal_and_turn_the_right_way():
    r = rot_axis((1.0, 2.0, 3.0), 0.7)
    assert np.allclose(r @ r.T, np.eye(3))
    assert np.allclose(r @ np.array([1.0, 2.0, 3.0]), [1.0, 2.0, 3.0])  # the axis is fixed
    assert np.allclose(rot_z(math.pi / 2) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])  # counter-clockwise
    batch = rot_z(np.array([0.0, math.pi]))
    assert batch.shape == (2, 3, 3) and np.allclose(batch[1] @ [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0])
    with pytest.raises(ShapeError):
        rot_axis((0.0, 0.0, 0.0), 1.0)


def test_quaternion_of_quarter_turn():
    assert np.allclose(quat_xyzw(rot_z(math.pi / 2)), (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)))
    assert np.allclose(quat_xyzw(np.eye(3)), (0.0, 0.0, 0.0, 1.0))


def test_signed_distances_of_primitives():
    shapes = ShapeSet([Sphere(1.0), Box((1.0, 2.0, 3.0)), Cylinder(0.5, 2.0)])
    rot = np.broadcast_to(np.eye(3), (3, 3, 3))
    pos = np.array([[10.0, 0, 0], [0, 10.0, 0], [0, 0, 10.0]])
    # Points chosen so that the answer is known by hand.
    pts = np.array([[13.0, 0, 0], [3.0, 10.0, 0], [0.0, 3.0, 10.0]])
    d = shapes.distance(rot, pos, pts)
    assert np.allclose(d, [2.0, 2.0, 2.5])
    inside = shapes.distance(rot, pos, pos)  # at each centre
    assert np.allclose(inside, [-1.0, -1.0, -0.5])
    corner = shapes.distance(rot[1:2], pos[1:2], np.array([[2.0, 13.0, 4.0]]), index=np.array([1]))
    assert np.allclose(corner, [math.sqrt(3.0)])  # box corner (1, 2, 3) + (1, 1, 1)


def test_distance_respects_the_pose():
    shapes = ShapeSet([Box((2.0, 0.1, 1.0))])
    turned = rot_z(math.pi / 2)  # the long side now along y
    # One shape, two query points: the pose gets a broadcast axis for the points.
    d = shapes.distance(turned[None, None], np.zeros((1, 1, 3)), np.array([[0.0, 1.9, 0.0], [1.9, 0.0, 0.0]]))
    assert d[0, 0] < 0 and d[0, 1] == pytest.approx(1.8)


def test_sphere_sweep_contact_distance():
    # A sphere of radius 0.2 flying along +x hits a sphere of radius 1 centred 10 m ahead at 8.8 m.
    assert sphere_sweep_distance(Sphere(1.0), Pose.from_xyz_yaw((10.0, 0.0, 0.0)), (0, 0, 0), (1, 0, 0),
                                 radius_m=0.2) == pytest.approx(8.8, abs=1e-3)
    # Off-axis by 1.1 m: the swept sphere (reach 1.2) grazes it.
    d = sphere_sweep_distance(Sphere(1.0), Pose.from_xyz_yaw((10.0, 1.1, 0.0)), (0, 0, 0), (1, 0, 0), radius_m=0.2)
    assert d == pytest.approx(10.0 - math.sqrt(1.2**2 - 1.1**2), abs=2e-3)
    # Behind, or too far to the side: never.
    assert math.isinf(sphere_sweep_distance(Sphere(1.0), Pose.from_xyz_yaw((-5.0, 0, 0)), (0, 0, 0), (1, 0, 0), radius_m=0.2))
    assert math.isinf(sphere_sweep_distance(Sphere(1.0), Pose.from_xyz_yaw((5.0, 1.3, 0)), (0, 0, 0), (1, 0, 0), radius_m=0.2))
    # A wall face 5 m ahead, head-on: 5 - radius.
    assert sphere_sweep_distance(Box((0.1, 10.0, 10.0)), Pose.from_xyz_yaw((5.1, 0, 0)), (0, 0, 0), (1, 0, 0),
                                 radius_m=0.15) == pytest.approx(4.85, abs=1e-3)


def test_shape_validation():
    with pytest.raises(ShapeError):
        Sphere(0.0)
    with pytest.raises(ShapeError):
        Box((1.0, -1.0, 1.0))
    with pytest.raises(ShapeError):
        Pose(np.eye(2), np.zeros(3))


# ---------------------------------------------------------------------------------- trajectories
def test_linear_trajectory_faces_its_velocity_and_holds_outside_its_window():
    traj = Linear((0.0, 0.0, 0.0), (0.0, 2.0, 0.0), t_start_s=1.0, t_end_s=3.0)
    r, p = traj.poses(np.array([0.0, 2.0, 5.0]))
    assert np.allclose(p[:, 1], [2.0, 4.0, 6.0])
    assert np.allclose(r[0] @ [1.0, 0, 0], [0, 1.0, 0])  # x (forward) along +y
    assert np.allclose(velocity(traj, 2.0), [0.0, 2.0, 0.0])
    assert np.allclose(velocity(traj, 5.0), [0.0, 0.0, 0.0])


def test_ballistic_passes_through_its_target_and_rests():
    from flowavoid.sim.scenarios import throw_at

    traj = throw_at((0.0, 5.0, 1.6), (4.0, 0.0, 1.5), 1.0, 2.0)
    assert np.allclose(traj.pose(3.0).position, [4.0, 0.0, 1.5])
    assert np.allclose(traj.pose(1.0).position, [0.0, 5.0, 1.6])  # held before the launch
    land = traj.t_land_s
    assert traj.pose(land + 5.0).position[2] == pytest.approx(traj.rest_height_m)


def test_waypoints_loop_and_drift_are_periodic():
    wp = Waypoints([(0, 0, 0), (4, 0, 0), (4, 3, 0)], speed_mps=1.0, loop=True)
    total = 4 + 3 + 5
    assert np.allclose(wp.pose(2.0).position, [2, 0, 0])
    assert np.allclose(wp.pose(2.0 + total).position, [2, 0, 0])
    drift = Drift((0, 0, 3), (1, 2, 0.5), (0.1, 0.2, 0.25))
    assert np.allclose(drift.pose(0.0).position, drift.pose(20.0).position)
    with pytest.raises(ShapeError):
        Waypoints([(0, 0, 0)], speed_mps=1.0)


def test_swing_rotates_about_its_pivot():
    sw = Swing((0, 1, 0), (0.0, 0.0, 1.0), 90.0, 0.25)  # quarter turn at t = 1 s
    r, t = sw.transforms(np.array([1.0]))
    pivot_image = r[0] @ np.array([0.0, 0.0, 1.0]) + t[0]
    assert np.allclose(pivot_image, [0.0, 0.0, 1.0])  # the pivot stays put
    below = r[0] @ np.array([0.0, 0.0, 0.0]) + t[0]
    assert np.linalg.norm(below - [0, 0, 1.0]) == pytest.approx(1.0)
    assert not np.allclose(below, [0, 0, 0])


def test_part_poses_compose_object_and_offset():
    obj = ObjectSpec("o", "box", (PartSpec(Sphere(0.1), Pose.from_xyz_yaw((1.0, 0.0, 0.0))),),
                     Static((5.0, 5.0, 0.0), math.pi / 2))
    (r, p), = part_poses(obj, np.array([0.0]))
    assert np.allclose(p[0], [5.0, 6.0, 0.0])


@pytest.mark.parametrize("name", ["crossing", "park", "thrown_ball"])
def test_part_poser_gives_part_poses_of_every_object_exactly(name):
    # People with swinging limbs, dogs, balls: the vectorised poses are bit for bit those of
    # part_poses object by object, so vectorising changed no simulated episode.
    moving = [o for o in build_scene(name, 1000, difficulty=3).objects if o.moving]
    assert any(part.swing is not None for o in moving for part in o.parts) or name == "thrown_ball"
    t = np.array([0.0, 1.3, 1.31, 7.9])
    rot, pos = PartPoser(moving)(t)
    expected = [pose for o in moving for pose in part_poses(o, t)]
    assert rot.shape == (len(expected), 4, 3, 3) and pos.shape == (len(expected), 4, 3)
    assert np.array_equal(rot, np.stack([r for r, _ in expected]))
    assert np.array_equal(pos, np.stack([p for _, p in expected]))
    empty_rot, empty_pos = PartPoser([])(t)
    assert empty_rot.shape == (0, 4, 3, 3) and empty_pos.shape == (0, 4, 3)


def test_rot_axes_is_rot_axis_per_axis():
    axes = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, -1.0]])
    angles = np.array([[0.3, -1.2], [2.0, 0.0]])
    r = rot_axes(axes[:, None, :], angles)
    assert r.shape == (2, 2, 3, 3)
    for i in range(2):
        assert np.array_equal(r[i], rot_axis(axes[i], angles[i]))
    with pytest.raises(ShapeError):
        rot_axes(np.zeros((1, 3)), 0.5)


# ---------------------------------------------------------------------------------- kinematics
def test_first_order_response_is_exact():
    lim = DroneLimits(velocity_tau_s=0.4, yaw_tau_s=0.2)
    kin = DroneKinematics(lim)
    state = DroneState(np.zeros(3))
    dt = 1 / 15
    for _ in range(9):
        state = kin.step(state, Command(forward_mps=1.0), dt)
    t = 9 * dt
    expected = 1.0 - math.exp(-t / 0.4)
    assert state.velocity_body_mps[0] == pytest.approx(expected, rel=1e-9)
    assert state.time_s == pytest.approx(t)
    # Distance = integral of the response: t - tau (1 - exp(-t / tau)).
    assert state.position_m[0] == pytest.approx(t - 0.4 * expected, rel=1e-9)


def test_limits_clip_commands():
    kin = DroneKinematics(DroneLimits(max_speed_mps=2.0, max_vertical_mps=0.5, max_yaw_rate_dps=45.0))
    v, yaw = kin.clip(Command(forward_mps=3.0, lateral_mps=4.0, vertical_mps=-2.0, yaw_rate_dps=300.0))
    assert np.allclose(v, [1.2, 1.6, -0.5]) and yaw == 45.0
    kin = DroneKinematics(DroneLimits(velocity_tau_s=0.0, yaw_tau_s=0.0))
    state = kin.step(DroneState(np.zeros(3)), Command(forward_mps=99.0), 0.1)
    assert state.velocity_body_mps[0] == pytest.approx(3.0)  # default limit, instant response
    with pytest.raises(ShapeError):
        DroneLimits(max_speed_mps=0.0)


def test_body_frame_and_yaw_directions():
    kin = DroneKinematics(DroneLimits(velocity_tau_s=0.0, yaw_tau_s=0.0))
    # Lateral is positive to the right: at heading 0 (facing +x) right is -y.
    s = kin.step(DroneState(np.zeros(3)), Command(lateral_mps=1.0), 1.0)
    assert s.position_m[1] == pytest.approx(-1.0)
    # A positive (rightward) yaw rate turns clockwise: heading decreases, telemetry yaw increases.
    s = kin.step(DroneState(np.zeros(3)), Command(yaw_rate_dps=90.0), 1.0)
    assert s.heading_rad == pytest.approx(-math.pi / 2)
    assert s.yaw_deg == pytest.approx(90.0)


def test_ceiling_holds_the_drone():
    kin = DroneKinematics(DroneLimits(max_altitude_m=2.0, velocity_tau_s=0.0))
    s = DroneState(np.array([0.0, 0.0, 1.9]))
    for _ in range(10):
        s = kin.step(s, Command(vertical_mps=1.0), 0.1)
    assert s.position_m[2] == pytest.approx(2.0)


# ---------------------------------------------------------------------------------- scenarios
def test_scenarios_are_registered_with_a_course():
    names = SCENARIOS.names()
    for required in ("forest", "crossing", "thrown_ball", "kite", "wall_gap", "park", "open", "pole", "wall"):
        assert required in names
    with pytest.raises(UnknownNameError, match="forest"):
        SCENARIOS.get("jungle")
    spec = build_scene("park", 0)
    assert spec.start_m == (0.0, 0.0, 1.5) and 15.0 <= spec.course_length_m <= 25.0
    assert sum(o.moving for o in spec.objects) >= 3
    kinds = {o.kind for o in spec.objects}
    assert {"tree", "person", "dog", "ball", "kite"} <= kinds


def _layout(spec: SceneSpec) -> list[tuple[str, tuple[float, ...]]]:
    return [(o.name, tuple(np.round(o.trajectory.pose(1.7).position, 9))) for o in spec.objects]


@pytest.mark.parametrize("name", ["forest", "crossing", "thrown_ball", "kite", "wall_gap", "park"])
def test_scenario_seeds_are_reproducible_and_distinct(name):
    a, b, c = build_scene(name, 3), build_scene(name, 3), build_scene(name, 4)
    assert _layout(a) == _layout(b)
    assert _layout(a) != _layout(c)
    assert a.seed == 3 and a.name == name


def test_scenario_settings_and_seed_validation():
    spec = build_scene("forest", 0, n_trees=5, n_on_line=0)
    assert len(spec.objects) == 5
    with pytest.raises(ConfigError, match="n_trees"):
        SCENARIOS.create("forest", n_trees=-1)
    with pytest.raises(ConfigError, match="seed"):
        SCENARIOS.create("forest").build(-1)


def test_progress_and_goal_line():
    spec = build_scene("open", 0)
    assert spec.progress((0.0, 0.0, 1.5)) == 0.0
    assert spec.progress((10.0, 3.0, 1.5)) == pytest.approx(0.5)
    assert spec.progress((-3.0, 0.0, 1.5)) == 0.0
    assert spec.goal_reached((20.1, 1.0, 1.5)) and not spec.goal_reached((19.0, 0.0, 1.5))
    assert not spec.goal_reached((20.5, 9.0, 1.5))  # crossed the line too far from the goal


def test_parse_seeds():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("1,4,7-8") == [1, 4, 7, 8]
    assert parse_seeds("5") == [5]
    for bad in ("", "3-1", "a", "-2"):
        with pytest.raises(ConfigError):
            parse_seeds(bad)


# ---------------------------------------------------------------------------------- textures
@pytest.mark.parametrize("name", sorted(TEXTURES))
def test_textures_are_deterministic_tileable_and_textured(name):
    img = make_texture(name, size=64, seed=1)
    assert img.shape == (64, 64, 3) and img.dtype == np.uint8
    assert np.array_equal(img, make_texture(name, size=64, seed=1))
    assert img.astype(np.float32).std() > 4.0  # something for optical flow to track
    # Tileable: the jump across the wrap is no larger than a typical step inside.
    g = img.astype(np.float32).mean(axis=2)
    inner = np.abs(np.diff(g, axis=1)).mean()
    wrap = np.abs(g[:, 0] - g[:, -1]).mean()
    assert wrap < 4.0 * inner + 2.0


def test_texture_levels_are_smoother_and_smaller():
    img = make_texture("grass", size=128)
    l2 = texture_level(img, 2)
    assert l2.shape == (32, 32, 3)
    assert np.abs(np.diff(l2.astype(np.float32), axis=1)).mean() < np.abs(np.diff(img.astype(np.float32), axis=1)).mean() * 4
    with pytest.raises(ConfigError):
        make_texture("marble")
    with pytest.raises(ShapeError):
        make_texture("grass", size=100)


# ---------------------------------------------------------------------------------- imports
def test_importing_the_simulator_does_not_import_pybullet():
    code = ("import sys; import flowavoid.sim, flowavoid.sim.scenarios, flowavoid.sim.env, flowavoid.sim.cli, "
            "flowavoid.sim.source, flowavoid.sim.export, flowavoid.sim.closed_loop, flowavoid.vehicles.sim; "
            "assert 'pybullet' not in sys.modules, 'pybullet imported'; "
            "from flowavoid.vehicles import VEHICLES; assert 'sim' in VEHICLES")
    subprocess.run([sys.executable, "-c", code], check=True, env=_env_with_src())


def _env_with_src() -> dict[str, str]:
    import os
    from pathlib import Path

    env = dict(os.environ)
    src = str(Path(__file__).resolve().parents[1] / "src")
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    return env
