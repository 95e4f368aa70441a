"""Scripted flights for datasets and demos: they fly the simulator without any vision.

* :class:`StraightPilot` flies towards the goal at a fixed speed, optionally weaving (a
  sinusoidal yaw) so that datasets contain rotation as well as translation.  It collides
  with whatever is on the line.
* :class:`OraclePilot` is *privileged*: it reads the scene's exact geometry and the moving
  objects' velocities and picks, each step, the heading that keeps the longest time to
  contact while staying close to the goal direction.  It is a reference for what a perfect
  perception could achieve and flies the demo and the dataset export without crashing.

Both are duck-typed pipelines for :func:`flowavoid.sim.closed_loop.run_episode`: ``reset()``
and ``process(frame, telemetry=None, *, observation=None)`` returning an object with a
``.command``; they set ``wants_observation = True`` so the runner passes the full observation,
and the oracle has ``bind(env)``, which the runner calls with the episode's environment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flowavoid.errors import ConfigError
from flowavoid.types import Command, CommandLabel, Frame, Telemetry
from flowavoid.vehicles.base import Observation

__all__ = ["PilotOutput", "StraightPilot", "OraclePilot", "PILOTS", "make_pilot"]


@dataclass(frozen=True)
class PilotOutput:
    """What a pilot returns for one frame (the same ``.command`` attribute as a pipeline result)."""

    command: Command
    notes: dict[str, float] = field(default_factory=dict)


def _heading_error_rad(obs: Observation, target_world: np.ndarray) -> float:
    """Angle from the drone's heading to a world direction, positive to the right."""
    tel = obs.telemetry
    heading = -math.radians(tel.yaw_deg) if math.isfinite(tel.yaw_deg) else 0.0
    want = math.atan2(float(target_world[1]), float(target_world[0]))
    return -((want - heading + math.pi) % (2 * math.pi) - math.pi)


def _position(obs: Observation) -> np.ndarray:
    if obs.telemetry.position_m is None:
        raise ConfigError("pilot: the observation carries no position (not a simulator observation?)")
    from flowavoid.sim.env import world_position

    return world_position(obs.telemetry.position_m)


def _goal(obs: Observation) -> np.ndarray:
    goal = obs.info.get("goal_m")
    if goal is None:
        raise ConfigError("pilot: the observation carries no goal_m (not a simulator observation?)")
    return np.asarray(goal, np.float64)


class StraightPilot:
    """Fly towards the goal at ``speed_mps``; ``weave_dps`` adds a sinusoidal yaw of that
    amplitude and ``weave_hz`` frequency (rotation in the flow)."""

    wants_observation = True

    def __init__(self, speed_mps: float = 1.0, *, weave_dps: float = 0.0, weave_hz: float = 0.2,
                 altitude_gain: float = 1.0) -> None:
        if not speed_mps >= 0:
            raise ConfigError(f"StraightPilot.speed_mps: expected >= 0, got {speed_mps}")
        self.speed_mps = float(speed_mps)
        self.weave_dps = float(weave_dps)
        self.weave_hz = float(weave_hz)
        self.altitude_gain = float(altitude_gain)

    def reset(self) -> None:
        """Nothing to forget."""

    def process(self, frame: Frame | None, telemetry: Telemetry | None = None, *,
                observation: Observation | None = None) -> PilotOutput:
        if observation is None:
            raise ConfigError("StraightPilot.process: needs observation= (the simulator's observation)")
        pos, goal = _position(observation), _goal(observation)
        t = observation.telemetry.timestamp_s if math.isfinite(observation.telemetry.timestamp_s) else 0.0
        yaw_err = _heading_error_rad(observation, goal - pos)
        yaw_rate = math.degrees(yaw_err) * 1.5 + self.weave_dps * math.sin(2 * math.pi * self.weave_hz * t)
        climb = self.altitude_gain * (goal[2] - pos[2])
        label = CommandLabel.FORWARD if self.speed_mps > 0 else CommandLabel.HOVER
        return PilotOutput(Command(forward_mps=self.speed_mps, vertical_mps=climb, yaw_rate_dps=yaw_rate, label=label,
                                   reason="straight"))


