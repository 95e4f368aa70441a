"""Stage 3: ego-motion. Estimate the camera's own motion and the focus of expansion."""

from flowavoid.egomotion.base import EGOMOTION, EgoMotionEstimator

__all__ = ["EGOMOTION", "EgoMotionEstimator"]
