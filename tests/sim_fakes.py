"""Small picklable pipelines and factories for the closed-loop tests (worker processes and Ray
import them by module name)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from flowavoid.types import Command, CommandLabel


class Result:
    """What a pipeline returns: the command (and no ego-motion or debug state, for the flight loop)."""

    def __init__(self, command: Command) -> None:
        self.command = command
        self.ego = None
        self.debug: dict = {}


class Forward:
    """Forward at ``speed_mps``, turning toward the goal bearing when given (``goal_gain`` deg/s per
    degree); nothing on the first frame, like the real pipeline.  Keeps every bearing it was given."""

    def __init__(self, speed_mps: float = 1.0, goal_gain: float = 1.5) -> None:
        self.speed_mps = speed_mps
        self.goal_gain = goal_gain
        self.frames = 0
        self.bearings: list[float | None] = []

    def reset(self) -> None:
        self.frames = 0
        self.bearings = []

    def process(self, frame, telemetry=None, *, rotation=None, goal_bearing_deg=None):
        self.frames += 1
        self.bearings.append(goal_bearing_deg)
        if self.frames == 1:
            return None
        yaw = 0.0 if goal_bearing_deg is None else self.goal_gain * goal_bearing_deg
        return Result(Command(forward_mps=self.speed_mps, yaw_rate_dps=yaw, label=CommandLabel.FORWARD))


class Hover(Forward):
    """Hovers on the spot from the first frame."""

    def process(self, frame, telemetry=None, *, rotation=None, goal_bearing_deg=None):
        self.bearings.append(goal_bearing_deg)
        return Result(Command.hover())


class Spy(Forward):
    """Forward, keeping everything it was handed."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple] = []

    def process(self, frame, telemetry=None, *, rotation=None, goal_bearing_deg=None):
        self.calls.append((frame, telemetry, rotation, goal_bearing_deg))
        return super().process(frame, telemetry, rotation=rotation, goal_bearing_deg=goal_bearing_deg)


@dataclass(frozen=True)
class FakeFactory:
    """``"hover"`` hovers, ``"fast"`` flies at 1.5 m/s, anything else at 1 m/s."""

    def __call__(self, planner: str) -> Forward:
        if planner == "hover":
            return Hover()
        return Forward(1.5 if planner == "fast" else 1.0)


@dataclass(frozen=True)
class DyingFactory:
    """Kills its own process when building the pipeline for ``seed`` (once, or always)."""

    marker_dir: str
    seed: int
    always: bool = False

    def __call__(self, planner: str) -> Forward:
        return _Dying(self)


class _Dying(Forward):
    def __init__(self, factory: DyingFactory) -> None:
        super().__init__()
        self.factory = factory

    def bind(self, env) -> None:
        """Told the episode's environment (as privileged pilots are): die on the chosen seed."""
        folder = Path(self.factory.marker_dir)
        if env.seed == self.factory.seed and (self.factory.always or not any(folder.glob("died_*"))):
            (folder / f"died_{os.getpid()}").write_text("x")
            os._exit(3)
