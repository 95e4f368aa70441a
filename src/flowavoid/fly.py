"""The flight loop: vehicle -> pipeline -> planner -> safety supervisor -> vehicle.

::

    vehicle = VEHICLES.create("dryrun", source=open_source("demo"))     # arm=True moves motors
    pipeline = Pipeline.from_preset("default")
    supervisor = SafetySupervisor(pipeline.config.supervisor.params)
    summary = fly(vehicle, pipeline, supervisor, record_dir="flight1", max_time_s=60)

:func:`fly` builds a :class:`FlightLoop`, which runs the flight as small named steps
(``perceive``, ``supervise``, ``send``, ``account``, ``record``, ``publish``, ``end_reason``,
``pace``).  Each iteration takes the newest observation.  A *new* frame goes through
:meth:`~flowavoid.pipeline.Pipeline.process` and the planner's command through
:meth:`~flowavoid.avoidance.supervisor.SafetySupervisor.update`; without a new frame the
supervisor decides alone (it holds the last command while the video is fresh, then hovers, then
lands).  The frame age handed to the supervisor is measured at the moment of sending, pipeline
time included, so no motion command leaves more than ``max_frame_age_s`` after the last good
frame.  After each step the loop calls ``vehicle.needs_keepalive()`` / ``keepalive()``.

The loop ends when the vehicle reports ``terminated`` (landed), when it reports ``truncated``
after a LAND was sent (the episode is over), after a LAND that does not complete within
``land_timeout_s``, or on an error; ``max_time_s``, ``truncated`` (with ``land_on_truncated``) and
the emergency stop make it land first.  The vehicle is closed in a
``finally`` (which lands a real drone).  While the loop runs, SIGINT / SIGTERM trigger the
emergency stop (a second Ctrl-C raises KeyboardInterrupt; the vehicle still lands on close).

Recording (``record_dir``): ``raw.mp4`` (the camera frames at their own size, to replay with
``flowavoid run DIR/raw.mp4``), ``events.jsonl`` (one line per iteration: the pipeline's
``FrameResult.to_event()`` when a frame was processed, plus ``supervisor``, ``telemetry``,
``sent``), ``commands.jsonl`` (one line per command sent), ``flight.json`` (what flew, with
which settings) and ``summary.json``.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from flowavoid.avoidance.supervisor import (
    EmergencyStop,
    Intervention,
    SafetySupervisor,
    SupervisedCommand,
    SupervisorState,
    estop_signal_handlers,
)
from flowavoid.errors import ConfigError, VehicleError, VehicleTimeoutError
from flowavoid.types import Command, CommandLabel, Frame, Telemetry
from flowavoid.vehicles.base import Observation, StepResult, Vehicle

log = logging.getLogger(__name__)

__all__ = ["GS_LAYERS", "FlightLoop", "FlightOptions", "FlightStep", "FlightSummary", "GoalBearing", "fly",
           "goal_bearing_toward", "watch_keyboard"]

#: What the ground station's annotated view draws.
GS_LAYERS = ("sparse", "detections", "tracks", "threats", "foe", "command")
#: The ground station's picture is drawn on the source frame, at most this wide (legible text
#: without paying for a full-size JPEG every step).
GS_MAX_WIDTH_PX = 640
DEFAULT_CONTROL_RATE_HZ = 30.0
DEFAULT_LAND_TIMEOUT_S = 15.0


@dataclass(frozen=True, eq=False)
class FlightStep:
    """One iteration of the loop, as handed to ``on_step``.

    ``t_s`` is seconds since ``reset`` returned (loop clock); ``frame_age_s`` the newest frame's
    age when the command was sent; ``result`` the pipeline's FrameResult when a new frame was
    processed (None otherwise); ``step`` what ``vehicle.step`` returned.
    """

    index: int
    t_s: float
    new_frame: bool
    frame: Frame | None
    frame_age_s: float
    result: Any
    supervised: SupervisedCommand
    step: StepResult
    keepalive: bool


@dataclass
class FlightSummary:
    """What happened during one flight (also written to ``summary.json``)."""

    vehicle: str = ""
    armed: bool = False
    steps: int = 0
    frames_processed: int = 0
    commands: dict[str, int] = field(default_factory=dict)
    interventions: dict[str, int] = field(default_factory=dict)
    keepalives: int = 0
    #: Motion commands sent with a frame older than the supervisor's max_frame_age_s (0 by design).
    motion_commands_on_stale_video: int = 0
    max_frame_age_at_motion_s: float = 0.0
    end_reason: str = ""
    estop: dict[str, Any] | None = None
    #: The scalar entries of the last step's ``info`` (the simulator's ``collided``, ``progress``,
    #: ``min_clearance_m``; the Tello's ``sent``...).
    vehicle_info: dict[str, Any] = field(default_factory=dict)
    duration_s: float = 0.0
    error: str | None = None
    outputs: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {k: (round(v, 4) if isinstance(v, float) and math.isfinite(v) else v) for k, v in self.__dict__.items()}


class CommandedView:
    """A FrameResult as the annotator sees it, with the command actually sent."""

    def __init__(self, result: Any, command: Command) -> None:
        self._result = result
        self.command = command

    def __getattr__(self, name: str) -> Any:
        return getattr(self._result, name)


class _Recorder:
    """raw.mp4, events.jsonl and commands.jsonl in one folder (each written as the flight goes)."""

    def __init__(self, folder: Path, stack: ExitStack, fps: float) -> None:
        from flowavoid.io.events import EventsWriter

        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.fps = fps
        self.events = stack.enter_context(EventsWriter(folder / "events.jsonl"))
        self.commands = stack.enter_context(EventsWriter(folder / "commands.jsonl"))
        self._stack = stack
        self._video: Any = None
        self._size: tuple[int, int] | None = None
        self.frames_written = 0

    @property
    def outputs(self) -> dict[str, str]:
        names = ["events.jsonl", "commands.jsonl", "flight.json", "summary.json"]
        if self.frames_written:
            names.insert(0, "raw.mp4")
        return {name.split(".")[0]: str(self.folder / name) for name in names}

    def frame(self, frame: Frame) -> None:
        image = frame.image
        if self._video is None:
            from flowavoid.io.video import VideoWriter

            self._video = self._stack.enter_context(VideoWriter(self.folder / "raw.mp4", fps=self.fps))
            self._size = (frame.width, frame.height)
        elif (frame.width, frame.height) != self._size:
            import cv2

            log.warning("flight recording: frame size changed from %s to %s; resizing to the first",
                        self._size, (frame.width, frame.height))
            image = cv2.resize(image, self._size, interpolation=cv2.INTER_AREA)
        self._video.write(image, timestamp_s=frame.timestamp_s)  # the flight's own time base
        self.frames_written += 1

    def write_json(self, name: str, data: dict[str, Any]) -> None:
        from flowavoid.io.events import to_jsonable
        from flowavoid.io.paths import atomic_write_text

        # Atomic (readers never see half a file) and never through a symlink or a special file.
        atomic_write_text(self.folder / name, json.dumps(to_jsonable(data), indent=2) + "\n")


def _describe(obj: Any) -> Any:
    settings = getattr(obj, "settings", None)
    return settings.model_dump(mode="json") if hasattr(settings, "model_dump") else None


def _scalars(info: dict[str, Any]) -> dict[str, Any]:
    """The JSON-friendly scalar entries of a step's info (numbers, bools, short strings, small tuples)."""
    out: dict[str, Any] = {}
    for key, value in info.items():
        if isinstance(value, np.generic):
            value = value.item()
        if value is None or isinstance(value, (bool, int, str)):
            out[str(key)] = value
        elif isinstance(value, float):
            out[str(key)] = value if math.isfinite(value) else None
        elif isinstance(value, (tuple, list)) and len(value) <= 8 and all(
                isinstance(v, (int, float, np.number)) for v in value):
            out[str(key)] = [float(v) for v in value]
    return out


