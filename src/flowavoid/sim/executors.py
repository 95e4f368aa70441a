"""Running many closed-loop episodes: serially, in worker processes, or as Ray tasks.

Every episode is independent (its world, its sensor noise and a fresh pipeline come from the
:class:`~flowavoid.sim.closed_loop.EpisodeSpec` alone), so the three ways give the same
results, returned in the order of the specs whatever order they finish in.

A failed episode is never dropped: an exception inside an episode, or a worker process that
dies (killed, out of memory), makes the episode run again, up to ``retries`` more times; after
that it is reported as a row with ``ended_by = "error"`` and the reason, and counts as a
failure.  With Ray (``executor="ray"``, optional extra ``flowavoid[ray]``) a task whose worker
dies is retried by Ray itself (``max_retries``), an exception by this module.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flowavoid.errors import ConfigError, MissingDependencyError
from flowavoid.sim.closed_loop import EpisodeResult, EpisodeSpec, failed_result, run_episode

log = logging.getLogger(__name__)

__all__ = ["PipelineFactory", "execute", "run_spec", "EXECUTORS"]

EXECUTORS = ("process", "ray")


@dataclass(frozen=True)
class PipelineFactory:
    """A picklable ``factory(planner_name) -> pipeline`` for worker processes and Ray tasks.

    ``default`` is ``preset`` (or ``config``) as it is; a privileged pilot name (``oracle``,
    ``straight``, ``hover``) flies from ground truth (:mod:`flowavoid.sim.pilots`); another
    preset's name is that preset (``baseline``: the study's pipeline); any other name
    is ``preset`` with that avoidance planner.
    """

    preset: str = "default"
    config: str | None = None

    def __call__(self, planner: str) -> Any:
        from flowavoid.sim.pilots import PRIVILEGED_PILOTS, make_pilot

        if planner in PRIVILEGED_PILOTS:
            return make_pilot(planner)
        try:
            from flowavoid.pipeline import Pipeline
        except ModuleNotFoundError as exc:
            if exc.name not in ("flowavoid.pipeline", "flowavoid.config"):
                raise
            raise ConfigError(f"planner {planner!r} needs the vision pipeline (flowavoid.pipeline), which is not "
                              f"part of this installation; use one of {', '.join(PRIVILEGED_PILOTS)}") from None

        from flowavoid.presets import PRESETS

        if planner != "default" and planner in PRESETS:
            return Pipeline.from_preset(planner)  # another whole pipeline on the same worlds (the baseline)
        overrides = None if planner == "default" else {"planner": {"name": planner}}
        if self.config is not None:
            return Pipeline.from_file(self.config, overrides=overrides)
        return Pipeline.from_preset(self.preset, overrides=overrides)


def run_spec(spec: EpisodeSpec, factory: Callable[[str], Any], failure_video_dir: str | None = None) -> EpisodeResult:
    """Fly one spec with a fresh pipeline from ``factory``."""
    return run_episode(spec.scenario, spec.seed, factory(spec.planner), planner_name=spec.planner,
                       max_time_s=spec.max_time_s, env_settings=dict(spec.env_settings), difficulty=spec.difficulty,
                       sensors=spec.sensors, failure_video_dir=failure_video_dir, stall_s=spec.stall_s,
                       end_unreachable=spec.end_unreachable)


def _with_attempts(result: EpisodeResult, attempts: int) -> EpisodeResult:
    from dataclasses import replace

    return replace(result, attempts=attempts)


def execute(specs: Sequence[EpisodeSpec], factory: Callable[[str], Any], *, workers: int = 1,
            executor: str = "process", ray_address: str | None = None, retries: int = 1,
            failure_video_dir: str | Path | None = None,
            on_episode: Callable[[EpisodeResult], None] | None = None) -> list[EpisodeResult]:
    """Fly every spec; results in the order of ``specs``.

    Parameters
    ----------
    workers:
        1: in this process; N > 1: N worker processes (``executor="process"``).
    executor:
        ``"process"`` or ``"ray"`` (Ray tasks on the cluster at ``ray_address``, or a local
        Ray started here when None).
    retries:
        Extra attempts for an episode whose run failed.
    """
    if workers < 1:
        raise ConfigError(f"workers: expected >= 1, got {workers}", key="workers")
    if retries < 0:
        raise ConfigError(f"retries: expected >= 0, got {retries}", key="retries")
    if executor not in EXECUTORS:
        raise ConfigError(f"executor: expected one of {', '.join(EXECUTORS)}, got {executor!r}", key="executor")
    videos = None if failure_video_dir is None else str(failure_video_dir)
    if executor == "ray":
        return _execute_ray(specs, factory, ray_address, retries, videos, on_episode)
    if workers == 1:
        return _execute_serial(specs, factory, retries, videos, on_episode)
    return _execute_processes(specs, factory, workers, retries, videos, on_episode)


def _execute_serial(specs: Sequence[EpisodeSpec], factory: Callable[[str], Any], retries: int, videos: str | None,
                    on_episode: Callable[[EpisodeResult], None] | None) -> list[EpisodeResult]:
    results = []
    for spec in specs:
        result = None
        for attempt in range(1, retries + 2):
            try:
                result = _with_attempts(run_spec(spec, factory, videos), attempt)
                break
            except ConfigError:
                raise  # the caller's mistake, the same for every episode: no retry
            except Exception as exc:  # noqa: BLE001 - reported in the row (or retried), never swallowed
                log.warning("episode %s failed (attempt %d): %s", spec.label(), attempt, exc)
                result = failed_result(spec, f"{type(exc).__name__}: {exc}", attempt)
        assert result is not None
        results.append(result)
        if on_episode is not None:
            on_episode(result)
    return results


def _share_cores(workers: int) -> None:
    """Worker start-up: OpenCV's threads share the cores among the ``workers`` processes (one
    each on a 2-core machine with 2 workers) instead of each pool taking all of them."""
    import os

    import cv2

    cv2.setNumThreads(max(1, (os.cpu_count() or 1) // workers))


def _run_pool(batch: Sequence[int], specs: Sequence[EpisodeSpec], factory: Callable[[str], Any], workers: int,
              videos: str | None, on_done: Callable[[int, EpisodeResult], None]
              ) -> tuple[dict[int, EpisodeResult], dict[int, str], dict[int, str]]:
    """One pool over ``batch``: finished results (each also handed to ``on_done`` as it comes),
    episodes that raised, episodes lost with a dead worker."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    done: dict[int, EpisodeResult] = {}
    raised: dict[int, str] = {}
    lost: dict[int, str] = {}
    context = multiprocessing.get_context("spawn")  # no forked copies of OpenCV's or PyBullet's threads
    n = min(workers, len(batch))
    with ProcessPoolExecutor(max_workers=n, mp_context=context, initializer=_share_cores, initargs=(n,)) as pool:
        futures = {pool.submit(run_spec, specs[i], factory, videos): i for i in batch}
        for future in as_completed(futures):
            i = futures[future]
            try:
                done[i] = future.result()
                on_done(i, done[i])
            except BrokenProcessPool as exc:
                lost[i] = f"worker process died ({exc})"
            except ConfigError:
                raise  # the caller's mistake, the same for every episode: no retry
            except Exception as exc:  # noqa: BLE001 - reported in the row (or retried), never swallowed
                raised[i] = f"{type(exc).__name__}: {exc}"
    return done, raised, lost


