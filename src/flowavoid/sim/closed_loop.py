"""Closed-loop flights: a pipeline flies the simulated drone; collisions are counted.

A pipeline follows the :class:`~flowavoid.pipeline.FlightPipeline` protocol: ``reset()``
before each episode and ``process(frame, telemetry=None, *, rotation=None,
goal_bearing_deg=None)`` for each new frame, returning None (nothing decided yet, e.g. on the
first frame) or an object with ``.command`` (a :class:`~flowavoid.types.Command`).  It gets
exactly what a drone has, through the episode's sensor profile (:mod:`flowavoid.sim.sensors`):
the newest delivered frame, the telemetry, the gyro's rotation since the previous frame, and
the goal bearing computed from the reported position or, without one (``tello``), by dead
reckoning of the reported velocity (:class:`~flowavoid.sim.navigation.DeadReckoning`).  While
no new frame has arrived (latency, a dropped frame) the last command is held.  Privileged
pilots (:class:`~flowavoid.sim.pilots.PrivilegedPilot`) are also handed the environment with
``bind(env)``: their explicit door to the truth.

Per episode (:class:`EpisodeResult`): collided, minimum clearance (metres between the drone's
collision sphere and any obstacle surface, over the whole path), progress (fraction of the
start-goal distance covered, 0..1), time, path length and its optimality (course length over
path length, for successful episodes), the world's difficulty measures
(:func:`~flowavoid.sim.difficulty.world_difficulty`), mean and max command speed.  *Success*
means reaching the goal without a collision.  :func:`flowavoid.sim.batch.run_batch` flies
several planners on the same scenarios and seeds (serially, in worker processes or as Ray
tasks, :mod:`flowavoid.sim.executors`) and returns::

    {"rows": [{"scenario": str, "seed": int, "planner": str, "collided": bool,
               "min_clearance_m": float, "progress": float, ...}, ...],
     "summary": {"<planner>": {"success_rate": float, "episodes": int, ...}}}
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError
from flowavoid.types import Command

log = logging.getLogger(__name__)

__all__ = ["EpisodeResult", "EpisodeSpec", "run_episode", "summarize", "benchmark_scenarios", "VideoWriter",
           "failed_result", "check_pipeline", "STALL_PROGRESS_M", "STALL_WINDOW_S"]

#: A flight *stalls* when its progress along the course has not grown by this many metres ...
STALL_PROGRESS_M = 0.5
#: ... for this many seconds (the window recorded when an episode runs without the stall rule).
STALL_WINDOW_S = 10.0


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
        ``"collision"``, ``"goal"``, ``"time"``, ``"landed"`` (the pipeline commanded a
        landing or stop), ``"stalled"`` (only with ``stall_s``), ``"unreachable"`` (only with
        ``end_unreachable``) or ``"error"`` (the episode could not be flown: see ``error``).
    wall_s:
        Real seconds the episode took (simulation and pipeline).
    difficulty, sensors:
        The scenario's difficulty level (1 easy, 2 default, 3 hard) and the sensor profile.
    path_length_m, course_length_m, path_optimality:
        Horizontal distance flown, the straight start-goal distance, and their ratio
        (course / path, 1 = straight) for successful episodes (None otherwise).
    frames_delivered, frames_dropped:
        Frames the pipeline got and frames the link lost.
    world:
        The world's difficulty measures (:func:`~flowavoid.sim.difficulty.world_difficulty`).
    attempts, error:
        How many times the episode was started (a failed worker's episode is retried) and,
        for ``ended_by == "error"``, why it could not be flown.
    failure_video:
        Path of the annotated video of a failed episode, when requested.
    stalled_at_s, unreachable_at_s:
        When the flight first *stalled* (its progress along the course had not grown by
        :data:`STALL_PROGRESS_M` for the stall window: ``stall_s``, or :data:`STALL_WINDOW_S`
        when the episode ran without the rule) and when the goal became *unreachable* (the
        distance left exceeds the top speed times the time left); None if never.  Recorded in
        every episode, so that a full-length run shows what an early ending would change;
        only ``stall_s`` and ``end_unreachable`` act on them (``ended_by = "stalled"`` /
        ``"unreachable"``).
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
    difficulty: int = 2
    sensors: str = "ideal"
    path_length_m: float = 0.0
    course_length_m: float = 0.0
    path_optimality: float | None = None
    frames_delivered: int = 0
    frames_dropped: int = 0
    world: dict[str, float] = field(default_factory=dict)
    attempts: int = 1
    error: str | None = None
    failure_video: str | None = None
    stalled_at_s: float | None = None
    unreachable_at_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, float):
                out[key] = round(value, 4) if math.isfinite(value) else None
        out["world"] = {k: (round(v, 4) if isinstance(v, float) and math.isfinite(v) else
                            (None if isinstance(v, float) else v)) for k, v in self.world.items()}
        return out

    @classmethod
    def from_json(cls, row: dict[str, Any]) -> EpisodeResult:
        """Inverse of :meth:`to_json` (None floats come back as NaN)."""
        data = dict(row)
        for key in ("min_clearance_m", "progress", "time_s", "mean_command_mps", "max_command_mps",
                    "mean_yaw_rate_dps", "wall_s", "path_length_m", "course_length_m"):
            if data.get(key) is None:
                data[key] = math.nan
        data["world"] = {k: (math.nan if v is None else v) for k, v in (data.get("world") or {}).items()}
        return cls(**data)


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode to fly: which world (scenario, difficulty, seed), which planner, which sensors.

    ``env_settings`` are extra :class:`~flowavoid.sim.env.SimEnv` settings (``fps``...);
    ``stall_s`` ends the episode as ``"stalled"`` once its progress has not grown by
    :data:`STALL_PROGRESS_M` for that long, ``end_unreachable`` once the goal is out of reach
    in the time left (both changes of the protocol: off by default).
    """

    scenario: str
    seed: int
    planner: str = "default"
    difficulty: int = 2
    sensors: str = "ideal"
    max_time_s: float = 40.0
    env_settings: tuple[tuple[str, Any], ...] = ()
    stall_s: float | None = None
    end_unreachable: bool = False

    @property
    def key(self) -> tuple[str, int, int, str, str]:
        return (self.scenario, self.difficulty, self.seed, self.planner, self.sensors)

    def label(self) -> str:
        return f"{self.scenario}_d{self.difficulty}_s{self.seed}_{self.planner}_{self.sensors}"