def _describe_config(pipeline: Any) -> Any:
    config = getattr(pipeline, "config", None)
    return config.model_dump(mode="json") if hasattr(config, "model_dump") else None


def _is_new(frame: Frame | None, last: Frame | None) -> bool:
    if frame is None:
        return False
    if last is None:
        return True
    if frame is last:
        return False
    return frame.index != last.index or frame.timestamp_s != last.timestamp_s


@dataclass(frozen=True)
class FlightOptions:
    """How :class:`FlightLoop` flies (the keyword parameters of :func:`fly`, documented there)."""

    record_dir: str | Path | None = None
    groundstation: Any = None
    max_time_s: float | None = None
    goal_bearing_deg: float | Callable[[Telemetry], float | None] | None = None
    control_rate_hz: float | None = DEFAULT_CONTROL_RATE_HZ
    land_on_truncated: bool = True
    land_timeout_s: float = DEFAULT_LAND_TIMEOUT_S
    seed: int | None = None
    record_fps: float = 30.0
    handle_signals: bool = True
    clock: Callable[[], float] = time.monotonic
    on_step: Callable[[FlightStep], None] | None = None

    def check(self) -> FlightOptions:
        if self.max_time_s is not None and not (self.max_time_s > 0 and math.isfinite(self.max_time_s)):
            raise ConfigError(f"fly: expected a finite max_time_s > 0 or None, got {self.max_time_s!r}", key="max_time_s")
        if self.control_rate_hz is not None and not (self.control_rate_hz > 0 and math.isfinite(self.control_rate_hz)):
            raise ConfigError(f"fly: expected control_rate_hz > 0 or None, got {self.control_rate_hz!r}",
                              key="control_rate_hz")
        if not (self.land_timeout_s > 0 and math.isfinite(self.land_timeout_s)):
            raise ConfigError(f"fly: expected land_timeout_s > 0, got {self.land_timeout_s!r}", key="land_timeout_s")
        return self


