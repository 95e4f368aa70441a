"""Named scenarios: seeded recipes that produce a :class:`~flowavoid.sim.spec.SceneSpec`.

Every scenario starts the drone at ``(0, 0, 1.5)`` facing ``+x`` with the goal
``course_length_m`` straight ahead at the same height, and places obstacles and moving objects
from a ``numpy`` generator seeded by the episode seed, so ``(name, seed)`` always gives the same
world.  Moving objects are timed for a drone that flies the course at ``nominal_speed_mps``:
people and dogs cross its path, balls are thrown at where it will be.

Scenarios are pluggable like every other role::

    SCENARIOS.create("forest", n_trees=30).build(seed=3)

Built-ins: ``forest``, ``crossing``, ``thrown_ball``, ``kite``, ``wall_gap``, ``park`` for
benchmarks, and ``open``, ``pole``, ``wall`` for tests (category ``"test"``).

Every scenario has a ``difficulty`` setting: level 2 (the default) is the scenario as it was
first tuned; 1 is easier and 3 harder (denser trees, narrower gaps, faster or more moving
objects, aimed closer: each scenario's class says how).  The difficulty each world really has
is measured on its spec by :func:`flowavoid.sim.difficulty.world_difficulty`.
"""

from __future__ import annotations

import hashlib
import math
from abc import abstractmethod
from typing import ClassVar

import numpy as np
from pydantic import Field

from flowavoid.errors import ConfigError
from flowavoid.registry import Registry
from flowavoid.settings import Configurable, Settings
from flowavoid.sim.geometry import Box, Cylinder, Pose, Sphere, rot_x, rot_y
from flowavoid.sim.spec import ObjectSpec, PartSpec, SceneSpec
from flowavoid.sim.trajectories import Ballistic, Drift, Linear, Static, Swing, Waypoints

__all__ = ["SCENARIOS", "Scenario", "build_scene", "parse_seeds",
           "tree", "pole", "crate", "wall_segment", "person", "dog", "ball", "frisbee", "kite"]

SCENARIOS: Registry[Scenario] = Registry("scenario", builtin_modules=("flowavoid.sim.scenarios",))

START_HEIGHT_M = 1.5


class Scenario(Configurable):
    """Base class of every scenario: settings plus :meth:`build`."""

    summary: ClassVar[str] = ""
    #: ``"benchmark"`` (closed-loop statistics) or ``"test"`` (simple worlds for unit tests).
    category: ClassVar[str] = "benchmark"

    class Settings(Settings):
        course_length_m: float = Field(20.0, ge=3.0, le=80.0, description="Distance from the start to the goal")
        nominal_speed_mps: float = Field(1.0, gt=0.0, le=5.0,
                                         description="Drone speed the moving objects are timed for")
        goal_radius_m: float = Field(4.0, gt=0.0, description="Lateral tolerance when crossing the goal line")
        difficulty: int = Field(2, ge=1, le=3, description="Difficulty level: 1 easy, 2 default, 3 hard")

    def build(self, seed: int = 0) -> SceneSpec:
        """The scene for ``seed`` (deterministic)."""
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ConfigError(f"{self.registry_name}: expected a seed >= 0, got {seed!r}", key="seed")
        salt = int(hashlib.sha256(self.registry_name.encode()).hexdigest()[:8], 16)
        rng = np.random.default_rng([int(seed), salt])
        objects = self._objects(rng)
        s = self.settings
        return SceneSpec(
            name=self.registry_name, seed=int(seed), start_m=(0.0, 0.0, START_HEIGHT_M),
            goal_m=(s.course_length_m, 0.0, START_HEIGHT_M), objects=tuple(objects), goal_radius_m=s.goal_radius_m,
            ground_texture=self.ground_texture, sky_seed=int(seed) % 7, description=self.summary,
        )

    ground_texture: ClassVar[str] = "grass"

    @abstractmethod
    def _objects(self, rng: np.random.Generator) -> list[ObjectSpec]: ...

    # -- helpers shared by the scenarios -----------------------------------------------------
    def _level(self, easy: float, default: float, hard: float) -> float:
        """The value for this scenario's difficulty level (level 2 is the scenario as it always was)."""
        return (easy, default, hard)[self.settings.difficulty - 1]

    def _arrival_s(self, x_m: float) -> float:
        """When a drone flying the course at the nominal speed reaches ``x_m``."""
        return x_m / self.settings.nominal_speed_mps


