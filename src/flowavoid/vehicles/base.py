"""The environment / vehicle interface shared by the simulator and real drones.

The lifecycle follows Gymnasium::

    with VEHICLES.create("dryrun") as vehicle:
        obs = vehicle.reset(seed=0)
        while True:
            result = vehicle.step(command)
            if result.terminated or result.truncated:
                break

``reset`` connects (or builds the scene) and returns the first observation; ``step`` sends one
command and returns the newest observation; ``close`` makes the vehicle safe (lands a real
drone) and releases every resource.  Calling ``step`` before ``reset`` or after ``close`` raises
:class:`~flowavoid.errors.EnvironmentStateError`.  Hardware adapters raise
:class:`~flowavoid.errors.VehicleTimeoutError` on timeouts and never return error strings.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

from flowavoid.errors import EnvironmentStateError
from flowavoid.registry import Registry
from flowavoid.settings import Configurable
from flowavoid.types import Command, Frame, Telemetry

__all__ = ["Vehicle", "Observation", "StepResult", "VEHICLES", "FrameFeed"]

VEHICLES: Registry[Vehicle] = Registry(
    "vehicle",
    builtin_modules=("flowavoid.vehicles.dryrun", "flowavoid.vehicles.sim", "flowavoid.vehicles.tello",
                     "flowavoid.vehicles.mavlink"),
)


@dataclass(frozen=True, eq=False)
class Observation:
    """What the vehicle reports after a reset or a step.

    Attributes
    ----------
    frame:
        The newest camera frame, or None when no video has arrived yet.
    telemetry:
        The newest vehicle state.
    frame_age_s:
        Seconds since ``frame`` was captured (``inf`` without a frame).
    info:
        Anything else (simulator ground truth, for example).
    """

    frame: Frame | None
    telemetry: Telemetry = field(default_factory=Telemetry)
    frame_age_s: float = math.inf
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class StepResult:
    """The outcome of one :meth:`Vehicle.step`.

    ``terminated``: the episode ended by itself (collision, goal reached, landed);
    ``truncated``: it was cut short (time limit).  ``info`` holds ``collided``,
    ``goal_reached`` and other details where the vehicle knows them.
    """

    observation: Observation
    terminated: bool = False
    truncated: bool = False
    info: dict[str, Any] = field(default_factory=dict)


class FrameFeed:
    """Frames for a vehicle whose camera is not its own: a source the user hands over.

    ``advance()`` takes the next frame (False once the source has run out); ``frame`` is the
    newest, received ``received_s`` ago on the monotonic clock (``age_s()``).
    """

    def __init__(self, owner: str) -> None:
        self.owner = owner
        self._frames: Any = None
        self.frame: Frame | None = None
        self.received_s = math.nan

    @property
    def active(self) -> bool:
        return self._frames is not None

    def start(self, source: Any) -> None:
        self.frame = None
        self.received_s = math.nan
        self._frames = iter(source) if source is not None else None
        if self._frames is not None:
            self.advance()

    def advance(self) -> bool:
        import time

        from flowavoid.errors import ShapeError

        if self._frames is None:
            return False
        try:
            frame = next(self._frames)
        except StopIteration:
            self._frames = None
            return False
        if not isinstance(frame, Frame):
            raise ShapeError(f"{self.owner}: expected the source to yield Frames, got {type(frame).__name__}")
        self.frame = frame
        self.received_s = time.monotonic()
        return True

    def age_s(self, now_s: float | None = None) -> float:
        """Seconds since the newest frame arrived (``inf`` without one)."""
        import time

        if self.frame is None:
            return math.inf
        return max(0.0, (time.monotonic() if now_s is None else now_s) - self.received_s)

    def stop(self) -> None:
        self._frames = None


class Vehicle(Configurable, ABC):
    """Base class of every environment and vehicle.

    Subclasses implement :meth:`_reset`, :meth:`_step` and :meth:`_close`; the base class enforces
    the lifecycle.
    """

    summary: ClassVar[str] = ""
    #: True for vehicles that can move real motors (they refuse to unless armed).
    real: ClassVar[bool] = False

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self._state = "new"  # new -> ready -> closed

    @property
    def is_ready(self) -> bool:
        return self._state == "ready"

    @property
    def is_closed(self) -> bool:
        return self._state == "closed"

    def reset(self, *, seed: int | None = None) -> Observation:
        if self._state == "closed":
            raise EnvironmentStateError(f"{type(self).__name__}: reset() after close()")
        obs = self._reset(seed)
        self._state = "ready"
        return obs

    def step(self, command: Command) -> StepResult:
        if self._state != "ready":
            raise EnvironmentStateError(
                f"{type(self).__name__}: step() {'after close()' if self._state == 'closed' else 'before reset()'}"
            )
        if not isinstance(command, Command):
            raise TypeError(f"{type(self).__name__}.step: expected a Command, got {type(command).__name__}")
        return self._step(command)

    def close(self) -> None:
        if self._state == "closed":
            return
        try:
            self._close()
        finally:
            self._state = "closed"

    def needs_keepalive(self, now: float | None = None) -> bool:
        """Whether the vehicle needs a keep-alive now (a Tello auto-lands after 15 s of silence)."""
        return False

    def keepalive(self) -> None:
        """Send whatever keeps the link alive without moving (no-op for most vehicles)."""

    @abstractmethod
    def _reset(self, seed: int | None) -> Observation: ...

    @abstractmethod
    def _step(self, command: Command) -> StepResult: ...

    @abstractmethod
    def _close(self) -> None: ...

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