def failed_result(spec: EpisodeSpec, error: str, attempts: int) -> EpisodeResult:
    """The row of an episode that could not be flown: reported, counted as a failure."""
    nan = math.nan
    return EpisodeResult(
        scenario=spec.scenario, seed=spec.seed, planner=spec.planner, collided=False, collided_with=None,
        goal_reached=False, success=False, min_clearance_m=nan, progress=nan, time_s=nan, steps=0,
        mean_command_mps=nan, max_command_mps=nan, mean_yaw_rate_dps=nan, ended_by="error", wall_s=nan,
        difficulty=spec.difficulty, sensors=spec.sensors, attempts=attempts, error=error)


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


def _overlay(image: np.ndarray, lines: Sequence[str], *, scale: float = 0.38) -> np.ndarray:
    import cv2

    out = image.copy()
    step = int(round(36 * scale))
    for i, text in enumerate(lines):
        y = step + step * i
        cv2.putText(out, text, (5, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, (5, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _command_of(output: object) -> Command:
    if output is None:
        return Command.hover("no decision yet")
    command = getattr(output, "command", None)
    if not isinstance(command, Command):
        raise ConfigError(f"pipeline.process: expected None or a result with .command (a Command), "
                          f"got {type(output).__name__}")
    return command


def check_pipeline(pipeline: Any) -> None:
    from flowavoid.pipeline import FlightPipeline

    if not isinstance(pipeline, FlightPipeline):
        raise ConfigError(f"run_episode: expected a pipeline with reset() and process(frame, telemetry, *, rotation, "
                          f"goal_bearing_deg) (flowavoid.pipeline.FlightPipeline), got {type(pipeline).__name__}")


def _cause(info: dict[str, Any], ended_by: str) -> str:
    if ended_by == "collision":
        return f"COLLISION with {info.get('collided_with')}"
    if ended_by == "landed":
        return "LANDED before the goal (the pipeline or supervisor commanded a landing)"
    if ended_by == "time":
        return f"TIMEOUT at {info.get('time_s', 0.0):.1f} s, progress {info.get('progress', 0.0):.2f}"
    if ended_by == "unreachable":
        return f"GOAL OUT OF REACH at {info.get('time_s', 0.0):.1f} s, progress {info.get('progress', 0.0):.2f}"
    if ended_by == "stalled":
        return f"STALLED at {info.get('time_s', 0.0):.1f} s, progress {info.get('progress', 0.0):.2f}"
    return ended_by.upper()


class _Flight:
    """Bookkeeping of one episode: commands, path, frames, the video."""

    def __init__(self, title: str, video: VideoWriter | None) -> None:
        self.title = title
        self.video = video
        self.speeds: list[float] = []
        self.yaw_rates: list[float] = []
        self.path_m = 0.0
        self.frames = 0
        self.last_image: np.ndarray | None = None

    def record(self, command: Command, info: dict[str, Any], frame: Any, moved_m: float) -> None:
        self.speeds.append(command.speed_mps)
        self.yaw_rates.append(abs(command.yaw_rate_dps))
        self.path_m += moved_m
        if self.video is not None and frame is not None:
            self.last_image = _overlay(frame.image, [
                f"{self.title}  t={info['time_s']:.1f}s",
                f"{command.label.value} f{command.forward_mps:+.1f} l{command.lateral_mps:+.1f} "
                f"y{command.yaw_rate_dps:+.0f}",
                f"clear {info['clearance_m']:.2f} m  prog {info['progress']:.2f}"
                + ("  COLLISION" if info["collided"] else ""),
            ])
            self.video.write(self.last_image)

    def end_card(self, cause: str, fps: float) -> None:
        """One second of the last frame with the cause written large."""
        if self.video is None or self.last_image is None:
            return
        card = _overlay(self.last_image // 2, ["", "", "", cause], scale=0.45)
        for _ in range(max(1, int(round(fps)))):
            self.video.write(card)


class _EarlyEnd:
    """When a flight first stalls and when its goal becomes unreachable (see :class:`EpisodeResult`).

    ``stall_s``: end the episode when it stalls for that long (None: only record when it would
    have, with the window :data:`STALL_WINDOW_S`); ``end_unreachable``: end it once the goal is
    out of reach.
    """

    def __init__(self, env: Any, stall_s: float | None, end_unreachable: bool = False) -> None:
        self.course_m = float(env.spec.course_length_m)
        self.max_speed_mps = float(env.settings.max_speed_mps)
        self.max_time_s = float(env.settings.max_time_s)
        self.stall_s = stall_s
        self.end_unreachable = bool(end_unreachable)
        self.window_s = STALL_WINDOW_S if stall_s is None else float(stall_s)
        self.best_m, self.best_t = 0.0, 0.0
        self.stalled_at_s: float | None = None
        self.unreachable_at_s: float | None = None

    def update(self, info: dict[str, Any]) -> str | None:
        """Take one step's info; why the episode is to end now (``"stalled"``, ``"unreachable"``) or None."""
        t = float(info["time_s"])
        done_m = float(info["progress"]) * self.course_m
        if done_m >= self.best_m + STALL_PROGRESS_M:
            self.best_m, self.best_t = done_m, t
        if self.stalled_at_s is None and t - self.best_t >= self.window_s - 1e-9:
            self.stalled_at_s = t
        if self.unreachable_at_s is None and self.course_m - done_m > self.max_speed_mps * (self.max_time_s - t) + 1e-9:
            self.unreachable_at_s = t
        if self.stall_s is not None and self.stalled_at_s is not None:
            return "stalled"
        return "unreachable" if self.end_unreachable and self.unreachable_at_s is not None else None


def _fly(env: Any, obs: Any, pipeline: Any, flight: _Flight, early: _EarlyEnd) -> dict[str, Any]:
    """The loop: feed each newly delivered frame, step the drone, until the episode ends."""
    from flowavoid.sim.env import telemetry_position
    from flowavoid.sim.navigation import DeadReckoning, bearing_deg

    goal = telemetry_position(env.spec.goal_m)[:2]
    nav = DeadReckoning()
    command = Command.hover("no decision yet")
    last_index: int | None = None
    while True:
        tel = obs.telemetry
        position = nav.update(tel)
        frame = obs.frame
        if frame is not None and frame.index != last_index:
            last_index = frame.index
            flight.frames += 1
            bearing = bearing_deg(position, tel.yaw_deg, goal) if math.isfinite(tel.yaw_deg) else None
            out = pipeline.process(frame, tel, rotation=obs.info.get("rotation_since_previous"),
                                   goal_bearing_deg=bearing)
            command = _command_of(out)
        before = np.asarray(env.state.position_m, np.float64)[:2].copy()
        result = env.step(command)
        obs = result.observation
        moved = float(np.linalg.norm(np.asarray(env.state.position_m, np.float64)[:2] - before))
        flight.record(command, result.info, obs.frame, moved)
        if result.terminated or result.truncated:
            early.update(result.info)
            return result.info
        why = early.update(result.info)
        if why is not None:
            return {**result.info, "early_end": why}


def run_episode(scenario: str, seed: int, pipeline: Any, *, planner_name: str = "default",
                max_time_s: float = 60.0, video_path: str | Path | None = None,
                env_settings: dict[str, Any] | None = None, video: VideoWriter | None = None,
                difficulty: int = 2, sensors: str | None = None,
                failure_video_dir: str | Path | None = None, stall_s: float | None = None,
                end_unreachable: bool = False) -> EpisodeResult:
    """Fly one episode of ``scenario`` with ``seed`` under ``pipeline``.

    Parameters
    ----------
    scenario, seed, difficulty:
        Which world (difficulty level 1 easy, 2 default, 3 hard).
    pipeline:
        A :class:`~flowavoid.pipeline.FlightPipeline` (see the module notes).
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
    sensors:
        Sensor profile (``ideal``, ``tello``); default: ``env_settings["sensors"]`` or ideal.
    failure_video_dir:
        Write the episode, annotated and ending on a card with the cause, as
        ``<dir>/<scenario>_d<difficulty>_s<seed>_<planner>_<sensors>.mp4`` if it fails.
    stall_s:
        End the episode (``ended_by = "stalled"``, a failure) once its progress has not grown
        by :data:`STALL_PROGRESS_M` for this long; None (default): fly to the time limit, only
        recording when the rule would have ended it (a change of the protocol, so off unless asked).
    end_unreachable:
        End the episode (``ended_by = "unreachable"``, a failure) once the course left exceeds
        the top speed times the time left: success is then impossible, but a later collision
        would no longer be counted (a change of the protocol, off unless asked).
    """
    from flowavoid.sim.difficulty import world_difficulty
    from flowavoid.sim.env import SimEnv

    check_pipeline(pipeline)
    settings = _episode_settings(scenario, max_time_s, env_settings, sensors=sensors, difficulty=difficulty)
    sensors = str(settings.get("sensors", "ideal"))
    spec = EpisodeSpec(scenario, int(seed), planner_name, int(difficulty), sensors, stall_s=stall_s,
                       end_unreachable=end_unreachable)
    wall0 = time.perf_counter()
    with SimEnv(settings) as env:
        obs = env.reset(seed=seed)
        fps = float(env.settings.fps)
        own_video, failure_path = (None, None) if video is not None else _open_own_video(
            env, fps, spec, video_path=video_path, failure_video_dir=failure_video_dir)
        flight = _Flight(f"{scenario} d{difficulty} s{seed} {planner_name} {sensors}",
                         own_video if own_video is not None else video)
        try:
            if callable(getattr(pipeline, "bind", None)):
                pipeline.bind(env)  # privileged pilots: their explicit door to the truth
            pipeline.reset()
            early = _EarlyEnd(env, stall_s, end_unreachable)
            info = _fly(env, obs, pipeline, flight, early)
            ended_by = _ended_by(info)
            if failure_path is not None and ended_by != "goal":
                flight.end_card(_cause(info, ended_by), fps)
        finally:
            if own_video is not None:
                own_video.close()
        world = world_difficulty(env.spec)
        course = env.spec.course_length_m
    return _finish_episode(spec, info, flight, ended_by, wall0=wall0, course_m=course, world=world,
                           failure_path=failure_path, early=early)


def _episode_settings(scenario: str, max_time_s: float, env_settings: dict[str, Any] | None, *,
                      sensors: str | None, difficulty: int) -> dict[str, Any]:
    """The :class:`~flowavoid.sim.env.SimEnv` settings of one episode (no flow truth unless asked for)."""
    settings: dict[str, Any] = {"flow_truth": False, **(env_settings or {}), "scenario": scenario,
                                "max_time_s": max_time_s}
    if sensors is not None:
        settings["sensors"] = sensors
    scenario_settings = {**settings.get("scenario_settings", {}), "difficulty": int(difficulty)}
    settings["scenario_settings"] = scenario_settings
    return settings


def _open_own_video(env: Any, fps: float, spec: EpisodeSpec, *, video_path: str | Path | None,
                    failure_video_dir: str | Path | None) -> tuple[VideoWriter | None, Path | None]:
    """``(the video the episode opens itself or None, its path if it is kept only on failure)``."""
    if video_path is not None:
        return VideoWriter(video_path, fps, (env.camera.width, env.camera.height)), None
    if failure_video_dir is not None:
        failure_path = Path(failure_video_dir) / f"{spec.label()}.mp4"
        return VideoWriter(failure_path, fps, (env.camera.width, env.camera.height)), failure_path
    return None, None


def _finish_episode(spec: EpisodeSpec, info: dict[str, Any], flight: _Flight, ended_by: str, *, wall0: float,
                    course_m: float, world: Any, failure_path: Path | None, early: _EarlyEnd) -> EpisodeResult:
    """The :class:`EpisodeResult` of a flown episode (``wall0``: its start, ``time.perf_counter()``).

    A successful episode's failure video (``failure_path``) is deleted first.
    """
    success = ended_by == "goal"
    if failure_path is not None and success:
        failure_path.unlink(missing_ok=True)
        failure_path = None
    return EpisodeResult(
        scenario=spec.scenario, seed=spec.seed, planner=spec.planner, collided=bool(info["collided"]),
        collided_with=info["collided_with"], goal_reached=bool(info["goal_reached"]), success=success,
        min_clearance_m=max(float(info["min_clearance_m"]), 0.0), progress=float(info["progress"]),
        time_s=float(info["time_s"]), steps=len(flight.speeds), mean_command_mps=float(np.mean(flight.speeds)),
        max_command_mps=float(np.max(flight.speeds)), mean_yaw_rate_dps=float(np.mean(flight.yaw_rates)),
        ended_by=ended_by, wall_s=time.perf_counter() - wall0, difficulty=spec.difficulty, sensors=spec.sensors,
        path_length_m=flight.path_m, course_length_m=course_m,
        path_optimality=(course_m / flight.path_m) if success and flight.path_m > 0 else None,
        frames_delivered=flight.frames, frames_dropped=int(info.get("frames_dropped", 0)), world=world,
        failure_video=None if failure_path is None else str(failure_path),
        stalled_at_s=early.stalled_at_s, unreachable_at_s=early.unreachable_at_s,
    )


def _ended_by(info: dict[str, Any]) -> str:
    if info["collided"]:
        return "collision"
    if info["goal_reached"]:
        return "goal"
    if info.get("early_end"):
        return str(info["early_end"])
    return "landed" if info.get("landed") else "time"


def summarize(results: Iterable[EpisodeResult]) -> dict[str, dict[str, Any]]:
    """Per planner: ``success_rate``, ``episodes``, ``collision_rate``, ``mean_progress``,
    ``mean_min_clearance_m``, ``mean_time_s`` (episodes that could not be flown count as
    failures and are counted in ``errors``)."""
    by: dict[str, list[EpisodeResult]] = {}
    for r in results:
        by.setdefault(r.planner, []).append(r)
    out: dict[str, dict[str, Any]] = {}
    for planner, rows in by.items():
        n = len(rows)
        flown = [r for r in rows if r.ended_by != "error"]
        out[planner] = {
            "success_rate": round(sum(r.success for r in rows) / n, 4),
            "episodes": n,
            "collision_rate": round(sum(r.collided for r in rows) / n, 4),
            "mean_progress": _mean([r.progress for r in flown], 4),
            "mean_min_clearance_m": _mean([r.min_clearance_m for r in flown], 4),
            "mean_time_s": _mean([r.time_s for r in flown], 3),
            "errors": n - len(flown),
        }
    return out


def _mean(values: Sequence[float], digits: int) -> float | None:
    """Rounded mean, None without values (plain JSON)."""
    return round(float(np.mean(values)), digits) if len(values) else None


def benchmark_scenarios() -> list[str]:
    """Names of the scenarios meant for closed-loop statistics (category ``"benchmark"``)."""
    from flowavoid.sim.scenarios import SCENARIOS

    return [name for name, cls in SCENARIOS.items() if getattr(cls, "category", "") == "benchmark"]
