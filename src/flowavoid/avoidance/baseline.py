"""The study's steering, kept as the named planner ``baseline``.

A region of interest in front of the drone is split at its vertical midline; the flow
magnitudes inside each half are summed (all pixels for dense flow, tracked corners for sparse
flow) and the drone turns away from the larger half.  The study always turned; we add one
threshold so that an ROI with (almost) no flow means "clear, keep going".
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from flowavoid.avoidance.base import PLANNERS, Planner, PlannerInput
from flowavoid.settings import Settings
from flowavoid.types import Command, CommandLabel

__all__ = ["BalancePlanner", "roi_pixels", "balance_sums"]


def roi_pixels(frame_shape: tuple[int, int], roi_frac: tuple[float, float, float, float]) -> tuple[int, int, int, int]:
    """The ROI ``(x0, y0, x1, y1)`` in pixels (x1, y1 exclusive) from fractions of the frame."""
    h, w = frame_shape
    x0, y0, x1, y1 = roi_frac
    return int(round(x0 * w)), int(round(y0 * h)), int(round(x1 * w)), int(round(y1 * h))


def balance_sums(inp: PlannerInput, roi: tuple[int, int, int, int]) -> tuple[float, float, int]:
    """Sums of flow magnitude in the ROI's left and right halves, and the number of samples."""
    x0, y0, x1, y1 = roi
    mid = (x0 + x1) / 2.0
    if inp.flow is not None:
        mag = inp.flow.magnitude[y0:y1, x0:x1]
        split = int(round(mid)) - x0
        return float(mag[:, :split].sum()), float(mag[:, split:].sum()), int(mag.size)
    if inp.sparse is not None and len(inp.sparse):
        v = inp.sparse.valid()
        x, y = v.next_points[:, 0], v.next_points[:, 1]
        inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        mag = np.linalg.norm(v.displacement, axis=1)
        left = inside & (x < mid)
        return float(mag[left].sum()), float(mag[inside & ~left].sum()), int(inside.sum())
    return 0.0, 0.0, 0


@PLANNERS.register("baseline", aliases=("balance",))
class BalancePlanner(Planner):
    """Turn away from the ROI half with more flow (the study's left/right balance)."""

    summary = "the study's left/right flow balance in a frontal region of interest"

    class Settings(Settings):
        roi: tuple[float, float, float, float] = Field(
            (0.2, 0.2, 0.8, 0.8), description="region of interest (x0, y0, x1, y1) as fractions of the frame")
        clear_mean_px: float = Field(0.5, ge=0, description="mean flow per ROI sample below which the way is clear (0: always turn, as the study)")
        forward_speed_mps: float = Field(0.5, ge=0, le=10, description="speed when clear")
        turn_forward_speed_mps: float = Field(0.2, ge=0, le=10, description="forward speed while turning")
        turn_lateral_speed_mps: float = Field(0.5, ge=0, le=10, description="sideways speed while turning")
        turn_yaw_rate_dps: float = Field(20.0, ge=0, le=360, description="yaw rate while turning")

    def __init__(self, settings=None, **overrides) -> None:  # type: ignore[no-untyped-def]
        super().__init__(settings, **overrides)
        x0, y0, x1, y1 = self.settings.roi
        if not (0 <= x0 < x1 <= 1 and 0 <= y0 < y1 <= 1):
            from flowavoid.errors import ConfigError

            raise ConfigError(f"baseline.roi: expected 0 <= x0 < x1 <= 1 and 0 <= y0 < y1 <= 1, got {self.settings.roi}", key="planner.params.roi")
        self.debug: dict = {}

    def update(self, inp: PlannerInput) -> Command:
        s = self.settings
        roi = roi_pixels(inp.frame_shape, s.roi)
        left, right, n = balance_sums(inp, roi)
        self.debug = {"roi": roi, "balance": (left, right)}
        mean = (left + right) / n if n else 0.0
        if n == 0 or mean <= s.clear_mean_px:
            return Command(forward_mps=s.forward_speed_mps, label=CommandLabel.FORWARD,
                           reason=f"clear: mean flow {mean:.2f} px in ROI")
        if left > right:
            return Command(forward_mps=s.turn_forward_speed_mps, lateral_mps=s.turn_lateral_speed_mps,
                           yaw_rate_dps=s.turn_yaw_rate_dps, label=CommandLabel.RIGHT,
                           reason=f"more flow on the left ({left:.0f} > {right:.0f})")
        return Command(forward_mps=s.turn_forward_speed_mps, lateral_mps=-s.turn_lateral_speed_mps,
                       yaw_rate_dps=-s.turn_yaw_rate_dps, label=CommandLabel.LEFT,
                       reason=f"more flow on the right ({right:.0f} >= {left:.0f})")
