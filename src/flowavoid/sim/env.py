"""``SimEnv``: the simulator behind the shared :class:`~flowavoid.vehicles.base.Vehicle` interface.

::

    with SimEnv(scenario="park", fps=15, sensors="tello") as env:
        obs = env.reset(seed=0)
        while True:
            result = env.step(Command(forward_mps=1.0, label=CommandLabel.FORWARD))
            obs = result.observation      # what the drone reports: frame, telemetry, gyro
            truth = env.truth()           # this frame's FrameTruth (evaluation only)
            flow = env.flow_truth()       # FlowTruth from the previous rendered frame to this one
            if result.terminated or result.truncated:
                break

Each :meth:`step` advances the simulated clock by ``1 / fps`` seconds: the drone responds to the
command (first-order, with limits), moving objects follow their scripts, the path in between
is checked for contact in small sub-steps, and the new frame is rendered.  The optical flow
*into* the new frame (from the previous one) is only known once the new frame exists, so each
step has the flow of the frame pair that ends at it; ``reset`` has none.

**Sensors and truth apart.**  The :class:`~flowavoid.vehicles.base.Observation` holds only
what a drone reports, through the sensor profile (``sensors``, :mod:`flowavoid.sim.sensors`:
``ideal`` is the renderer's frame and the exact state; ``tello`` adds latency, drops, H.264,
blur, gyro noise, coarse velocity and no position): ``frame`` (the newest frame that has
arrived), ``telemetry``, ``frame_age_s``, and in ``info`` the gyro's
``rotation_since_previous`` (the ``(3, 3)`` camera rotation from the previously delivered frame
to this one: a direction ``d`` in the earlier camera frame is ``R @ d`` in this one), the
mission's ``goal_m`` (world frame), ``time_s``, ``scenario`` and ``seed``.  Ground truth is
reached only through explicit calls: :meth:`SimEnv.truth` (:class:`~flowavoid.sim.truth.FrameTruth`),
:meth:`SimEnv.flow_truth` and :meth:`SimEnv.episode_info`; ``StepResult.info`` (what the
caller of ``step`` gets for evaluation, not the pipeline) holds ``collided``, ``collided_with``
(object name, ``"ground"`` or None), ``goal_reached``, ``clearance_m`` (now),
``min_clearance_m`` (so far this episode), ``progress`` (0..1 along the course), ``time_s``,
``scenario``, ``seed``, ``landed`` and ``frames_dropped``.  ``Telemetry.position_m`` follows the
package's convention, ``(x forward at take-off, y right, z up)`` from the start; the scene's world
frame has y to the *left* (:func:`telemetry_position` / :func:`world_position` convert).  An
episode is *terminated* by a collision or by reaching the goal, *truncated* at ``max_time_s``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from pydantic import Field

from flowavoid.errors import ConfigError, EnvironmentStateError
from flowavoid.settings import Settings
from flowavoid.sim.camera import camera_rotation, pixel_rays
from flowavoid.sim.drone import DroneKinematics, DroneLimits, DroneState
from flowavoid.sim.scene import RenderOutput, Scene
from flowavoid.sim.spec import SceneSpec
from flowavoid.sim.truth import (
    FlowTruth,
    FrameTruth,
    ObjectTruth,
    compute_flow,
    object_boxes,
)
from flowavoid.types import CameraModel, Command, CommandLabel
from flowavoid.vehicles.base import Observation, StepResult, Vehicle

__all__ = ["SimEnv"]

_SWEEP_STEP_M = 0.04  # contact checks at most this far apart along the relative path
_MAX_SUBSTEPS = 64
_VEL_DT_S = 1e-3


class SimEnv(Vehicle):
    """A simulated drone in a textured PyBullet scene, with exact ground truth."""

    summary = "simulated drone in a PyBullet scenario (TinyRenderer, headless) with exact ground truth"
    real = False

    class Settings(Settings):
        scenario: str = Field("park", description="Scenario name (see `flowavoid sim list`)")
        scenario_settings: dict[str, Any] = Field(default_factory=dict, description="Settings of the scenario")
        seed: int = Field(0, ge=0, description="Seed of the first reset(seed=None); later ones count up")
        width: int = Field(320, ge=16, le=4096, description="Image width in pixels")
        height: int = Field(240, ge=16, le=4096, description="Image height in pixels")
        hfov_deg: float = Field(82.6, ge=10.0, le=170.0, description="Horizontal field of view (Tello: 82.6)")
        camera_pitch_deg: float = Field(0.0, ge=-60.0, le=60.0, description="Camera tilt, negative looks down")
        fps: float = Field(15.0, gt=0.0, le=240.0, description="Frames per second; one step lasts 1/fps")
        max_time_s: float = Field(60.0, gt=0.0, description="Episode time limit (truncation)")
        max_speed_mps: float = Field(3.0, gt=0.0, description="Horizontal speed limit")
        max_vertical_mps: float = Field(1.0, gt=0.0, description="Vertical speed limit")
        max_yaw_rate_dps: float = Field(100.0, gt=0.0, description="Yaw rate limit")
        velocity_tau_s: float = Field(0.35, ge=0.0, description="Velocity response time constant")
        yaw_tau_s: float = Field(0.2, ge=0.0, description="Yaw-rate response time constant")
        max_altitude_m: float = Field(10.0, gt=0.0, description="Ceiling")
        drone_radius_m: float = Field(0.15, gt=0.0, le=2.0, description="Collision sphere radius")
        flow_truth: bool = Field(True, description="Compute the exact optical flow every step")
        near_m: float = Field(0.05, gt=0.0, description="Near clipping plane")
        far_m: float = Field(150.0, gt=1.0, description="Far clipping plane")
        texture_size: int = Field(256, ge=16, le=2048, description="Texels per texture tile (power of two)")
        ground: Literal["analytic", "raster"] = Field("analytic", description="Ground drawing: analytic (ray cast, default) or raster "
                                                    "(TinyRenderer tiles, the slower pre-2026-12 path)")
        sensors: str = Field("ideal", description="Sensor and link profile: ideal or tello (flowavoid.sim.sensors)")
        sensor_settings: dict[str, Any] = Field(default_factory=dict,
                                                description="Overrides of the sensor profile's settings")

    def __init__(self, settings: Any = None, *, scene_factory: Callable[[int], SceneSpec] | None = None,
                 **overrides: Any) -> None:
        """See the class and module docs; ``scene_factory(seed) -> SceneSpec`` replaces the named
        scenario with a custom scene (tests, experiments)."""
        super().__init__(settings, **overrides)
        s = self.settings
        self.camera = CameraModel(s.width, s.height, s.hfov_deg)
        self.dt_s = 1.0 / s.fps
        self.kinematics = DroneKinematics(DroneLimits(
            max_speed_mps=s.max_speed_mps, max_vertical_mps=s.max_vertical_mps, max_yaw_rate_dps=s.max_yaw_rate_dps,
            velocity_tau_s=s.velocity_tau_s, yaw_tau_s=s.yaw_tau_s, max_altitude_m=s.max_altitude_m,
            radius_m=s.drone_radius_m))
        from flowavoid.sim.scenarios import SCENARIOS

        self._scene_factory = scene_factory
        self._scenario = None if scene_factory is not None else SCENARIOS.create(s.scenario, s.scenario_settings)
        self._rays = pixel_rays(self.camera)
        self._scene: Scene | None = None
        self._spec: SceneSpec | None = None
        self._next_seed = s.seed
        self._seed = s.seed
        from flowavoid.sim.sensors import SensorModel, sensor_settings

        self.sensors = SensorModel(sensor_settings(s.sensors, s.sensor_settings), self.camera, s.fps)
        self._truth: FrameTruth | None = None
        # The arguments of _frame_truth for the newest frame, until truth() asks for it.
        self._pending_truth: tuple[Any, ...] | None = None
        self._flow_truth: FlowTruth | None = None
        self._last_info: dict[str, Any] = {}

    # ------------------------------------------------------------------ properties
    @property
    def scene(self) -> Scene:
        if self._scene is None:
            raise EnvironmentStateError("SimEnv.scene: call reset() first")
        return self._scene

    @property
    def spec(self) -> SceneSpec:
        """The current episode's scene description."""
        if self._spec is None:
            raise EnvironmentStateError("SimEnv.spec: call reset() first")
        return self._spec

    @property
    def state(self) -> DroneState:
        """The drone's current state."""
        return self._drone

    @property
    def seed(self) -> int:
        return self._seed

    # ------------------------------------------------------------------ truth (evaluation, privileged pilots)
    def truth(self) -> FrameTruth:
        """The exact truth of the newest rendered frame: depth, masks, objects, the drone's pose.

        This is the door to ground truth: the observation the flight loop and the pipeline get
        holds only what a drone reports (see :mod:`flowavoid.sim.sensors`); evaluation, dataset
        export and the privileged pilots ask here.  It is computed on the first call for a
        frame (a closed-loop flight that never asks pays nothing for masks, boxes and times to
        contact); the contact distances behind ``episode_info`` are computed every step.
        """
        if self._truth is None:
            if self._pending_truth is None:
                raise EnvironmentStateError("SimEnv.truth: call reset() first")
            self._truth = self._frame_truth(*self._pending_truth)
            self._pending_truth = None
        return self._truth

    def flow_truth(self) -> FlowTruth | None:
        """The exact flow from the previous rendered frame to the newest (None after reset or
        with ``flow_truth = False``)."""
        if self._truth is None and self._pending_truth is None:
            raise EnvironmentStateError("SimEnv.flow_truth: call reset() first")
        return self._flow_truth

    def episode_info(self) -> dict[str, Any]:
        """Evaluation scalars now: ``collided``, ``collided_with``, ``goal_reached``,
        ``clearance_m``, ``min_clearance_m``, ``progress``, ``time_s``, ``scenario``, ``seed``."""
        if self._truth is None and self._pending_truth is None:
            raise EnvironmentStateError("SimEnv.episode_info: call reset() first")
        return dict(self._last_info)

    # ------------------------------------------------------------------ lifecycle
    def _reset(self, seed: int | None) -> Observation:
        if seed is None:
            seed = self._next_seed
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ConfigError(f"SimEnv.reset: expected a seed >= 0 or None, got {seed!r}", key="seed")
        self._seed = int(seed)
        self._next_seed = self._seed + 1
        spec = self._scene_factory(self._seed) if self._scene_factory is not None else self._scenario.build(self._seed)
        if not isinstance(spec, SceneSpec):
            raise ConfigError(f"SimEnv: scene_factory must return a SceneSpec, got {type(spec).__name__}")
        if self._scene is not None:
            self._scene.close()
            self._scene = None
        s = self.settings
        self._scene = Scene(spec, self.camera, near_m=s.near_m, far_m=s.far_m, texture_size=s.texture_size,
                            ground=s.ground)
        self._spec = spec
        self._drone = DroneState(np.asarray(spec.start_m, np.float64), spec.start_heading_rad)
        self._index = 0
        self._collided_with: str | None = None
        self._scene.set_time(0.0)
        self._render = self._scene.render(*self._camera_pose(self._drone))
        poses = self._poses_around(np.array([0.0]))
        clearance, dist = self._contact(self._drone, poses)
        self._min_clearance = clearance
        self.sensors.reset(self._seed)
        return self._observation((self._scene, self._render, self._drone, poses, dist, self._index), clearance, None)

    def _close(self) -> None:
        if self._scene is not None:
            self._scene.close()
            self._scene = None

    def _step(self, command: Command) -> StepResult:
        scene = self.scene
        if self._collided_with is not None:
            raise EnvironmentStateError(f"SimEnv.step: the drone crashed into {self._collided_with}; call reset()")
        prev = self._drone
        new = self.kinematics.step(prev, command, self.dt_s)
        new, hit, sweep_min, poses = self._sweep(prev, new)
        scene.set_time(new.time_s, (poses[0][:, 0], poses[1][:, 0]))
        render = scene.render(*self._camera_pose(new))
        flow = None
        if self.settings.flow_truth:
            flow = self._flow(self._render, prev, self._poses_now, render, new, poses)
        self._drone = new
        self._render = render
        self._index += 1
        clearance, dist = self._contact(new, poses)
        self._min_clearance = min(self._min_clearance, sweep_min, clearance)
        self._collided_with = hit
        obs = self._observation((scene, render, new, poses, dist, self._index), clearance, flow)
        goal = bool(self._last_info["goal_reached"])
        # LAND and STOP end the flight: the simulated drone sets down where it is.
        landed = command.label in (CommandLabel.LAND, CommandLabel.STOP)
        terminated = hit is not None or goal or landed
        truncated = (not terminated) and new.time_s >= self.settings.max_time_s - 1e-9
        info = {**self._last_info, "landed": landed, "frames_dropped": self.sensors.frames_dropped}
        return StepResult(obs, terminated=terminated, truncated=truncated, info=info)

    # ------------------------------------------------------------------ internals
    def _camera_pose(self, state: DroneState) -> tuple[np.ndarray, np.ndarray]:
        return (camera_rotation(state.heading_rad, math.radians(self.settings.camera_pitch_deg)),
                np.asarray(state.position_m, np.float64))

    def _poses_around(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Part poses at ``times`` followed by ``times[-1] -/+ dt`` (for velocities): ``(P, K + 2, ...)``."""
        t = float(times[-1])
        return self.scene.part_poses(np.concatenate([times, [t - _VEL_DT_S, t + _VEL_DT_S]]))

    def _sweep(self, prev: DroneState, new: DroneState
               ) -> tuple[DroneState, str | None, float, tuple[np.ndarray, np.ndarray]]:
        """Check the path from ``prev`` to ``new`` for contact; stop at the first one.

        Returns the (possibly shortened) new state, what was hit (or None), the smallest
        clearance along the path, and the part poses at the new state's time and ``-/+ dt``
        (``(P, 3, ...)``).
        """
        scene = self.scene
        radius = self.kinematics.limits.radius_m
        t0, t1 = prev.time_s, new.time_s
        p0, p1 = np.asarray(prev.position_m), np.asarray(new.position_m)
        # How far things can move relative to each other in this step, from the speeds at t0.
        reach = float(np.linalg.norm(p1 - p0)) + self._max_part_speed * (t1 - t0) * 1.5
        k = int(np.clip(math.ceil(reach / _SWEEP_STEP_M), 1, _MAX_SUBSTEPS))
        fractions = np.arange(1, k + 1) / k
        times = t0 + fractions * (t1 - t0)
        points = p0 + fractions[:, None] * (p1 - p0)
        ground = points[:, 2] - radius
        rot, pos = self._poses_around(times)
        if scene.n_parts:
            dist = scene.shapes.distance(rot[:, :k], pos[:, :k], points) - radius  # (P, K)
            per_step = dist.min(axis=0)
        else:
            dist = np.zeros((0, k))
            per_step = np.full(k, np.inf)
        contact = np.flatnonzero((per_step <= 0.0) | (ground <= 0.0))
        if contact.size == 0:
            return new, None, float(per_step.min()), (rot[:, k - 1:], pos[:, k - 1:])
        j = int(contact[0])
        if ground[j] <= 0.0 and not (per_step[j] <= 0.0 and dist[:, j].min() <= ground[j]):
            what = "ground"
        else:
            part = int(np.argmin(dist[:, j]))
            what = scene.spec.objects[scene.parts[part][0]].name
        f = fractions[j]
        state = DroneState(p0 + f * (p1 - p0), prev.heading_rad + f * _angle_diff(new.heading_rad, prev.heading_rad),
                           np.zeros(3), 0.0, float(times[j]))
        return state, what, float(per_step[: j + 1].min()), self._poses_around(np.array([state.time_s]))

    def _flow(self, r0: RenderOutput, s0: DroneState, poses0: tuple[np.ndarray, np.ndarray], r1: RenderOutput,
              s1: DroneState, poses1: tuple[np.ndarray, np.ndarray]) -> FlowTruth:
        scene = self.scene
        motion: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        (rot0, pos0), (rot1, pos1) = poses0, poses1
        for i in scene.moving_parts:
            rm = rot1[i, 0] @ rot0[i, 0].T
            motion[int(i)] = (rm, pos1[i, 0] - rm @ pos0[i, 0])
        return compute_flow(r0.depth_m, r0.part, self._camera_pose(s0), self._camera_pose(s1), r1.depth_m, r1.part,
                            self.camera, self._rays, part_motion=motion, changed_parts=r1.lod_changed,
                            from_index=self._index, to_index=self._index + 1)

    def _contact(self, state: DroneState, poses: tuple[np.ndarray, np.ndarray]) -> tuple[float, np.ndarray]:
        """What every step needs of the truth: the clearance now (metres from the drone's
        sphere to the nearest obstacle surface) and each part's signed distance ``(P,)``.

        ``poses``: part poses at ``t``, ``t - dt``, ``t + dt`` (from :meth:`_poses_around`); the
        parts' speeds bound the next step's contact sweep.
        """
        scene = self.scene
        rot, pos = poses
        self._poses_now = (rot[:, :1], pos[:, :1])
        if not scene.n_parts:
            self._max_part_speed = 0.0
            return math.inf, np.zeros(0)
        part_vel = (pos[:, 2] - pos[:, 1]) / (2 * _VEL_DT_S)
        self._max_part_speed = float(np.max(np.linalg.norm(part_vel, axis=1)))
        drone_pos = np.asarray(state.position_m, np.float64)
        dist = scene.shapes.distance(rot[:, 0], pos[:, 0], drone_pos) - self.kinematics.limits.radius_m
        return float(dist.min()), dist

    def _frame_truth(self, scene: Scene, render: RenderOutput, state: DroneState,
                     poses: tuple[np.ndarray, np.ndarray], dist: np.ndarray, index: int) -> FrameTruth:
        """Truth of a frame rendered in ``scene`` (built when :meth:`truth` asks, which may be
        after :meth:`close`); ``poses``: part poses at ``t``, ``t - dt``, ``t + dt``; ``dist``:
        each part's distance from :meth:`_contact`."""
        spec = scene.spec
        t = state.time_s
        drone_pos = np.asarray(state.position_m, np.float64)
        drone_vel = state.velocity_world_mps
        seg = scene.object_ids(render.part)
        labels = self._moving_label_lut(spec)[seg + 1]
        n = len(spec.objects)
        boxes, counts = object_boxes(seg, n)
        objects: list[ObjectTruth] = []
        if n:
            rot, pos = poses
            obj_dist = np.minimum.reduceat(dist, scene.object_first_part)
            obj_ttc = np.minimum.reduceat(self._ttc(scene, rot, pos, drone_pos, drone_vel, dist), scene.object_first_part)
            opos, ovel = scene.object_states(t)
            label_of = self._label_of
            for k, obj in enumerate(spec.objects):
                objects.append(ObjectTruth(
                    object_id=k + 1, name=obj.name, kind=obj.kind, moving=obj.moving, label=label_of[k],
                    box=boxes[k], pixels=int(counts[k]), distance_m=float(obj_dist[k]), ttc_s=float(obj_ttc[k]),
                    position_m=tuple(float(v) for v in opos[k]), velocity_mps=tuple(float(v) for v in ovel[k])))
        rot_wc, cam_pos = self._camera_pose(state)
        return FrameTruth(index=index, timestamp_s=float(t), camera=self.camera, camera_position_m=cam_pos,
                          camera_rotation=rot_wc, depth_m=render.depth_m, segmentation=seg, moving_labels=labels,
                          objects=tuple(objects), drone_position_m=drone_pos.copy(), drone_velocity_mps=drone_vel)

    def _ttc(self, scene: Scene, rot: np.ndarray, pos: np.ndarray, drone_pos: np.ndarray, drone_vel: np.ndarray,
             dist: np.ndarray) -> np.ndarray:
        """Time to contact with each part ``(P,)`` if everything keeps its velocity (0 in contact)."""
        part_vel = (pos[:, 2] - pos[:, 1]) / (2 * _VEL_DT_S)
        rel = drone_vel[None, :] - part_vel
        speed = np.linalg.norm(rel, axis=1)
        ttc = np.full(scene.n_parts, np.inf)
        moving = speed > 1e-6
        if moving.any():
            direction = np.where(moving[:, None], rel / np.maximum(speed, 1e-12)[:, None], np.array([1.0, 0.0, 0.0]))
            hit = scene.shapes.ray_cast(rot[:, 0], pos[:, 0], np.broadcast_to(drone_pos, (scene.n_parts, 3)),
                                        direction, inflate_m=self.kinematics.limits.radius_m,
                                        max_range_m=self.settings.far_m)
            ttc = np.where(moving, hit / np.maximum(speed, 1e-12), np.inf)
        return np.where(dist <= 0.0, 0.0, ttc)

    def _moving_label_lut(self, spec: SceneSpec) -> np.ndarray:
        """Instance label by object id + 1 (sky, ground, objects...): 1..254 for moving objects."""
        if getattr(self, "_lut_spec", None) is not spec:
            label_of = [0] * len(spec.objects)
            next_label = 1
            for k, obj in enumerate(spec.objects):
                if obj.moving and next_label <= 254:
                    label_of[k] = next_label
                    next_label += 1
            self._label_of = label_of
            self._label_lut = np.asarray([0, 0] + label_of, np.uint8)
            self._lut_spec = spec
        return self._label_lut

    def _observation(self, truth_args: tuple[Any, ...], clearance: float, flow: FlowTruth | None) -> Observation:
        """Keep the truth (built lazily from ``truth_args``) behind :meth:`truth`; hand out what
        the sensors report."""
        from flowavoid.sim.sensors import TrueState

        state = self._drone
        spec = self.spec
        self._truth, self._pending_truth, self._flow_truth = None, truth_args, flow
        self._last_info = {
            "collided": self._collided_with is not None, "collided_with": self._collided_with,
            "goal_reached": spec.goal_reached(state.position_m), "clearance_m": clearance,
            "min_clearance_m": self._min_clearance, "progress": spec.progress(state.position_m),
            "time_s": float(state.time_s), "scenario": spec.name, "seed": spec.seed,
        }
        true = TrueState(
            time_s=float(state.time_s), index=self._index, image=self._render.image,
            camera_rotation=self._camera_pose(state)[0], velocity_body_mps=np.asarray(state.velocity_body_mps),
            yaw_rate_dps=float(state.yaw_rate_dps), yaw_deg=state.yaw_deg, height_m=float(state.position_m[2]),
            position_m=telemetry_position(state.position_m))
        self.sensors.capture(true)
        reading = self.sensors.read(true)
        # Mission knowledge (where the goal is) and the gyro; nothing that a drone cannot know.
        info = {"rotation_since_previous": reading.gyro_rotation, "goal_m": spec.goal_m,
                "time_s": float(state.time_s), "scenario": spec.name, "seed": spec.seed}
        return Observation(frame=reading.frame, telemetry=reading.telemetry, frame_age_s=reading.frame_age_s,
                           info=info)


def _angle_diff(a: float, b: float) -> float:
    """``a - b`` wrapped to ``(-pi, pi]``."""
    return (a - b + math.pi) % (2.0 * math.pi) - math.pi


def telemetry_position(world_m: np.ndarray | tuple[float, float, float]) -> tuple[float, float, float]:
    """World ``(x, y left, z)`` -> Telemetry ``(x forward, y right, z up)`` (start facing +x)."""
    x, y, z = (float(v) for v in world_m)
    return (x, -y, z)


def world_position(telemetry_m: tuple[float, float, float]) -> np.ndarray:
    """Telemetry ``(x, y right, z)`` -> world ``(x, y left, z)``."""
    x, y, z = (float(v) for v in telemetry_m)
    return np.array([x, -y, z])

