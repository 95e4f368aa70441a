"""Side-by-side mosaics, for the ``compare`` command (several dense backends on one frame)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.viz._common import as_color, as_image, put_text_inplace, text_size

__all__ = ["tile_grid", "MISSING_CELL_COLOR"]

#: Fill of a cell whose image is None (no result from that backend on this frame).
MISSING_CELL_COLOR = (128, 128, 128)


def _positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"{name}: expected a positive integer, got {value!r}", key=name)
    return int(value)


def _fit(image: np.ndarray, cell_w: int, cell_h: int, keep_aspect: bool, background: tuple[int, int, int]) -> np.ndarray:
    h, w = image.shape[:2]
    if (w, h) == (cell_w, cell_h):
        return image
    if not keep_aspect:
        interp = cv2.INTER_AREA if w > cell_w and h > cell_h else cv2.INTER_LINEAR
        return cv2.resize(image, (cell_w, cell_h), interpolation=interp)
    s = min(cell_w / w, cell_h / h)
    nw, nh = max(1, int(round(w * s))), max(1, int(round(h * s)))
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    out = np.empty((cell_h, cell_w, 3), np.uint8)
    out[:] = background
    y0, x0 = (cell_h - nh) // 2, (cell_w - nw) // 2
    out[y0:y0 + nh, x0:x0 + nw] = resized
    return out


def tile_grid(images: Sequence[Any], titles: Sequence[str] | None = None, *, columns: int | None = None,
              cell_size: tuple[int, int] | None = None, title_height_px: int | None = None,
              keep_aspect: bool = False, background: Sequence[int] = (0, 0, 0)) -> np.ndarray:
    """Tile images into one mosaic, each cell with a title bar above it.

    Parameters
    ----------
    images:
        ``(H, W, 3)`` uint8 BGR arrays, ``(H, W)`` uint8 grey arrays, Frames, or None (a grey
        cell labelled "no image": e.g. a backend that failed on this frame).
    titles:
        One title per image (e.g. the backend names), or None for no title bars.
    columns:
        Cells per row; None picks ``ceil(sqrt(n))``.
    cell_size:
        ``(width, height)`` of every cell's image area in pixels; None uses the first image's
        size.  Every image is resized to it (stretched, or letterboxed with ``keep_aspect``).
    title_height_px:
        Height of each title bar; None picks one from the cell height (about 7 %, at least 18).
    keep_aspect:
        Letterbox instead of stretching when an image's aspect ratio differs from the cell's.
    background:
        BGR of title bars, letterbox borders and unused cells at the end of the last row.

    Returns
    -------
    ``(rows * (cell_h + title_h), columns * cell_w, 3)`` uint8 BGR.
    """
    items = list(images)
    if not items:
        raise ShapeError("images: expected at least one image, got an empty sequence")
    if titles is not None:
        titles = [str(t) for t in titles]
        if len(titles) != len(items):
            raise ShapeError(f"titles: expected {len(items)} titles (one per image), got {len(titles)}")
    arrays = [None if im is None else as_image(im, f"images[{i}]") for i, im in enumerate(items)]
    cell_w, cell_h = _cell_size(arrays, cell_size)
    n = len(arrays)
    cols = math.ceil(math.sqrt(n)) if columns is None else _positive_int(columns, "columns")
    cols = min(cols, n)
    rows = math.ceil(n / cols)
    bg = as_color(background, "background")
    if titles is None:
        bar_h = 0
    elif title_height_px is None:
        bar_h = max(18, int(round(cell_h * 0.07)))
    else:
        bar_h = _positive_int(title_height_px, "title_height_px")
    step_h = cell_h + bar_h
    out = np.empty((rows * step_h, cols * cell_w, 3), np.uint8)
    out[:] = bg
    font_scale = max(0.35, min(1.0, (bar_h - 6) / 24.0)) if bar_h else 0.0
    for i, arr in enumerate(arrays):
        r, c = divmod(i, cols)
        y0, x0 = r * step_h, c * cell_w
        _fill_cell(out[y0 + bar_h:y0 + step_h, x0:x0 + cell_w], arr, keep_aspect, bg)
        if bar_h and titles is not None and titles[i]:
            _title_inplace(out[y0:y0 + bar_h, x0:x0 + cell_w], titles[i], font_scale)
    return out


def _cell_size(arrays: list[np.ndarray | None], cell_size: tuple[int, int] | None) -> tuple[int, int]:
    """``(width, height)`` of a cell: ``cell_size`` checked, or the first image's size."""
    if cell_size is None:
        first = next((a for a in arrays if a is not None), None)
        if first is None:
            raise ShapeError("cell_size: expected a (width, height) when every image is None")
        return int(first.shape[1]), int(first.shape[0])
    try:
        cw, ch = cell_size
    except (TypeError, ValueError):
        raise ConfigError(f"cell_size: expected (width, height), got {cell_size!r}", key="cell_size") from None
    return _positive_int(cw, "cell_size[0]"), _positive_int(ch, "cell_size[1]")


def _fill_cell(cell: np.ndarray, arr: np.ndarray | None, keep_aspect: bool, bg: Any) -> None:
    """One cell's image (fitted), or a grey "no image" cell."""
    cell_h, cell_w = cell.shape[:2]
    if arr is None:
        cell[:] = MISSING_CELL_COLOR
        scale = max(0.35, min(1.0, cell_h / 480.0))
        tw, th, _ = text_size("no image", scale)
        put_text_inplace(cell, "no image", ((cell_w - tw) / 2.0, (cell_h + th) / 2.0), scale=scale)
    else:
        cell[:] = _fit(arr, cell_w, cell_h, keep_aspect, bg)


def _title_inplace(bar: np.ndarray, text: str, font_scale: float) -> None:
    """A title centred in its bar, shortened with "..." when it does not fit."""
    bar_h, cell_w = bar.shape[:2]
    tw, th, _ = text_size(text, font_scale)
    while tw > cell_w - 8 and len(text) > 4:
        text = text[:-4] + "..."
        tw, th, _ = text_size(text, font_scale)
    put_text_inplace(bar, text, (max(4.0, (cell_w - tw) / 2.0), (bar_h + th) / 2.0), scale=font_scale)
