"""The closed-loop benchmark protocol: a declared set of worlds x trials, and its tables.

``flowavoid sim bench`` flies :data:`PROTOCOLS` (``quick`` for development, ``full`` for the
published numbers): every benchmark scenario at three difficulty levels, ``trials`` seeds per
level from the validation split (:data:`flowavoid.splits.SIM_VALIDATION_SEEDS`, never the
tuning seeds), every planner on the same worlds, under each sensor profile asked for.

:func:`protocol_summary` turns the rows into tables: success, collision (each with its count
and 95 % Wilson interval, :func:`flowavoid.evaluation.stats.rate`), mean progress, time,
minimum clearance and path-length optimality, per sensor profile and planner overall, per
difficulty level, and per scenario and level; plus the measured difficulty of the worlds
(:func:`~flowavoid.sim.difficulty.world_difficulty`) per scenario and level, and what an early
ending (a stall rule, or stopping once the goal is out of reach) would have changed.

>>> PROTOCOLS["full"].episodes(planners=2) >= 300
True
>>> PROTOCOLS["full"].seeds()[:2]
[1000, 1001]
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError
from flowavoid.sim.closed_loop import EpisodeResult, EpisodeSpec, benchmark_scenarios

__all__ = ["BenchProtocol", "PROTOCOLS", "protocol_summary", "run_protocol", "LEVEL_NAMES"]

LEVEL_NAMES = {1: "easy", 2: "default", 3: "hard"}


@dataclass(frozen=True)
class BenchProtocol:
    """Which worlds a benchmark flies.

    Attributes
    ----------
    name:
        ``quick`` or ``full``.
    difficulties:
        Difficulty levels of every scenario (1 easy, 2 default, 3 hard).
    trials:
        Seeds per scenario and level, from ``first_seed`` on (validation seeds).
    scenarios:
        Scenario names; empty = every benchmark scenario.
    max_time_s, fps:
        Episode time limit and camera rate.
    stall_s:
        End an episode as ``"stalled"`` (a failure) once its progress has not grown by
        :data:`~flowavoid.sim.closed_loop.STALL_PROGRESS_M` for this long; None (the published
        protocol): every episode flies to its time limit.  A change of the protocol, not a speed-up.
    end_unreachable:
        End an episode as ``"unreachable"`` (a failure) once the goal is out of reach in the time
        left (success is then impossible; a later collision is no longer counted).  Off in the
        published protocol.
    """

    name: str
    difficulties: tuple[int, ...] = (1, 2, 3)
    trials: int = 9
    scenarios: tuple[str, ...] = ()
    first_seed: int = 1000
    max_time_s: float = 40.0
    fps: float = 15.0
    stall_s: float | None = None
    end_unreachable: bool = False

    def scenario_names(self) -> list[str]:
        return list(self.scenarios) or benchmark_scenarios()

    def seeds(self) -> list[int]:
        from flowavoid.splits import require_validation_seeds

        return require_validation_seeds(list(range(self.first_seed, self.first_seed + self.trials)))

    def episodes(self, planners: int = 2, sensors: int = 1) -> int:
        return len(self.scenario_names()) * len(self.difficulties) * self.trials * planners * sensors

    def specs(self, planners: Sequence[str], sensors: Sequence[str]) -> list[EpisodeSpec]:
        """Every episode, planners alternating on each world (the same worlds for all)."""
        if not planners or not sensors:
            raise ConfigError("bench: expected at least one planner and one sensor profile")
        env = (("fps", self.fps),)
        return [EpisodeSpec(scenario, seed, planner, level, profile, self.max_time_s, env, self.stall_s,
                            self.end_unreachable)
                for profile in sensors for scenario in self.scenario_names() for level in self.difficulties
                for seed in self.seeds() for planner in planners]

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["scenarios"] = self.scenario_names()
        out["seeds"] = self.seeds()
        return out


#: ``full``: 6 scenarios x 3 levels x 9 validation seeds x 2 planners = 324 episodes per sensor
#: profile.  ``quick``: one seed at the default level (12 episodes with two planners).
PROTOCOLS: dict[str, BenchProtocol] = {
    "quick": BenchProtocol("quick", difficulties=(2,), trials=1),
    "full": BenchProtocol("full", difficulties=(1, 2, 3), trials=9),
}


def _stats(rows: list[EpisodeResult]) -> dict[str, Any]:
    from flowavoid.evaluation.stats import rate

    flown = [r for r in rows if r.ended_by != "error"]
    ok = [r for r in rows if r.success]

    def mean(values: Iterable[float | None]) -> float | None:
        v = [float(x) for x in values if x is not None and np.isfinite(x)]
        return round(float(np.mean(v)), 4) if v else None

    return {
        "episodes": len(rows),
        "success": rate(sum(r.success for r in rows), len(rows)).as_dict(),
        "collision": rate(sum(r.collided for r in rows), len(rows)).as_dict(),
        "timeouts": sum(r.ended_by == "time" for r in rows),
        "stalled": sum(r.ended_by == "stalled" for r in rows),
        "unreachable": sum(r.ended_by == "unreachable" for r in rows),
        "landed": sum(r.ended_by == "landed" for r in rows),
        "errors": len(rows) - len(flown),
        "mean_progress": mean(r.progress for r in flown),
        "mean_time_s": mean(r.time_s for r in ok),
        "mean_min_clearance_m": mean(r.min_clearance_m for r in flown),
        "mean_path_optimality": mean(r.path_optimality for r in ok),
    }


def _group(results: Sequence[EpisodeResult], keys: Sequence[str]) -> list[dict[str, Any]]:
    by: dict[tuple, list[EpisodeResult]] = {}
    for r in results:
        by.setdefault(tuple(getattr(r, k) for k in keys), []).append(r)
    return [{**dict(zip(keys, key)), **_stats(rows)} for key, rows in sorted(by.items(), key=lambda kv: str(kv[0]))]


def _difficulty_table(results: Sequence[EpisodeResult]) -> list[dict[str, Any]]:
    by: dict[tuple[str, int], list[dict[str, float]]] = {}
    for r in results:
        if r.world:
            by.setdefault((r.scenario, r.difficulty), []).append(r.world)
    table = []
    for (scenario, level), worlds in sorted(by.items()):
        row: dict[str, Any] = {"scenario": scenario, "difficulty": level, "worlds": len(worlds)}
        for key in ("gap_m", "line_blocked", "density_per_100m2", "moving", "max_speed_mps"):
            values = [float(w[key]) for w in worlds if w.get(key) is not None]
            row[key] = round(float(np.mean(values)), 3) if values else None
        table.append(row)
    return table


def _early_endings(results: Sequence[EpisodeResult]) -> list[dict[str, Any]]:
    """What ending episodes early would have changed, per sensor profile and planner.

    From each episode's recorded ``stalled_at_s`` and ``unreachable_at_s``: how many stalled
    (and of those, how many went on to succeed or to collide, outcomes a stall rule would have
    turned into a stall), and the share of the flown time that came after the stall or after the
    goal went out of reach (what each rule would save).
    """
    by: dict[tuple[str, str], list[EpisodeResult]] = {}
    for r in results:
        if r.ended_by != "error":
            by.setdefault((r.sensors, r.planner), []).append(r)
    table = []
    for (sensors, planner), rows in sorted(by.items()):
        flown = sum(r.time_s for r in rows)
        stalled = [r for r in rows if r.stalled_at_s is not None and r.ended_by != "stalled"]
        unreachable = [r for r in rows if r.unreachable_at_s is not None]
        table.append({
            "sensors": sensors, "planner": planner, "episodes": len(rows), "stalled": len(stalled),
            "stalled_then_succeeded": sum(r.success for r in stalled),
            "stalled_then_collided": sum(r.collided for r in stalled),
            "time_after_stall_share": round(sum(r.time_s - r.stalled_at_s for r in stalled) / flown, 4) if flown else None,
            "unreachable": len(unreachable),
            "unreachable_then_collided": sum(r.collided for r in unreachable),
            "time_after_unreachable_share": (round(sum(r.time_s - r.unreachable_at_s for r in unreachable) / flown, 4)
                                             if flown else None),
        })
    return table


def protocol_summary(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Tables of a benchmark's rows (see the module notes)."""
    worlds: dict[tuple[str, int, int], EpisodeResult] = {}
    for r in results:
        worlds.setdefault((r.scenario, r.difficulty, r.seed), r)  # one row per world, not per planner
    return {
        "overall": _group(results, ("sensors", "planner")),
        "by_difficulty": _group(results, ("sensors", "planner", "difficulty")),
        "by_scenario": _group(results, ("sensors", "planner", "scenario", "difficulty")),
        "difficulty_measures": _difficulty_table(list(worlds.values())),
        "early_endings": _early_endings(results),
    }


