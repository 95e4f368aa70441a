"""Label blocks that never overlap: one block of text lines per box, placed beside it.

Every overlay that writes text next to a box (detections, tracks, threats) hands a
:class:`Label` to :func:`layout_labels` instead of drawing at a fixed offset; the layout tries
the places a reader looks first (below the box, above it, to its right, to its left, inside its
top edge), keeps each block inside the frame, and moves on when a place would cover a block
already placed or a region to keep clear (the command HUD, the FOE marker).  Only when no free
place exists on the whole frame does a block overlap, and then as little as possible.

All numbers shown next to a box use one format, shared with the HUD and the ground-station page:
:func:`format_ttc` (``"TTC 1.8 s"``, ``"TTC -"`` for unknown, never ``inf``) and
:func:`format_bearing` (``"+14 deg"``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from flowavoid.viz._common import Color, put_text_inplace, text_size

__all__ = [
    "Label",
    "PlacedLabel",
    "Rect",
    "format_ttc",
    "format_bearing",
    "format_signed",
    "label_font_scale",
    "layout_labels",
    "draw_labels_inplace",
    "rects_intersect",
    "legible",
]

#: ``(x0, y0, x1, y1)`` integer pixels, ``x1`` / ``y1`` exclusive.
Rect = tuple[int, int, int, int]

_GAP_PX = 2
_MIN_SCALE = 0.3
_BLOCK_ALPHA = 0.45


def format_ttc(ttc_s: float | None) -> str:
    """``"TTC 1.8 s"``, or ``"TTC -"`` when not approaching (None, inf, NaN or not positive).

    >>> format_ttc(1.83), format_ttc(float("inf"))
    ('TTC 1.8 s', 'TTC -')
    """
    if ttc_s is None or not math.isfinite(ttc_s) or ttc_s <= 0:
        return "TTC -"
    return f"TTC {ttc_s:.1f} s"


def format_signed(value: float | None, digits: int = 2) -> str:
    """``value`` with its sign and ``digits`` decimals; a value that rounds to zero reads ``+0.00``
    (never ``-0.00``), an unknown one ``-``.

    >>> format_signed(0.304), format_signed(-0.001), format_signed(-12.04, 1), format_signed(None)
    ('+0.30', '+0.00', '-12.0', '-')
    """
    if value is None or not math.isfinite(value):
        return "-"
    rounded = float(f"{value:.{digits}f}") + 0.0  # -0.0 + 0.0 is +0.0
    return f"{rounded:+.{digits}f}"


def format_bearing(bearing_deg: float | None) -> str:
    """``"+14 deg"`` (positive right of the nose), ``"- deg"`` when unknown.

    >>> format_bearing(14.4), format_bearing(-3.6)
    ('+14 deg', '-4 deg')
    """
    if bearing_deg is None or not math.isfinite(bearing_deg):
        return "- deg"
    return f"{format_signed(bearing_deg, 0)} deg"


def label_font_scale(width_px: int, height_px: int) -> float:
    """A font scale sized to the frame: 0.5 at 640x480, smaller on narrow or short frames.

    Limited by the height (as the HUD) and by the width, so a label of ~14 characters stays
    under a quarter of a 240-pixel-wide frame.
    """
    by_height = height_px / 960.0
    by_width = width_px / 1280.0
    return float(min(1.2, max(_MIN_SCALE, min(by_height, by_width))))


def rects_intersect(a: Rect, b: Rect) -> bool:
    """Whether two half-open rectangles share at least one pixel."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _overlap_area(a: Rect, b: Rect) -> int:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(0, w) * max(0, h)


@dataclass(frozen=True)
class Label:
    """Text lines that belong to one box.

    Attributes
    ----------
    lines:
        The text, one entry per line (ASCII: the Hershey fonts have no other glyphs).
    color:
        BGR of the text (usually the box's colour).
    box:
        ``(x0, y0, x1, y1)`` of the box in the canvas's pixels.
    """

    lines: tuple[str, ...]
    color: Color
    box: tuple[float, float, float, float]


@dataclass(frozen=True)
class PlacedLabel:
    """A :class:`Label` with where it is drawn (``rect``, inside the frame) and its font scale."""

    label: Label
    rect: Rect
    scale: float


def _fit(label: Label, scale: float, width: int) -> tuple[tuple[str, ...], float, int, int]:
    """The lines, scale and block size, shrinking then truncating so the block fits ``width``."""
    lines = tuple(label.lines)
    pad = max(1, int(round(2 * scale / 0.5)))
    while True:
        sizes = [text_size(t, scale) for t in lines]
        bw = max(s[0] for s in sizes) + 2 * pad
        if bw <= width or scale <= _MIN_SCALE:
            break
        scale = max(_MIN_SCALE, scale * 0.85)
    while bw > width and any(len(t) > 1 for t in lines):
        lines = tuple(t[:-1] if len(t) > 1 and text_size(t, scale)[0] + 2 * pad > width else t for t in lines)
        sizes = [text_size(t, scale) for t in lines]
        bw = max(s[0] for s in sizes) + 2 * pad
    bh = sum(s[1] + s[2] for s in sizes) + 2 * pad
    return lines, scale, min(bw, width), bh


