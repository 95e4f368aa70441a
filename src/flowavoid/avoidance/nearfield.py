"""Near-field memory: static obstacles the drone has seen loom, kept after they stop looming.

A static wall looms only while the drone moves toward it.  Once the drone has braked in front
of it, the flow shows nothing (no expansion, no residual motion), and a planner that reasons
only on the current frame's threats sees a clear corridor and creeps forward again, or slides
into it at an angle (issue 10: ``wall_gap``, where the drone crept forward at 0.1-0.2 m/s 0.2 m
from the wall and then slid into its edge).  This memory keeps what looming said, for a short
while, as a last filter on the velocity command:

* **Distance from looming.**  A surface that looms with time to contact ``ttc`` while the drone
  closes on it at ``v`` (its reported body velocity projected on the surface's bearing, or the
  planner's own last command where the vehicle reports none) is ``ttc * v`` away, along the
  optical axis for a surface seen head-on.  Each sighting (the planner gives the frame-wide
  looming's column runs and the tracked looming obstacles) at least ``min_width_deg`` wide,
  with a finite time to contact up to ``max_ttc_s`` and a
  distance up to ``max_depth_m`` becomes a segment across the view at that depth, its ends at
  the threat's bearings; a run that touches the image border is extended by ``edge_extend_m``.
  Only near sightings count: from afar, one looming region can span the gap in a wall.
* **Dead reckoning.**  Segments live in a 2-D frame integrated from the same velocity and the
  reported yaw (or the commanded yaw rate), so they stay where they are while the drone moves.
* **Forgetting.**  A newer sighting replaces the segments it covers; a segment the drone flies
  toward (closing faster than ``check_speed_mps``, predicted within ``check_ttc_s``) without any
  looming in its direction for ``miss_frames`` frames was not there; a segment behind the drone,
  or not seen again for ``hold_s`` (6 s), is dropped.  With ``still_mps`` set, time spent
  holding still does not age a segment (a drone hovering in front of a wall sees no looming,
  and the wall is still there), at the price of waiting for good in front of a phantom.  The
  hold is short on purpose: a much longer one (20 s was tried) kept the drone off the gap it
  had to find.
* **Confirmation and probing.**  A sighting in a segment's direction confirms it; with
  ``confirm_factor`` only one that fits it does (the drone closes on it and the sighting's
  time to contact x closing speed is within that factor of its distance): a hovering drone's
  noise (under the tello profile, looming at 1-90 s every few frames) no longer keeps a
  phantom alive.  With ``probe_after_s`` a segment unconfirmed for that long is probed: the
  drone may approach it at ``probe_mps`` down to ``probe_min_m``, so that the miss check above
  runs, and a wall looms again (and stays) where a phantom does not (and goes).
* **Checked by the parallax.**  With ``parallax_check`` and the pipeline's nearness, each
  segment in view is compared with the motion parallax in its direction: a bin over it whose
  reach (:attr:`~flowavoid.types.Nearness.reach_s`) is well beyond the segment's time (its
  range along the bin / the speed) and which reads far says the segment is not there; three
  frames of that in a row and it is forgotten.  Looming only times what the drone closes on,
  so a phantom ahead of a hovering or sidestepping drone lived until ``hold_s`` of flight; the
  parallax sees through it as soon as the drone moves across it (or passes it at an angle).
  Agreeing, the parallax leaves the segment's age to the sightings.
* **The filter** (:meth:`NearFieldMemory.limit`): the drone approaches no segment faster than
  ``(distance - standoff_m) / approach_tau_s``, backs off at up to ``retreat_mps`` inside the
  standoff, and keeps any motion along the segment (sliding along a wall toward its gap).

The planner's decisions are left as they are: tried on simulator tuning seeds, letting the
memory block the way ahead and steer round it cost most successes (the distances from ``ttc * v``
are within a factor of about two, and segments covered the gap), while the filter alone cut the
collisions without costing successes (``wall_gap`` under the tello profile, tuning seeds 0-3 at
levels 1-3: 10 collisions of 12 without the memory, 1 with it; the commit messages have the runs).
A drone held in front of a segment it no longer sees loom waits there, though; the planner's
``memory_slide`` option slides it along the segment instead (:meth:`NearFieldMemory.passing`
says how far each way).

>>> from flowavoid.avoidance.nearfield import NearFieldMemory, Sighting
>>> m = NearFieldMemory()
>>> m.update(0.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0,
...          sightings=[Sighting(-30.0, 30.0, ttc_s=2.0)])  # a wall 2 s x 0.5 m/s = 1 m ahead
>>> round(m.obstacles[0].depth_m, 2)
1.0
>>> m.limit(0.5, 0.0)[0]  # 1 m ahead, standoff 0.4 m, tau 1 s: approach at most 0.6 m/s
0.5
>>> m.update(1.0, forward_mps=0.5, lateral_mps=0.0, yaw_deg=0.0, yaw_rate_dps=0.0, sightings=[])
>>> round(m.limit(0.5, 0.0)[0], 2)  # 0.5 m ahead now: at most 0.1 m/s toward it
0.1
>>> round(m.limit(0.0, 0.4)[1], 2)  # sliding along it is free
0.4
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from pydantic import Field

from flowavoid.settings import Settings
from flowavoid.types import Nearness

__all__ = ["NearFieldMemory", "NearFieldSettings", "Sighting", "RememberedObstacle"]


class NearFieldSettings(Settings):
    """The memory's settings (``[planner.params.near_field]`` of the ``threat`` planner)."""

    enabled: bool = Field(True, description="remember looming obstacles in a dead-reckoned frame")
    behind_m: float = Field(0.35, gt=0, le=5, description="a segment wholly this far behind the drone is forgotten")
    standoff_m: float = Field(0.4, ge=0, le=5, description="distance to a remembered obstacle the drone does not close below")
    approach_tau_s: float = Field(1.0, gt=0, le=10, description="approach speed toward an obstacle at most (distance - standoff) / this")
    retreat_mps: float = Field(0.2, ge=0, le=5, description="largest speed of backing off inside the standoff")
    min_speed_mps: float = Field(0.1, ge=0, le=5, description="a looming seen while closing slower than this gives no distance")
    max_depth_m: float = Field(1.0, gt=0, le=50, description="a looming farther than this is not remembered (from afar one looming region can span a gap)")
    max_ttc_s: float = Field(4.0, gt=0, le=60, description="a looming with a longer time to contact gives no distance")
    min_width_deg: float = Field(20.0, ge=0, le=180, description="a narrower looming is not remembered (small looming boxes are often moving objects, for which ttc x own speed is no distance)")
    edge_extend_m: float = Field(0.3, ge=0, le=10, description="a looming run that touches the image border is extended by this")
    margin_m: float = Field(0.0, ge=0, le=10, description="every other run is extended by this (looming finds a surface's middle first, not its ends)")
    hold_s: float = Field(6.0, gt=0, le=600, description="a segment not seen again for this long (of flight, with still_mps) is forgotten (6 s: under the tello profile a creeping drone sees the wall loom only now and then)")
    still_mps: float = Field(0.0, ge=0, le=5, description="below this speed the drone holds still and its memory does not age (0: it always ages; 0.05 in the default preset). 0.05 keeps a wall in front of a hovering drone, which with the looming texture gate cut tello collisions 10 -> 7 of 36 on tuning seeds; without the gate it changed no count and lowered progress (0.43 -> 0.42)")
    check_speed_mps: float = Field(0.2, ge=0, le=5, description="flying toward a segment at least this fast ...")
    check_ttc_s: float = Field(2.0, gt=0, le=60, description="... and predicted closer than this in time ...")
    miss_frames: int = Field(8, ge=1, le=1000, description="... for this many frames without any looming in its direction: it was not there")
    max_obstacles: int = Field(8, ge=1, le=100, description="segments kept at most (the oldest go first)")
    confirm_factor: float = Field(0.0, ge=0, le=100, description="a sighting in a segment's direction confirms it (resets its misses and its age) only if the drone closes on it at min_speed_mps or more and the sighting's time to contact x closing speed is within this factor of the segment's distance (0: any sighting in its direction confirms it, even one that gives no distance: under the tello profile a hovering drone sees noise loom at 1-90 s every few frames, which kept a phantom for good). Measured with probe_after_s 2: see probe_after_s")
    probe_after_s: float = Field(0.0, ge=0, le=600, description="a segment not seen loom for this long (holding still included) is probed: the drone may approach it at probe_mps down to probe_min_m, so that the miss check can tell a wall (it looms again) from a phantom (it does not, and is forgotten). 0: never probed (a drone held in front of a phantom waits for good). Off: on tuning seeds 6-9 (6 scenarios, levels 1-3, 72 episodes, tello) 2 s with confirm_factor 2 reached 11 goals against 9 and progress 0.69 against 0.64, but collided 4 times against 2; with the planner's memory_looming_frames 2 as well, 13 goals, progress 0.72, and again 4 collisions (two of them walls in wall_gap, which a probe closes on)")
    probe_mps: float = Field(0.25, gt=0, le=5, description="approach speed of a probe (above check_speed_mps, so that the miss check runs)")
    probe_min_m: float = Field(0.25, ge=0, le=5, description="a probe stops this far from the remembered segment")
    parallax_check: bool = Field(False, description="(on in the default preset) with the pipeline's nearness: a segment in view is checked against the motion parallax in its direction; where the parallax says clear (far) in the bins that could have seen it for parallax_miss_frames frames in a row, it was not there. Looming times only what the drone closes on; a phantom ahead of a drone sidestepping or passing is seen through at once")
    parallax_factor: float = Field(2.0, gt=1, le=100, description="a bin agrees with a segment when its parallax time is within this factor of the segment's (range along the bin / speed), and disagrees when it reads longer than that factor times it")
    parallax_margin: float = Field(3.0, ge=1, le=100, description="a bin counts only if the segment lies within 1 / this of the bin's reach (its parallax would be this many times the smallest one measured)")
    parallax_min_bins: int = Field(2, ge=1, le=64, description="a frame says something about a segment only with this many bins counted over it")
    parallax_miss_frames: int = Field(3, ge=1, le=100, description="a segment that the parallax says is clear for this many frames in a row (frames without a verdict in between do not count) is forgotten")


