"""The detector interface and its registry."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from flowavoid.registry import Registry
from flowavoid.settings import Configurable
from flowavoid.types import CameraModel, Detections, EgoMotion, FlowField, Frame, SparseFlow

__all__ = ["Detector", "DetectorInput", "DETECTORS"]

DETECTORS: Registry[Detector] = Registry(
    "detector",
    builtin_modules=("flowavoid.detection.baseline", "flowavoid.detection.residual", "flowavoid.detection.sparse",
                     "flowavoid.detection.background", "flowavoid.detection.learned"),
)


@dataclass(frozen=True, eq=False)
class DetectorInput:
    """Everything a detector may look at for one frame pair.

    ``frame`` is the *earlier* frame of the pair (the one the flow starts from); ``next_frame``
    the later one.  ``flow`` is present for dense backends, ``sparse`` for sparse ones (and may
    be present for both, when the pipeline tracked points for ego-motion).
    """

    frame: Frame
    next_frame: Frame
    camera: CameraModel
    flow: FlowField | None = None
    sparse: SparseFlow | None = None
    ego: EgoMotion | None = None
    backward_flow: FlowField | None = None


class Detector(Configurable, ABC):
    """Base class of detectors. State across frames (if any) is cleared by :meth:`reset`."""

    summary: ClassVar[str] = ""
    #: ``"dense"``, ``"sparse"``, ``"any"``, or ``"image"`` (no flow at all: the pipeline skips
    #: the flow stage, as for the static-camera background subtractors).
    needs: ClassVar[str] = "dense"

    @abstractmethod
    def update(self, inp: DetectorInput) -> Detections:
        """Detections in ``inp.frame``'s pixel coordinates."""

    def reset(self) -> None:
        """Forget state across frames."""
