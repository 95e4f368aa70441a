"""The safety supervisor: the last word between the planner and the vehicle.

Every command the flight loop sends passes :meth:`SafetySupervisor.update`, which applies these
rules in order of priority (:data:`RULE_TABLE`, one small :class:`Rule` object each, tested on
its own) and records each change it makes as an :class:`Intervention`:

==================  ========================================================================
rule                what it does
==================  ========================================================================
``estop``           the :class:`EmergencyStop` was triggered (keyboard, SIGINT / SIGTERM, the
                    ground-station button): LAND now, latched (STOP instead when
                    ``estop_action="stop"`` and the vehicle is armed)
``landing``         a LAND was decided earlier (by any rule, or asked for by the loop): keep
                    landing, whatever the planner says
``battery``         battery at or below ``battery_land_pct``: LAND (latched)
``stale_video``     the newest frame is older than ``max_frame_age_s`` (or there is none):
                    HOVER; LAND (latched) once it has been stale for ``land_after_stale_s``
``link``            the vehicle reports its link untrustworthy (``Observation.info["link_warning"]``:
                    datagrams from a host that is not the drone): HOVER while it lasts
``waiting``         no planner command yet (the pipeline needs two frames): HOVER
``untrusted``       perception not trustworthy (ego-motion invalid, or the detector reports a
                    state such as a frame-wide change): horizontal speed capped at
                    ``untrusted_max_speed_mps``; HOVER once untrusted for ``max_untrusted_s``
``geofence``        farther than ``geofence_radius_m`` from the take-off point: only commands
                    that head back pass; others become a return at ``return_speed_mps``
                    (or HOVER with ``geofence_action="hover"``, or when the heading is unknown)
``altitude_floor``  below ``min_height_m``: climb back at ``altitude_return_mps`` at least
``altitude_ceiling`` above ``max_height_m``: descend back at ``altitude_return_mps`` at least
``max_speed``       horizontal speed, vertical speed and yaw rate clamped
==================  ========================================================================

The consequence, tested with the flight loop: no command other than HOVER / LAND / STOP is sent
more than ``max_frame_age_s`` after the last good frame.

Time is whatever clock the caller passes as ``now_s`` (monotonic seconds); nothing here reads
the wall clock, so the rules are tested with an injected clock.
"""

from __future__ import annotations

import enum
import logging
import math
import signal
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from pydantic import Field, model_validator

from flowavoid.errors import ShapeError
from flowavoid.settings import Configurable, Settings
from flowavoid.types import Command, CommandLabel, EgoMotion, Telemetry

log = logging.getLogger(__name__)

__all__ = [
    "RULES",
    "RULE_TABLE",
    "Decision",
    "EmergencyStop",
    "Intervention",
    "Rule",
    "SafetySupervisor",
    "SupervisedCommand",
    "SupervisorState",
    "estop_signal_handlers",
]

#: Every rule name, in order of priority.
RULES = ("estop", "landing", "battery", "stale_video", "link", "waiting", "untrusted", "geofence", "altitude_floor",
         "altitude_ceiling", "max_speed")
_EPS = 1e-9
#: Longest time :meth:`EmergencyStop.wait` takes to notice a trigger from a signal handler.
SIGNAL_POLL_S = 0.05


class SupervisorState(str, enum.Enum):
    """What the supervisor is doing, most severe first."""

    ESTOP = "ESTOP"        #: emergency stop triggered: landing (or motors stopped)
    LANDING = "LANDING"    #: landing decided (battery, stale video for too long, asked for)
    HOVER = "HOVER"        #: holding position (stale video, untrusted perception, waiting)
    LIMITED = "LIMITED"    #: the planner's command passes with limits applied
    NOMINAL = "NOMINAL"    #: the planner's command passes unchanged


@dataclass(frozen=True)
class Intervention:
    """One change the supervisor made: which rule, why, and the command it started from."""

    rule: str
    reason: str
    original: Command | None

    def to_json(self) -> dict[str, Any]:
        return {"rule": self.rule, "reason": self.reason,
                "original": None if self.original is None else self.original.to_json()}


