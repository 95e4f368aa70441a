"""Kinematics of the simulated drone: body-frame velocity and yaw-rate commands with a
first-order response and limits.

A real quadrotor's velocity controller tracks a commanded velocity with a lag; modelled here
as ``v' = (v_cmd - v) / tau`` per axis, integrated exactly over each step
(``v(t + dt) = v_cmd + (v(t) - v_cmd) exp(-dt / tau)``), with the command first clipped to the
limits (horizontal speed, vertical speed, yaw rate).  Positions integrate that response exactly
in the body frame and rotate it along the step's mean heading.

Body frame: forward, right, up; yaw rate positive turning right (clockwise seen from above),
as :class:`~flowavoid.types.Command` defines.  Internally the heading is counter-clockwise
from world ``+x`` (see :mod:`flowavoid.sim.geometry`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flowavoid.errors import ShapeError
from flowavoid.types import Command

__all__ = ["DroneLimits", "DroneState", "DroneKinematics"]


@dataclass(frozen=True)
class DroneLimits:
    """Limits and response of the simulated drone (Tello-like defaults).

    Attributes
    ----------
    max_speed_mps:
        Horizontal speed limit (forward and lateral together).
    max_vertical_mps:
        Climb / descent speed limit.
    max_yaw_rate_dps:
        Yaw rate limit.
    velocity_tau_s, yaw_tau_s:
        First-order time constants of the velocity and yaw-rate response.
    max_altitude_m:
        Ceiling; the drone cannot climb above it.
    radius_m:
        Collision sphere radius (propeller guards included).
    """

    max_speed_mps: float = 3.0
    max_vertical_mps: float = 1.0
    max_yaw_rate_dps: float = 100.0
    velocity_tau_s: float = 0.35
    yaw_tau_s: float = 0.2
    max_altitude_m: float = 10.0
    radius_m: float = 0.15

    def __post_init__(self) -> None:
        for name in ("max_speed_mps", "max_vertical_mps", "max_yaw_rate_dps", "max_altitude_m", "radius_m"):
            if not getattr(self, name) > 0:
                raise ShapeError(f"DroneLimits.{name}: expected > 0, got {getattr(self, name)}")
        for name in ("velocity_tau_s", "yaw_tau_s"):
            if not getattr(self, name) >= 0:
                raise ShapeError(f"DroneLimits.{name}: expected >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class DroneState:
    """Where the drone is and how it moves.

    Attributes
    ----------
    position_m:
        ``(3,)`` world position of the body centre (z up).
    heading_rad:
        Counter-clockwise from world ``+x``.
    velocity_body_mps:
        ``(3,)`` forward, right, up.
    yaw_rate_dps:
        Positive turning right.
    time_s:
        Simulated time.
    """

    position_m: np.ndarray
    heading_rad: float = 0.0
    velocity_body_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rate_dps: float = 0.0
    time_s: float = 0.0

    @property
    def yaw_deg(self) -> float:
        """Heading as :class:`~flowavoid.types.Telemetry` reports it: clockwise positive, (-180, 180]."""
        deg = -math.degrees(self.heading_rad)
        return float(-((-deg + 180.0) % 360.0 - 180.0))

    @property
    def velocity_world_mps(self) -> np.ndarray:
        """``(3,)`` world velocity."""
        return body_to_world(self.velocity_body_mps, self.heading_rad)


def body_to_world(v_body: np.ndarray, heading_rad: float) -> np.ndarray:
    """Rotate a forward/right/up vector into the world frame."""
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    f, r, u = (float(x) for x in v_body)
    return np.array([f * c + r * s, f * s - r * c, u])


class DroneKinematics:
    """Steps a :class:`DroneState` under commands."""

    def __init__(self, limits: DroneLimits | None = None) -> None:
        self.limits = limits or DroneLimits()

    def clip(self, command: Command) -> tuple[np.ndarray, float]:
        """The command clipped to the limits: body velocity ``(3,)`` and yaw rate (deg/s)."""
        lim = self.limits
        f, r = command.forward_mps, command.lateral_mps
        horizontal = math.hypot(f, r)
        if horizontal > lim.max_speed_mps:
            f, r = f * lim.max_speed_mps / horizontal, r * lim.max_speed_mps / horizontal
        u = float(np.clip(command.vertical_mps, -lim.max_vertical_mps, lim.max_vertical_mps))
        yaw = float(np.clip(command.yaw_rate_dps, -lim.max_yaw_rate_dps, lim.max_yaw_rate_dps))
        return np.array([f, r, u]), yaw

    def step(self, state: DroneState, command: Command, dt_s: float) -> DroneState:
        """The state ``dt_s`` seconds later under ``command``."""
        if not dt_s > 0:
            raise ShapeError(f"DroneKinematics.step: expected dt_s > 0, got {dt_s}")
        lim = self.limits
        v_cmd, yaw_cmd = self.clip(command)
        a_v = 1.0 - math.exp(-dt_s / lim.velocity_tau_s) if lim.velocity_tau_s > 0 else 1.0
        a_y = 1.0 - math.exp(-dt_s / lim.yaw_tau_s) if lim.yaw_tau_s > 0 else 1.0
        v_old = np.asarray(state.velocity_body_mps, np.float64)
        v_new = v_old + a_v * (v_cmd - v_old)
        yaw_new = state.yaw_rate_dps + a_y * (yaw_cmd - state.yaw_rate_dps)
        # Exact integrals of the first-order responses over the step:
        # int v dt = v_cmd dt + (v_old - v_cmd) tau (1 - exp(-dt / tau)).
        v_int = v_cmd * dt_s + (v_old - v_cmd) * lim.velocity_tau_s * a_v
        yaw_int = yaw_cmd * dt_s + (state.yaw_rate_dps - yaw_cmd) * lim.yaw_tau_s * a_y
        # Heading grows counter-clockwise; a positive (rightward) yaw rate turns it clockwise.
        heading_new = state.heading_rad - math.radians(yaw_int)
        heading_mid = 0.5 * (state.heading_rad + heading_new)
        displacement = body_to_world(v_int, heading_mid)
        position = np.asarray(state.position_m, np.float64) + displacement
        if position[2] > lim.max_altitude_m:
            position[2] = lim.max_altitude_m
            v_new[2] = min(v_new[2], 0.0)
        heading_new = (heading_new + math.pi) % (2.0 * math.pi) - math.pi
        return DroneState(position, heading_new, v_new, yaw_new, state.time_s + dt_s)