@dataclass(frozen=True)
class Sighting:
    """One looming observation: bearings of its left and right edges, its time to contact.

    ``left_edge`` / ``right_edge``: the run touches the image's left / right border.
    ``depth_m``: where the sighting measured its distance itself (motion parallax: the
    obstacle's depth along the optical axis, metres), it is used instead of ``ttc_s`` times the
    closing speed, and no closing speed or width is asked for.
    """

    left_deg: float
    right_deg: float
    ttc_s: float
    left_edge: bool = False
    right_edge: bool = False
    depth_m: float = math.nan


@dataclass
class RememberedObstacle:
    """A segment in the dead-reckoned frame ``(x forward at reset, y right)``, metres."""

    a: tuple[float, float]
    b: tuple[float, float]
    depth_m: float
    misses: int = 0
    parallax_misses: int = 0  # frames in a row in which the parallax said clear (parallax_check)
    unseen_s: float = 0.0  # time since the last sighting (with still_mps: time spent moving)
    quiet_s: float = 0.0  # time since the last sighting, holding still included (for probe_after_s)


@dataclass
class _Pose:
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0  # radians, clockwise

    def to_body(self, p: tuple[float, float]) -> tuple[float, float]:
        dx, dy = p[0] - self.x, p[1] - self.y
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return dx * c + dy * s, -dx * s + dy * c

    def to_world(self, fwd: float, right: float) -> tuple[float, float]:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + fwd * c - right * s, self.y + fwd * s + right * c