@dataclass
class _Perception:
    """What one iteration took from the newest observation."""

    frame: Frame | None
    new: bool
    result: Any = None
    command: Command | None = None
    ego: Any = None
    detector_state: str | None = None


class FlightLoop:
    """The flight loop as small named steps (module docstring); :func:`fly` builds and runs one.

    One iteration: :meth:`perceive` (a new frame through the pipeline), :meth:`supervise` (the
    supervisor's decision on the planner's command), :meth:`send` (``vehicle.step`` and the
    keep-alive), :meth:`account` (summary counters), :meth:`record` (the flight folder),
    :meth:`publish` (the ground station), then :meth:`end_reason` decides whether the flight is
    over and :meth:`pace` waits out the control period.  :attr:`summary` is complete after
    :meth:`run`, whichever way it ended.
    """

    def __init__(self, vehicle: Vehicle, pipeline: Any, supervisor: SafetySupervisor,
                 options: FlightOptions | None = None, *, estop: EmergencyStop | None = None) -> None:
        if not isinstance(vehicle, Vehicle):
            raise TypeError(f"fly: expected a Vehicle, got {type(vehicle).__name__}")
        if not isinstance(supervisor, SafetySupervisor):
            raise TypeError(f"fly: expected a SafetySupervisor, got {type(supervisor).__name__}")
        from flowavoid.pipeline import FlightPipeline

        if not isinstance(pipeline, FlightPipeline):
            raise TypeError(f"fly: expected a pipeline with reset() and process(frame, telemetry, *, rotation, "
                            f"goal_bearing_deg) (flowavoid.pipeline.FlightPipeline), got {type(pipeline).__name__}")
        self.options = (options or FlightOptions()).check()
        self.vehicle, self.pipeline, self.supervisor = vehicle, pipeline, supervisor
        if estop is not None:
            supervisor.estop = estop
        self.estop = supervisor.estop
        self.gs = self.options.groundstation
        if self.gs is not None:
            self.gs.bind_estop(self.estop)
        self.armed = bool(getattr(vehicle, "armed", False) or getattr(getattr(vehicle, "settings", None), "arm", False))
        self.name = getattr(vehicle, "registry_name", "") or type(vehicle).__name__
        self.summary = FlightSummary(vehicle=self.name, armed=self.armed)
        self.commands: Counter[str] = Counter()
        self.interventions: Counter[str] = Counter()
        self.clock = self.options.clock
        self.status = "starting"
        self.recorder: _Recorder | None = None
        self.annotator: Any = None
        self._last_gs_state: dict[str, Any] = {}
        self._last_frame: Frame | None = None
        self._prev_frame: Frame | None = None  # the source frame the newest result refers to
        self._last_result: Any = None
        self._landing_since: float | None = None
        self._land_request: str | None = None
        self._flight_start = math.nan
        self._reset_done = False

    # ------------------------------------------------------------------ the whole flight
    def run(self) -> FlightSummary:
        """Reset, iterate until the flight ends, close the vehicle and write the summary."""
        pending: VehicleTimeoutError | None = None
        started = self.clock()
        with ExitStack() as stack:
            self._open_outputs(stack)
            if self.options.handle_signals:
                stack.enter_context(estop_signal_handlers(self.estop))
            failed = True
            try:
                self._iterate(self._start())
                failed = False
            except VehicleTimeoutError as exc:
                pending = exc
                failed = False
                self._on_timeout(exc)
            except BaseException as exc:
                self.summary.error = f"{type(exc).__name__}: {exc}"
                self.summary.end_reason = self.summary.end_reason or f"error: {type(exc).__name__}"
                raise
            finally:
                self._finish(started, raise_close_error=not failed and pending is None)
        if pending is not None:
            raise self._timeout_error(pending) from pending
        log.info("fly: ended (%s) after %d steps", self.summary.end_reason, self.summary.steps)
        return self.summary

    def _open_outputs(self, stack: ExitStack) -> None:
        if self.gs is not None:
            from flowavoid.viz import Annotator

            self.annotator = Annotator(layers=GS_LAYERS)
        if self.options.record_dir is None:
            return
        self.recorder = _Recorder(Path(self.options.record_dir).expanduser(), stack, self.options.record_fps)
        self.summary.outputs = self.recorder.outputs
        self.recorder.write_json("flight.json", {
            "vehicle": self.name, "vehicle_class": type(self.vehicle).__name__, "armed": self.armed,
            "vehicle_settings": _describe(self.vehicle), "supervisor": _describe(self.supervisor),
            "pipeline": _describe_config(self.pipeline), "started_unix_s": time.time(),
            "max_time_s": self.options.max_time_s, "control_rate_hz": self.options.control_rate_hz,
        })

    def _start(self) -> tuple[Observation, float]:
        from flowavoid.warmup import warm_up

        warm_up(self.pipeline)  # lazy imports and first allocations before the first frame, not at step 1
        self.pipeline.reset()
        self.supervisor.reset(armed=self.armed)
        goal_reset = getattr(self.options.goal_bearing_deg, "reset", None)
        if callable(goal_reset):
            goal_reset()
        log.info("fly: resetting %s (%s)", self.name, "ARMED" if self.armed else "dry run: motors off")
        obs = self.vehicle.reset(seed=self.options.seed)
        self._flight_start = self.clock()  # flight time counts from the end of the take-off
        self._reset_done = True
        self.status = "flying"
        return obs, self._flight_start

    def _iterate(self, first: tuple[Observation, float]) -> None:
        obs, obs_at = first
        period_s = None if self.options.control_rate_hz is None else 1.0 / self.options.control_rate_hz
        i = 0
        while True:
            iter_start = self.clock()
            t_s = iter_start - self._flight_start
            max_time = self.options.max_time_s
            if max_time is not None and t_s >= max_time and self._land_request is None:
                self._land_request = f"flight time limit {max_time:g} s reached"
            seen = self.perceive(obs)
            supervised, sent_age = self.supervise(seen, obs, obs_at)
            step, keepalive = self.send(supervised.command)
            obs, obs_at = step.observation, self.clock()
            self.account(supervised, sent_age)
            self.record(i, t_s, seen, sent_age, supervised, step, keepalive)
            self.publish(i, t_s, seen, sent_age, supervised, step)
            if self.options.on_step is not None:
                self.options.on_step(FlightStep(i, t_s, seen.new, seen.frame, sent_age, seen.result, supervised,
                                                step, keepalive))
            i += 1
            reason = self.end_reason(step, supervised.command)
            if reason is not None:
                self.summary.end_reason = reason
                return
            self.pace(iter_start, period_s)

    # ------------------------------------------------------------------ one iteration
    def perceive(self, obs: Observation) -> _Perception:
        """Run the pipeline on the observation's frame when it is new."""
        frame = obs.frame
        seen = _Perception(frame, _is_new(frame, self._last_frame))
        observe = getattr(self.options.goal_bearing_deg, "observe", None)
        if callable(observe):  # dead reckoning takes every telemetry report, not only those with a frame
            observe(obs.telemetry)
        if seen.new and frame is not None:
            self._prev_frame, self._last_frame = self._last_frame, frame
            if self.recorder is not None:
                self.recorder.frame(frame)
            goal_fn = self.options.goal_bearing_deg
            goal = goal_fn(obs.telemetry) if callable(goal_fn) else goal_fn
            # A gyro's rotation since the previous frame, where the vehicle reports one (the
            # simulator does; it lets ego-motion derotate before fitting translation).
            rotation = obs.info.get("rotation_since_previous") if isinstance(obs.info, dict) else None
            result = self.pipeline.process(frame, obs.telemetry, goal_bearing_deg=goal, rotation=rotation)
            if result is not None:
                self.summary.frames_processed += 1
                self._last_result = result
                seen.result, seen.command, seen.ego = result, result.command, result.ego
                seen.detector_state = (getattr(result, "debug", None) or {}).get("state")
        if self._land_request is not None:
            seen.command = Command.land(self._land_request)
        return seen

    def supervise(self, seen: _Perception, obs: Observation, obs_at: float) -> tuple[SupervisedCommand, float]:
        """The supervisor's decision, and the frame's age at the moment of sending."""
        now = self.clock()
        frame_age = obs.frame_age_s + max(0.0, now - obs_at)
        link_warning = obs.info.get("link_warning") if isinstance(obs.info, dict) else None
        supervised = self.supervisor.update(seen.command, now_s=now, frame_age_s=frame_age, telemetry=obs.telemetry,
                                            ego=seen.ego, detector_state=seen.detector_state,
                                            link_warning=link_warning)
        sent_age = obs.frame_age_s + max(0.0, self.clock() - obs_at)
        return _fresh_at_sending(supervised, sent_age, self.supervisor.settings.max_frame_age_s), sent_age

    def send(self, command: Command) -> tuple[StepResult, bool]:
        """``vehicle.step(command)`` and the keep-alive when one is due."""
        step = self.vehicle.step(command)
        self.summary.vehicle_info = _scalars(step.info)
        if self.vehicle.needs_keepalive():
            self.vehicle.keepalive()
            self.summary.keepalives += 1
            return step, True
        return step, False

    def account(self, supervised: SupervisedCommand, sent_age: float) -> None:
        """Count the command, the interventions and any motion on stale video."""
        command = supervised.command
        self.summary.steps += 1
        self.commands[command.label.value] += 1
        for iv in supervised.interventions:
            self.interventions[iv.rule] += 1
        if command.is_motion:
            self.summary.max_frame_age_at_motion_s = max(self.summary.max_frame_age_at_motion_s, sent_age)
            max_age = self.supervisor.settings.max_frame_age_s
            if sent_age > max_age:
                self.summary.motion_commands_on_stale_video += 1
                log.error("fly: motion command sent on a %.3f s old frame (limit %.3f s)", sent_age, max_age)
        if command.label in (CommandLabel.LAND, CommandLabel.STOP):
            if self._landing_since is None:
                self._landing_since = self.clock()
                log.warning("fly: landing (%s)", command.reason)
            self.status = "landing"

    def record(self, i: int, t_s: float, seen: _Perception, sent_age: float, supervised: SupervisedCommand,
               step: StepResult, keepalive: bool) -> None:
        """One line in events.jsonl and one in commands.jsonl."""
        if self.recorder is None:
            return
        frame, command, obs = seen.frame, supervised.command, step.observation
        event = seen.result.to_event() if seen.result is not None else {
            "frame": None if frame is None else frame.index,
            "timestamp_s": None if frame is None else round(frame.timestamp_s, 6)}
        event.update({"step": i, "t_s": round(t_s, 4), "new_frame": seen.new, "frame_age_s": sent_age,
                      "supervisor": supervised.to_json(), "telemetry": obs.telemetry.to_json(),
                      "sent": command.to_json(), "keepalive": keepalive})
        self.recorder.events.write(event)
        self.recorder.commands.write({
            "step": i, "t_s": round(t_s, 4), "frame": None if frame is None else frame.index,
            "new_frame": seen.new, "frame_age_s": sent_age, "sent": command.to_json(),
            "planner": None if supervised.original is None else supervised.original.to_json(),
            "state": supervised.state.value, "rules": list(supervised.rules), "vehicle": self.summary.vehicle_info,
            "terminated": step.terminated, "truncated": step.truncated})

    def publish(self, i: int, t_s: float, seen: _Perception, sent_age: float, supervised: SupervisedCommand,
                step: StepResult) -> None:
        """Hand the annotated picture (new frames only) and the state to the ground station."""
        if self.gs is None:
            return
        image = None
        if seen.new and seen.frame is not None:
            if seen.result is not None and self.annotator is not None:
                from flowavoid.viz.output import output_image

                source = self._prev_frame
                width = None if source is None or source.width <= GS_MAX_WIDTH_PX else GS_MAX_WIDTH_PX
                image = self.annotator.annotate(output_image(source, seen.result, width),
                                                CommandedView(seen.result, supervised.command))
            else:
                image = seen.frame.image
        self._last_gs_state = _gs_state(self.summary, self.status, i, t_s, seen.frame, sent_age, supervised,
                                        self._last_result, step.observation.telemetry, self.estop, self.name,
                                        self.armed)
        self.gs.publish(image=image, state=self._last_gs_state)

    def end_reason(self, step: StepResult, command: Command) -> str | None:
        """Why the flight is over after this step, or None to go on."""
        if step.terminated:
            return f"vehicle terminated after {command.label.value}" + (f" ({command.reason})" if command.reason else "")
        if step.truncated and self._landing_since is not None:
            # The episode is over (a simulator past its time limit, a dry run whose video ran
            # out) and the landing was sent: nothing more will happen.
            return f"episode truncated while landing ({command.reason}); vehicle closed"
        if step.truncated and self._land_request is None:
            if self.options.land_on_truncated:
                self._land_request = "episode truncated by the vehicle"
            else:
                log.info("fly: the vehicle reported truncated; continuing under the supervisor")
        timeout = self.options.land_timeout_s
        if self._landing_since is not None and self.clock() - self._landing_since > timeout:
            return f"landing not confirmed within {timeout:g} s; closing the vehicle"
        return None

    def pace(self, iter_start: float, period_s: float | None) -> None:
        """Wait out the rest of the control period (at once on an e-stop)."""
        if period_s is None:
            return
        remaining = period_s - (self.clock() - iter_start)
        if remaining > 0 and not self.estop.triggered:
            self.estop.wait(remaining)

    # ------------------------------------------------------------------ how it ends
    def _on_timeout(self, exc: VehicleTimeoutError) -> None:
        self.summary.error = f"{type(exc).__name__}: {exc}"
        if not self._reset_done:
            self.summary.end_reason = "the vehicle did not answer while connecting"
            log.error("fly: %s", exc)
            return
        self.summary.end_reason = "vehicle link timed out"
        log.error("fly: %s; sending LAND and closing", exc)
        try:
            self.vehicle.step(Command.land("vehicle link timed out"))
        except VehicleError as land_exc:
            log.error("fly: the LAND after the timeout failed too: %s", land_exc)

    def _timeout_error(self, exc: VehicleTimeoutError) -> VehicleTimeoutError:
        if not self._reset_done:
            return VehicleTimeoutError(f"no flight: {exc}")
        return VehicleTimeoutError(
            f"flight aborted: {exc}. LAND was sent (if the link still worked) and the vehicle was closed; "
            f"a Tello lands by itself after 15 s without commands, a MAVLink autopilot follows its own failsafe")

    def _finish(self, started: float, *, raise_close_error: bool) -> None:
        close_error: VehicleError | None = None
        try:
            self.vehicle.close()
        except VehicleError as exc:
            close_error = exc
            log.error("fly: closing the vehicle failed: %s", exc)
        self.status = "ended"
        s = self.summary
        s.duration_s = self.clock() - started
        s.commands = dict(self.commands)
        s.interventions = dict(self.interventions)
        s.estop = self.estop.to_json() if self.estop.triggered else None
        if self.recorder is not None:
            s.outputs = self.recorder.outputs
            self.recorder.write_json("summary.json", s.to_json())
        if self.gs is not None:
            final = dict(self._last_gs_state)
            final["flight"] = {**final.get("flight", {}), "status": self.status, "end_reason": s.end_reason,
                               "error": s.error, "vehicle": self.name, "armed": self.armed}
            self.gs.publish(state=final)
        if close_error is not None and raise_close_error:
            raise close_error


