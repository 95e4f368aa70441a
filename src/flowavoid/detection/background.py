"""Static-camera references: OpenCV's MOG2 and KNN background subtractors as detectors.

These detectors look at the images alone (``needs = "image"``: the pipeline then skips the flow
stage).  They learn a per-pixel model of the background over the last ``history`` frames and
report the pixels that do not fit it, so they only make sense for a camera that does not move
(CDnet's "baseline" category, a drone hovering still).  They are kept as the references that
motion-based detectors are compared with on CDnet, not for flight.

Per frame: ``apply`` the subtractor to the *earlier* frame of the pair (results are in its
coordinates, as for every detector), keep the definite foreground (255; shadows, which the
subtractors mark 127, count as background), a small opening removes speckle and a small closing
joins the fragments of one object (parts that happen to match the background), and connected
components larger than ``min_area_frac`` of the frame become detections (box, mask, score =
the fraction of the box the component fills).  While the model is still learning (the first
``warmup_frames`` frames since construction or :meth:`reset`) nothing is reported: the first
frames are all foreground to a subtractor that has seen nothing yet.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field

from flowavoid.detection.base import DETECTORS, Detector, DetectorInput
from flowavoid.errors import ShapeError
from flowavoid.settings import Settings
from flowavoid.types import Detections

__all__ = ["BackgroundSubtractorDetector", "MOG2Detector", "KNNDetector", "foreground_to_detections",
           "FOREGROUND_VALUE", "SHADOW_VALUE"]

#: What OpenCV's subtractors write for foreground and for shadow pixels.
FOREGROUND_VALUE = 255
SHADOW_VALUE = 127


class _BackgroundSettings(Settings):
    history: int = Field(500, ge=1, le=100_000, description="frames the background model remembers")
    detect_shadows: bool = Field(True, description="mark shadows (then treated as background) instead of foreground")
    learning_rate: float = Field(-1.0, ge=-1.0, le=1.0,
                                 description="model update rate per frame; -1 = automatic (1 / frames seen, up to history)")
    open_kernel_px: int = Field(3, ge=0, le=31, description="side of the square opening that removes speckle; 0 = none")
    close_kernel_px: int = Field(5, ge=0, le=31,
                                 description="side of the square closing (after the opening) that joins the fragments of one object; 0 = none")
    min_area_frac: float = Field(0.0005, ge=0, le=1, description="smallest detection, fraction of the frame area")
    connectivity: Literal[4, 8] = Field(8, description="connected-component connectivity")
    warmup_frames: int = Field(10, ge=0, description="frames learnt before anything is reported")


def foreground_to_detections(foreground: np.ndarray, *, min_area_px: float, connectivity: int = 8,
                             flow: np.ndarray | None = None) -> Detections:
    """Connected components of a foreground mask as detections.

    Parameters
    ----------
    foreground:
        ``(H, W)`` bool, True = foreground.
    min_area_px:
        Components with fewer pixels are dropped.
    connectivity:
        4 or 8.
    flow:
        Optional ``(H, W, 2)`` float32 flow; each detection's ``flow`` is its mean over the
        component (zeros when None).

    Returns
    -------
    Detections with inclusive ``xyxy`` boxes, one ``(H, W)`` mask each, and score = the fraction
    of its box the component fills, in ``(0, 1]``.
    """
    import cv2

    if not isinstance(foreground, np.ndarray) or foreground.ndim != 2:
        raise ShapeError(f"foreground: expected an (H, W) mask, got {getattr(foreground, 'shape', type(foreground).__name__)}")
    h, w = foreground.shape
    n, labels, stats, _ = cv2.connectedComponentsWithStats(foreground.astype(np.uint8), connectivity=connectivity,
                                                           ltype=cv2.CV_32S)
    keep = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= max(1.0, min_area_px)]
    if not keep:
        return Detections.empty((h, w))
    x, y = stats[keep, cv2.CC_STAT_LEFT], stats[keep, cv2.CC_STAT_TOP]
    bw, bh = stats[keep, cv2.CC_STAT_WIDTH], stats[keep, cv2.CC_STAT_HEIGHT]
    boxes = np.stack([x, y, x + bw - 1, y + bh - 1], axis=1).astype(np.float32)
    scores = (stats[keep, cv2.CC_STAT_AREA] / (bw * bh).astype(np.float64)).astype(np.float32)
    masks = np.stack([labels == i for i in keep])
    mean_flow = np.zeros((len(keep), 2), np.float32)
    if flow is not None:
        mean_flow = np.array([flow[m].mean(axis=0) for m in masks], np.float32)
    return Detections(boxes, scores, masks, mean_flow)


class BackgroundSubtractorDetector(Detector):
    """Shared logic of the OpenCV background subtractors (stateful: :meth:`reset` starts over)."""

    needs: ClassVar[str] = "image"
    Settings: ClassVar[type[Settings]] = _BackgroundSettings

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        import cv2

        k_open, k_close = self.settings.open_kernel_px, self.settings.close_kernel_px
        self._open_kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k_open, k_open)) if k_open > 0 else None
        self._close_kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k_close, k_close)) if k_close > 0 else None
        self._subtractor: Any = None
        self._shape: tuple[int, int] | None = None
        self.frames_seen = 0
        self.debug: dict[str, Any] = {}
        self.reset()

    @abstractmethod
    def _create(self) -> Any:
        """A fresh OpenCV ``BackgroundSubtractor``."""

    def reset(self) -> None:
        """Forget the background model (a new subtractor is created)."""
        self._subtractor = self._create()
        self._shape = None
        self.frames_seen = 0
        self.debug = {}

    def foreground(self, image: np.ndarray) -> np.ndarray:
        """Learn from ``image`` ((H, W, 3) uint8 BGR) and return its ``(H, W)`` bool foreground.

        Definite foreground only (shadows are background), after the opening and the closing.
        """
        import cv2

        shape = image.shape[:2]
        if self._shape is None:
            self._shape = shape
        elif shape != self._shape:
            raise ShapeError(f"{self.registry_name}: frame is {shape[1]}x{shape[0]} but the background model was "
                             f"learnt at {self._shape[1]}x{self._shape[0]}; call reset() before changing size")
        raw = self._subtractor.apply(image, learningRate=self.settings.learning_rate)
        self.frames_seen += 1
        fg = np.where(raw == FOREGROUND_VALUE, np.uint8(255), np.uint8(0))
        if self._open_kernel is not None:
            fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, self._open_kernel)
        if self._close_kernel is not None:
            fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, self._close_kernel)
        return fg > 0

    def update(self, inp: DetectorInput) -> Detections:
        """Detections in ``inp.frame`` (the earlier frame of the pair, which is what is learnt from)."""
        s = self.settings
        fg = self.foreground(inp.frame.image)
        h, w = fg.shape
        self.debug = {"foreground_frac": float(np.count_nonzero(fg)) / float(h * w),
                      "warming_up": self.frames_seen <= s.warmup_frames}
        if self.frames_seen <= s.warmup_frames:
            return Detections.empty((h, w))
        flow = inp.flow.flow if inp.flow is not None else None
        return foreground_to_detections(fg, min_area_px=s.min_area_frac * h * w, connectivity=s.connectivity,
                                        flow=flow)


@DETECTORS.register("mog2")
class MOG2Detector(BackgroundSubtractorDetector):
    """OpenCV's Gaussian-mixture background subtractor (Zivkovic 2004/2006); static camera only."""

    summary = "OpenCV MOG2 background subtraction (static-camera reference; no flow)"

    class Settings(_BackgroundSettings):
        var_threshold: float = Field(16.0, gt=0, description="squared Mahalanobis distance above which a pixel is foreground")

    def _create(self) -> Any:
        import cv2

        s = self.settings
        return cv2.createBackgroundSubtractorMOG2(history=s.history, varThreshold=s.var_threshold,
                                                  detectShadows=s.detect_shadows)


@DETECTORS.register("knn")
class KNNDetector(BackgroundSubtractorDetector):
    """OpenCV's k-nearest-neighbours background subtractor (Zivkovic 2006); static camera only."""

    summary = "OpenCV KNN background subtraction (static-camera reference; no flow)"

    class Settings(_BackgroundSettings):
        dist2_threshold: float = Field(400.0, gt=0, description="squared distance to the samples above which a pixel is foreground")

    def _create(self) -> Any:
        import cv2

        s = self.settings
        return cv2.createBackgroundSubtractorKNN(history=s.history, dist2Threshold=s.dist2_threshold,
                                                 detectShadows=s.detect_shadows)