class OraclePilot:
    """Avoid obstacles with the simulator's exact geometry (privileged; see the module notes).

    Parameters
    ----------
    env:
        The :class:`~flowavoid.sim.env.SimEnv` being flown (the pilot reads its scene).
    speed_mps:
        Cruise speed.
    horizon_s:
        Times to contact beyond this count as free.
    margin_m:
        Extra clearance added to the drone's radius when sweeping candidate paths.
    escape_speed_mps:
        Speed of evasive moves when something is about to hit the drone.
    """

    wants_observation = True
    CANDIDATES_DEG = (0.0, -12.0, 12.0, -25.0, 25.0, -40.0, 40.0, -60.0, 60.0, -85.0, 85.0)

    def __init__(self, env: object = None, *, speed_mps: float = 1.2, horizon_s: float = 4.0,
                 margin_m: float = 0.35, escape_speed_mps: float = 2.5) -> None:
        self.env = None
        if env is not None:
            self.bind(env)
        self.speed_mps = float(speed_mps)
        self.horizon_s = float(horizon_s)
        self.margin_m = float(margin_m)
        self.escape_speed_mps = float(escape_speed_mps)

    def bind(self, env: object) -> None:
        """Fly this environment (the closed-loop runner calls it with the episode's env)."""
        from flowavoid.sim.env import SimEnv

        if not isinstance(env, SimEnv):
            raise ConfigError(f"OraclePilot: expected a SimEnv, got {type(env).__name__}")
        self.env = env

    def reset(self) -> None:
        """Nothing to forget."""

    def _time_free(self, pos: np.ndarray, velocity: np.ndarray) -> float:
        """Seconds until the drone (inflated by the margin) would touch anything, flying
        ``velocity`` while every part keeps its current velocity."""
        env = self.env
        if env is None:
            raise ConfigError("OraclePilot: not bound to an environment; call bind(env) first")
        scene = env.scene
        if scene.n_parts == 0:
            return math.inf
        t = env.state.time_s
        rot, p = scene.part_poses(np.array([t, t - 1e-3, t + 1e-3]))
        part_vel = (p[:, 2] - p[:, 1]) / 2e-3
        rel = velocity[None, :] - part_vel
        speed = np.linalg.norm(rel, axis=1)
        ok = speed > 1e-6
        direction = np.where(ok[:, None], rel / np.maximum(speed, 1e-12)[:, None], np.array([1.0, 0.0, 0.0]))
        reach = env.kinematics.limits.radius_m + self.margin_m
        hit = scene.shapes.ray_cast(rot[:, 0], p[:, 0], np.broadcast_to(pos, (scene.n_parts, 3)), direction,
                                    inflate_m=reach, max_range_m=self.horizon_s * (self.speed_mps + 10.0),
                                    max_iterations=48)
        times = np.where(ok, hit / np.maximum(speed, 1e-12), np.inf)
        return float(times.min())

    def process(self, frame: Frame | None, telemetry: Telemetry | None = None, *,
                observation: Observation | None = None) -> PilotOutput:
        if observation is None:
            raise ConfigError("OraclePilot.process: needs observation= (the simulator's observation)")
        pos, goal = _position(observation), _goal(observation)
        to_goal = goal - pos
        to_goal[2] = 0.0
        base = math.atan2(to_goal[1], to_goal[0])
        best, best_score, best_free = 0.0, -math.inf, 0.0
        for offset in self.CANDIDATES_DEG:
            ang = base - math.radians(offset)  # positive offsets turn right (clockwise)
            v = self.speed_mps * np.array([math.cos(ang), math.sin(ang), 0.0])
            free = min(self._time_free(pos, v), self.horizon_s)
            score = free - 0.012 * abs(offset)
            if score > best_score:
                best, best_score, best_free = offset, score, free
        climb = 1.0 * (goal[2] - pos[2])
        if best_free < 1.0:
            # Nothing is comfortably free at cruise speed (something flies at us): take the escape
            # velocity, in any direction and up or down, that stays free longest.
            escape, escape_free = np.zeros(3), self._time_free(pos, np.zeros(3))
            for deg in range(0, 360, 30):
                ang = base + math.radians(deg)
                for speed in (self.speed_mps, self.escape_speed_mps):
                    v = np.array([speed * math.cos(ang), speed * math.sin(ang), 0.0])
                    free = self._time_free(pos, v)
                    if free > escape_free + 1e-6:
                        escape, escape_free = v, free
            for vz in (1.0, -0.8):
                if pos[2] + vz > 0.6:
                    free = self._time_free(pos, np.array([0.0, 0.0, vz]))
                    if free > escape_free + 1e-6:
                        escape, escape_free = np.array([0.0, 0.0, vz]), free
            if escape_free > best_free:
                tel = observation.telemetry
                heading = -math.radians(tel.yaw_deg) if math.isfinite(tel.yaw_deg) else 0.0
                fwd = float(escape[0] * math.cos(heading) + escape[1] * math.sin(heading))
                lat = float(escape[0] * math.sin(heading) - escape[1] * math.cos(heading))
                vz = float(escape[2]) if escape[2] else climb
                label = CommandLabel.BRAKE if not np.any(escape[:2]) else (CommandLabel.RIGHT if lat > 0 else CommandLabel.LEFT)
                return PilotOutput(Command(forward_mps=fwd, lateral_mps=lat, vertical_mps=vz, label=label,
                                           reason="oracle: escape"), {"free_s": min(escape_free, self.horizon_s)})
        ang = base - math.radians(best)
        world = np.array([math.cos(ang), math.sin(ang)])
        tel = observation.telemetry
        heading = -math.radians(tel.yaw_deg) if math.isfinite(tel.yaw_deg) else 0.0
        fwd = self.speed_mps * float(world[0] * math.cos(heading) + world[1] * math.sin(heading))
        lat = self.speed_mps * float(world[0] * math.sin(heading) - world[1] * math.cos(heading))
        yaw_rate = math.degrees(_heading_error_rad(observation, np.array([world[0], world[1], 0.0]))) * 1.2
        label = CommandLabel.FORWARD if best == 0 else (CommandLabel.RIGHT if best > 0 else CommandLabel.LEFT)
        return PilotOutput(Command(forward_mps=fwd, lateral_mps=lat, vertical_mps=climb, yaw_rate_dps=yaw_rate,
                                   label=label, reason=f"oracle: {best:+.0f} deg"),
                           {"free_s": best_free, "offset_deg": best})


PILOTS = ("straight", "weave", "hover", "oracle")


def make_pilot(name: str, env: object = None, *, speed_mps: float = 1.0) -> StraightPilot | OraclePilot:
    """A pilot by name: ``straight``, ``weave`` (straight with a yaw weave), ``hover`` or ``oracle``."""
    if name == "straight":
        return StraightPilot(speed_mps)
    if name == "weave":
        return StraightPilot(speed_mps, weave_dps=25.0, weave_hz=0.25)
    if name == "hover":
        return StraightPilot(0.0)
    if name == "oracle":
        return OraclePilot(env, speed_mps=speed_mps)
    raise ConfigError(f"pilot: expected one of {', '.join(PILOTS)}, got {name!r}", key="pilot")