def _fresh_at_sending(supervised: SupervisedCommand, sent_age_s: float, max_age_s: float) -> SupervisedCommand:
    """``supervised``, or a hover when its motion would go out on a frame past the age limit.

    The supervisor judged the frame's age when it decided; a loop slowed between that moment
    and the send (a loaded machine, a long supervisor step) can carry the frame over the limit.
    Motion never goes out on stale video, so the last check is made with the age at sending.
    """
    if not supervised.command.is_motion or sent_age_s <= max_age_s:
        return supervised
    reason = f"video {sent_age_s:.2f} s old at sending > {max_age_s:.2f} s: hover"
    return SupervisedCommand(Command.hover(reason),
                             supervised.interventions + (Intervention("stale_video", reason, supervised.command),),
                             SupervisorState.HOVER, supervised.original)


def fly(vehicle: Vehicle, pipeline: Any, supervisor: SafetySupervisor, *, record_dir: str | Path | None = None,
        groundstation: Any = None, max_time_s: float | None = None, estop: EmergencyStop | None = None,
        goal_bearing_deg: float | Callable[[Telemetry], float | None] | None = None,
        control_rate_hz: float | None = DEFAULT_CONTROL_RATE_HZ, land_on_truncated: bool = True,
        land_timeout_s: float = DEFAULT_LAND_TIMEOUT_S, seed: int | None = None, record_fps: float = 30.0,
        handle_signals: bool = True, clock: Callable[[], float] = time.monotonic,
        on_step: Callable[[FlightStep], None] | None = None) -> FlightSummary:
    """Fly ``vehicle`` with ``pipeline`` under ``supervisor`` until it lands (module docstring).

    A thin front for :class:`FlightLoop`, which does the work in named steps.

    Parameters
    ----------
    vehicle:
        A fresh or reset :class:`~flowavoid.vehicles.base.Vehicle`; reset here, closed at the end.
        Motors move only if it was built with ``arm=True``.
    pipeline:
        A :class:`~flowavoid.pipeline.Pipeline` (reset here).
    supervisor:
        The :class:`~flowavoid.avoidance.supervisor.SafetySupervisor` (reset here).
    record_dir:
        Folder for the flight recording (created); None records nothing.
    groundstation:
        A started :class:`~flowavoid.groundstation.GroundStation` to push the annotated view and
        the state to (its e-stop button is bound to the supervisor's emergency stop).
    max_time_s:
        Land after this many seconds of flight (loop clock, counted from the end of ``reset``,
        so a take-off does not eat into it).
    estop:
        The emergency stop to obey; None uses ``supervisor.estop``.  Given, it replaces it.
    goal_bearing_deg:
        Where to head when the way is clear: degrees from the nose (positive right), or a
        function of the telemetry giving it (None: straight on).
    control_rate_hz:
        Iterations per second at most (the loop waits out the rest of each period, waking at
        once on an e-stop); None: as fast as the vehicle delivers.
    land_on_truncated:
        Land when a step reports ``truncated`` (a simulator's time limit; the dry run's source
        running out).  False keeps going, so the supervisor handles the lost video itself.
    land_timeout_s:
        Stop the loop (and close, which lands) when a landing has not finished after this long.
    seed:
        For ``vehicle.reset``.
    record_fps:
        Frame rate written into ``raw.mp4``.
    handle_signals:
        Install the SIGINT / SIGTERM e-stop handlers while flying (main thread only).
    clock:
        Monotonic seconds for the supervisor's timers and the flight time (injectable for tests).
    on_step:
        Called after every iteration with its :class:`FlightStep`.

    Returns
    -------
    FlightSummary

    Raises
    ------
    VehicleTimeoutError
        The vehicle's link timed out; a LAND was attempted and the vehicle closed first.  When
        the vehicle never answered while connecting, the message says so (nothing was flown).
    """
    options = FlightOptions(record_dir=record_dir, groundstation=groundstation, max_time_s=max_time_s,
                            goal_bearing_deg=goal_bearing_deg, control_rate_hz=control_rate_hz,
                            land_on_truncated=land_on_truncated, land_timeout_s=land_timeout_s, seed=seed,
                            record_fps=record_fps, handle_signals=handle_signals, clock=clock, on_step=on_step)
    return FlightLoop(vehicle, pipeline, supervisor, options, estop=estop).run()