def build_scene(name: str, seed: int = 0, **settings: object) -> SceneSpec:
    """``SCENARIOS.create(name, **settings).build(seed)``."""
    return SCENARIOS.create(name, **settings).build(seed)


#: Most seeds one command takes, and the largest seed (numpy's seed range).
MAX_SEEDS = 100_000
MAX_SEED = 2**32 - 1


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``"3"``, ``"0-9"`` or ``"1,4,7-9"``."""
    seeds: list[int] = []
    for chunk in str(text).split(","):
        chunk = chunk.strip()
        if not chunk:
            continue
        lo, sep, hi = chunk.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ConfigError(f"seeds: expected 'N', 'A-B' or a comma list, got {text!r}", key="seeds") from None
        if a < 0 or b < a:
            raise ConfigError(f"seeds: expected 0 <= A <= B in 'A-B', got {chunk!r}", key="seeds")
        if b > MAX_SEED or len(seeds) + (b - a + 1) > MAX_SEEDS:  # "0-100000000000" must not fill memory
            raise ConfigError(f"seeds: expected at most {MAX_SEEDS} seeds, each at most {MAX_SEED}, got {chunk!r}",
                              key="seeds")
        seeds.extend(range(a, b + 1))
    if not seeds:
        raise ConfigError(f"seeds: expected at least one seed, got {text!r}", key="seeds")
    return seeds


# ============================================================================================
# Object builders (object frame: x forward, y left, z up, origin on the ground)
# ============================================================================================


def _at(x: float, y: float, z: float) -> Pose:
    return Pose(np.eye(3), np.array([x, y, z], np.float64))


def tree(name: str, x: float, y: float, rng: np.random.Generator, *, trunk_radius_m: float | None = None,
         height_m: float | None = None) -> ObjectSpec:
    """A trunk (cylinder) and a crown (low-poly sphere)."""
    r = trunk_radius_m if trunk_radius_m is not None else float(rng.uniform(0.12, 0.28))
    h = height_m if height_m is not None else float(rng.uniform(2.4, 4.0))
    crown = float(rng.uniform(0.9, 1.6))
    parts = (
        PartSpec(Cylinder(r, h / 2), _at(0, 0, h / 2), texture="bark", tile_m=2.0, segments=8),
        PartSpec(Sphere(crown), _at(0, 0, h + 0.55 * crown), texture="leaves", tile_m=2.5, segments=8),
    )
    return ObjectSpec(name, "tree", parts, Static((x, y, 0.0), float(rng.uniform(0, 2 * math.pi))))


def pole(name: str, x: float, y: float, *, radius_m: float = 0.08, height_m: float = 3.5) -> ObjectSpec:
    """A painted post (lamp post, sign pole)."""
    part = PartSpec(Cylinder(radius_m, height_m / 2), _at(0, 0, height_m / 2), texture="paint", tile_m=1.5, segments=8)
    return ObjectSpec(name, "pole", (part,), Static((x, y, 0.0)))


def crate(name: str, x: float, y: float, size_m: float, yaw_rad: float = 0.0) -> ObjectSpec:
    part = PartSpec(Box((size_m / 2,) * 3), _at(0, 0, size_m / 2), texture="wood", tile_m=2.0)
    return ObjectSpec(name, "box", (part,), Static((x, y, 0.0), yaw_rad))


def wall_segment(name: str, x: float, y_from: float, y_to: float, *, height_m: float = 4.0,
                 thickness_m: float = 0.25) -> ObjectSpec:
    """A brick wall across the course (perpendicular to ``x``) from ``y_from`` to ``y_to``."""
    lo, hi = sorted((y_from, y_to))
    part = PartSpec(Box((thickness_m / 2, (hi - lo) / 2, height_m / 2)), _at(0, 0, height_m / 2), texture="brick",
                    tile_m=3.0)
    return ObjectSpec(name, "wall", (part,), Static((x, (lo + hi) / 2, 0.0)))


def bench(name: str, x: float, y: float, yaw_rad: float) -> ObjectSpec:
    parts = (
        PartSpec(Box((0.8, 0.2, 0.04)), _at(0, 0, 0.45), texture="wood", tile_m=2.0),
        PartSpec(Box((0.8, 0.03, 0.2)), _at(0, -0.2, 0.7), texture="wood", tile_m=2.0),
        PartSpec(Box((0.04, 0.2, 0.22)), _at(-0.7, 0, 0.22), texture="concrete", tile_m=2.0),
        PartSpec(Box((0.04, 0.2, 0.22)), _at(0.7, 0, 0.22), texture="concrete", tile_m=2.0),
    )
    return ObjectSpec(name, "bench", parts, Static((x, y, 0.0), yaw_rad))


_SHIRTS = ((1.0, 0.35, 0.3), (0.35, 0.4, 1.0), (0.4, 1.0, 0.45), (1.0, 1.0, 0.4), (0.8, 0.5, 1.0))


def person(name: str, trajectory: Linear | Waypoints | Static, rng: np.random.Generator, *,
           speed_mps: float = 1.4) -> ObjectSpec:
    """A walker: torso, head, swinging arms and legs (gait frequency from ``speed_mps``)."""
    shirt = _SHIRTS[int(rng.integers(len(_SHIRTS)))]
    walking = trajectory.moving and speed_mps > 0
    stride_hz = speed_mps / 1.5 if walking else 0.0
    phase = float(rng.uniform(0, 2 * math.pi))

    def swing(pivot: tuple[float, float, float], amp: float, ph: float) -> Swing | None:
        return Swing((0, 1, 0), pivot, amp, stride_hz, ph) if walking else None

    parts = [
        PartSpec(Box((0.12, 0.2, 0.3)), _at(0, 0, 1.17), texture="cloth", tint_bgr=shirt, tile_m=2.0),
        PartSpec(Sphere(0.12), _at(0, 0, 1.62), texture="skin", tile_m=1.5, segments=8),
    ]
    for side, sign in (("l", 1.0), ("r", -1.0)):
        ph = phase + (0.0 if sign > 0 else math.pi)
        parts.append(PartSpec(Box((0.08, 0.08, 0.43)), _at(0, 0.1 * sign, 0.44), texture="cloth",
                              tint_bgr=(0.5, 0.4, 0.35), tile_m=2.0, swing=swing((0, 0.1 * sign, 0.87), 25.0, ph)))
        parts.append(PartSpec(Box((0.05, 0.05, 0.3)), _at(0, 0.26 * sign, 1.13), texture="cloth", tint_bgr=shirt,
                              tile_m=2.0, swing=swing((0, 0.26 * sign, 1.43), 20.0, ph + math.pi)))
    return ObjectSpec(name, "person", tuple(parts), trajectory)


def dog(name: str, trajectory: Linear | Waypoints, rng: np.random.Generator, *, speed_mps: float = 4.0) -> ObjectSpec:
    """A running dog: body, head, tail and four legs in a gallop."""
    hz = max(speed_mps / 1.2, 1.0)
    phase = float(rng.uniform(0, 2 * math.pi))
    parts = [
        PartSpec(Box((0.33, 0.12, 0.12)), _at(0, 0, 0.48), texture="fur", tile_m=1.5),
        PartSpec(Box((0.12, 0.09, 0.1)), _at(0.42, 0, 0.64), texture="fur", tile_m=1.5),
        PartSpec(Cylinder(0.03, 0.14), Pose(rot_y(-0.8), np.array([-0.42, 0, 0.6])), texture="fur", tile_m=1.5,
                 segments=6, swing=Swing((0, 0, 1), (-0.33, 0, 0.55), 30.0, hz, phase)),
    ]
    for fx, fy, ph in ((0.25, 0.08, 0.0), (0.25, -0.08, 0.4), (-0.25, 0.08, math.pi), (-0.25, -0.08, math.pi + 0.4)):
        parts.append(PartSpec(Box((0.04, 0.04, 0.19)), _at(fx, fy, 0.19), texture="fur", tile_m=1.5,
                              swing=Swing((0, 1, 0), (fx, fy, 0.38), 35.0, hz, phase + ph)))
    return ObjectSpec(name, "dog", tuple(parts), trajectory)


def ball(name: str, trajectory: Ballistic, *, radius_m: float = 0.11) -> ObjectSpec:
    return ObjectSpec(name, "ball", (PartSpec(Sphere(radius_m), texture="ball", tile_m=1.0, segments=10),), trajectory)


def frisbee(name: str, trajectory: Ballistic) -> ObjectSpec:
    part = PartSpec(Cylinder(0.14, 0.015), texture="kite", tile_m=1.0, segments=12)
    return ObjectSpec(name, "frisbee", (part,), trajectory)


def kite(name: str, trajectory: Drift) -> ObjectSpec:
    """A diamond kite: a thin square turned 45 degrees, facing ``-x`` (the drone)."""
    part = PartSpec(Box((0.015, 0.42, 0.42)), Pose(rot_x(math.pi / 4), np.zeros(3)), texture="kite", tile_m=1.5)
    return ObjectSpec(name, "kite", (part,), trajectory)


def throw_at(origin: tuple[float, float, float], target: tuple[float, float, float], flight_s: float,
             t_launch_s: float, *, gravity_mps2: float = 9.81, spin_dps: float = 360.0,
             rest_height_m: float = 0.11) -> Ballistic:
    """A ballistic throw from ``origin`` that passes through ``target`` after ``flight_s`` seconds."""
    o = np.asarray(origin, np.float64)
    d = np.asarray(target, np.float64) - o
    v = d / flight_s
    v[2] += 0.5 * gravity_mps2 * flight_s
    return Ballistic(o, v, t_launch_s, gravity_mps2, (0.3, 1.0, 0.2), spin_dps, rest_height_m)


def _scatter(rng: np.random.Generator, n: int, x_range: tuple[float, float], y_range: tuple[float, float],
             min_gap_m: float, avoid: list[tuple[float, float]] | None = None, tries: int = 4000) -> list[tuple[float, float]]:
    """Up to ``n`` points uniformly in the box with pairwise spacing ``min_gap_m`` (rejection)."""
    pts: list[tuple[float, float]] = list(avoid or [])
    start = len(pts)
    for _ in range(tries):
        if len(pts) - start >= n:
            break
        p = (float(rng.uniform(*x_range)), float(rng.uniform(*y_range)))
        if all(math.dist(p, q) >= min_gap_m for q in pts):
            pts.append(p)
    return pts[start:]


def _crosser_speed(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


# ============================================================================================
# Scenarios
# ============================================================================================


@SCENARIOS.register("open")
class OpenField(Scenario):
    summary = "test: an empty field (no obstacles)"
    category = "test"

    def _objects(self, rng: np.random.Generator) -> list[ObjectSpec]:
        return []


@SCENARIOS.register("pole")
class SinglePole(Scenario):
    summary = "test: one pole straight ahead on the course"
    category = "test"

    class Settings(Scenario.Settings):
        distance_m: float = Field(6.0, gt=0.5, description="Distance from the start to the pole")
        radius_m: float = Field(0.12, gt=0.0, description="Pole radius")

    def _objects(self, rng: np.random.Generator) -> list[ObjectSpec]:
        s = self.settings
        return [pole("pole_0", s.distance_m + float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.05, 0.05)),
                     radius_m=s.radius_m)]


@SCENARIOS.register("wall")
class SolidWall(Scenario):
    summary = "test: a solid brick wall across the course"
    category = "test"
    ground_texture = "concrete"

    class Settings(Scenario.Settings):
        distance_m: float = Field(8.0, gt=0.5, description="Distance from the start to the wall's face")

    def _objects(self, rng: np.random.Generator) -> list[ObjectSpec]:
        thickness = 0.25
        return [wall_segment("wall_0", self.settings.distance_m + thickness / 2, -10.0, 10.0, thickness_m=thickness)]


@SCENARIOS.register("forest")
class Forest(Scenario):
    summary = "trees scattered over the course, some right on the line"

    class Settings(Scenario.Settings):
        n_trees: int = Field(22, ge=0, le=80, description="Trees scattered over the course")
        n_on_line: int = Field(2, ge=0, le=10, description="Extra trees placed on the straight line to the goal")
        half_width_m: float = Field(7.0, gt=1.0, description="Half width of the wooded strip")
        min_gap_m: float = Field(2.2, gt=0.5, description="Minimum distance between trunks")

    def _objects(self, rng: np.random.Generator) -> list[ObjectSpec]:
        # Levels: 55 % / 100 % / 145 % of the trees, one fewer / more on the line, wider / closer spacing.
        s = self.settings
        length = s.course_length_m
        n_trees = int(round(s.n_trees * self._level(0.55, 1.0, 1.45)))
        n_on_line = max(0, s.n_on_line + int(self._level(-1, 0, 1)))
        min_gap = s.min_gap_m * self._level(1.2, 1.0, 0.85)
        on_line = [(float(rng.uniform(4.0, length - 2.0)), float(rng.uniform(-0.25, 0.25))) for _ in range(n_on_line)]
        on_line = [p for i, p in enumerate(on_line) if all(math.dist(p, q) >= min_gap for q in on_line[:i])]
        others = _scatter(rng, n_trees, (3.0, length + 4.0), (-s.half_width_m, s.half_width_m), min_gap,
                          avoid=on_line + [(0.0, 0.0), (1.5, 0.0)])
        return [tree(f"tree_{i}", x, y, rng) for i, (x, y) in enumerate(on_line + others)]


@SCENARIOS.register("wall_gap")
class WallGap(Scenario):
    summary = "a brick wall across the course with one gap to fly through"
    ground_texture = "concrete"

    class Settings(Scenario.Settings):
        gap_m: float = Field(1.8, gt=0.4, description="Gap width")
        max_offset_m: float = Field(2.5, ge=0.0, description="Largest lateral offset of the gap from the line")

    def _objects(self, rng: np.random.Generator) -> list[ObjectSpec]:
        # Levels: the gap 1.5x / 1x / 0.75x as wide, offset at most 0.6x / 1x / 1.4x as far.
        s = self.settings
        x = float(rng.uniform(0.4, 0.6) * s.course_length_m)
        offset = s.max_offset_m * self._level(0.6, 1.0, 1.4)
        gap_y = float(rng.uniform(-offset, offset))
        gap = float(rng.uniform(0.85, 1.15) * s.gap_m * self._level(1.5, 1.0, 0.75))
        objs = [wall_segment("wall_left", x, gap_y + gap / 2, 12.0), wall_segment("wall_right", x, -12.0, gap_y - gap / 2)]
        for i, (cx, cy) in enumerate(_scatter(rng, 3, (3.0, x - 2.0), (-4.0, 4.0), 2.0, avoid=[(0.0, 0.0)])):
            objs.append(crate(f"crate_{i}", cx, cy, float(rng.uniform(0.5, 1.0)), float(rng.uniform(0, math.pi))))
        return objs


@SCENARIOS.register("crossing")
class Crossing(Scenario):
    summary = "people and a dog crossing the course, one person walking towards the drone"

    def _objects(self, rng: np.random.Generator) -> list[ObjectSpec]:
        # Levels: everyone 0.7x / 1x / 1.3x as fast; level 3 adds a third walker crossing.
        length = self.settings.course_length_m
        k = self._level(0.7, 1.0, 1.3)
        objs: list[ObjectSpec] = []
        for i in range(2):
            xc = float(rng.uniform(0.3, 0.7) * length)
            speed = _crosser_speed(rng, 1.1, 1.7) * k
            side = 1.0 if rng.random() < 0.5 else -1.0
            meet = self._arrival_s(xc) + float(rng.uniform(-1.0, 1.0))
            traj = Linear((xc, 0.0, 0.0), (0.0, -side * speed, 0.0), t_ref_s=meet, bob_m=0.03, bob_hz=speed / 0.75)
            objs.append(person(f"person_{i}", traj, rng, speed_mps=speed))
        xd = float(rng.uniform(0.4, 0.8) * length)
        speed = _crosser_speed(rng, 3.0, 5.5) * k
        side = 1.0 if rng.random() < 0.5 else -1.0
        meet = self._arrival_s(xd) + float(rng.uniform(-0.5, 0.5))
        objs.append(dog("dog_0", Linear((xd, 0.0, 0.0), (0.0, -side * speed, 0.0), t_ref_s=meet), rng, speed_mps=speed))
        # Someone walking down the course towards the drone, slightly off the line.
        speed = _crosser_speed(rng, 1.0, 1.5) * k
        y = float(rng.uniform(-0.6, 0.6))
        objs.append(person("person_2", Linear((length + 2.0, y, 0.0), (-speed, 0.0, 0.0), t_ref_s=0.0, bob_m=0.03,
                                              bob_hz=speed / 0.75), rng, speed_mps=speed))
        for i, (x, y) in enumerate(_scatter(rng, 4, (4.0, length), (-7.0, 7.0), 3.0, avoid=[(0.0, 0.0)])):
            if abs(y) > 2.5:
                objs.append(tree(f"tree_{i}", x, y, rng))
        if self.settings.difficulty == 3:
            xc = float(rng.uniform(0.3, 0.7) * length)
            speed = _crosser_speed(rng, 1.1, 1.7) * k
            side = 1.0 if rng.random() < 0.5 else -1.0
            meet = self._arrival_s(xc) + float(rng.uniform(-0.5, 0.5))
            traj = Linear((xc, 0.0, 0.0), (0.0, -side * speed, 0.0), t_ref_s=meet, bob_m=0.03, bob_hz=speed / 0.75)
            objs.append(person("person_3", traj, rng, speed_mps=speed))
        return objs


@SCENARIOS.register("thrown_ball")
class ThrownBall(Scenario):
    summary = "balls thrown across and towards the drone's path, and a frisbee"

    class Settings(Scenario.Settings):
        n_throws: int = Field(3, ge=1, le=10, description="Balls thrown during the flight")

    def _objects(self, rng: np.random.Generator) -> list[ObjectSpec]:
        # Levels: one throw fewer / as set / two more, aimed 1.5x / 1x / 0.5x as wide of the drone.
        s = self.settings
        length = s.course_length_m
        aim = self._level(1.5, 1.0, 0.5)
        objs: list[ObjectSpec] = []
        for i in range(max(1, s.n_throws + int(self._level(-1, 0, 2)))):
            xc = float(rng.uniform(0.2, 0.8) * length)
            t_meet = self._arrival_s(xc) + float(rng.uniform(-0.4, 0.4)) * aim
            target = (xc, float(rng.uniform(-0.4, 0.4)) * aim, START_HEIGHT_M + float(rng.uniform(-0.3, 0.3)) * aim)
            if rng.random() < 0.5:  # from the side, across the path
                side = 1.0 if rng.random() < 0.5 else -1.0
                origin = (xc + float(rng.uniform(-2.0, 2.0)), side * float(rng.uniform(5.0, 8.0)), 1.6)
            else:  # from ahead, towards the drone
                origin = (xc + float(rng.uniform(6.0, 9.0)), float(rng.uniform(-1.5, 1.5)), 1.6)
                if math.hypot(origin[0] - length, origin[1]) < 3.0:  # nobody stands on the goal
                    origin = (origin[0], math.copysign(3.0, origin[1]), origin[2])
            flight = float(rng.uniform(0.8, 1.3))
            traj = throw_at(origin, target, flight, t_meet - flight)
            objs.append(ball(f"ball_{i}", traj, radius_m=float(rng.uniform(0.08, 0.12))))
            objs.append(person(f"thrower_{i}", Static((origin[0], origin[1], 0.0), math.atan2(-origin[1], xc - origin[0])),
                               rng, speed_mps=0.0))
        xf = float(rng.uniform(0.3, 0.7) * length)
        side = 1.0 if rng.random() < 0.5 else -1.0
        flight = float(rng.uniform(1.5, 2.5))
        traj = throw_at((xf + 2.0, side * 7.0, 1.3), (xf, 0.0, START_HEIGHT_M + 0.2), flight,
                        self._arrival_s(xf) - flight, gravity_mps2=1.5, spin_dps=900.0, rest_height_m=0.02)
        objs.append(frisbee("frisbee_0", Ballistic(traj.position, traj.velocity_mps, traj.t_launch_s, 1.5,
                                                   (0.0, 0.0, 1.0), 900.0, 0.02)))
        return objs


@SCENARIOS.register("kite")
class KiteScenario(Scenario):
    summary = "a kite drifting low over the course, with its flyer and a few poles"

    def _objects(self, rng: np.random.Generator) -> list[ObjectSpec]:
        # Levels: 2 / 4 / 7 poles, the kites sweep 0.7x / 1x / 1.3x as far sideways.
        length = self.settings.course_length_m
        sweep = self._level(0.7, 1.0, 1.3)
        objs: list[ObjectSpec] = []
        for i in range(2):
            xc = float(rng.uniform(0.3, 0.8) * length)
            center = (xc, float(rng.uniform(-1.0, 1.0)), float(rng.uniform(1.6, 2.4)))
            drift = Drift(center, (float(rng.uniform(0.3, 0.8)), float(rng.uniform(1.5, 2.5)) * sweep,
                                   float(rng.uniform(0.3, 0.6))),
                          (float(rng.uniform(0.05, 0.1)), float(rng.uniform(0.08, 0.18)), float(rng.uniform(0.1, 0.2))),
                          tuple(float(v) for v in rng.uniform(0, 2 * math.pi, 3)), yaw_rad=0.0, rock_deg=15.0)
            objs.append(kite(f"kite_{i}", drift))
            objs.append(person(f"flyer_{i}", Static((xc + float(rng.uniform(8.0, 12.0)), center[1] + float(rng.uniform(-3, 3)), 0.0),
                                                    math.pi), rng, speed_mps=0.0))
        n_poles = int(self._level(2, 4, 7))
        for i, (x, y) in enumerate(_scatter(rng, n_poles, (4.0, length), (-5.0, 5.0), 3.0, avoid=[(0.0, 0.0)])):
            objs.append(pole(f"pole_{i}", x, y, radius_m=float(rng.uniform(0.06, 0.12))))
        return objs


@SCENARIOS.register("park")
class Park(Scenario):
    summary = "a park: trees, benches, lamp posts, a walker, a running dog, a thrown ball and a kite"

    def _objects(self, rng: np.random.Generator) -> list[ObjectSpec]:
        # Levels: the tree on the line up to 1.2 m / 0.3 m / 0.3 m off it, the walker and the dog
        # 0.7x / 1x / 1.3x as fast; level 3 adds a second tree near the line.
        length = self.settings.course_length_m
        k = self._level(0.7, 1.0, 1.3)
        objs: list[ObjectSpec] = []
        spots = _scatter(rng, 10, (3.0, length + 3.0), (-8.0, 8.0), 2.5, avoid=[(0.0, 0.0)])
        for i, (x, y) in enumerate(spots[:6]):
            objs.append(tree(f"tree_{i}", x, y, rng))
        for i, (x, y) in enumerate(spots[6:8]):
            objs.append(bench(f"bench_{i}", x, y, float(rng.uniform(0, math.pi))))
        for i, (x, y) in enumerate(spots[8:10]):
            objs.append(pole(f"lamp_{i}", x, y, radius_m=0.07, height_m=3.8))
        # One obstacle near the line so that flying straight is not free.
        x_line = float(rng.uniform(0.35, 0.6) * length)
        objs.append(tree("tree_line", x_line, float(rng.uniform(-0.3, 0.3)) * self._level(4.0, 1.0, 1.0), rng))
        # A walker crossing.
        xc = float(rng.uniform(0.2, 0.8) * length)
        speed = _crosser_speed(rng, 1.1, 1.6) * k
        side = 1.0 if rng.random() < 0.5 else -1.0
        objs.append(person("person_0", Linear((xc, 0.0, 0.0), (0.0, -side * speed, 0.0),
                                              t_ref_s=self._arrival_s(xc) + float(rng.uniform(-1, 1)), bob_m=0.03,
                                              bob_hz=speed / 0.75), rng, speed_mps=speed))
        # A dog running a loop across the course.
        cx, cy = float(rng.uniform(0.3, 0.7) * length), float(rng.uniform(-2.0, 2.0))
        loop = [(cx + 3.0, cy - 5.0, 0.0), (cx - 2.0, cy + 5.0, 0.0), (cx + 5.0, cy + 6.0, 0.0), (cx + 1.0, cy - 6.0, 0.0)]
        speed = _crosser_speed(rng, 3.0, 5.0) * k
        objs.append(dog("dog_0", Waypoints(loop, speed, t_start_s=float(rng.uniform(0.0, 2.0)), loop=True), rng,
                        speed_mps=speed))
        # A ball thrown across the path.
        xb = float(rng.uniform(0.3, 0.8) * length)
        side = 1.0 if rng.random() < 0.5 else -1.0
        origin = (xb + float(rng.uniform(-1.5, 1.5)), side * float(rng.uniform(5.0, 7.0)), 1.6)
        flight = float(rng.uniform(0.8, 1.2))
        t_meet = self._arrival_s(xb) + float(rng.uniform(-0.4, 0.4))
        objs.append(ball("ball_0", throw_at(origin, (xb, 0.0, START_HEIGHT_M), flight, t_meet - flight)))
        objs.append(person("thrower_0", Static((origin[0], origin[1], 0.0), -side * math.pi / 2), rng, speed_mps=0.0))
        # A kite drifting over the far part of the course.
        center = (float(rng.uniform(0.6, 0.9) * length), float(rng.uniform(-2.0, 2.0)), float(rng.uniform(2.5, 3.5)))
        objs.append(kite("kite_0", Drift(center, (0.5, 2.0, 0.8), (0.07, 0.12, 0.15),
                                         tuple(float(v) for v in rng.uniform(0, 2 * math.pi, 3)), rock_deg=12.0)))
        if self.settings.difficulty == 3:
            objs.append(tree("tree_line_2", float(rng.uniform(0.65, 0.85) * length), float(rng.uniform(-0.5, 0.5)), rng))
        return objs