def _closest(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float]:
    """The point of segment ``a-b`` closest to the origin."""
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 <= 0.0 else max(0.0, min(1.0, -(ax * dx + ay * dy) / length2))
    return ax + t * dx, ay + t * dy


def _ray_hits(a: tuple[float, float], b: tuple[float, float], cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
    """Range along each ray from the origin (direction ``(cx, cy)``) to segment ``a-b`` (inf: a miss).

    >>> _ray_hits((1.0, -1.0), (1.0, 1.0), np.array([1.0, 0.0]), np.array([0.0, 1.0])).tolist()
    [1.0, inf]
    """
    ex, ey = b[0] - a[0], b[1] - a[1]
    den = cx * ey - cy * ex  # cross(ray, segment)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (a[0] * ey - a[1] * ex) / den  # range along the ray
        t = (a[0] * cy - a[1] * cx) / den  # position along the segment, 0..1
    hit = (np.abs(den) > 1e-12) & (r > 0.0) & (t >= 0.0) & (t <= 1.0)
    return np.where(hit, r, np.inf)


@dataclass
class NearFieldMemory:
    """Segments of looming obstacles in a dead-reckoned frame (module docstring)."""

    settings: NearFieldSettings = field(default_factory=NearFieldSettings)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.obstacles: list[RememberedObstacle] = []
        self._pose = _Pose()
        self._last_t: float | None = None
        self._last_yaw_deg: float | None = None

    # ------------------------------------------------------------------------------------
    def update(self, now_s: float, *, forward_mps: float, lateral_mps: float, yaw_deg: float,
               yaw_rate_dps: float, sightings: Iterable[Sighting], nearness: Nearness | None = None,
               speed_mps: float = 0.0) -> None:
        """Move the drone by its velocity since the last frame, then take this frame's sightings.

        ``yaw_deg`` is the reported heading (NaN: integrate ``yaw_rate_dps`` instead).
        ``nearness`` (with ``parallax_check``): this frame's motion parallax, its times
        turned into metres at ``speed_mps``, which checks the segments in view.
        """
        if not self.settings.enabled:
            return
        dt = 0.0 if self._last_t is None else max(0.0, min(1.0, now_s - self._last_t))
        self._last_t = now_s
        self._move(dt, forward_mps, lateral_mps, yaw_deg, yaw_rate_dps)
        moving = math.hypot(forward_mps, lateral_mps) >= self.settings.still_mps
        for o in self.obstacles:
            o.quiet_s += dt
            if moving:
                o.unseen_s += dt  # dead reckoning drifts only while the drone moves
        sightings = tuple(sightings)
        for sighting in sightings:
            self._add(sighting, forward_mps, lateral_mps)
        self._forget(forward_mps, lateral_mps, sightings)
        if self.settings.parallax_check and nearness is not None and nearness.valid and speed_mps > 0.0:
            self._check_parallax(nearness, speed_mps)

    def _move(self, dt: float, forward: float, lateral: float, yaw_deg: float, yaw_rate_dps: float) -> None:
        pose = self._pose
        if math.isfinite(yaw_deg):
            if self._last_yaw_deg is not None:
                pose.yaw += math.radians((yaw_deg - self._last_yaw_deg + 180.0) % 360.0 - 180.0)
            self._last_yaw_deg = yaw_deg
        else:
            pose.yaw += math.radians(yaw_rate_dps) * dt
        pose.x, pose.y = pose.to_world(forward * dt, lateral * dt)

    def _add(self, s: Sighting, forward: float, lateral: float) -> None:
        cfg = self.settings
        if math.isfinite(s.depth_m):
            depth = s.depth_m
        else:
            mid = math.radians(0.5 * (s.left_deg + s.right_deg))
            closing = forward * math.cos(mid) + lateral * math.sin(mid)
            if not (math.isfinite(s.ttc_s) and 0.0 < s.ttc_s <= cfg.max_ttc_s) or closing < cfg.min_speed_mps:
                return
            if s.right_deg - s.left_deg < cfg.min_width_deg:
                return
            depth = s.ttc_s * closing
        if not 0.0 < depth <= cfg.max_depth_m:
            return
        left = depth * math.tan(math.radians(max(-85.0, s.left_deg))) - (cfg.edge_extend_m if s.left_edge else cfg.margin_m)
        right = depth * math.tan(math.radians(min(85.0, s.right_deg))) + (cfg.edge_extend_m if s.right_edge else cfg.margin_m)
        new = RememberedObstacle(self._pose.to_world(depth, left), self._pose.to_world(depth, right), depth)
        self.obstacles = [o for o in self.obstacles if not self._covers(new, o)]
        self.obstacles.append(new)
        del self.obstacles[:-cfg.max_obstacles]

    def _span_deg(self, o: RememberedObstacle) -> tuple[float, float]:
        """Bearings of a segment's ends from the current pose (behind the drone: +-90)."""
        out = []
        for p in (o.a, o.b):
            x, y = self._pose.to_body(p)
            out.append(math.degrees(math.atan2(y, max(x, 1e-6))))
        return min(out), max(out)

    def _covers(self, new: RememberedObstacle, old: RememberedObstacle) -> bool:
        """Whether ``new`` replaces ``old``: it covers half or more of ``old``'s bearings."""
        n0, n1 = self._span_deg(new)
        o0, o1 = self._span_deg(old)
        overlap = min(n1, o1) - max(n0, o0)
        return overlap > 0.0 and overlap >= 0.5 * min(n1 - n0, o1 - o0)

    def _forget(self, forward: float, lateral: float, sightings: Sequence[Sighting]) -> None:
        cfg = self.settings
        kept = []
        for o in self.obstacles:
            qx, qy = _closest(*(self._pose.to_body(p) for p in (o.a, o.b)))
            a0, a1 = self._span_deg(o)
            behind = max(self._pose.to_body(o.a)[0], self._pose.to_body(o.b)[0]) < -cfg.behind_m
            if o.unseen_s > cfg.hold_s or behind:
                continue
            dist = math.hypot(qx, qy)
            closing = (forward * qx + lateral * qy) / max(dist, 1e-6)
            seen = any(s.left_deg <= a1 and s.right_deg >= a0 and self._confirms(s, dist, closing) for s in sightings)
            if seen:
                o.misses = 0
                o.unseen_s = o.quiet_s = 0.0
            elif closing >= cfg.check_speed_mps and dist / closing < cfg.check_ttc_s:
                o.misses += 1
                if o.misses >= cfg.miss_frames:
                    continue
            kept.append(o)
        self.obstacles = kept

    def _confirms(self, s: Sighting, dist: float, closing: float) -> bool:
        """Whether sighting ``s`` in a segment's direction says the segment ``dist`` away is there."""
        cfg = self.settings
        if cfg.confirm_factor <= 0.0:
            return True
        if math.isfinite(s.depth_m):
            return dist / cfg.confirm_factor <= s.depth_m <= dist * cfg.confirm_factor
        if closing < cfg.min_speed_mps or not (math.isfinite(s.ttc_s) and s.ttc_s > 0.0):
            return False  # a static surface does not loom at a creeping speed: this is noise
        depth = s.ttc_s * closing
        return dist / cfg.confirm_factor <= depth <= dist * cfg.confirm_factor

    def _check_parallax(self, near: Nearness, speed_mps: float) -> None:
        """Forget the segments the parallax has said clear for ``parallax_miss_frames`` frames in a row.

        Agreeing, the parallax only restarts that count: a segment's age is left to the
        sightings (a wall that confirmed itself whenever the parallax saw it held the drone
        for good in front of it: tuning episode ``wall_gap`` seed 7 level 2 under ``tello``,
        progress 0.97 -> 0.43, where forgetting the wall after ``hold_s`` let it find the gap).
        """
        kept = []
        for o in self.obstacles:
            verdict = self._parallax_verdict(o, near, speed_mps)
            if verdict > 0:
                o.parallax_misses = 0
            elif verdict < 0:
                o.parallax_misses += 1
                if o.parallax_misses >= self.settings.parallax_miss_frames:
                    continue
            kept.append(o)
        self.obstacles = kept

    def _parallax_verdict(self, o: RememberedObstacle, near: Nearness, speed_mps: float) -> int:
        """+1: the parallax sees segment ``o`` where it is; -1: it sees through it; 0: no verdict.

        A bin over the segment counts when the segment's time (range along the bin's middle /
        ``speed_mps``) lies well within the bin's reach (``parallax_margin``); it agrees when
        its own time is within ``parallax_factor`` of the segment's.  Half the counted bins
        agreeing see it (+1), under a quarter agreeing see through it (-1).
        """
        cfg = self.settings
        if near.reach_s is None:
            return 0
        a, b = (self._pose.to_body(p) for p in (o.a, o.b))
        mids = np.radians(0.5 * (near.edges_deg[:-1] + near.edges_deg[1:]))
        ranges = _ray_hits(a, b, np.cos(mids), np.sin(mids))
        expected = ranges / speed_mps
        counted = np.isfinite(expected) & (expected * cfg.parallax_margin <= near.reach_s)
        n = int(np.count_nonzero(counted))
        if n < cfg.parallax_min_bins:
            return 0
        agree = int(np.count_nonzero(counted & (near.tau_s <= expected * cfg.parallax_factor)))
        if agree >= 0.5 * n:
            return 1
        return -1 if agree < 0.25 * n else 0

    # ------------------------------------------------------------------------------------
    def body_segments(self) -> list[tuple[tuple[float, float], tuple[float, float]]]:
        """Each segment's ends in the body frame ``(forward, right)``, metres."""
        return [(self._pose.to_body(o.a), self._pose.to_body(o.b)) for o in self.obstacles]

    def _probed(self, o: RememberedObstacle) -> bool:
        """Whether ``o`` has been quiet long enough to be probed (``probe_after_s``)."""
        after = self.settings.probe_after_s
        return after > 0.0 and o.quiet_s >= after

    @property
    def pose(self) -> tuple[float, float, float]:
        """The drone's dead-reckoned ``(x, y, yaw_deg)`` in the memory's frame (metres, degrees clockwise)."""
        return self._pose.x, self._pose.y, math.degrees(self._pose.yaw)

    def passing(self, forward_mps: float, below_mps: float) -> tuple[float, float] | None:
        """How far to slide ``(left, right)`` (metres) to pass what holds the way ahead, or None.

        The way ahead is held when :meth:`limit` cuts a straight-ahead ``forward_mps`` below
        ``below_mps``; a side's distance is the sideways travel until every segment within reach
        (closer than the standoff plus ``forward_mps * approach_tau_s``) lies past the standoff
        on the other side.
        """
        cfg = self.settings
        if forward_mps <= 0.0 or self.limit(forward_mps, 0.0)[0] >= below_mps:
            return None
        reach = cfg.standoff_m + forward_mps * cfg.approach_tau_s
        left = right = 0.0
        for a, b in self.body_segments():
            qx, qy = _closest(a, b)
            if qx <= 0.0 or math.hypot(qx, qy) > reach:
                continue
            left = max(left, cfg.standoff_m - min(a[1], b[1]))
            right = max(right, max(a[1], b[1]) + cfg.standoff_m)
        return left, right

    def limit(self, forward_mps: float, lateral_mps: float) -> tuple[float, float, str]:
        """``(forward, lateral, reason)``: the velocity with its approach to every segment capped."""
        cfg = self.settings
        f, r = float(forward_mps), float(lateral_mps)
        why = ""
        for _ in range(2):  # a second pass: a correction for one segment may push toward another
            for o, (a, b) in zip(self.obstacles, self.body_segments()):
                qx, qy = _closest(a, b)
                dist = math.hypot(qx, qy)
                if dist <= 1e-6:
                    continue
                nx, ny = qx / dist, qy / dist
                allowed = (dist - cfg.standoff_m) / cfg.approach_tau_s
                if allowed < 0.0:
                    allowed = max(allowed, -cfg.retreat_mps)
                if self._probed(o) and dist > cfg.probe_min_m:
                    allowed = max(allowed, cfg.probe_mps)
                approach = f * nx + r * ny
                if approach > allowed + 1e-9:
                    f, r = f - (approach - allowed) * nx, r - (approach - allowed) * ny
                    probe = " (probing it)" if self._probed(o) and dist > cfg.probe_min_m else ""
                    why = f"near field: remembered obstacle {dist:.2f} m away, approach <= {allowed:+.2f} m/s{probe}"
        return f, r, why
