"""The planner interface and its registry."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from flowavoid.registry import Registry
from flowavoid.settings import Configurable
from flowavoid.types import CameraModel, Command, EgoMotion, FlowField, Looming, Nearness, SparseFlow, Telemetry, Threat

__all__ = ["Planner", "PlannerInput", "PLANNERS"]

PLANNERS: Registry[Planner] = Registry(
    "planner", builtin_modules=("flowavoid.avoidance.baseline", "flowavoid.avoidance.planner"),
)


@dataclass(frozen=True, eq=False)
class PlannerInput:
    """What a planner sees for one frame.

    ``threats`` come from the threat assessment; ``flow`` / ``sparse`` are the raw flow (the
    study's balance strategy steers on it directly); ``frame_shape`` is ``(H, W)`` at the
    processing resolution.  ``looming`` is the frame-wide time to contact from the flow's
    expansion; ``corridor_occupancy`` the fraction of the flight corridor that confirmed obstacles
    cover (``[0, 1]``): a large one means "close" whatever the obstacles' time to contact.
    ``nearness`` is the motion parallax per column (distance / own speed), where measured.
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
    looming: Looming | None = None
    corridor_occupancy: float = 0.0
    nearness: Nearness | None = None


class Planner(Configurable, ABC):
    """Base class of planners (stateful: hysteresis and smoothing live here)."""

    summary: ClassVar[str] = ""

    @abstractmethod
    def update(self, inp: PlannerInput) -> Command:
        """The command for this frame."""

    def reset(self) -> None:
        """Forget state across frames."""
