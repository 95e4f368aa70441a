"""Scripted flights for datasets and demos: they fly the simulator without any vision.

* :class:`StraightPilot` flies towards the goal at a fixed speed, optionally weaving (a
  sinusoidal yaw) so that datasets contain rotation as well as translation.  It collides
  with whatever is on the line.
* :class:`OraclePilot` is *privileged*: it reads the scene's exact geometry and the moving
  objects' velocities and picks, each step, the heading that keeps the longest time to
  contact while staying close to the goal direction.  It is a reference for what a perfect
  perception could achieve and flies the demo and the dataset export without crashing.

Both follow the :class:`~flowavoid.pipeline.FlightPipeline` protocol (``reset()`` and
``process(frame, telemetry=None, *, rotation=None, goal_bearing_deg=None)`` returning an object
with a ``.command``) and are :class:`PrivilegedPilot`: ``bind(env)``, which the closed-loop
runner calls with the episode's environment, is their explicit door to the truth
(:meth:`~flowavoid.sim.env.SimEnv.truth`): they fly from the drone's exact pose, whatever
the sensor profile reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError
from flowavoid.types import Command, CommandLabel, Frame, Telemetry

__all__ = ["PilotOutput", "PrivilegedPilot", "StraightPilot", "OraclePilot", "PILOTS", "PRIVILEGED_PILOTS",
           "make_pilot"]


@dataclass(frozen=True)
class PilotOutput:
    """What a pilot returns for one frame (the same ``.command`` attribute as a pipeline result)."""

    command: Command
    notes: dict[str, float] = field(default_factory=dict)


def _heading_error_rad(heading_rad: float, target_world: np.ndarray) -> float:
    """Angle from a heading (counter-clockwise from +x) to a world direction, positive to the right."""
    want = math.atan2(float(target_world[1]), float(target_world[0]))
    return -((want - heading_rad + math.pi) % (2 * math.pi) - math.pi)


class PrivilegedPilot:
    """Base of the pilots that fly from the simulator's truth: ``bind(env)`` before flying."""

    def __init__(self, env: object = None) -> None:
        self.env: Any = None
        if env is not None:
            self.bind(env)

    def bind(self, env: object) -> None:
        """Fly this environment (the closed-loop runner calls it with the episode's env)."""
        from flowavoid.sim.env import SimEnv

        if not isinstance(env, SimEnv):
            raise ConfigError(f"{type(self).__name__}: expected a SimEnv, got {type(env).__name__}")
        self.env = env

    def reset(self) -> None:
        """Nothing to forget."""

    def _pose(self) -> tuple[np.ndarray, float, np.ndarray, float]:
        """The drone's exact world position, heading (rad, counter-clockwise), the goal and the time."""
        if self.env is None:
            raise ConfigError(f"{type(self).__name__}: not bound to an environment; call bind(env) first")
        state = self.env.state
        return (np.asarray(state.position_m, np.float64).copy(), float(state.heading_rad),
                np.asarray(self.env.spec.goal_m, np.float64), float(state.time_s))


class StraightPilot(PrivilegedPilot):
    """Fly towards the goal at ``speed_mps``; ``weave_dps`` adds a sinusoidal yaw of that
    amplitude and ``weave_hz`` frequency (rotation in the flow)."""

    def __init__(self, speed_mps: float = 1.0, *, weave_dps: float = 0.0, weave_hz: float = 0.2,
                 altitude_gain: float = 1.0, env: object = None) -> None:
        super().__init__(env)
        if not speed_mps >= 0:
            raise ConfigError(f"StraightPilot.speed_mps: expected >= 0, got {speed_mps}")
        self.speed_mps = float(speed_mps)
        self.weave_dps = float(weave_dps)
        self.weave_hz = float(weave_hz)
        self.altitude_gain = float(altitude_gain)

    def process(self, frame: Frame | None, telemetry: Telemetry | None = None, *,
                rotation: np.ndarray | None = None, goal_bearing_deg: float | None = None) -> PilotOutput:
        pos, heading, goal, t = self._pose()
        yaw_err = _heading_error_rad(heading, goal - pos)
        yaw_rate = math.degrees(yaw_err) * 1.5 + self.weave_dps * math.sin(2 * math.pi * self.weave_hz * t)
        climb = self.altitude_gain * (goal[2] - pos[2])
        label = CommandLabel.FORWARD if self.speed_mps > 0 else CommandLabel.HOVER
        return PilotOutput(Command(forward_mps=self.speed_mps, vertical_mps=climb, yaw_rate_dps=yaw_rate, label=label,
                                   reason="straight"))


