"""The ego-motion interface and its registry.

An estimator takes point correspondences between two frames (from a sparse backend, or
sampled from a dense field) and returns an :class:`~flowavoid.types.EgoMotion`: which model
explains the background, its matrix, the focus of expansion, inlier count and residual, and a
validity flag with a reason.  Too few background points is a reported state (``valid=False``),
never an exception.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from flowavoid.registry import Registry
from flowavoid.settings import Configurable
from flowavoid.types import CameraModel, EgoMotion, SparseFlow, Telemetry

__all__ = ["EgoMotionEstimator", "EGOMOTION", "NoEgoMotion"]

EGOMOTION: Registry[EgoMotionEstimator] = Registry(
    "ego-motion estimator", builtin_modules=("flowavoid.egomotion.base", "flowavoid.egomotion.models"),
)


class EgoMotionEstimator(Configurable, ABC):
    """Base class of ego-motion estimators (stateful ones override :meth:`reset`)."""

    summary = ""

    @abstractmethod
    def estimate(self, correspondences: SparseFlow, camera: CameraModel, *,
                 rotation: np.ndarray | None = None, telemetry: Telemetry | None = None) -> EgoMotion:
        """Estimate the camera motion from tracked background candidates.

        Parameters
        ----------
        correspondences:
            Points in the earlier frame and where they went; only ``status`` True are used.
        camera:
            Intrinsics at the processing resolution.
        rotation:
            Optional ``(3, 3)`` camera rotation between the frames from the vehicle's gyro /
            attitude (earlier -> later camera frame), for derotation.
        telemetry:
            The vehicle's state, if known (its forward speed tells a translation-aware model
            that the drone is flying forward).
        """

    def reset(self) -> None:
        """Forget any state across frames."""


@EGOMOTION.register("none", aliases=("static",))
class NoEgoMotion(EgoMotionEstimator):
    """Assume a static camera: the identity homography (the study's pipeline does this)."""

    summary = "assume a static camera (identity); the study's baseline"

    def estimate(self, correspondences: SparseFlow, camera: CameraModel, *,
                 rotation: np.ndarray | None = None, telemetry: Telemetry | None = None) -> EgoMotion:
        return EgoMotion.identity()


def dense_correspondences(flow: Any, step_px: int, confidence_min: float = 0.0) -> SparseFlow:
    """Sample a dense :class:`~flowavoid.types.FlowField` on a regular grid as correspondences."""
    h, w = flow.shape
    off = step_px // 2
    ys, xs = np.mgrid[off:h:step_px, off:w:step_px]
    pts = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float32)
    d = flow.flow[ys.ravel(), xs.ravel()]
    status = np.ones(len(pts), bool)
    if flow.confidence is not None and confidence_min > 0:
        status &= flow.confidence[ys.ravel(), xs.ravel()] >= confidence_min
    return SparseFlow(pts, pts + d, status, None, flow.backend)
