"""Closed-loop flights: a pipeline flies the simulated drone; collisions are counted.

A *pipeline* is duck-typed: ``reset()`` before each episode and ``process(frame,
telemetry=None)`` per frame, returning None (nothing decided yet, e.g. on the first frame) or
an object with ``.command`` (a :class:`~flowavoid.types.Command`).  Pipelines that set
``wants_observation = True`` also receive ``observation=`` (the simulator's full observation,
ground truth included: the privileged pilots of :mod:`flowavoid.sim.pilots`), a pipeline
with ``bind(env)`` is given each episode's environment, and a ``process`` that accepts
``goal_bearing_deg`` is told where the goal lies (degrees from the heading, positive right),
as a real drone would know from its mission.

Per episode (:class:`EpisodeResult`): collided, minimum clearance (metres between the drone's
collision sphere and any obstacle surface, over the whole path), progress (fraction of the
start-goal distance covered, 0..1), time, mean and max command speed.  *Success* means
reaching the goal without a collision.  :func:`run_batch` flies several planners on the same
scenarios and seeds and returns::

    {"rows": [{"scenario": str, "seed": int, "planner": str, "collided": bool,
               "min_clearance_m": float, "progress": float, ...}, ...],
     "summary": {"<planner>": {"success_rate": float, "episodes": int, ...}}}
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError
from flowavoid.types import Command

log = logging.getLogger(__name__)

__all__ = ["EpisodeResult", "run_episode", "run_batch", "summarize", "benchmark_scenarios", "VideoWriter",
           "goal_bearing_deg"]


@dataclass(frozen=True)
class EpisodeResult:
    """The outcome of one closed-loop flight.

    Attributes
    ----------
    scenario, seed, planner:
        What flew where.
    collided, collided_with:
        Whether the episode ended in contact, and with what (object name or ``"ground"``).
    goal_reached, success:
        Crossed the goal line; success = goal reached without a collision.
    min_clearance_m:
        Smallest clearance over the episode (negative never: contact ends the episode at 0).
    progress:
        Fraction of the start-goal distance covered at the end, ``[0, 1]``.
    time_s, steps:
        Simulated duration and number of steps.
    mean_command_mps, max_command_mps:
        Mean and max commanded speed (``Command.speed_mps``).
    mean_yaw_rate_dps:
        Mean absolute commanded yaw rate.
    ended_by:
        ``"collision"``, ``"goal"`` or ``"time"``.
    wall_s:
        Real seconds the episode took (simulation and pipeline).
    """

    scenario: str
    seed: int
    planner: str
    collided: bool
    collided_with: str | None
    goal_reached: bool
    success: bool
    min_clearance_m: float
    progress: float
    time_s: float
    steps: int
    mean_command_mps: float
    max_command_mps: float
    mean_yaw_rate_dps: float
    ended_by: str
    wall_s: float

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, float):
                out[key] = round(value, 4) if math.isfinite(value) else None
        return out


class VideoWriter:
    """H.264 (``.mp4``/``.mkv``/``.mov``) or MJPEG (``.avi``) writer of BGR frames, via PyAV."""

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int]) -> None:
        import av

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        w, h = size
        self._size = (w + (w % 2), h + (h % 2))  # yuv420p needs even sides
        self._container = av.open(str(self.path), mode="w")
        codec = "mjpeg" if self.path.suffix.lower() == ".avi" else "libx264"
        self._stream = self._container.add_stream(codec, rate=Fraction(fps).limit_denominator(1000))
        self._stream.width, self._stream.height = self._size
        self._stream.pix_fmt = "yuvj420p" if codec == "mjpeg" else "yuv420p"
        self.frames = 0

    def write(self, image_bgr: np.ndarray) -> None:
        import av

        img = image_bgr
        if (img.shape[1], img.shape[0]) != self._size:
            pad = np.zeros((self._size[1], self._size[0], 3), np.uint8)
            pad[: img.shape[0], : img.shape[1]] = img[: self._size[1], : self._size[0]]
            img = pad
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        if self._container is None:
            return
        try:
            for packet in self._stream.encode(None):
                self._container.mux(packet)
        finally:
            self._container.close()
            self._container = None  # type: ignore[assignment]

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _overlay(image: np.ndarray, lines: Sequence[str]) -> np.ndarray:
    import cv2

    out = image.copy()
    for i, text in enumerate(lines):
        y = 14 + 14 * i
        cv2.putText(out, text, (5, y), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, (5, y), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _command_of(output: object) -> Command:
    if output is None:
        return Command.hover("no decision yet")
    command = getattr(output, "command", None)
    if not isinstance(command, Command):
        raise ConfigError(f"pipeline.process: expected None or a result with .command (a Command), "
                          f"got {type(output).__name__}")
    return command


def _accepts(func: Callable[..., Any], name: str) -> bool:
    import inspect

    try:
        params = inspect.signature(func).parameters
    except (TypeError, ValueError):  # builtins without a signature: pass nothing extra
        return False
    return name in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def goal_bearing_deg(observation: Any) -> float:
    """Bearing of the goal from the drone's heading in degrees, positive to the right."""
    tel = observation.telemetry
    from flowavoid.sim.env import world_position

    pos = world_position(tel.position_m)
    goal = np.asarray(observation.info["goal_m"], np.float64)
    heading = -math.radians(tel.yaw_deg)
    want = math.atan2(goal[1] - pos[1], goal[0] - pos[0])
    return -math.degrees((want - heading + math.pi) % (2 * math.pi) - math.pi)


