"""The flight loop: vehicle -> pipeline -> planner -> safety supervisor -> vehicle.

::

    vehicle = VEHICLES.create("dryrun", source=open_source("demo"))     # arm=True moves motors
    pipeline = Pipeline.from_preset("default")
    supervisor = SafetySupervisor(pipeline.config.supervisor.params)
    summary = fly(vehicle, pipeline, supervisor, record_dir="flight1", max_time_s=60)

Each iteration takes the newest observation.  A *new* frame goes through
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

from flowavoid.avoidance.supervisor import EmergencyStop, SafetySupervisor, SupervisedCommand, estop_signal_handlers
from flowavoid.errors import ConfigError, VehicleError, VehicleTimeoutError
from flowavoid.types import Command, CommandLabel, Frame, Telemetry
from flowavoid.vehicles.base import Observation, StepResult, Vehicle

log = logging.getLogger(__name__)

__all__ = ["fly", "FlightSummary", "FlightStep", "watch_keyboard", "goal_bearing_toward", "GS_LAYERS"]

#: What the ground station's annotated view draws.
GS_LAYERS = ("sparse", "detections", "tracks", "threats", "foe", "command")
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
        self._video.write(image)
        self.frames_written += 1

    def write_json(self, name: str, data: dict[str, Any]) -> None:
        from flowavoid.io.events import to_jsonable

        path = self.folder / name
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(to_jsonable(data), indent=2) + "\n")
        tmp.replace(path)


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


def fly(vehicle: Vehicle, pipeline: Any, supervisor: SafetySupervisor, *, record_dir: str | Path | None = None,
        groundstation: Any = None, max_time_s: float | None = None, estop: EmergencyStop | None = None,
        goal_bearing_deg: float | Callable[[Telemetry], float | None] | None = None,
        control_rate_hz: float | None = DEFAULT_CONTROL_RATE_HZ, land_on_truncated: bool = True,
        land_timeout_s: float = DEFAULT_LAND_TIMEOUT_S, seed: int | None = None, record_fps: float = 30.0,
        handle_signals: bool = True, clock: Callable[[], float] = time.monotonic,
        on_step: Callable[[FlightStep], None] | None = None) -> FlightSummary:
    """Fly ``vehicle`` with ``pipeline`` under ``supervisor`` until it lands (module docstring).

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
        The vehicle's link timed out; a LAND was attempted and the vehicle closed first.
    """
    if not isinstance(vehicle, Vehicle):
        raise TypeError(f"fly: expected a Vehicle, got {type(vehicle).__name__}")
    if not isinstance(supervisor, SafetySupervisor):
        raise TypeError(f"fly: expected a SafetySupervisor, got {type(supervisor).__name__}")
    if not callable(getattr(pipeline, "process", None)):
        raise TypeError(f"fly: expected a Pipeline (with process()), got {type(pipeline).__name__}")
    if max_time_s is not None and not max_time_s > 0:
        raise ConfigError(f"fly: expected max_time_s > 0 or None, got {max_time_s!r}", key="max_time_s")
    if control_rate_hz is not None and not control_rate_hz > 0:
        raise ConfigError(f"fly: expected control_rate_hz > 0 or None, got {control_rate_hz!r}", key="control_rate_hz")
    if not land_timeout_s > 0:
        raise ConfigError(f"fly: expected land_timeout_s > 0, got {land_timeout_s!r}", key="land_timeout_s")
    if estop is not None:
        supervisor.estop = estop
    estop = supervisor.estop
    if groundstation is not None:
        groundstation.bind_estop(estop)
    armed = bool(getattr(vehicle, "armed", False) or getattr(getattr(vehicle, "settings", None), "arm", False))
    name = getattr(vehicle, "registry_name", "") or type(vehicle).__name__
    summary = FlightSummary(vehicle=name, armed=armed)
    commands: Counter[str] = Counter()
    interventions: Counter[str] = Counter()
    max_age = supervisor.settings.max_frame_age_s
    period_s = None if control_rate_hz is None else 1.0 / control_rate_hz
    annotator = None
    if groundstation is not None:
        from flowavoid.viz import Annotator

        annotator = Annotator(layers=GS_LAYERS)

    started = clock()
    status = "starting"
    last_gs_state: dict[str, Any] = {}
    pending_error: BaseException | None = None
    failed = False

    def publish(state: dict[str, Any], image: np.ndarray | None) -> None:
        nonlocal last_gs_state
        if groundstation is not None:
            last_gs_state = state
            groundstation.publish(image=image, state=state)

    with ExitStack() as stack:
        recorder = None
        if record_dir is not None:
            recorder = _Recorder(Path(record_dir).expanduser(), stack, record_fps)
            summary.outputs = recorder.outputs
            recorder.write_json("flight.json", {
                "vehicle": name, "vehicle_class": type(vehicle).__name__, "armed": armed,
                "vehicle_settings": _describe(vehicle), "supervisor": _describe(supervisor),
                "pipeline": _describe_config(pipeline),
                "started_unix_s": time.time(), "max_time_s": max_time_s, "control_rate_hz": control_rate_hz,
            })
        if handle_signals:
            stack.enter_context(estop_signal_handlers(estop))
        try:
            pipeline.reset()
            supervisor.reset(armed=armed)
            log.info("fly: resetting %s (%s)", name, "ARMED" if armed else "dry run: motors off")
            obs: Observation = vehicle.reset(seed=seed)
            obs_at = flight_start = clock()  # flight time counts from the end of the take-off
            status = "flying"
            last_frame: Frame | None = None
            landing_since: float | None = None
            land_request: str | None = None
            last_result: Any = None
            i = 0
            while True:
                iter_start = clock()
                t_s = iter_start - flight_start
                if max_time_s is not None and t_s >= max_time_s and land_request is None:
                    land_request = f"flight time limit {max_time_s:g} s reached"
                frame = obs.frame
                new = _is_new(frame, last_frame)
                result = None
                planner_command: Command | None = None
                ego = None
                detector_state = None
                if new:
                    assert frame is not None
                    last_frame = frame
                    if recorder is not None:
                        recorder.frame(frame)
                    goal = goal_bearing_deg(obs.telemetry) if callable(goal_bearing_deg) else goal_bearing_deg
                    # A gyro's rotation since the previous frame, where the vehicle reports one
                    # (the simulator does; it lets ego-motion derotate before fitting translation).
                    rotation = obs.info.get("rotation_since_previous") if isinstance(obs.info, dict) else None
                    result = pipeline.process(frame, obs.telemetry, goal_bearing_deg=goal, rotation=rotation)
                    if result is not None:
                        summary.frames_processed += 1
                        last_result = result
                        planner_command = result.command
                        ego = result.ego
                        detector_state = (getattr(result, "debug", None) or {}).get("state")
                    else:
                        planner_command = None
                if land_request is not None:
                    planner_command = Command.land(land_request)
                now = clock()
                frame_age = obs.frame_age_s + max(0.0, now - obs_at)
                supervised = supervisor.update(planner_command, now_s=now, frame_age_s=frame_age,
                                               telemetry=obs.telemetry, ego=ego, detector_state=detector_state)
                command = supervised.command
                sent_age = obs.frame_age_s + max(0.0, clock() - obs_at)
                step = vehicle.step(command)
                obs, obs_at = step.observation, clock()
                summary.vehicle_info = _scalars(step.info)
                keepalive = False
                if vehicle.needs_keepalive():
                    vehicle.keepalive()
                    keepalive = True
                    summary.keepalives += 1

                # ---- bookkeeping ---------------------------------------------------------
                summary.steps += 1
                commands[command.label.value] += 1
                for iv in supervised.interventions:
                    interventions[iv.rule] += 1
                if command.is_motion:
                    summary.max_frame_age_at_motion_s = max(summary.max_frame_age_at_motion_s, sent_age)
                    if sent_age > max_age:
                        summary.motion_commands_on_stale_video += 1
                        log.error("fly: motion command sent on a %.3f s old frame (limit %.3f s)", sent_age, max_age)
                if command.label in (CommandLabel.LAND, CommandLabel.STOP):
                    if landing_since is None:
                        landing_since = now
                        log.warning("fly: landing (%s)", command.reason)
                    status = "landing"
                if recorder is not None:
                    event = result.to_event() if result is not None else {
                        "frame": None if frame is None else frame.index,
                        "timestamp_s": None if frame is None else round(frame.timestamp_s, 6)}
                    event.update({"step": i, "t_s": round(t_s, 4), "new_frame": new, "frame_age_s": sent_age,
                                  "supervisor": supervised.to_json(), "telemetry": obs.telemetry.to_json(),
                                  "sent": command.to_json(), "keepalive": keepalive})
                    recorder.events.write(event)
                    recorder.commands.write({
                        "step": i, "t_s": round(t_s, 4), "frame": None if frame is None else frame.index,
                        "new_frame": new, "frame_age_s": sent_age, "sent": command.to_json(),
                        "planner": None if supervised.original is None else supervised.original.to_json(),
                        "state": supervised.state.value, "rules": list(supervised.rules),
                        "vehicle": summary.vehicle_info,
                        "terminated": step.terminated, "truncated": step.truncated})
                if groundstation is not None:
                    image = None
                    if new and frame is not None:
                        if result is not None and annotator is not None:
                            image = annotator.annotate(result.frame.image, CommandedView(result, command))
                        else:
                            image = frame.image
                    publish(_gs_state(summary, status, i, t_s, frame, sent_age, supervised, last_result,
                                      obs.telemetry, estop, name, armed), image)
                if on_step is not None:
                    on_step(FlightStep(i, t_s, new, frame, sent_age, result, supervised, step, keepalive))
                i += 1

                # ---- how the flight ends -------------------------------------------------
                if step.terminated:
                    summary.end_reason = (f"vehicle terminated after {command.label.value}"
                                          + (f" ({command.reason})" if command.reason else ""))
                    break
                if step.truncated and landing_since is not None:
                    # The episode is over (a simulator past its time limit, a dry run whose video
                    # ran out) and the landing was sent: nothing more will happen.
                    summary.end_reason = f"episode truncated while landing ({command.reason}); vehicle closed"
                    break
                if step.truncated and land_request is None:
                    if land_on_truncated:
                        land_request = "episode truncated by the vehicle"
                    elif not summary.end_reason:
                        log.info("fly: the vehicle reported truncated; continuing under the supervisor")
                if landing_since is not None and clock() - landing_since > land_timeout_s:
                    summary.end_reason = f"landing not confirmed within {land_timeout_s:g} s; closing the vehicle"
                    break
                if period_s is not None:
                    remaining = period_s - (clock() - iter_start)
                    if remaining > 0 and not estop.triggered:
                        estop.wait(remaining)
        except VehicleTimeoutError as exc:
            pending_error = exc
            summary.error = f"{type(exc).__name__}: {exc}"
            summary.end_reason = "vehicle link timed out"
            log.error("fly: %s; sending LAND and closing", exc)
            try:
                vehicle.step(Command.land("vehicle link timed out"))
            except VehicleError as land_exc:
                log.error("fly: the LAND after the timeout failed too: %s", land_exc)
        except BaseException as exc:
            failed = True
            summary.error = f"{type(exc).__name__}: {exc}"
            summary.end_reason = summary.end_reason or f"error: {type(exc).__name__}"
            raise
        finally:
            close_error: BaseException | None = None
            try:
                vehicle.close()
            except VehicleError as exc:
                close_error = exc
                log.error("fly: closing the vehicle failed: %s", exc)
            status = "ended"
            summary.duration_s = clock() - started
            summary.commands = dict(commands)
            summary.interventions = dict(interventions)
            summary.estop = estop.to_json() if estop.triggered else None
            if recorder is not None:
                summary.outputs = recorder.outputs
                recorder.write_json("summary.json", summary.to_json())
            if groundstation is not None:
                final = dict(last_gs_state)
                final["flight"] = {**final.get("flight", {}), "status": status, "end_reason": summary.end_reason,
                                   "error": summary.error}
                groundstation.publish(state=final)
            if close_error is not None and pending_error is None and not failed:
                raise close_error
    if pending_error is not None:
        raise VehicleTimeoutError(
            f"flight aborted: {pending_error}. LAND was sent (if the link still worked) and the vehicle was closed; "
            f"a Tello lands by itself after 15 s without commands, a MAVLink autopilot follows its own failsafe"
        ) from pending_error
    log.info("fly: ended (%s) after %d steps", summary.end_reason, summary.steps)
    return summary


def _gs_state(summary: FlightSummary, status: str, step: int, t_s: float, frame: Frame | None, frame_age_s: float,
              supervised: SupervisedCommand, result: Any, telemetry: Telemetry, estop: EmergencyStop, name: str,
              armed: bool) -> dict[str, Any]:
    from flowavoid.io.events import to_jsonable

    threats = [] if result is None else [t.to_json() for t in result.threats]
    return to_jsonable({
        "flight": {"status": status, "vehicle": name, "armed": armed, "step": step, "t_s": round(t_s, 3),
                   "frames_processed": summary.frames_processed, "end_reason": summary.end_reason},
        "frame": {"index": None if frame is None else frame.index, "age_s": frame_age_s},
        "command": supervised.command.to_json(),
        "planner": None if supervised.original is None else supervised.original.to_json(),
        "supervisor": supervised.to_json(),
        "threats": threats,
        "telemetry": telemetry.to_json(),
        "estop": estop.to_json(),
    })


def goal_bearing_toward(goal_m: tuple[float, float]) -> Callable[[Telemetry], float | None]:
    """A ``goal_bearing_deg`` function for ``fly``: the bearing of a point in the take-off frame.

    ``goal_m`` is ``(x, y)`` in ``Telemetry.position_m`` coordinates (x forward at take-off / north,
    y right / east).  The function returns degrees from the nose, positive right, or None when
    the telemetry has no position or heading (the planner then flies straight on).
    """
    gx, gy = (float(v) for v in goal_m)
    if not (math.isfinite(gx) and math.isfinite(gy)):
        raise ConfigError(f"goal_bearing_toward: expected a finite (x, y), got {goal_m!r}", key="goal_m")

    def bearing(telemetry: Telemetry) -> float | None:
        if telemetry.position_m is None or not math.isfinite(telemetry.yaw_deg):
            return None
        x, y = float(telemetry.position_m[0]), float(telemetry.position_m[1])
        if math.hypot(gx - x, gy - y) < 1e-6:
            return None
        b = math.degrees(math.atan2(gy - y, gx - x)) - telemetry.yaw_deg
        return (b + 180.0) % 360.0 - 180.0

    return bearing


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
