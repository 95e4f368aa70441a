"""Batches of closed-loop episodes: every planner on the same worlds, serially or in parallel.

:func:`run_batch` declares the episodes (scenarios x difficulty levels x seeds x planners x
sensor profiles) as :class:`~flowavoid.sim.closed_loop.EpisodeSpec` values and hands them to
:func:`~flowavoid.sim.executors.execute`; the result is plain JSON (see
:mod:`flowavoid.sim.closed_loop`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from flowavoid.errors import ConfigError
from flowavoid.sim.closed_loop import (
    EpisodeResult, EpisodeSpec, VideoWriter, benchmark_scenarios, check_pipeline, run_episode, summarize,
)
from flowavoid.sim.executors import execute

__all__ = ["run_batch"]


def run_batch(scenarios: str | Sequence[str], episodes: int, seed: int,
              pipeline_factory: Callable[[str], Any], *, planners: Sequence[str] = ("default", "baseline"),
              max_time_s: float = 60.0, video_path: str | Path | None = None,
              env_settings: dict[str, Any] | None = None,
              on_episode: Callable[[EpisodeResult], None] | None = None,
              difficulties: Sequence[int] = (2,), sensors: Sequence[str] = ("ideal",), workers: int = 1,
              executor: str = "process", ray_address: str | None = None, retries: int = 1,
              failure_video_dir: str | Path | None = None) -> dict[str, Any]:
    """Fly every planner on the same scenarios and seeds.

    Parameters
    ----------
    scenarios:
        Names, or ``"all"`` for :func:`benchmark_scenarios`.
    episodes, seed:
        Seeds ``seed .. seed + episodes - 1`` per scenario and difficulty.
    pipeline_factory:
        ``factory(planner_name) -> pipeline``, called for each episode (a fresh pipeline per
        episode, so serial and parallel runs give the same results).  With ``workers > 1`` or
        Ray it must be picklable (:class:`~flowavoid.sim.executors.PipelineFactory`).
    planners:
        Planner names, flown alternately on each (scenario, seed).
    difficulties, sensors:
        Difficulty levels and sensor profiles; every combination is flown.
    workers, executor, ray_address, retries:
        See :func:`~flowavoid.sim.executors.execute`.
    video_path:
        Record the first planner's episodes, one after the other, in this file (serial only).
    failure_video_dir:
        Write every failed episode as an annotated video into this folder.
    on_episode:
        Called with each result as it finishes (progress display).

    Returns
    -------
    ``{"rows": [...], "summary": {...}}`` (see the module notes), plus ``"settings"``.
    """
    from flowavoid.sim.scenarios import SCENARIOS

    names = benchmark_scenarios() if scenarios == "all" else ([scenarios] if isinstance(scenarios, str) else list(scenarios))
    for name in names:
        SCENARIOS.resolve(name)  # unknown names fail before anything flies
    if episodes < 1:
        raise ConfigError(f"episodes: expected >= 1, got {episodes}", key="episodes")
    if not planners:
        raise ConfigError("planners: expected at least one planner", key="planners")
    for planner in planners:
        check_pipeline(pipeline_factory(planner))  # a planner that cannot be built fails before anything flies
    env_items = tuple(sorted((env_settings or {}).items()))
    jobs = [EpisodeSpec(scenario, s, planner, int(level), profile, max_time_s, env_items)
            for profile in sensors for scenario in names for level in difficulties
            for s in range(seed, seed + episodes) for planner in planners]
    if video_path is not None:
        results = _run_with_video(jobs, pipeline_factory, video_path, planners[0], on_episode)
    else:
        results = execute(jobs, pipeline_factory, workers=workers, executor=executor, ray_address=ray_address,
                          retries=retries, failure_video_dir=failure_video_dir, on_episode=on_episode)
    return {
        "rows": [r.to_json() for r in results],
        "summary": summarize(results),
        "settings": {"scenarios": names, "episodes": episodes, "seed": seed, "planners": list(planners),
                     "max_time_s": max_time_s, "difficulties": list(difficulties), "sensors": list(sensors),
                     **({"env": env_settings} if env_settings else {})},
    }


def _run_with_video(jobs: Sequence[EpisodeSpec], factory: Callable[[str], Any], video_path: str | Path,
                    first_planner: str, on_episode: Callable[[EpisodeResult], None] | None) -> list[EpisodeResult]:
    """Serially, the first planner's episodes recorded one after the other in one file."""
    from flowavoid.sim.env import SimEnv

    results = []
    probe = SimEnv(dict(jobs[0].env_settings)) if jobs else None
    video = None
    try:
        for job in jobs:
            if video is None and probe is not None:
                video = VideoWriter(video_path, probe.settings.fps, (probe.camera.width, probe.camera.height))
            r = run_episode(job.scenario, job.seed, factory(job.planner), planner_name=job.planner,
                            max_time_s=job.max_time_s, env_settings=dict(job.env_settings),
                            video=video if job.planner == first_planner else None, difficulty=job.difficulty,
                            sensors=job.sensors)
            results.append(r)
            if on_episode is not None:
                on_episode(r)
    finally:
        if video is not None:
            video.close()
    return results