def run_episode(scenario: str, seed: int, pipeline: Any, *, planner_name: str = "default",
                max_time_s: float = 60.0, video_path: str | Path | None = None,
                env_settings: dict[str, Any] | None = None, video: VideoWriter | None = None) -> EpisodeResult:
    """Fly one episode of ``scenario`` with ``seed`` under ``pipeline``.

    Parameters
    ----------
    scenario, seed:
        Which world.
    pipeline:
        See the module notes.
    planner_name:
        Recorded in the result.
    max_time_s:
        Episode time limit (simulated seconds).
    video_path:
        Write this episode's frames, annotated, to a video file.
    env_settings:
        Extra :class:`~flowavoid.sim.env.SimEnv` settings (``fps``, ``width``...).
    video:
        An open :class:`VideoWriter` to append to instead (several episodes in one file).
    """
    from flowavoid.sim.env import SimEnv

    settings = {"flow_truth": False, **(env_settings or {}), "scenario": scenario, "max_time_s": max_time_s}
    wall0 = time.perf_counter()
    speeds: list[float] = []
    yaw_rates: list[float] = []
    own_video = None
    with SimEnv(settings) as env:
        obs = env.reset(seed=seed)
        if video is None and video_path is not None:
            own_video = video = VideoWriter(video_path, env.settings.fps, (env.camera.width, env.camera.height))
        try:
            if hasattr(pipeline, "bind"):
                pipeline.bind(env)
            pipeline.reset()
            wants_obs = bool(getattr(pipeline, "wants_observation", False))
            wants_goal = _accepts(pipeline.process, "goal_bearing_deg")
            steps = 0
            while True:
                kwargs: dict[str, Any] = {}
                if wants_obs:
                    kwargs["observation"] = obs
                if wants_goal:
                    kwargs["goal_bearing_deg"] = goal_bearing_deg(obs)
                if _accepts(pipeline.process, "rotation"):
                    kwargs["rotation"] = obs.info.get("rotation_since_previous")
                out = pipeline.process(obs.frame, telemetry=obs.telemetry, **kwargs)
                command = _command_of(out)
                speeds.append(command.speed_mps)
                yaw_rates.append(abs(command.yaw_rate_dps))
                result = env.step(command)
                steps += 1
                obs = result.observation
                if video is not None and obs.frame is not None:
                    info = obs.info
                    video.write(_overlay(obs.frame.image, [
                        f"{scenario} s{seed} {planner_name}  t={info['time_s']:.1f}s",
                        f"{command.label.value} f{command.forward_mps:+.1f} l{command.lateral_mps:+.1f} "
                        f"y{command.yaw_rate_dps:+.0f}",
                        f"clear {info['clearance_m']:.2f} m  prog {info['progress']:.2f}"
                        + ("  COLLISION" if info["collided"] else ""),
                    ]))
                if result.terminated or result.truncated:
                    break
        finally:
            if own_video is not None:
                own_video.close()
        info = result.info
    collided = bool(info["collided"])
    goal = bool(info["goal_reached"])
    return EpisodeResult(
        scenario=scenario, seed=int(seed), planner=planner_name, collided=collided,
        collided_with=info["collided_with"], goal_reached=goal, success=goal and not collided,
        min_clearance_m=max(float(info["min_clearance_m"]), 0.0), progress=float(info["progress"]),
        time_s=float(info["time_s"]), steps=steps, mean_command_mps=float(np.mean(speeds)),
        max_command_mps=float(np.max(speeds)), mean_yaw_rate_dps=float(np.mean(yaw_rates)),
        ended_by="collision" if collided else ("goal" if goal else "time"), wall_s=time.perf_counter() - wall0,
    )