@dataclass(frozen=True)
class SupervisedCommand:
    """The command to send, the interventions that shaped it and the supervisor's state.

    ``original`` is the planner's command this decision started from (None when there was none).
    """

    command: Command
    interventions: tuple[Intervention, ...]
    state: SupervisorState
    original: Command | None = None

    @property
    def intervened(self) -> bool:
        return bool(self.interventions)

    @property
    def rules(self) -> tuple[str, ...]:
        return tuple(i.rule for i in self.interventions)

    def to_json(self) -> dict[str, Any]:
        """The events file's ``supervisor`` field: state, first rule / reason / original, all interventions."""
        first = self.interventions[0] if self.interventions else None
        return {
            "state": self.state.value,
            "rule": None if first is None else first.rule,
            "reason": None if first is None else first.reason,
            "original": None if self.original is None else self.original.to_json(),
            "interventions": [i.to_json() for i in self.interventions],
        }


class EmergencyStop:
    """A latch that any thread may trigger: the supervisor's next command is LAND (or STOP).

    Triggered from the keyboard, from SIGINT / SIGTERM (see :func:`estop_signal_handlers`, which
    the flight loop installs while it runs) and from the ground station's button.
    """

    def __init__(self) -> None:
        self._event = threading.Event()
        self._lock = threading.Lock()
        # Set by signal handlers, which must not take locks (the interrupted main thread may hold
        # them); promoted to a real trigger by the next look at ``triggered``.
        self._pending_signal: str | None = None
        self.source: str | None = None
        self.reason = ""
        self.triggered_at_s = math.nan

    @property
    def triggered(self) -> bool:
        if self._pending_signal is not None and not self._event.is_set():
            self.trigger("signal", f"{self._pending_signal} received")
        return self._event.is_set()

    def trigger_from_signal(self, name: str) -> bool:
        """Lock-free trigger for a signal handler; True the first time."""
        first = self._pending_signal is None and not self._event.is_set()
        if first:
            self._pending_signal = name
        return first

    def trigger(self, source: str = "api", reason: str = "") -> bool:
        """Trigger it; True the first time, False when it was already triggered (the first cause stays)."""
        with self._lock:
            if self._event.is_set():
                return False
            self.source = source
            self.reason = reason or f"emergency stop from {source}"
            self.triggered_at_s = time.monotonic()
            self._event.set()
        log.warning("EMERGENCY STOP (%s): %s", source, self.reason)
        return True

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until triggered or ``timeout_s`` passed; whether it is triggered.

        Wakes within :data:`SIGNAL_POLL_S` of a trigger from a signal handler.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.triggered:
            remaining = SIGNAL_POLL_S if deadline is None else min(SIGNAL_POLL_S, deadline - time.monotonic())
            if remaining <= 0:
                return False
            if self._event.wait(remaining):
                return True
        return True

    def reset(self) -> None:
        """Clear it (for a new flight; never during one)."""
        with self._lock:
            self._event.clear()
            self._pending_signal = None
            self.source = None
            self.reason = ""
            self.triggered_at_s = math.nan

    def to_json(self) -> dict[str, Any]:
        return {"triggered": self.triggered, "source": self.source, "reason": self.reason}

    def __repr__(self) -> str:
        return f"EmergencyStop(triggered={self.triggered}, source={self.source!r})"


