"""Stage 4: detection. Obstacles as boxes and masks from flow, with low-cost image analysis."""

from flowavoid.detection.base import DETECTORS, Detector, DetectorInput

__all__ = ["DETECTORS", "Detector", "DetectorInput"]