def summarize(results: Iterable[EpisodeResult]) -> dict[str, dict[str, Any]]:
    """Per planner: ``success_rate``, ``episodes``, ``collision_rate``, ``mean_progress``,
    ``mean_min_clearance_m``, ``mean_time_s``."""
    by: dict[str, list[EpisodeResult]] = {}
    for r in results:
        by.setdefault(r.planner, []).append(r)
    out: dict[str, dict[str, Any]] = {}
    for planner, rows in by.items():
        n = len(rows)
        out[planner] = {
            "success_rate": round(sum(r.success for r in rows) / n, 4),
            "episodes": n,
            "collision_rate": round(sum(r.collided for r in rows) / n, 4),
            "mean_progress": round(float(np.mean([r.progress for r in rows])), 4),
            "mean_min_clearance_m": round(float(np.mean([r.min_clearance_m for r in rows])), 4),
            "mean_time_s": round(float(np.mean([r.time_s for r in rows])), 3),
        }
    return out


def benchmark_scenarios() -> list[str]:
    """Names of the scenarios meant for closed-loop statistics (category ``"benchmark"``)."""
    from flowavoid.sim.scenarios import SCENARIOS

    return [name for name, cls in SCENARIOS.items() if getattr(cls, "category", "") == "benchmark"]


def run_batch(scenarios: str | Sequence[str], episodes: int, seed: int,
              pipeline_factory: Callable[[str], Any], *, planners: Sequence[str] = ("default", "baseline"),
              max_time_s: float = 60.0, video_path: str | Path | None = None,
              env_settings: dict[str, Any] | None = None,
              on_episode: Callable[[EpisodeResult], None] | None = None) -> dict[str, Any]:
    """Fly every planner on the same scenarios and seeds.

    Parameters
    ----------
    scenarios:
        Names, or ``"all"`` for :func:`benchmark_scenarios`.
    episodes, seed:
        Seeds ``seed .. seed + episodes - 1`` per scenario.
    pipeline_factory:
        ``factory(planner_name) -> pipeline``; called once per planner, the pipeline is reset
        before each episode.
    planners:
        Planner names, flown alternately on each (scenario, seed).
    video_path:
        Record the first planner's episodes, one after the other, in this file.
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
    pipelines = {name: pipeline_factory(name) for name in planners}
    results: list[EpisodeResult] = []
    video = None
    try:
        for scenario in names:
            for s in range(seed, seed + episodes):
                for planner in planners:
                    if video_path is not None and video is None and planner == planners[0]:
                        from flowavoid.sim.env import SimEnv

                        probe = SimEnv(env_settings or {})
                        video = VideoWriter(video_path, probe.settings.fps, (probe.camera.width, probe.camera.height))
                    r = run_episode(scenario, s, pipelines[planner], planner_name=planner, max_time_s=max_time_s,
                                    env_settings=env_settings, video=video if planner == planners[0] else None)
                    results.append(r)
                    log.info("%s seed %d %s: %s, progress %.2f, min clearance %.2f m", scenario, s, planner,
                             r.ended_by, r.progress, r.min_clearance_m)
                    if on_episode is not None:
                        on_episode(r)
    finally:
        if video is not None:
            video.close()
    return {
        "rows": [r.to_json() for r in results],
        "summary": summarize(results),
        "settings": {"scenarios": names, "episodes": episodes, "seed": seed, "planners": list(planners),
                     "max_time_s": max_time_s, **({"env": env_settings} if env_settings else {})},
    }
