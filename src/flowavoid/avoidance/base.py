"""The planner interface and its registry."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from flowavoid.registry import Registry
from flowavoid.settings import Configurable
from flowavoid.types import CameraModel, Command, EgoMotion, FlowField, SparseFlow, Telemetry, Threat

__all__ = ["Planner", "PlannerInput", "PLANNERS"]

PLANNERS: Registry[Planner] = Registry(
    "planner", builtin_modules=("flowavoid.avoidance.baseline", "flowavoid.avoidance.planner"),
)


@dataclass(frozen=True, eq=False)
class PlannerInput:
    """What a planner sees for one frame.

    ``threats`` come from the threat assessment; ``flow`` / ``sparse`` are the raw flow (the
    study's balance strategy steers on it directly); ``frame_shape`` is ``(H, W)`` at the
    processing resolution.
    """

    threats: tuple[Threat, ...]
    frame_shape: tuple[int, int]
    camera: CameraModel
    timestamp_s: float
    flow: FlowField | None = None
    sparse: SparseFlow | None = None
    ego: EgoMotion | None = None
    telemetry: Telemetry | None = None
    goal_bearing_deg: float | None = None


class Planner(Configurable, ABC):
    """Base class of planners (stateful: hysteresis and smoothing live here)."""

    summary: ClassVar[str] = ""

    @abstractmethod
    def update(self, inp: PlannerInput) -> Command:
        """The command for this frame."""

    def reset(self) -> None:
        """Forget state across frames."""