class OraclePilot(PrivilegedPilot):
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

    CANDIDATES_DEG = (0.0, -12.0, 12.0, -25.0, 25.0, -40.0, 40.0, -60.0, 60.0, -85.0, 85.0)

    def __init__(self, env: object = None, *, speed_mps: float = 1.2, horizon_s: float = 4.0,
                 margin_m: float = 0.35, escape_speed_mps: float = 2.5) -> None:
        super().__init__(env)
        self.speed_mps = float(speed_mps)
        self.horizon_s = float(horizon_s)
        self.margin_m = float(margin_m)
        self.escape_speed_mps = float(escape_speed_mps)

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
                rotation: np.ndarray | None = None, goal_bearing_deg: float | None = None) -> PilotOutput:
        pos, heading, goal, _t = self._pose()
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
                fwd = float(escape[0] * math.cos(heading) + escape[1] * math.sin(heading))
                lat = float(escape[0] * math.sin(heading) - escape[1] * math.cos(heading))
                vz = float(escape[2]) if escape[2] else climb
                label = CommandLabel.BRAKE if not np.any(escape[:2]) else (CommandLabel.RIGHT if lat > 0 else CommandLabel.LEFT)
                return PilotOutput(Command(forward_mps=fwd, lateral_mps=lat, vertical_mps=vz, label=label,
                                           reason="oracle: escape"), {"free_s": min(escape_free, self.horizon_s)})
        ang = base - math.radians(best)
        world = np.array([math.cos(ang), math.sin(ang)])
        fwd = self.speed_mps * float(world[0] * math.cos(heading) + world[1] * math.sin(heading))
        lat = self.speed_mps * float(world[0] * math.sin(heading) - world[1] * math.cos(heading))
        yaw_rate = math.degrees(_heading_error_rad(heading, np.array([world[0], world[1], 0.0]))) * 1.2
        label = CommandLabel.FORWARD if best == 0 else (CommandLabel.RIGHT if best > 0 else CommandLabel.LEFT)
        return PilotOutput(Command(forward_mps=fwd, lateral_mps=lat, vertical_mps=climb, yaw_rate_dps=yaw_rate,
                                   label=label, reason=f"oracle: {best:+.0f} deg"),
                           {"free_s": best_free, "offset_deg": best})


PILOTS = ("straight", "weave", "hover", "oracle")
#: Pilots that can stand in for a planner in closed-loop batches (references: what perfect
#: perception achieves, or what flying blind costs).
PRIVILEGED_PILOTS = ("oracle", "straight", "hover")


def make_pilot(name: str, env: object = None, *, speed_mps: float = 1.0) -> StraightPilot | OraclePilot:
    """A pilot by name: ``straight``, ``weave`` (straight with a yaw weave), ``hover`` or ``oracle``."""
    if name == "straight":
        return StraightPilot(speed_mps, env=env)
    if name == "weave":
        return StraightPilot(speed_mps, weave_dps=25.0, weave_hz=0.25, env=env)
    if name == "hover":
        return StraightPilot(0.0, env=env)
    if name == "oracle":
        return OraclePilot(env, speed_mps=speed_mps)
    raise ConfigError(f"pilot: expected one of {', '.join(PILOTS)}, got {name!r}", key="pilot")