def _execute_processes(specs: Sequence[EpisodeSpec], factory: Callable[[str], Any], workers: int, retries: int,
                       videos: str | None, on_episode: Callable[[EpisodeResult], None] | None) -> list[EpisodeResult]:
    """Worker processes.  When a worker dies, every episode in flight in that pool is lost with
    it; those are then run one per pool, so that only the one that kills its worker uses up
    its attempts."""
    results: dict[int, EpisodeResult] = {}
    started = dict.fromkeys(range(len(specs)), 0)
    charged = dict.fromkeys(range(len(specs)), 0)  # failures that are surely the episode's own
    pending, isolate = list(range(len(specs))), False
    while pending:
        again: list[int] = []
        broke = False
        for batch in ([[i] for i in pending] if isolate else [pending]):
            for i in batch:
                started[i] += 1

            def finished(i: int, result: EpisodeResult) -> None:
                results[i] = _with_attempts(result, started[i])
                if on_episode is not None:
                    on_episode(results[i])

            _done, raised, lost = _run_pool(batch, specs, factory, workers, videos, finished)
            # An episode lost in a shared pool may not be the one that killed it: no retry used up.
            shared = len(batch) > 1
            broke = broke or (bool(lost) and shared)
            for i, error in {**raised, **lost}.items():
                charged[i] += 0 if (i in lost and shared) else 1
                log.warning("episode %s failed (attempt %d): %s", specs[i].label(), started[i], error)
                if charged[i] <= retries:
                    again.append(i)
                else:
                    results[i] = failed_result(specs[i], error, started[i])
                    if on_episode is not None:
                        on_episode(results[i])
        pending, isolate = sorted(again), isolate or broke  # once a pool broke, suspects run alone
    return [results[i] for i in range(len(specs))]


def _execute_ray(specs: Sequence[EpisodeSpec], factory: Callable[[str], Any], address: str | None, retries: int,
                 videos: str | None, on_episode: Callable[[EpisodeResult], None] | None) -> list[EpisodeResult]:
    try:
        import ray
    except ImportError as exc:
        raise MissingDependencyError("--executor ray needs Ray: pip install 'flowavoid[ray]'") from exc
    started = False
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=retries)(run_spec)
        refs = {task.remote(spec, factory, videos): i for i, spec in enumerate(specs)}
        results: dict[int, EpisodeResult] = {}
        attempts = dict.fromkeys(range(len(specs)), 1)
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1)
            ref = done[0]
            i = refs.pop(ref)
            try:
                result: EpisodeResult | None = _with_attempts(ray.get(ref), attempts[i])
            except (ray.exceptions.RayError, Exception) as exc:  # noqa: BLE001 - reported or retried
                log.warning("episode %s failed (attempt %d): %s", specs[i].label(), attempts[i], exc)
                if attempts[i] <= retries:
                    attempts[i] += 1
                    refs[task.remote(specs[i], factory, videos)] = i
                    continue
                result = failed_result(specs[i], f"{type(exc).__name__}: {str(exc).splitlines()[0]}", attempts[i])
            results[i] = result
            if on_episode is not None:
                on_episode(result)
        return [results[i] for i in range(len(specs))]
    finally:
        if started:
            ray.shutdown()
