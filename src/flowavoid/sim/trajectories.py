"""Scripted motion: poses as analytic functions of time.

Moving objects follow these trajectories exactly (nothing is left to a physics engine), so a
scenario and a seed give the same motion every time, and the ground truth can evaluate any
object's pose at any instant, including between frames.

Every trajectory maps an array of times ``t`` (seconds, shape ``(K,)``) to world poses:
rotations ``(K, 3, 3)`` and positions ``(K, 3)``.  An object's frame has ``x`` forward (its
direction of travel where that makes sense), ``y`` to its left and ``z`` up.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flowavoid.errors import ShapeError
from flowavoid.sim.geometry import Pose, rot_axis, rot_z

__all__ = ["Trajectory", "Static", "Linear", "Waypoints", "Ballistic", "Drift", "Swing", "velocity"]

_VEL_DT_S = 1e-3


def _times(t: float | np.ndarray) -> np.ndarray:
    return np.atleast_1d(np.asarray(t, np.float64))


def _vec3(name: str, value: Sequence[float]) -> np.ndarray:
    v = np.asarray(value, np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ShapeError(f"{name}: expected three finite numbers, got {value!r}")
    return v


def _heading(vx: np.ndarray, vy: np.ndarray, fallback: float) -> np.ndarray:
    speed = np.hypot(vx, vy)
    return np.where(speed > 1e-9, np.arctan2(vy, vx), fallback)


class Trajectory(ABC):
    """A pose for every instant."""

    #: False only for :class:`Static`.
    moving: bool = True

    @abstractmethod
    def poses(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World poses at times ``t``: rotations ``(K, 3, 3)`` and positions ``(K, 3)``."""

    def pose(self, t: float) -> Pose:
        """The pose at one instant."""
        r, p = self.poses(t)
        return Pose(r[0], p[0])


def velocity(trajectory: Trajectory, t: float) -> np.ndarray:
    """World velocity ``(3,)`` in m/s of the trajectory's origin at ``t`` (central difference)."""
    _, p = trajectory.poses(np.array([t - _VEL_DT_S, t + _VEL_DT_S]))
    return (p[1] - p[0]) / (2.0 * _VEL_DT_S)


@dataclass(frozen=True, eq=False)
class Static(Trajectory):
    """A fixed pose: at ``position`` turned ``yaw_rad`` about ``z``."""

    position: Sequence[float]
    yaw_rad: float = 0.0
    moving = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vec3("Static.position", self.position))

    def poses(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = _times(t).shape[0]
        return np.broadcast_to(rot_z(self.yaw_rad), (k, 3, 3)).copy(), np.broadcast_to(self.position, (k, 3)).copy()


@dataclass(frozen=True, eq=False)
class Linear(Trajectory):
    """Constant velocity through ``position`` at time ``t_ref_s``.

    The object faces the direction of travel, or ``yaw_rad`` when given.  Before
    ``t_start_s`` and after ``t_end_s`` it stands still at the end points.  ``bob_m``/``bob_hz``
    add a vertical bounce (a walker's gait).
    """

    position: Sequence[float]
    velocity_mps: Sequence[float]
    t_ref_s: float = 0.0
    t_start_s: float = -math.inf
    t_end_s: float = math.inf
    bob_m: float = 0.0
    bob_hz: float = 0.0
    yaw_rad: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vec3("Linear.position", self.position))
        object.__setattr__(self, "velocity_mps", _vec3("Linear.velocity_mps", self.velocity_mps))
        if not self.t_start_s <= self.t_end_s:
            raise ShapeError(f"Linear: expected t_start_s <= t_end_s, got {self.t_start_s} > {self.t_end_s}")

    def poses(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ts = np.clip(_times(t), self.t_start_s, self.t_end_s)
        p = self.position + (ts - self.t_ref_s)[:, None] * self.velocity_mps
        if self.bob_m:
            p[:, 2] += self.bob_m * np.abs(np.sin(math.pi * self.bob_hz * ts))
        v = self.velocity_mps
        if self.yaw_rad is not None:
            yaw = self.yaw_rad
        else:
            yaw = math.atan2(v[1], v[0]) if math.hypot(v[0], v[1]) > 1e-9 else 0.0
        return np.broadcast_to(rot_z(yaw), (ts.shape[0], 3, 3)).copy(), p


@dataclass(frozen=True, eq=False)
class Waypoints(Trajectory):
    """Piecewise-linear path through ``points`` at ``speed_mps``, starting at ``t_start_s``.

    Faces along each segment.  ``loop`` runs the closed polygon forever; otherwise the object
    stops at the last point.  Before ``t_start_s`` it waits at the first point.
    """

    points: Sequence[Sequence[float]]
    speed_mps: float
    t_start_s: float = 0.0
    loop: bool = False
    bob_m: float = 0.0
    bob_hz: float = 0.0
    _pts: np.ndarray = field(init=False, repr=False)
    _cum: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise ShapeError(f"Waypoints.points: expected (N >= 2, 3), got {pts.shape}")
        if not self.speed_mps > 0:
            raise ShapeError(f"Waypoints.speed_mps: expected > 0, got {self.speed_mps}")
        if self.loop:
            pts = np.concatenate([pts, pts[:1]], 0)
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(seg <= 0):
            raise ShapeError("Waypoints.points: consecutive points must differ")
        object.__setattr__(self, "_pts", pts)
        object.__setattr__(self, "_cum", np.concatenate([[0.0], np.cumsum(seg)]))

    def poses(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ts = _times(t)
        s = np.maximum(ts - self.t_start_s, 0.0) * self.speed_mps
        total = self._cum[-1]
        s = np.mod(s, total) if self.loop else np.minimum(s, total)
        i = np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self._cum) - 2)
        frac = (s - self._cum[i]) / (self._cum[i + 1] - self._cum[i])
        a, b = self._pts[i], self._pts[i + 1]
        p = a + frac[:, None] * (b - a)
        if self.bob_m:
            p[:, 2] += self.bob_m * np.abs(np.sin(math.pi * self.bob_hz * ts))
        d = b - a
        yaw = _heading(d[:, 0], d[:, 1], 0.0)
        return rot_z(yaw), p


