"""Plain descriptions of a scene: what the scenarios produce and :class:`~flowavoid.sim.scene.Scene` builds.

A scene is a list of objects; an object is one or more rigid parts (primitive shapes with a
texture) that share the object's :class:`~flowavoid.sim.trajectories.Trajectory`, each part
optionally swinging on its own (legs, arms).  Specs hold no simulator state, so they can be
built, inspected and compared without PyBullet.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.sim.geometry import Box, Cylinder, Pose, Shape, Sphere, rot_axes
from flowavoid.sim.textures import TEXTURES
from flowavoid.sim.trajectories import Swing, Trajectory

__all__ = ["PartSpec", "ObjectSpec", "SceneSpec", "part_poses", "PartPoser"]


@dataclass(frozen=True, eq=False)
class PartSpec:
    """One rigid, textured primitive of an object.

    Attributes
    ----------
    shape:
        :class:`~flowavoid.sim.geometry.Sphere`, ``Box`` or ``Cylinder``, centred on the part frame.
    offset:
        Pose of the part frame in the object frame.
    texture:
        A name from :data:`~flowavoid.sim.textures.TEXTURES`.
    tint_bgr:
        Optional colour multiplier for the texture.
    tile_m:
        Metres covered by one repeat of the texture (sets texel density).
    swing:
        Optional periodic motion of the part relative to the object.
    segments:
        Facets around cylinders and spheres (fewer render faster).
    """

    shape: Shape
    offset: Pose = field(default_factory=Pose.identity)
    texture: str = "noise"
    tint_bgr: tuple[float, float, float] | None = None
    tile_m: float = 1.0
    swing: Swing | None = None
    segments: int = 10

    def __post_init__(self) -> None:
        if not isinstance(self.shape, (Sphere, Box, Cylinder)):
            raise ShapeError(f"PartSpec.shape: expected a Sphere, Box or Cylinder, got {type(self.shape).__name__}")
        if self.texture not in TEXTURES:
            raise ConfigError(f"PartSpec.texture: expected one of {', '.join(sorted(TEXTURES))}, got {self.texture!r}")
        if not self.tile_m > 0:
            raise ShapeError(f"PartSpec.tile_m: expected > 0, got {self.tile_m}")
        if not 3 <= self.segments <= 64:
            raise ShapeError(f"PartSpec.segments: expected 3 to 64, got {self.segments}")


@dataclass(frozen=True, eq=False)
class ObjectSpec:
    """An obstacle or a moving object.

    Attributes
    ----------
    name:
        Unique within the scene (``"tree_3"``, ``"person_0"``).
    kind:
        Category: ``tree``, ``pole``, ``wall``, ``box``, ``bench``, ``person``, ``dog``,
        ``ball``, ``frisbee``, ``kite``.
    parts:
        The rigid pieces.
    trajectory:
        World pose of the object frame over time (:class:`Static` for fixed obstacles).
    """

    name: str
    kind: str
    parts: tuple[PartSpec, ...]
    trajectory: Trajectory

    def __post_init__(self) -> None:
        if not self.parts:
            raise ShapeError(f"ObjectSpec {self.name!r}: expected at least one part")
        object.__setattr__(self, "parts", tuple(self.parts))

    @property
    def moving(self) -> bool:
        """True when the object moves independently of the camera (its trajectory or a part moves)."""
        return bool(self.trajectory.moving or any(p.swing is not None for p in self.parts))


@dataclass(frozen=True, eq=False)
class SceneSpec:
    """Everything needed to build one episode's world.

    Attributes
    ----------
    name, seed:
        The scenario and the seed that produced it.
    start_m, start_heading_rad:
        Where the drone starts (world metres) and which way it faces (counter-clockwise from
        ``+x``; the scenarios start at the origin facing ``+x``).
    goal_m:
        The goal point; the episode succeeds when the drone crosses the goal plane (normal
        to the start-goal line) within ``goal_radius_m`` of the goal.
    objects:
        Obstacles and moving objects.
    ground_texture, ground_tile_m, ground_size_m:
        The textured ground plane at ``z = 0``.
    sky_seed:
        Which sky panorama.
    description:
        One line for listings.
    """

    name: str
    seed: int
    start_m: tuple[float, float, float]
    goal_m: tuple[float, float, float]
    objects: tuple[ObjectSpec, ...] = ()
    start_heading_rad: float = 0.0
    goal_radius_m: float = 4.0
    ground_texture: str = "grass"
    ground_tile_m: float = 4.0
    ground_size_m: float = 160.0
    sky_seed: int = 0
    description: str = ""

    def __post_init__(self) -> None:
        start = tuple(float(v) for v in self.start_m)
        goal = tuple(float(v) for v in self.goal_m)
        if len(start) != 3 or len(goal) != 3:
            raise ShapeError("SceneSpec: start_m and goal_m must have three coordinates")
        if math.dist(start, goal) < 1.0:
            raise ShapeError(f"SceneSpec: expected the goal at least 1 m from the start, got {math.dist(start, goal):.2f} m")
        object.__setattr__(self, "start_m", start)
        object.__setattr__(self, "goal_m", goal)
        object.__setattr__(self, "objects", tuple(self.objects))
        names = [o.name for o in self.objects]
        if len(set(names)) != len(names):
            raise ShapeError(f"SceneSpec {self.name!r}: object names must be unique, got {names}")
        if self.ground_texture not in TEXTURES:
            raise ConfigError(f"SceneSpec.ground_texture: expected one of {', '.join(sorted(TEXTURES))}, got {self.ground_texture!r}")

    @property
    def course_length_m(self) -> float:
        return math.dist(self.start_m, self.goal_m)

    def progress(self, position: Sequence[float]) -> float:
        """Fraction of the start-goal distance covered along the course, clipped to ``[0, 1]``."""
        s = np.asarray(self.start_m)
        g = np.asarray(self.goal_m)
        d = g - s
        return float(np.clip(np.dot(np.asarray(position, np.float64) - s, d) / np.dot(d, d), 0.0, 1.0))

    def goal_reached(self, position: Sequence[float]) -> bool:
        """Crossed the goal plane within ``goal_radius_m`` of the goal point."""
        s = np.asarray(self.start_m)
        g = np.asarray(self.goal_m)
        d = g - s
        p = np.asarray(position, np.float64)
        along = np.dot(p - s, d) / np.dot(d, d)
        off = np.linalg.norm((p - s) - along * d)
        return bool(along >= 1.0 and off <= self.goal_radius_m)

    def summary(self) -> dict[str, object]:
        counts: dict[str, int] = {}
        for o in self.objects:
            counts[o.kind] = counts.get(o.kind, 0) + 1
        return {"name": self.name, "seed": self.seed, "start_m": list(self.start_m), "goal_m": list(self.goal_m),
                "objects": counts, "moving": sum(o.moving for o in self.objects)}


def part_poses(obj: ObjectSpec, t: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """World poses of every part of ``obj`` at times ``t``: per part ``(K, 3, 3)``, ``(K, 3)``."""
    r_obj, p_obj = obj.trajectory.poses(t)
    out = []
    for part in obj.parts:
        r_loc = np.broadcast_to(part.offset.rotation, r_obj.shape)
        p_loc = np.broadcast_to(part.offset.position, p_obj.shape)
        if part.swing is not None:
            r_sw, p_sw = part.swing.transforms(t)
            p_loc = np.einsum("kij,kj->ki", r_sw, p_loc) + p_sw
            r_loc = r_sw @ r_loc
        r = r_obj @ r_loc
        p = np.einsum("kij,kj->ki", r_obj, p_loc) + p_obj
        out.append((r, p))
    return out


class PartPoser:
    """:func:`part_poses` of the parts of many objects at once: ``poser(t)`` gives
    ``(P, K, 3, 3)`` and ``(P, K, 3)`` for the objects' ``P`` parts in order, the same poses
    as :func:`part_poses` object by object, with one NumPy operation per step for all the parts
    (a scene's people have a dozen swinging parts each; evaluating them one by one cost the
    simulator more than rendering some frames).

    >>> from flowavoid.sim.geometry import Sphere
    >>> from flowavoid.sim.trajectories import Linear
    >>> obj = ObjectSpec("b", "ball", (PartSpec(Sphere(0.1)),), Linear((0, 0, 1), (1, 0, 0)))
    >>> rot, pos = PartPoser([obj])(np.array([0.0, 2.0]))
    >>> rot.shape, pos[0].tolist()
    ((1, 2, 3, 3), [[0.0, 0.0, 1.0], [2.0, 0.0, 1.0]])
    """

    def __init__(self, objects: Sequence[ObjectSpec]) -> None:
        self._objects = tuple(objects)
        parts = [(k, part) for k, obj in enumerate(self._objects) for part in obj.parts]
        self._owner = np.asarray([k for k, _ in parts], np.int64)
        self._r0 = np.asarray([part.offset.rotation for _, part in parts], np.float64).reshape(-1, 1, 3, 3)
        self._p0 = np.asarray([part.offset.position for _, part in parts], np.float64).reshape(-1, 1, 3)
        self._swung = np.asarray([i for i, (_, part) in enumerate(parts) if part.swing is not None], np.int64)
        swings = [parts[i][1].swing for i in self._swung]
        self._axis = np.asarray([sw.axis for sw in swings], np.float64).reshape(-1, 1, 3)
        self._pivot = np.asarray([sw.pivot_m for sw in swings], np.float64).reshape(-1, 3)
        self._amp = np.radians(np.asarray([sw.amplitude_deg for sw in swings], np.float64)).reshape(-1, 1)
        # Swing.transforms: amplitude * sin(2 pi f t + phase), evaluated in the same order.
        self._omega = np.asarray([2.0 * math.pi * sw.frequency_hz for sw in swings], np.float64).reshape(-1, 1)
        self._phase = np.asarray([sw.phase_rad for sw in swings], np.float64).reshape(-1, 1)

    @property
    def n_parts(self) -> int:
        return int(self._owner.shape[0])

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ts = np.atleast_1d(np.asarray(t, np.float64))
        k = ts.shape[0]
        if not self._objects:
            return np.zeros((0, k, 3, 3)), np.zeros((0, k, 3))
        poses = [obj.trajectory.poses(ts) for obj in self._objects]
        r_obj = np.stack([r for r, _ in poses])[self._owner]  # (P, K, 3, 3)
        p_obj = np.stack([p for _, p in poses])[self._owner]  # (P, K, 3)
        r_loc = np.broadcast_to(self._r0, r_obj.shape).copy()
        p_loc = np.broadcast_to(self._p0, p_obj.shape).copy()
        if self._swung.size:
            sw = self._swung
            r_sw = rot_axes(self._axis, self._amp * np.sin(self._omega * ts[None, :] + self._phase))  # (S, K, 3, 3)
            p_sw = self._pivot[:, None, :] - np.einsum("skij,sj->ski", r_sw, self._pivot)
            p_loc[sw] = np.einsum("skij,skj->ski", r_sw, p_loc[sw]) + p_sw
            r_loc[sw] = r_sw @ r_loc[sw]
        return r_obj @ r_loc, np.einsum("pkij,pkj->pki", r_obj, p_loc) + p_obj
