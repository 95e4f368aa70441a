"""Per-frame preprocessing before flow: resize to the processing resolution, normalise brightness.

Brightness normalisation counters the study's observation that flow is sensitive to
illumination changes (auto-exposure steps, flicker): ``mean`` matches each frame's luminance mean
and spread to the previous processed frame's (a global gain/offset correction), ``clahe``
equalises local contrast.
"""

from __future__ import annotations

import numpy as np

from flowavoid.config import PreprocessConfig
from flowavoid.types import Frame

__all__ = ["Preprocessor", "processing_size"]


def processing_size(width: int, height: int, max_width: int | None) -> tuple[int, int]:
    """``(w, h)`` after limiting the width to ``max_width``, keeping the aspect ratio (even sizes)."""
    if max_width is None or width <= max_width:
        return width, height
    scale = max_width / width
    return max_width, max(8, int(round(height * scale / 2.0)) * 2)


class Preprocessor:
    """Stateful (it remembers the previous frame's brightness for ``mean``)."""

    def __init__(self, config: PreprocessConfig | None = None) -> None:
        self.config = config or PreprocessConfig()
        self._ref: tuple[float, float] | None = None
        self._clahe = None

    def reset(self) -> None:
        self._ref = None

    def __call__(self, frame: Frame) -> tuple[Frame, float]:
        """The processed frame and the scale (source pixels per processed pixel)."""
        import cv2

        w, h = processing_size(frame.width, frame.height, self.config.max_width)
        image = frame.image
        scale = 1.0
        if (w, h) != (frame.width, frame.height):
            image = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
            scale = frame.width / w
        mode = self.config.normalize
        if mode == "mean":
            image = self._match_mean(image)
        elif mode == "clahe":
            if self._clahe is None:
                self._clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8))
            lab = cv2.cvtColor(image, cv2.COLOR_BGR2LAB)
            lab[..., 0] = self._clahe.apply(lab[..., 0])
            image = cv2.cvtColor(lab, cv2.COLOR_LAB2BGR)
        if image is frame.image:
            return frame, scale
        return Frame(image, frame.timestamp_s, frame.index), scale

    def _match_mean(self, image: np.ndarray) -> np.ndarray:
        import cv2

        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        mean, std = cv2.meanStdDev(gray)
        m, s = float(mean[0, 0]), max(float(std[0, 0]), 1.0)
        if self._ref is None:
            self._ref = (m, s)
            return image
        ref_m, ref_s = self._ref
        gain = ref_s / s
        out = cv2.convertScaleAbs(image, alpha=gain, beta=ref_m - gain * m)
        # Track slow scene changes: the reference drifts toward the corrected frame.
        self._ref = (0.9 * ref_m + 0.1 * m, 0.9 * ref_s + 0.1 * s)
        return out