@dataclass(frozen=True, eq=False)
class Ballistic(Trajectory):
    """A thrown object: held at ``position`` until ``t_launch_s``, then a parabola.

    ``gravity_mps2`` is the downward acceleration (9.81 for a ball, less for a frisbee that
    glides); the object spins about ``spin_axis`` (world) at ``spin_dps``; it stops where its
    centre falls to ``rest_height_m`` (it lies on the ground).
    """

    position: Sequence[float]
    velocity_mps: Sequence[float]
    t_launch_s: float = 0.0
    gravity_mps2: float = 9.81
    spin_axis: Sequence[float] = (0.0, 1.0, 0.0)
    spin_dps: float = 0.0
    rest_height_m: float = 0.1

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vec3("Ballistic.position", self.position))
        object.__setattr__(self, "velocity_mps", _vec3("Ballistic.velocity_mps", self.velocity_mps))
        object.__setattr__(self, "spin_axis", _vec3("Ballistic.spin_axis", self.spin_axis))

    @property
    def t_land_s(self) -> float:
        """When the centre reaches ``rest_height_m`` (``inf`` if it never does)."""
        z0, vz, g = self.position[2], self.velocity_mps[2], self.gravity_mps2
        dz = z0 - self.rest_height_m
        if g <= 0:
            return self.t_launch_s + dz / -vz if vz < 0 else math.inf
        return self.t_launch_s + (vz + math.sqrt(max(vz * vz + 2.0 * g * dz, 0.0))) / g

    def poses(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ts = _times(t)
        tau = np.clip(ts, self.t_launch_s, self.t_land_s) - self.t_launch_s
        p = self.position + tau[:, None] * self.velocity_mps
        p[:, 2] -= 0.5 * self.gravity_mps2 * tau**2
        v = self.velocity_mps
        yaw = math.atan2(v[1], v[0]) if math.hypot(v[0], v[1]) > 1e-9 else 0.0
        rot = rot_axis(self.spin_axis, np.radians(self.spin_dps) * tau) @ rot_z(yaw)
        return rot, p


@dataclass(frozen=True, eq=False)
class Drift(Trajectory):
    """Slow sinusoidal drift about ``center`` (a kite on its string).

    Position ``center + amplitude_m * sin(2 pi frequency_hz t + phase_rad)`` per axis; the
    object faces ``yaw_rad`` and rocks by ``rock_deg`` about its forward axis.
    """

    center: Sequence[float]
    amplitude_m: Sequence[float]
    frequency_hz: Sequence[float]
    phase_rad: Sequence[float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    rock_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("center", "amplitude_m", "frequency_hz", "phase_rad"):
            object.__setattr__(self, name, _vec3(f"Drift.{name}", getattr(self, name)))

    def poses(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ts = _times(t)
        arg = 2.0 * math.pi * ts[:, None] * self.frequency_hz + self.phase_rad
        p = self.center + self.amplitude_m * np.sin(arg)
        rock = np.radians(self.rock_deg) * np.sin(arg[:, 1] + 0.7)
        return rot_z(self.yaw_rad) @ rot_axis((1.0, 0.0, 0.0), rock), p


@dataclass(frozen=True, eq=False)
class Swing:
    """A part's periodic rotation about ``axis`` through ``pivot_m`` (both in the object frame):
    ``angle = amplitude_deg * sin(2 pi frequency_hz t + phase_rad)`` (legs, arms, a tail)."""

    axis: Sequence[float]
    pivot_m: Sequence[float]
    amplitude_deg: float
    frequency_hz: float
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "axis", _vec3("Swing.axis", self.axis))
        object.__setattr__(self, "pivot_m", _vec3("Swing.pivot_m", self.pivot_m))

    def transforms(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Object-frame rigid transforms ``(K, 3, 3)``, ``(K, 3)`` at times ``t``."""
        angle = np.radians(self.amplitude_deg) * np.sin(2.0 * math.pi * self.frequency_hz * _times(t) + self.phase_rad)
        r = rot_axis(self.axis, angle)
        return r, self.pivot_m - np.einsum("kij,j->ki", r, self.pivot_m)