def _clamp(x: float, y: float, bw: int, bh: int, w: int, h: int) -> Rect:
    x0 = int(round(min(max(x, 0.0), max(0, w - bw))))
    y0 = int(round(min(max(y, 0.0), max(0, h - bh))))
    return (x0, y0, min(w, x0 + bw), min(h, y0 + bh))


def _candidates(box: Sequence[float], bw: int, bh: int, w: int, h: int) -> list[Rect]:
    x0, y0, x1, y1 = box
    g = _GAP_PX
    places = [(x0, y1 + g), (x0, y0 - g - bh), (x1 - bw, y1 + g), (x1 - bw, y0 - g - bh),
              (x1 + g, y0), (x0 - g - bw, y0), (x1 + g, y1 - bh), (x0 - g - bw, y1 - bh), (x0 + g, y0 + g)]
    return [_clamp(x, y, bw, bh, w, h) for x, y in places]


def _scan(box: Sequence[float], bw: int, bh: int, w: int, h: int) -> list[Rect]:
    """Every place on a coarse grid, nearest to the box first."""
    step_x, step_y = max(2, bw // 6), max(2, bh // 4)
    cx, cy = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0
    rects = {_clamp(x, y, bw, bh, w, h) for y in range(0, max(1, h - bh + 1), step_y)
             for x in range(0, max(1, w - bw + 1), step_x)}
    return sorted(rects, key=lambda r: (r[0] + bw / 2.0 - cx) ** 2 + (r[1] + bh / 2.0 - cy) ** 2)


def layout_labels(labels: Iterable[Label], frame_size: tuple[int, int], *, scale: float | None = None,
                  keep_clear: Iterable[Rect] = ()) -> list[PlacedLabel]:
    """Place each label beside its box, inside the frame, without covering another.

    Parameters
    ----------
    labels:
        The blocks to place, most important first (earlier ones get the better places).
    frame_size:
        ``(width, height)`` of the canvas in pixels.
    scale:
        Font scale; None picks :func:`label_font_scale` for the frame.
    keep_clear:
        Rectangles no label may cover when a free place exists (HUD panel, FOE marker).

    Returns
    -------
    One :class:`PlacedLabel` per label, in order.  Rectangles are inside the frame; they do not
    intersect each other or ``keep_clear`` unless the frame has no free place left.
    """
    w, h = int(frame_size[0]), int(frame_size[1])
    base = label_font_scale(w, h) if scale is None else float(scale)
    taken: list[Rect] = list(keep_clear)
    placed: list[PlacedLabel] = []
    for label in labels:
        if not label.lines:
            continue
        lines, s, bw, bh = _fit(label, base, w)
        bh = min(bh, h)
        chosen = None
        for rect in (*_candidates(label.box, bw, bh, w, h), *_scan(label.box, bw, bh, w, h)):
            if not any(rects_intersect(rect, t) for t in taken):
                chosen = rect
                break
        if chosen is None:  # a crowded frame: the place covering the least
            options = _candidates(label.box, bw, bh, w, h)
            chosen = min(options, key=lambda r: sum(_overlap_area(r, t) for t in taken))
        taken.append(chosen)
        placed.append(PlacedLabel(Label(lines, label.color, label.box), chosen, s))
    return placed


def legible(color: Color, min_luma: float = 150.0) -> Color:
    """``color`` lightened toward white until its luma (BT.601) reaches ``min_luma``, so text in a
    dark track colour (a deep blue) still reads on the darkened label block; hue is kept.

    >>> legible((255, 255, 255)), legible((255, 0, 0))
    ((255, 255, 255), (255, 136, 136))
    """
    b, g, r = (float(c) for c in color)
    luma = 0.114 * b + 0.587 * g + 0.299 * r
    if luma >= min_luma:
        return color
    t = (min_luma - luma) / (255.0 - luma)
    mix = [int(round(c + (255.0 - c) * t)) for c in (b, g, r)]
    return (mix[0], mix[1], mix[2])


def draw_labels_inplace(canvas: np.ndarray, placed: Iterable[PlacedLabel]) -> np.ndarray:
    """Draw placed label blocks into ``canvas`` (modified): a darkened block, then the lines (in the
    box's colour, lightened where it would be too dark to read: :func:`legible`)."""
    for p in placed:
        x0, y0, x1, y1 = p.rect
        region = canvas[y0:y1, x0:x1]
        np.multiply(region, 1.0 - _BLOCK_ALPHA, out=region, casting="unsafe")
        pad = max(1, int(round(2 * p.scale / 0.5)))
        y = y0 + pad
        for text in p.label.lines:
            _, th, base = text_size(text, p.scale)
            y += th
            put_text_inplace(canvas, text, (x0 + pad, y), color=legible(p.label.color), scale=p.scale)
            y += base
    return canvas
