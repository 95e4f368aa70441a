"""Rigid poses, primitive shapes, signed distances and ray casts, in plain numpy.

World frame: right-handed, metres, ``z`` up (PyBullet's convention); a heading of 0 looks
along ``+x``, and headings grow counter-clockwise seen from above (the mathematical sense).
A pose ``(R, t)`` maps body coordinates to world coordinates: ``x_world = R @ x_body + t``.

Every shape is centred on its own frame: a :class:`Box` spans ``[-h, h]`` on each axis, a
:class:`Cylinder` runs along its local ``z`` from ``-half_length`` to ``+half_length``.
Distances are *exact* signed distances (negative inside), so sphere tracing along a ray stops
exactly at the first contact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flowavoid.errors import ShapeError

__all__ = [
    "Pose", "Sphere", "Box", "Cylinder", "Shape", "ShapeSet",
    "rot_x", "rot_y", "rot_z", "rot_axis", "rot_axes", "quat_xyzw", "sphere_sweep_distance",
]


def rot_x(angle_rad: float | np.ndarray) -> np.ndarray:
    """Rotation about ``x`` by ``angle_rad``; ``(3, 3)``, or ``(K, 3, 3)`` for ``K`` angles."""
    return rot_axis(np.array([1.0, 0.0, 0.0]), angle_rad)


def rot_y(angle_rad: float | np.ndarray) -> np.ndarray:
    """Rotation about ``y``; see :func:`rot_x`."""
    return rot_axis(np.array([0.0, 1.0, 0.0]), angle_rad)


def rot_z(angle_rad: float | np.ndarray) -> np.ndarray:
    """Rotation about ``z`` (counter-clockwise seen from above for positive angles)."""
    return rot_axis(np.array([0.0, 0.0, 1.0]), angle_rad)


def rot_axis(axis: np.ndarray | Sequence[float], angle_rad: float | np.ndarray) -> np.ndarray:
    """Rotation about the unit vector ``axis`` (Rodrigues); ``(3, 3)`` or ``(K, 3, 3)``."""
    x, y, z = (float(v) for v in np.asarray(axis, np.float64).reshape(3))
    norm = math.sqrt(x * x + y * y + z * z)
    if norm == 0.0:
        raise ShapeError("rot_axis: expected a non-zero axis, got (0, 0, 0)")
    return _rodrigues(x / norm, y / norm, z / norm, np.asarray(angle_rad, np.float64))


def rot_axes(axes: np.ndarray, angle_rad: float | np.ndarray) -> np.ndarray:
    """Rotations about many axes at once (Rodrigues): ``axes`` ``(..., 3)`` (normalised here)
    broadcast against ``angle_rad`` ``(...)``; the result is ``broadcast shape + (3, 3)``.

    >>> r = rot_axes(np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 0.0]]), np.array([math.pi / 2, 0.0]))
    >>> np.round(r[0] @ [1.0, 0.0, 0.0], 12).tolist(), np.allclose(r[1], np.eye(3))
    ([0.0, 1.0, 0.0], True)
    """
    a = np.asarray(axes, np.float64)
    norm = np.sqrt(a[..., 0] * a[..., 0] + a[..., 1] * a[..., 1] + a[..., 2] * a[..., 2])
    if np.any(norm == 0.0):
        raise ShapeError("rot_axes: expected non-zero axes, got (0, 0, 0)")
    return _rodrigues(a[..., 0] / norm, a[..., 1] / norm, a[..., 2] / norm, np.asarray(angle_rad, np.float64))


def _rodrigues(x: float | np.ndarray, y: float | np.ndarray, z: float | np.ndarray, ang: np.ndarray) -> np.ndarray:
    """Rotation matrices about the unit axis ``(x, y, z)`` (broadcast against ``ang``)."""
    c, s = np.cos(ang), np.sin(ang)
    k = 1.0 - c
    out = np.empty(np.broadcast_shapes(np.shape(x), ang.shape) + (3, 3))
    out[..., 0, 0] = c + x * x * k
    out[..., 0, 1] = x * y * k - z * s
    out[..., 0, 2] = x * z * k + y * s
    out[..., 1, 0] = y * x * k + z * s
    out[..., 1, 1] = c + y * y * k
    out[..., 1, 2] = y * z * k - x * s
    out[..., 2, 0] = z * x * k - y * s
    out[..., 2, 1] = z * y * k + x * s
    out[..., 2, 2] = c + z * z * k
    return out


def quat_xyzw(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion ``(x, y, z, w)`` (PyBullet's order) of a ``(3, 3)`` rotation."""
    m = np.asarray(rotation, np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = math.sqrt(trace + 1.0) * 2.0
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return (x / n, y / n, z / n, w / n)


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform from a body frame to the world: ``x_world = rotation @ x_body + position``.

    Attributes
    ----------
    rotation:
        ``(3, 3)`` float64 rotation matrix.
    position:
        ``(3,)`` float64 translation in metres.
    """

    rotation: np.ndarray
    position: np.ndarray

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, np.float64)
        p = np.asarray(self.position, np.float64)
        if r.shape != (3, 3):
            raise ShapeError(f"Pose.rotation: expected shape (3, 3), got {r.shape}")
        if p.shape != (3,):
            raise ShapeError(f"Pose.position: expected shape (3,), got {p.shape}")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "position", p)

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_xyz_yaw(cls, position: Sequence[float], yaw_rad: float = 0.0) -> Pose:
        """A pose at ``position`` turned ``yaw_rad`` counter-clockwise about ``z``."""
        return cls(rot_z(yaw_rad), np.asarray(position, np.float64))

    def compose(self, other: Pose) -> Pose:
        """``self * other``: first ``other``, then ``self``."""
        return Pose(self.rotation @ other.rotation, self.rotation @ other.position + self.position)

    def inverse(self) -> Pose:
        rt = self.rotation.T
        return Pose(rt, -rt @ self.position)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map ``(..., 3)`` body points to the world."""
        return np.asarray(points) @ self.rotation.T + self.position

    def matrix(self) -> np.ndarray:
        """``(4, 4)`` homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.position
        return m


# --------------------------------------------------------------------------------------------
# Shapes
# --------------------------------------------------------------------------------------------

_SPHERE, _BOX, _CYLINDER = 0, 1, 2


@dataclass(frozen=True)
class Sphere:
    """A sphere of ``radius_m`` centred on its frame."""

    radius_m: float

    def __post_init__(self) -> None:
        if not self.radius_m > 0.0:
            raise ShapeError(f"Sphere.radius_m: expected > 0, got {self.radius_m}")

    @property
    def bounding_radius_m(self) -> float:
        return self.radius_m


@dataclass(frozen=True)
class Box:
    """A box spanning ``[-h, h]`` on each local axis, ``h = half_extents_m``."""

    half_extents_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        h = tuple(float(v) for v in self.half_extents_m)
        if len(h) != 3 or min(h) <= 0.0:
            raise ShapeError(f"Box.half_extents_m: expected three values > 0, got {self.half_extents_m}")
        object.__setattr__(self, "half_extents_m", h)

    @property
    def bounding_radius_m(self) -> float:
        return float(np.linalg.norm(self.half_extents_m))


@dataclass(frozen=True)
class Cylinder:
    """A solid cylinder along the local ``z`` axis, from ``-half_length_m`` to ``+half_length_m``."""

    radius_m: float
    half_length_m: float

    def __post_init__(self) -> None:
        if not (self.radius_m > 0.0 and self.half_length_m > 0.0):
            raise ShapeError(f"Cylinder: expected radius and half length > 0, got {self.radius_m}, {self.half_length_m}")

    @property
    def bounding_radius_m(self) -> float:
        return math.hypot(self.radius_m, self.half_length_m)


Shape = Sphere | Box | Cylinder


def _shape_params(shape: Shape) -> tuple[int, tuple[float, float, float]]:
    if isinstance(shape, Sphere):
        return _SPHERE, (shape.radius_m, 0.0, 0.0)
    if isinstance(shape, Box):
        return _BOX, shape.half_extents_m
    if isinstance(shape, Cylinder):
        return _CYLINDER, (shape.radius_m, shape.half_length_m, 0.0)
    raise ShapeError(f"expected a Sphere, Box or Cylinder, got {type(shape).__name__}")


class ShapeSet:
    """Many shapes evaluated together: signed distances and sphere-swept ray casts.

    Parameters
    ----------
    shapes:
        ``P`` shapes; their poses are given at each call, so moving shapes cost nothing extra.
    """

    def __init__(self, shapes: Sequence[Shape]) -> None:
        kinds, params = [], []
        for shape in shapes:
            kind, p = _shape_params(shape)
            kinds.append(kind)
            params.append(p)
        self.shapes = tuple(shapes)
        self.kinds = np.asarray(kinds, np.int8)
        self.params = np.asarray(params, np.float64).reshape(len(kinds), 3)
        self.bounding_radii = np.asarray([s.bounding_radius_m for s in shapes], np.float64)

    def __len__(self) -> int:
        return len(self.shapes)

    def distance(self, rotations: np.ndarray, positions: np.ndarray, points: np.ndarray,
                 index: np.ndarray | None = None) -> np.ndarray:
        """Signed distance of points to each shape.

        Parameters
        ----------
        rotations, positions:
            ``(P, ..., 3, 3)`` and ``(P, ..., 3)``: each shape's pose (extra axes broadcast,
            e.g. one pose per time step).
        points:
            ``(..., 3)`` or ``(P, ..., 3)`` world points in metres.
        index:
            Optional ``(P,)`` indices: evaluate only these shapes (the poses are theirs).

        Returns
        -------
        ``(P, ...)`` float64 metres; negative inside.
        """
        kinds = self.kinds if index is None else self.kinds[index]
        params = self.params if index is None else self.params[index]
        n = kinds.shape[0]
        rotations = np.asarray(rotations, np.float64)
        positions = np.asarray(positions, np.float64)
        points = np.asarray(points, np.float64)
        if rotations.shape[0] != n or positions.shape[0] != n:
            raise ShapeError(f"ShapeSet.distance: expected poses for {n} shapes, got {rotations.shape[0]}")
        rel = points - positions
        local = np.einsum("p...ji,p...j->p...i", rotations, rel)
        out = np.empty(local.shape[:-1], np.float64)
        for kind in (_SPHERE, _BOX, _CYLINDER):
            idx = np.flatnonzero(kinds == kind)
            if idx.size == 0:
                continue
            q = local[idx]
            prm = params[idx].reshape((idx.size,) + (1,) * (q.ndim - 2) + (3,))
            if kind == _SPHERE:
                out[idx] = np.linalg.norm(q, axis=-1) - prm[..., 0]
            elif kind == _BOX:
                d = np.abs(q) - prm
                outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
                inside = np.minimum(np.max(d, axis=-1), 0.0)
                out[idx] = outside + inside
            else:
                dr = np.hypot(q[..., 0], q[..., 1]) - prm[..., 0]
                dz = np.abs(q[..., 2]) - prm[..., 1]
                outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
                inside = np.minimum(np.maximum(dr, dz), 0.0)
                out[idx] = outside + inside
        return out

    def ray_cast(self, rotations: np.ndarray, positions: np.ndarray, origins: np.ndarray,
                 directions: np.ndarray, *, inflate_m: float = 0.0, max_range_m: float = 200.0,
                 tolerance_m: float = 1e-4, max_iterations: int = 128) -> np.ndarray:
        """Distance along each ray until a sphere of radius ``inflate_m`` first touches each shape.

        Sphere tracing on the exact signed distance inflated by ``inflate_m`` (the Minkowski
        sum of the shape and the sphere), so the answer is the contact distance of a swept
        sphere.

        Parameters
        ----------
        rotations, positions:
            ``(P, 3, 3)`` and ``(P, 3)`` shape poses.
        origins, directions:
            ``(P, 3)`` ray origin and **unit** direction for each shape (they may differ, e.g.
            rays along the velocity relative to each moving shape).

        Returns
        -------
        ``(P,)`` float64 metres; ``0`` when already in contact, ``inf`` when the ray misses
        within ``max_range_m``.
        """
        n = len(self)
        result = np.full(n, np.inf)
        if n == 0:
            return result
        origins = np.asarray(origins, np.float64)
        directions = np.asarray(directions, np.float64)
        rotations = np.asarray(rotations, np.float64)
        positions = np.asarray(positions, np.float64)
        # Cheap rejection with bounding spheres: behind the ray or passing too far to the side.
        to_center = positions - origins
        along = np.einsum("pi,pi->p", to_center, directions)
        perp = np.linalg.norm(to_center - along[:, None] * directions, axis=1)
        reach = self.bounding_radii + inflate_m
        inside_bound = np.linalg.norm(to_center, axis=1) <= reach
        candidates = np.flatnonzero(inside_bound | ((along > -reach) & (perp <= reach) & (along - reach <= max_range_m)))
        if candidates.size == 0:
            return result
        o, d = origins[candidates], directions[candidates]
        rots, pos = rotations[candidates], positions[candidates]
        s = np.zeros(candidates.size)
        active = np.ones(candidates.size, bool)
        hit = np.zeros(candidates.size, bool)
        for _ in range(max_iterations):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            pts = o[idx] + s[idx, None] * d[idx]
            dist = self.distance(rots[idx], pos[idx], pts, index=candidates[idx]) - inflate_m
            touching = dist <= tolerance_m
            hit[idx[touching]] = True
            active[idx[touching]] = False
            step_idx = idx[~touching]
            s[step_idx] += dist[~touching]
            gone = step_idx[s[step_idx] > max_range_m]
            active[gone] = False
        result[candidates[hit]] = s[hit]
        return result


def sphere_sweep_distance(shape: Shape, pose: Pose, origin: Sequence[float], direction: Sequence[float], *,
                          radius_m: float, max_range_m: float = 200.0) -> float:
    """Distance a sphere of ``radius_m`` travels from ``origin`` along ``direction`` before it
    touches ``shape`` at ``pose`` (``inf`` if it never does). Convenience wrapper for one shape."""
    d = np.asarray(direction, np.float64)
    norm = float(np.linalg.norm(d))
    if norm == 0.0:
        raise ShapeError("sphere_sweep_distance: expected a non-zero direction")
    out = ShapeSet([shape]).ray_cast(pose.rotation[None], pose.position[None], np.asarray(origin, np.float64)[None],
                                     (d / norm)[None], inflate_m=radius_m, max_range_m=max_range_m)
    return float(out[0])