def run_protocol(protocol: str | BenchProtocol, pipeline_factory: Any, *, planners: Sequence[str] = ("default", "baseline"),
                 sensors: Sequence[str] = ("tello",), trials: int | None = None, scenarios: Sequence[str] | None = None,
                 workers: int = 1, executor: str = "process", ray_address: str | None = None, retries: int = 1,
                 failure_video_dir: Any = None, on_episode: Any = None, stall_s: float | None = None,
                 end_unreachable: bool = False) -> dict[str, Any]:
    """Fly a protocol (a name from :data:`PROTOCOLS` or a :class:`BenchProtocol`); plain JSON.

    ``trials``, ``scenarios``, ``stall_s`` and ``end_unreachable`` (when true) override the protocol's; the other arguments are those of
    :func:`~flowavoid.sim.executors.execute`.  Returns ``{"protocol", "planners", "sensors",
    "split", "episodes", "wall_s", "workers", "executor", "rows", "summary"}``.
    """
    import time
    from dataclasses import replace

    from flowavoid.sim.closed_loop import check_pipeline
    from flowavoid.sim.executors import execute
    from flowavoid.sim.scenarios import SCENARIOS

    if isinstance(protocol, str):
        if protocol not in PROTOCOLS:
            raise ConfigError(f"protocol: expected one of {', '.join(PROTOCOLS)}, got {protocol!r}", key="protocol")
        protocol = PROTOCOLS[protocol]
    if trials is not None:
        protocol = replace(protocol, trials=int(trials))
    if scenarios:
        protocol = replace(protocol, scenarios=tuple(SCENARIOS.resolve(n) for n in scenarios))
    if stall_s is not None:
        if not stall_s > 0:
            raise ConfigError(f"stall_s: expected > 0 seconds, got {stall_s}", key="stall_s")
        protocol = replace(protocol, stall_s=float(stall_s))
    if end_unreachable:
        protocol = replace(protocol, end_unreachable=True)
    for planner in planners:
        check_pipeline(pipeline_factory(planner))  # fails before anything flies
    specs = protocol.specs(planners, sensors)
    t0 = time.perf_counter()
    results = execute(specs, pipeline_factory, workers=workers, executor=executor, ray_address=ray_address,
                      retries=retries, failure_video_dir=failure_video_dir, on_episode=on_episode)
    return {
        "protocol": protocol.to_json(), "planners": list(planners), "sensors": list(sensors), "split": "validation",
        "episodes": len(results), "wall_s": round(time.perf_counter() - t0, 1), "workers": workers,
        "executor": "serial" if executor == "process" and workers == 1 else executor,
        "rows": [r.to_json() for r in results], "summary": protocol_summary(results),
    }
