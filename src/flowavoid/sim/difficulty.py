"""How hard a generated world is, measured on its description (no rendering).

:func:`world_difficulty` reports, in the spirit of AvoidBench's traversability measures:

* ``gap_m``: the bottleneck of the free corridor along the straight path.  The static
  obstacles are cut at the flight height; each slice across the course (every 0.1 m from the
  start to the goal) keeps its widest free interval within ``corridor_m`` of the line, and the
  smallest of those is the width the drone must fit through somewhere (``2 * corridor_m`` when
  nothing is in the way).
* ``line_blocked``: fraction of the straight path that passes within ``clearance_m`` of a
  static obstacle (the drone cannot fly straight there).
* ``density_per_100m2``: static obstacles per 100 m^2 of the corridor.
* ``moving``: how many objects move; ``max_speed_mps`` and ``mean_speed_mps``: their fastest
  and mean speed over the nominal flight (the first ``course / 1 m/s`` seconds).

>>> from flowavoid.sim.scenarios import build_scene
>>> d = world_difficulty(build_scene("open", 0))
>>> d["gap_m"], d["line_blocked"], d["moving"]
(6.0, 0.0, 0)
>>> round(world_difficulty(build_scene("wall_gap", 3, difficulty=2))["gap_m"], 1) < 2.5
True
"""

from __future__ import annotations

import math

import numpy as np

from flowavoid.sim.geometry import ShapeSet
from flowavoid.sim.spec import SceneSpec, part_poses

__all__ = ["world_difficulty"]


def _longest_run(free: np.ndarray) -> np.ndarray:
    """Per row of a boolean ``(R, C)`` array, the length of the longest run of True."""
    rows, cols = free.shape
    run = np.zeros(rows, np.int64)
    best = np.zeros(rows, np.int64)
    for c in range(cols):
        run = np.where(free[:, c], run + 1, 0)
        best = np.maximum(best, run)
    return best


def world_difficulty(spec: SceneSpec, *, corridor_m: float = 3.0, clearance_m: float = 0.5,
                     step_m: float = 0.1) -> dict[str, float]:
    """The difficulty measures of ``spec`` (see the module notes); all floats except ``moving``."""
    start = np.asarray(spec.start_m, np.float64)
    goal = np.asarray(spec.goal_m, np.float64)
    length = spec.course_length_m
    along = (goal - start) / length
    across = np.array([-along[1], along[0], 0.0])
    xs = np.arange(0.0, length + 1e-9, step_m)
    ys = np.arange(-corridor_m, corridor_m + 1e-9, step_m / 2)
    static = [o for o in spec.objects if not o.moving]
    shapes, rotations, positions = [], [], []
    for obj in static:
        for part, (r, p) in zip(obj.parts, part_poses(obj, np.zeros(1))):
            shapes.append(part.shape)
            rotations.append(r[0])
            positions.append(p[0])
    points = start + xs[:, None, None] * along + ys[None, :, None] * across  # (X, Y, 3) at the flight height
    if shapes:
        dist = ShapeSet(shapes).distance(np.asarray(rotations)[:, None, None], np.asarray(positions)[:, None, None],
                                         points).min(axis=0)
    else:
        dist = np.full(points.shape[:2], np.inf)
    free = dist > 0.0
    gap = float(_longest_run(free).min() * (step_m / 2)) if free.size else 2 * corridor_m
    gap = min(gap, 2 * corridor_m)
    centre = int(np.argmin(np.abs(ys)))
    line_blocked = float(np.mean(dist[:, centre] <= clearance_m))
    area = length * 2 * corridor_m
    in_corridor = 0
    for obj in static:
        _, p = obj.trajectory.poses(np.zeros(1))
        rel = p[0] - start
        if 0.0 <= float(rel @ along) <= length and abs(float(rel @ across)) <= corridor_m:
            in_corridor += 1
    speeds = []
    t = np.linspace(0.0, length / 1.0, 64)
    for obj in spec.objects:
        if not obj.trajectory.moving:
            continue
        _, p = obj.trajectory.poses(t)
        v = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)
        speeds.append(float(np.max(v)) if v.size else 0.0)
    return {
        "gap_m": round(gap, 3),
        "line_blocked": round(line_blocked, 4),
        "density_per_100m2": round(100.0 * in_corridor / area, 3) if area > 0 else math.nan,
        "moving": sum(o.moving for o in spec.objects),
        "max_speed_mps": round(max(speeds), 3) if speeds else 0.0,
        "mean_speed_mps": round(float(np.mean(speeds)), 3) if speeds else 0.0,
    }