@contextmanager
def estop_signal_handlers(estop: EmergencyStop,
                          signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[bool]:
    """While inside, SIGINT / SIGTERM trigger ``estop`` instead of killing the process.

    A second SIGINT after the e-stop raises :class:`KeyboardInterrupt` (the flight loop's
    ``finally`` still closes, and so lands, the vehicle).  The previous handlers come back on
    exit.  Signal handlers can only be installed from the main thread; elsewhere nothing is
    installed and the context yields False.
    """
    if threading.current_thread() is not threading.main_thread():
        yield False
        return

    def handler(signum: int, frame: Any) -> None:
        # No locks and no logging here: the interrupted main thread may hold their locks.
        if not estop.trigger_from_signal(signal.Signals(signum).name) and signum == signal.SIGINT:
            raise KeyboardInterrupt
    previous = {}
    try:
        for sig in signals:
            previous[sig] = signal.signal(sig, handler)
        yield True
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _finite(value: float | None) -> bool:
    return value is not None and math.isfinite(value)


class SafetySupervisor(Configurable):
    """Apply the safety rules (module docstring) to every command before it reaches the vehicle.

    Parameters
    ----------
    settings, **overrides:
        :class:`SafetySupervisor.Settings` (or a mapping, such as ``config.supervisor.params``).
    estop:
        The :class:`EmergencyStop` to obey; a new one when None (see :attr:`estop`).

    Call :meth:`reset` at the start of each flight, then :meth:`update` once per command.
    """

    class Settings(Settings):
        max_frame_age_s: float = Field(0.5, gt=0, le=10, description="video older than this is stale: hover")
        land_after_stale_s: float = Field(3.0, ge=0, le=60, description="land after the video has been stale this long")
        max_untrusted_s: float = Field(1.0, ge=0, le=60, description="hover after perception has been untrusted this long")
        untrusted_max_speed_mps: float = Field(0.2, ge=0, le=10, description="horizontal speed cap while perception is untrusted")
        require_valid_ego: bool = Field(True, description="treat an invalid ego-motion estimate as untrusted perception")
        battery_land_pct: float = Field(15.0, ge=0, le=100, description="land at or below this battery charge")
        min_height_m: float | None = Field(0.3, ge=0, description="altitude floor above take-off (None: none)")
        max_height_m: float | None = Field(5.0, gt=0, description="altitude ceiling above take-off (None: none)")
        altitude_return_mps: float = Field(0.3, gt=0, le=5, description="vertical speed back inside the altitude band")
        max_horizontal_speed_mps: float = Field(1.0, ge=0, le=20, description="largest horizontal speed")
        max_vertical_speed_mps: float = Field(0.5, ge=0, le=10, description="largest vertical speed")
        max_yaw_rate_dps: float = Field(60.0, ge=0, le=720, description="largest yaw rate")
        geofence_radius_m: float | None = Field(10.0, gt=0, description="horizontal radius around the take-off point (None: none)")
        geofence_action: Literal["return", "hover"] = Field("return", description="outside the fence: fly back, or hover")
        return_speed_mps: float = Field(0.3, gt=0, le=10, description="speed of a geofence return")
        estop_action: Literal["land", "stop"] = Field(
            "land", description="emergency stop: land, or stop = cut the motors (only when the vehicle is armed)")

        @model_validator(mode="after")
        def _band(self) -> SafetySupervisor.Settings:
            if self.min_height_m is not None and self.max_height_m is not None and self.min_height_m >= self.max_height_m:
                raise ValueError(f"expected min_height_m < max_height_m, got {self.min_height_m} >= {self.max_height_m}")
            return self

    settings: SafetySupervisor.Settings
    registry_name = "supervisor.params"  # error messages name the TOML key

    def __init__(self, settings: Any = None, *, estop: EmergencyStop | None = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self.estop = estop if estop is not None else EmergencyStop()
        self.armed = False
        self.reset()

    def reset(self, *, armed: bool = False, home_m: tuple[float, float, float] | None = None) -> None:
        """Start a flight: forget every timer and latch (the e-stop is left as it is).

        Parameters
        ----------
        armed:
            Whether the vehicle can move motors (``estop_action="stop"`` needs it).
        home_m:
            The take-off point in ``Telemetry.position_m`` coordinates; None: the first position seen.
        """
        self.armed = bool(armed)
        self._home = None if home_m is None else (float(home_m[0]), float(home_m[1]))
        self._landing: Intervention | None = None
        self._stale_since_s: float | None = None
        self._untrusted_since_s: float | None = None
        self._untrusted_reason = ""
        self._last_planner: Command | None = None
        self.last: SupervisedCommand | None = None

    @property
    def home_m(self) -> tuple[float, float] | None:
        return self._home

    # ------------------------------------------------------------------------------------
    def update(self, command: Command | None, *, now_s: float, frame_age_s: float,
               telemetry: Telemetry | None = None, ego: EgoMotion | None = None,
               detector_state: str | None = None, link_warning: str | None = None) -> SupervisedCommand:
        """The command to send now.

        Parameters
        ----------
        command:
            The planner's command for a new frame, or None when there is no new one (the
            previous planner command is then held while the video is fresh, and the perception
            state carries over).  A LAND or STOP given here (by the flight loop) always passes.
        now_s:
            The caller's monotonic clock, seconds.
        frame_age_s:
            Age of the newest frame at the moment of sending (``inf`` without any frame).
        telemetry:
            The vehicle's latest state (battery, height, position, yaw).
        ego:
            The frame's ego-motion estimate (its ``valid`` is a trust signal).
        detector_state:
            The detector's own report (``FrameResult.debug["state"]``), e.g. a frame-wide change;
            any non-empty text means perception is not to be trusted.
        link_warning:
            The vehicle's report that its link is not to be trusted (``Observation.info
            ["link_warning"]``: datagrams from a host that is not the vehicle, for example):
            HOVER while it lasts.
        """
        if command is not None and not isinstance(command, Command):
            raise TypeError(f"SafetySupervisor.update: expected a Command or None, got {type(command).__name__}")
        if not _finite(now_s):
            raise ShapeError(f"SafetySupervisor.update: expected a finite now_s, got {now_s!r}")
        if frame_age_s is None or math.isnan(frame_age_s) or frame_age_s < 0:
            raise ShapeError(f"SafetySupervisor.update: expected frame_age_s >= 0 (inf for none), got {frame_age_s!r}")
        telemetry = telemetry if telemetry is not None else Telemetry()
        new_perception = command is not None
        if command is not None and command.label not in (CommandLabel.LAND, CommandLabel.STOP):
            self._last_planner = command
        if new_perception:
            self._update_trust(now_s, ego, detector_state)
        if self._home is None and telemetry.position_m is not None:
            self._home = (float(telemetry.position_m[0]), float(telemetry.position_m[1]))
        original = command if command is not None else self._last_planner
        result = self._decide(Decision(command, original, now_s=now_s, frame_age_s=float(frame_age_s),
                                       telemetry=telemetry, link_warning=link_warning or None))
        self.last = result
        return result

    def _update_trust(self, now_s: float, ego: EgoMotion | None, detector_state: str | None) -> None:
        reasons = []
        if self.settings.require_valid_ego and ego is not None and not ego.valid:
            reasons.append(f"ego-motion invalid ({ego.reason or 'no reason given'})")
        if detector_state:
            reasons.append(f"detector: {detector_state}")
        if reasons:
            if self._untrusted_since_s is None:
                self._untrusted_since_s = now_s
            self._untrusted_reason = "; ".join(reasons)
        else:
            self._untrusted_since_s = None
            self._untrusted_reason = ""

    def _latch_landing(self, rule: str, reason: str, original: Command | None) -> SupervisedCommand:
        iv = Intervention(rule, reason, original)
        self._landing = iv
        return SupervisedCommand(Command.land(reason), (iv,), SupervisorState.LANDING, original)

    def _decide(self, decision: Decision) -> SupervisedCommand:
        """Apply :data:`RULE_TABLE` in order; the first rule that decides the whole command wins."""
        for rule in RULE_TABLE:
            rule.apply(self, decision)
            if decision.final is not None:
                return decision.final
        base = decision.base
        assert base is not None  # the waiting rule decides when there is no command at all
        if not base.is_motion:
            state = SupervisorState.HOVER
        else:
            state = SupervisorState.LIMITED if decision.interventions else SupervisorState.NOMINAL
        return SupervisedCommand(base, tuple(decision.interventions), state, decision.original)

    def _geofence(self, command: Command, telemetry: Telemetry) -> tuple[Command, str] | None:
        """None when the fence allows ``command``; else the replacement and why."""
        s = self.settings
        if s.geofence_radius_m is None or telemetry.position_m is None or self._home is None:
            return None
        dx = float(telemetry.position_m[0]) - self._home[0]
        dy = float(telemetry.position_m[1]) - self._home[1]
        r = math.hypot(dx, dy)
        if not math.isfinite(r) or r <= s.geofence_radius_m:
            return None
        where = f"{r:.1f} m from take-off > geofence {s.geofence_radius_m:.1f} m"
        yaw = telemetry.yaw_deg
        if not _finite(yaw):
            return Command.hover(f"{where}, heading unknown: hover"), f"{where}, heading unknown: hover"
        c, sn = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        # body (forward, right) -> take-off frame (x, y), yaw clockwise from x toward y
        vx = command.forward_mps * c - command.lateral_mps * sn
        vy = command.forward_mps * sn + command.lateral_mps * c
        radial = (vx * dx + vy * dy) / r
        if radial < -_EPS:
            return None  # already heading back
        if s.geofence_action == "hover":
            return Command.hover(f"{where}: hover"), f"{where}: hover"
        ux, uy = -dx / r * s.return_speed_mps, -dy / r * s.return_speed_mps
        forward = ux * c + uy * sn
        right = -ux * sn + uy * c
        if abs(forward) >= abs(right):
            label = CommandLabel.FORWARD
        else:
            label = CommandLabel.RIGHT if right > 0 else CommandLabel.LEFT
        reason = f"{where}: returning at {s.return_speed_mps:.2f} m/s"
        return Command(forward_mps=forward, lateral_mps=right, vertical_mps=0.0, yaw_rate_dps=0.0, label=label,
                       reason=reason), reason


def _cap_horizontal(command: Command, cap_mps: float) -> Command:
    """``command`` with its horizontal speed scaled down to ``cap_mps`` (itself when within)."""
    speed = math.hypot(command.forward_mps, command.lateral_mps)
    if speed <= cap_mps + _EPS:
        return command
    k = cap_mps / speed
    return _with(command, forward_mps=command.forward_mps * k, lateral_mps=command.lateral_mps * k)


def _with(command: Command, **changes: Any) -> Command:
    """A copy of ``command`` with ``changes`` (Command is frozen)."""
    data = {"forward_mps": command.forward_mps, "lateral_mps": command.lateral_mps,
            "vertical_mps": command.vertical_mps, "yaw_rate_dps": command.yaw_rate_dps,
            "label": command.label, "reason": command.reason}
    data.update(changes)
    return Command(**data)


# ============================================================================================
# The rules, one small object each, applied in the order of RULE_TABLE
# ============================================================================================


@dataclass
class Decision:
    """One :meth:`SafetySupervisor.update` being decided: its inputs and the command so far.

    A rule either decides the whole outcome (sets ``final``) or reshapes ``base`` and appends
    its :class:`Intervention`.
    """

    command: Command | None
    original: Command | None
    now_s: float
    frame_age_s: float
    telemetry: Telemetry
    link_warning: str | None = None
    base: Command | None = None
    interventions: list[Intervention] = field(default_factory=list)
    final: SupervisedCommand | None = None

    def decide(self, command: Command, state: SupervisorState, rule: str | None = None,
               reason: str = "") -> None:
        ivs = tuple(self.interventions) + ((Intervention(rule, reason, self.original),) if rule else ())
        self.final = SupervisedCommand(command, ivs, state, self.original)

    def reshape(self, command: Command, rule: str, reason: str) -> None:
        self.base = command
        self.interventions.append(Intervention(rule, reason, self.original))

    @property
    def moving(self) -> bool:
        """Whether there is a motion command to shape (a planner HOVER passes as it is)."""
        return self.base is not None and self.base.is_motion


class Rule:
    """One supervisor rule: :meth:`apply` looks at the decision and the supervisor's timers."""

    name: ClassVar[str] = ""

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


class EstopRule(Rule):
    name = "estop"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        if not sup.estop.triggered:
            return
        stop = sup.settings.estop_action == "stop" and sup.armed
        reason = (sup.estop.reason or "emergency stop") + (": motors stop" if stop else ": landing")
        out = Command(label=CommandLabel.STOP, reason=reason) if stop else Command.land(reason)
        sup._landing = sup._landing or Intervention("estop", reason, d.original)
        d.decide(out, SupervisorState.ESTOP, self.name, reason)


class LandingRule(Rule):
    """A landing decided earlier is kept; a LAND / STOP asked for by the flight loop passes."""

    name = "landing"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        if sup._landing is not None:
            cause = sup._landing
            detail = cause.reason if cause.rule == "landing" else f"{cause.rule}: {cause.reason}"
            reason = f"keep landing ({detail})"
            d.decide(Command.land(reason), SupervisorState.LANDING, self.name, reason)
        elif d.command is not None and d.command.label in (CommandLabel.LAND, CommandLabel.STOP):
            # Asked for by the flight loop (time limit, end of episode): always allowed.
            sup._landing = Intervention("landing", d.command.reason or "landing requested", d.command)
            d.final = SupervisedCommand(d.command, (), SupervisorState.LANDING, d.command)


class BatteryRule(Rule):
    name = "battery"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        battery, limit = d.telemetry.battery_pct, sup.settings.battery_land_pct
        if _finite(battery) and battery <= limit:
            d.final = sup._latch_landing(self.name, f"battery {battery:.0f}% <= {limit:.0f}%: landing", d.original)


class StaleVideoRule(Rule):
    """HOVER on old or missing video; LAND (latched) once it has been stale too long."""

    name = "stale_video"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        s, age = sup.settings, d.frame_age_s
        if age <= s.max_frame_age_s:
            sup._stale_since_s = None
            return
        if math.isfinite(age):
            stale_for = age - s.max_frame_age_s
            sup._stale_since_s = d.now_s - stale_for
        else:
            if sup._stale_since_s is None:
                sup._stale_since_s = d.now_s
            stale_for = d.now_s - sup._stale_since_s
        what = "no video" if not math.isfinite(age) else f"video {age:.2f} s old"
        if stale_for >= s.land_after_stale_s:
            d.final = sup._latch_landing(
                self.name, f"{what}, stale for {stale_for:.2f} s >= {s.land_after_stale_s:.2f} s: landing", d.original)
            return
        reason = f"{what} > {s.max_frame_age_s:.2f} s: hover (landing in {s.land_after_stale_s - stale_for:.1f} s)"
        d.decide(Command.hover(reason), SupervisorState.HOVER, self.name, reason)


class LinkRule(Rule):
    """HOVER while the vehicle reports its link untrustworthy (packets from another host)."""

    name = "link"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        if d.link_warning:
            reason = f"link not trusted ({d.link_warning}): hover"
            d.decide(Command.hover(reason), SupervisorState.HOVER, self.name, reason)


class WaitingRule(Rule):
    name = "waiting"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        if d.original is None:
            reason = "waiting for the first planner command"
            d.final = SupervisedCommand(Command.hover(reason), (Intervention(self.name, reason, None),),
                                        SupervisorState.HOVER, None)
        else:
            d.base = d.original


class UntrustedRule(Rule):
    """Speed capped while perception is untrusted; HOVER once it has been for too long."""

    name = "untrusted"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        s = sup.settings
        if sup._untrusted_since_s is None or d.base is None:
            return
        untrusted_for = d.now_s - sup._untrusted_since_s
        if untrusted_for >= s.max_untrusted_s:
            reason = (f"perception untrusted for {untrusted_for:.2f} s >= {s.max_untrusted_s:.2f} s "
                      f"({sup._untrusted_reason}): hover")
            d.decide(Command.hover(reason), SupervisorState.HOVER, self.name, reason)
            return
        capped = _cap_horizontal(d.base, s.untrusted_max_speed_mps)
        if capped is not d.base:
            reason = f"perception untrusted ({sup._untrusted_reason}): speed capped at {s.untrusted_max_speed_mps:.2f} m/s"
            d.reshape(_with(capped, reason=f"{d.base.reason}; {reason}"), self.name, reason)


class GeofenceRule(Rule):
    """Outside the fence only commands heading back pass (braking always does)."""

    name = "geofence"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        if not d.moving or d.base is None or d.base.label is CommandLabel.BRAKE:
            return
        fenced = sup._geofence(d.base, d.telemetry)
        if fenced is not None:
            d.reshape(fenced[0], self.name, fenced[1])


class AltitudeFloorRule(Rule):
    name = "altitude_floor"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        s, height = sup.settings, d.telemetry.height_m
        if not d.moving or d.base is None or not _finite(height) or d.telemetry.flying is False:
            return
        if s.min_height_m is not None and height < s.min_height_m and d.base.vertical_mps < s.altitude_return_mps:
            reason = f"height {height:.2f} m < floor {s.min_height_m:.2f} m: climbing at {s.altitude_return_mps:.2f} m/s"
            d.reshape(_with(d.base, vertical_mps=s.altitude_return_mps, reason=f"{d.base.reason}; {reason}"),
                      self.name, reason)


class AltitudeCeilingRule(Rule):
    name = "altitude_ceiling"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        s, height = sup.settings, d.telemetry.height_m
        if not d.moving or d.base is None or not _finite(height) or d.telemetry.flying is False:
            return
        if d.interventions and d.interventions[-1].rule == "altitude_floor":
            return  # below the floor already: climbing wins
        if s.max_height_m is not None and height > s.max_height_m and d.base.vertical_mps > -s.altitude_return_mps:
            reason = f"height {height:.2f} m > ceiling {s.max_height_m:.2f} m: descending at {s.altitude_return_mps:.2f} m/s"
            d.reshape(_with(d.base, vertical_mps=-s.altitude_return_mps, reason=f"{d.base.reason}; {reason}"),
                      self.name, reason)


class MaxSpeedRule(Rule):
    name = "max_speed"

    def apply(self, sup: SafetySupervisor, d: Decision) -> None:
        s, base = sup.settings, d.base
        if not d.moving or base is None:
            return
        limited = _cap_horizontal(base, s.max_horizontal_speed_mps)
        vertical = max(-s.max_vertical_speed_mps, min(s.max_vertical_speed_mps, limited.vertical_mps))
        yaw = max(-s.max_yaw_rate_dps, min(s.max_yaw_rate_dps, limited.yaw_rate_dps))
        if limited is not base or abs(vertical - base.vertical_mps) > _EPS or abs(yaw - base.yaw_rate_dps) > _EPS:
            reason = (f"clamped to {s.max_horizontal_speed_mps:.2f} m/s horizontal, {s.max_vertical_speed_mps:.2f} m/s "
                      f"vertical, {s.max_yaw_rate_dps:.0f} deg/s yaw")
            d.reshape(_with(limited, vertical_mps=vertical, yaw_rate_dps=yaw), self.name, reason)


#: The rules in order of priority (their names are :data:`RULES`).
RULE_TABLE: tuple[Rule, ...] = (EstopRule(), LandingRule(), BatteryRule(), StaleVideoRule(), LinkRule(), WaitingRule(),
                                UntrustedRule(), GeofenceRule(), AltitudeFloorRule(), AltitudeCeilingRule(),
                                MaxSpeedRule())