def _gs_state(summary: FlightSummary, status: str, step: int, t_s: float, frame: Frame | None, frame_age_s: float,
              supervised: SupervisedCommand, result: Any, telemetry: Telemetry, estop: EmergencyStop, name: str,
              armed: bool) -> dict[str, Any]:
    from flowavoid.io.events import to_jsonable

    threats = [] if result is None else [t.to_json() for t in result.threats]
    looming = getattr(result, "looming", None)
    near_field = {"looming": None if looming is None else looming.to_json(),
                  "corridor_occupancy": None if result is None else getattr(result, "corridor_occupancy", None)}
    return to_jsonable({
        "flight": {"status": status, "vehicle": name, "armed": armed, "step": step, "t_s": round(t_s, 3),
                   "frames_processed": summary.frames_processed, "end_reason": summary.end_reason},
        "frame": {"index": None if frame is None else frame.index, "age_s": frame_age_s},
        "command": supervised.command.to_json(),
        "planner": None if supervised.original is None else supervised.original.to_json(),
        "supervisor": supervised.to_json(),
        "threats": threats,
        "near_field": near_field,
        "telemetry": telemetry.to_json(),
        "estop": estop.to_json(),
    })


class GoalBearing:
    """A ``goal_bearing_deg`` callable for ``fly``: the bearing of a point in the take-off frame.

    ``goal_m`` is ``(x, y)`` in ``Telemetry.position_m`` coordinates (x forward at take-off /
    north, y right / east).  Where the vehicle reports a position it is used as it is.  Where
    it does not (a Tello: body velocity in whole dm/s and yaw only), the position comes from
    dead reckoning of the reported velocity from the take-off point
    (:class:`~flowavoid.sim.navigation.DeadReckoning`), with the yaw of the first report as the
    take-off heading, as it would on the drone; it drifts with the velocity's quantisation and
    delay.  :class:`FlightLoop` calls :meth:`observe` with every telemetry report (not only
    with frames) and :meth:`reset` at take-off.

    Returns degrees from the nose, positive right, or None when neither a position nor a usable
    velocity and heading are reported (the planner then flies straight on).
    """

    def __init__(self, goal_m: tuple[float, float]) -> None:
        from flowavoid.sim.navigation import DeadReckoning

        gx, gy = (float(v) for v in goal_m)
        if not (math.isfinite(gx) and math.isfinite(gy)):
            raise ConfigError(f"goal_bearing_toward: expected a finite (x, y), got {goal_m!r}", key="goal_m")
        self.goal_m = (gx, gy)
        self.nav = DeadReckoning()
        self.reset()

    def reset(self) -> None:
        """Forget the flight so far: the next report is at the take-off point."""
        self.nav.reset()
        self._yaw0: float | None = None
        #: ``"position"`` (reported), ``"dead reckoning"`` or None (nothing usable yet).
        self.source: str | None = None

    def observe(self, telemetry: Telemetry) -> None:
        """Take one telemetry report (integrates the velocity when there is no position)."""
        from dataclasses import replace

        if telemetry.position_m is not None:
            self.nav.update(telemetry)
            self.source = "position"
            return
        usable = all(math.isfinite(v) for v in (telemetry.timestamp_s, telemetry.yaw_deg, telemetry.forward_mps,
                                                telemetry.lateral_mps))
        if not usable:
            return
        if self._yaw0 is None:
            self._yaw0 = float(telemetry.yaw_deg)
        self.nav.update(replace(telemetry, yaw_deg=float(telemetry.yaw_deg) - self._yaw0))
        self.source = "dead reckoning"

    def __call__(self, telemetry: Telemetry) -> float | None:
        from flowavoid.sim.navigation import bearing_deg

        self.observe(telemetry)
        if self.source is None or not math.isfinite(telemetry.yaw_deg):
            return None
        yaw = float(telemetry.yaw_deg) - (self._yaw0 if self.source == "dead reckoning" and self._yaw0 is not None
                                          else 0.0)
        x, y = (float(v) for v in self.nav.position_m)
        if math.hypot(self.goal_m[0] - x, self.goal_m[1] - y) < 1e-6:
            return None
        return bearing_deg((x, y), yaw, self.goal_m)


def goal_bearing_toward(goal_m: tuple[float, float]) -> GoalBearing:
    """A ``goal_bearing_deg`` callable for ``fly`` toward ``goal_m`` (see :class:`GoalBearing`)."""
    return GoalBearing(goal_m)


def watch_keyboard(estop: EmergencyStop, stream: IO[str] | None = None) -> threading.Thread:
    """Trigger ``estop`` when a line (Enter) is read from ``stream`` (stdin by default).

    Starts and returns a daemon thread; it ends at end of file or after triggering.
    """
    stream = sys.stdin if stream is None else stream

    def run() -> None:
        line = stream.readline()
        if line:
            estop.trigger("keyboard", "Enter pressed")
        else:
            log.debug("keyboard e-stop: input closed")

    thread = threading.Thread(target=run, name="flowavoid-keyboard-estop", daemon=True)
    thread.start()
    return thread
