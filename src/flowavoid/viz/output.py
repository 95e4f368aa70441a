"""The size annotated outputs are drawn at: the source's own, or a width the user asks for.

The pipeline works on a reduced copy of each frame; what a pilot watches is drawn on the
source frame (or that frame resized to ``--out-width``), so text and lines are sharp and sized
to the picture, not a 320-pixel processing frame blown up.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flowavoid.errors import ConfigError
from flowavoid.viz._common import as_image

__all__ = ["output_size", "to_output_size", "output_image", "MIN_OUT_WIDTH_PX", "MAX_OUT_WIDTH_PX"]

MIN_OUT_WIDTH_PX = 64
MAX_OUT_WIDTH_PX = 7680


def output_size(width: int, height: int, out_width: int | None) -> tuple[int, int]:
    """``(w, h)`` of the output for a ``width x height`` source: the source's, or ``out_width`` wide.

    The aspect ratio is kept and both sides are even (what H.264 4:2:0 needs).

    >>> output_size(854, 480, None), output_size(854, 480, 1280)
    ((854, 480), (1280, 720))
    """
    if out_width is None:
        return int(width), int(height)
    if isinstance(out_width, bool) or not isinstance(out_width, (int, np.integer)) or not (
            MIN_OUT_WIDTH_PX <= out_width <= MAX_OUT_WIDTH_PX):
        raise ConfigError(f"out_width: expected an integer in [{MIN_OUT_WIDTH_PX}, {MAX_OUT_WIDTH_PX}] or None, "
                          f"got {out_width!r}", key="out_width")
    w = int(out_width) + int(out_width) % 2
    h = max(2, int(round(height * w / width / 2.0)) * 2)
    return w, h


def to_output_size(image: Any, out_width: int | None) -> np.ndarray:
    """``image`` (a Frame or BGR array) at :func:`output_size`; the same array when no resize is needed."""
    import cv2

    src = as_image(image)
    h, w = src.shape[:2]
    size = output_size(w, h, out_width)
    if size == (w, h):
        return src
    interpolation = cv2.INTER_AREA if size[0] < w else cv2.INTER_LINEAR
    return cv2.resize(src, size, interpolation=interpolation)


def output_image(source_frame: Any, result: Any, out_width: int | None = None) -> np.ndarray:
    """The image to annotate ``result`` on: its source frame at :func:`output_size`.

    ``source_frame`` is the frame as the source delivered it (full resolution) whose index is
    ``result.frame.index``; when it is None or another frame, the result's own (processing
    size) frame is used.
    """
    frame = getattr(result, "frame", None)
    if source_frame is not None and frame is not None and getattr(source_frame, "index", None) == frame.index:
        return to_output_size(source_frame, out_width)
    return to_output_size(frame if frame is not None else source_frame, out_width)
