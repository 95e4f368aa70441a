"""Shared checks and tiny drawing primitives for the visualisation layer.

Everything here validates caller input at the boundary (raising the project's errors with
"expected X, got Y" messages) or draws into a canvas the caller already owns.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.types import FlowField, Frame

__all__ = [
    "Color",
    "as_image",
    "as_canvas",
    "as_flow",
    "as_color",
    "as_box",
    "positive_number",
    "put_text_inplace",
    "put_text",
    "text_size",
    "auto_font_scale",
    "FONT",
]

#: A BGR colour, each channel 0..255.
Color = tuple[int, int, int]

FONT = cv2.FONT_HERSHEY_SIMPLEX


def as_image(image: Any, name: str = "image") -> np.ndarray:
    """``image`` as an ``(H, W, 3)`` uint8 BGR array, *without* copying.

    Accepts a :class:`~flowavoid.types.Frame`, a BGR array, or a ``(H, W)`` uint8 grey image
    (converted to BGR, which makes a new array).  The caller must copy before drawing.
    """
    if isinstance(image, Frame):
        return image.image
    if not isinstance(image, np.ndarray):
        raise ShapeError(f"{name}: expected a Frame or a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ShapeError(f"{name}: expected dtype uint8, got {image.dtype}")
    if image.ndim == 2:
        if image.shape[0] < 1 or image.shape[1] < 1:
            raise ShapeError(f"{name}: expected a non-empty image, got shape {image.shape}")
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ShapeError(f"{name}: expected shape (H, W, 3) BGR or (H, W) grey, got {image.shape}")
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise ShapeError(f"{name}: expected a non-empty image, got shape {image.shape}")
    return image


def as_canvas(image: Any, name: str = "image") -> np.ndarray:
    """A new, C-contiguous copy of ``image`` (see :func:`as_image`) to draw on."""
    src = as_image(image, name)
    return np.array(src, dtype=np.uint8, copy=True, order="C")


def as_flow(flow: Any, name: str = "flow") -> np.ndarray:
    """The ``(H, W, 2)`` float32 array of a :class:`FlowField` or array, without copying when possible."""
    if isinstance(flow, FlowField):
        return flow.flow
    if not isinstance(flow, np.ndarray):
        raise ShapeError(f"{name}: expected a FlowField or a numpy array, got {type(flow).__name__}")
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise ShapeError(f"{name}: expected shape (H, W, 2), got {flow.shape}")
    if flow.shape[0] < 1 or flow.shape[1] < 1:
        raise ShapeError(f"{name}: expected a non-empty flow field, got shape {flow.shape}")
    if not np.issubdtype(flow.dtype, np.floating):
        raise ShapeError(f"{name}: expected a floating-point dtype, got {flow.dtype}")
    return flow.astype(np.float32, copy=False)


def as_color(color: Any, name: str = "color") -> Color:
    """``color`` as a BGR tuple of three ints in 0..255."""
    try:
        values = tuple(color)
    except TypeError:
        raise ConfigError(f"{name}: expected a BGR triple such as (0, 0, 255), got {color!r}", key=name) from None
    if len(values) != 3:
        raise ConfigError(f"{name}: expected 3 values (B, G, R), got {len(values)}: {color!r}", key=name)
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not 0 <= v <= 255:
            raise ConfigError(f"{name}: expected channel values in 0..255, got {color!r}", key=name)
        out.append(int(round(float(v))))
    return (out[0], out[1], out[2])


def as_box(box: Any, name: str = "box") -> tuple[float, float, float, float]:
    """``box`` as four finite floats ``(x_min, y_min, x_max, y_max)`` with max >= min."""
    try:
        values = [float(v) for v in np.asarray(box, dtype=np.float64).reshape(-1)]
    except (TypeError, ValueError):
        raise ShapeError(f"{name}: expected 4 numbers (x_min, y_min, x_max, y_max), got {box!r}") from None
    if len(values) != 4:
        raise ShapeError(f"{name}: expected 4 numbers (x_min, y_min, x_max, y_max), got {len(values)}")
    if not all(math.isfinite(v) for v in values):
        raise ShapeError(f"{name}: expected finite coordinates, got {values}")
    x0, y0, x1, y1 = values
    if x1 < x0 or y1 < y0:
        raise ShapeError(f"{name}: expected x_max >= x_min and y_max >= y_min, got {values}")
    return (x0, y0, x1, y1)


def positive_number(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """``value`` as a finite float > 0 (or >= 0 with ``allow_zero``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name}: expected a number, got {value!r}", key=name)
    v = float(value)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        want = "a finite number >= 0" if allow_zero else "a finite number > 0"
        raise ConfigError(f"{name}: expected {want}, got {value!r}", key=name)
    return v


def auto_font_scale(image_height_px: int) -> float:
    """A font scale that stays legible from 240p to 1080p (0.5 at 480 rows)."""
    return float(min(1.2, max(0.35, image_height_px / 960.0)))


def _outline_px(scale: float) -> int:
    return 1 if scale < 0.8 else 2


def text_size(text: str, scale: float, thickness: int = 1) -> tuple[int, int, int]:
    """``(width, height, baseline)`` in pixels of ``text`` drawn with :func:`put_text_inplace`."""
    (w, h), baseline = cv2.getTextSize(text, FONT, scale, thickness)
    d = _outline_px(scale)
    return int(w) + 2 * d, int(h) + d, int(baseline) + d


def put_text_inplace(canvas: np.ndarray, text: str, org: tuple[float, float], *,
                     color: Color = (255, 255, 255), scale: float = 0.5, thickness: int = 1,
                     outline_color: Color = (0, 0, 0)) -> np.ndarray:
    """Draw ``text`` with a dark outline into ``canvas`` (modified) and return it.

    ``org`` is the bottom-left corner of the text in pixels, as in ``cv2.putText``.  The
    outline is the text stamped at the 8 neighbouring offsets rather than drawn thicker:
    OpenCV 5 renders a larger ``thickness`` as a bolder, *wider* font, so a thick outline
    would not line up with the glyphs.
    """
    x, y = int(round(org[0])), int(round(org[1]))
    d = _outline_px(scale)
    for ox, oy in ((-d, -d), (0, -d), (d, -d), (-d, 0), (d, 0), (-d, d), (0, d), (d, d)):
        cv2.putText(canvas, text, (x + ox, y + oy), FONT, scale, outline_color, thickness, cv2.LINE_AA)
    cv2.putText(canvas, text, (x, y), FONT, scale, color, thickness, cv2.LINE_AA)
    return canvas


def put_text(image: Any, text: str, org: tuple[float, float], *, color: Sequence[int] = (255, 255, 255),
             scale: float = 0.5, thickness: int = 1, outline_color: Sequence[int] = (0, 0, 0)) -> np.ndarray:
    """A copy of ``image`` with ``text`` drawn at ``org`` (bottom-left, pixels) with a dark outline.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame); not modified.
    text:
        ASCII text (Hershey fonts have no other glyphs).
    org:
        ``(x, y)`` of the text's bottom-left corner in pixels.
    color, outline_color:
        BGR fill and outline colours.
    scale:
        ``cv2.putText`` font scale.
    thickness:
        Stroke thickness in pixels (in OpenCV 5, 2 and more select a bold weight).
    """
    canvas = as_canvas(image)
    return put_text_inplace(canvas, str(text), org, color=as_color(color), scale=positive_number(scale, "scale"),
                            thickness=max(1, int(thickness)), outline_color=as_color(outline_color, "outline_color"))
