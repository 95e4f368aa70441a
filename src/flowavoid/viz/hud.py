"""Heads-up display: the study's ROI steering overlay and a compact command panel.

Both functions return a new image; the public ``*_inplace`` twins draw into a canvas the
caller owns (used by :class:`~flowavoid.viz.annotate.Annotator`), and :func:`command_panel_rect`
says where the command panel goes, so labels can keep clear of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.types import Command, CommandLabel
from flowavoid.viz._common import Color, as_box, as_canvas, as_color, put_text_inplace, text_size
from flowavoid.viz.labels import format_signed, label_font_scale

__all__ = ["draw_roi_steering", "draw_command", "LABEL_COLORS", "label_text", "roi_steering_inplace",
           "command_inplace", "command_panel_rect"]

#: Colour of each command label in the HUD (BGR): go green, turn / climb yellow, stop red.
LABEL_COLORS: dict[str, Color] = {
    "FORWARD": (0, 220, 0),
    "LEFT": (0, 230, 255), "RIGHT": (0, 230, 255), "UP": (0, 230, 255), "DOWN": (0, 230, 255),
    "BRAKE": (0, 140, 255), "HOVER": (0, 140, 255),
    "LAND": (0, 0, 255), "STOP": (0, 0, 255),
}
_BAR_HIGH_COLOR: Color = (0, 0, 255)   # the half with more flow (the obstacle side)
_BAR_LOW_COLOR: Color = (0, 200, 0)    # the half with less flow (the free side)
_PANEL_ALPHA = 0.55
_CORNERS = ("tl", "tr", "bl", "br")


def label_text(label: Any) -> str:
    """A command label (a :class:`CommandLabel`, a string or None) as display text."""
    if label is None:
        return ""
    if isinstance(label, CommandLabel):
        return label.value
    return str(label)


def _value(v: Any, name: str) -> float | None:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ShapeError(f"{name}: expected a number or None, got {v!r}")
    return float(v)


def _fmt(v: float | None) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.1f}"


def roi_steering_inplace(canvas: np.ndarray, roi: tuple[float, float, float, float], left: float | None,
                          right: float | None, label: str, *, color: Color, thickness: int) -> np.ndarray:
    h, w = canvas.shape[:2]
    x0, y0, x1, y1 = roi
    x0, x1 = min(max(x0, 0.0), w - 1.0), min(max(x1, 0.0), w - 1.0)
    y0, y1 = min(max(y0, 0.0), h - 1.0), min(max(y1, 0.0), h - 1.0)
    p0, p1 = (int(round(x0)), int(round(y0))), (int(round(x1)), int(round(y1)))
    xm = int(round((x0 + x1) / 2.0))
    cv2.rectangle(canvas, p0, p1, color, thickness, cv2.LINE_8)
    cv2.line(canvas, (xm, p0[1]), (xm, p1[1]), color, thickness, cv2.LINE_8)
    scale = label_font_scale(w, h)
    roi_h = max(1.0, y1 - y0)
    half_w = max(1.0, (x1 - x0) / 2.0)
    if left is not None or right is not None:
        vals = [v if v is not None and math.isfinite(v) and v > 0 else 0.0 for v in (left, right)]
        top = max(vals) or 1.0
        bar_w = max(2, int(half_w * 0.25))
        bar_max_h = 0.45 * roi_h
        for side, (v, raw) in enumerate(zip(vals, (left, right))):
            cx = x0 + half_w * (0.5 + side)
            bar_h = bar_max_h * v / top
            bar_color = _BAR_HIGH_COLOR if v == max(vals) and v > min(vals) else _BAR_LOW_COLOR
            bx0, bx1 = int(round(cx - bar_w / 2)), int(round(cx + bar_w / 2))
            by1 = int(round(y1 - thickness - 2))
            by0 = int(round(by1 - bar_h))
            if bar_h >= 1:
                cv2.rectangle(canvas, (bx0, by0), (bx1, by1), bar_color, -1, cv2.LINE_8)
            text = f"{'LR'[side]} {_fmt(raw)}"
            tw, th, _ = text_size(text, scale)
            put_text_inplace(canvas, text, (cx - tw / 2.0, max(by0 - 4, y0 + th + 4)), color=(255, 255, 255), scale=scale)
    text = label.upper()
    if text:
        big = scale * 1.4
        tw, th, _ = text_size(text, big, 2)
        arrow_len = max(12.0, min(half_w * 0.6, 60.0))
        ay = y0 - th - 14 if y0 - th - 14 - arrow_len * 0.3 > 0 else y0 + 16 + th
        mid = (x0 + x1) / 2.0
        direction = {"LEFT": (-1, 0), "RIGHT": (1, 0), "FORWARD": (0, -1), "UP": (0, -1), "DOWN": (0, 1)}.get(text)
        label_color = LABEL_COLORS.get(text, (255, 255, 255))
        if direction is not None:
            dx, dy = direction
            start = (mid - dx * arrow_len / 2.0, ay - dy * arrow_len / 2.0)
            end = (mid + dx * arrow_len / 2.0, ay + dy * arrow_len / 2.0)
            for col, thick in (((0, 0, 0), 6), (label_color, 3)):
                cv2.arrowedLine(canvas, (int(round(start[0])), int(round(start[1]))),
                                (int(round(end[0])), int(round(end[1]))), col, thick, cv2.LINE_AA, 0, 0.35)
        ty = ay + th / 2.0 + (arrow_len / 2.0 + 6 if direction is not None and direction[1] else 0)
        tx = mid - tw / 2.0
        if direction is not None and direction[0]:
            tx = mid + arrow_len / 2.0 + 8 if direction[0] > 0 else mid - arrow_len / 2.0 - 8 - tw
        put_text_inplace(canvas, text, (tx, ty), color=label_color, scale=big, thickness=2)
    return canvas


def draw_roi_steering(image: Any, roi_xyxy: Any, left_value: float | None = None, right_value: float | None = None,
                      label: str | CommandLabel = "", *, color: Sequence[int] = (0, 0, 0),
                      thickness: int = 2) -> np.ndarray:
    """A copy of ``image`` with the study's ROI steering overlay.

    The region of interest is a black rectangle split at its vertical midline; each half shows
    a bar proportional to its flow-magnitude sum (the larger one red: the obstacle side; the
    smaller one green: the free side) and the value as text; the decision is an arrow (LEFT,
    RIGHT, FORWARD / UP, DOWN) with its label.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame); not modified.
    roi_xyxy:
        ``(x_min, y_min, x_max, y_max)`` in pixels; clipped to the image.
    left_value, right_value:
        Flow-magnitude sums (pixels, summed over points or pixels) in the left and right halves;
        None draws no bars.
    label:
        The decision, e.g. ``"LEFT"`` or a :class:`~flowavoid.types.CommandLabel`; empty draws
        none.
    color:
        BGR of the rectangle and midline (the study's black by default).
    thickness:
        Line thickness in pixels.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    canvas = as_canvas(image)
    roi = as_box(roi_xyxy, "roi_xyxy")
    return roi_steering_inplace(canvas, roi, _value(left_value, "left_value"), _value(right_value, "right_value"),
                                 label_text(label), color=as_color(color), thickness=max(1, int(thickness)))


def _truncate(text: str, max_chars: int) -> str:
    text = " ".join(str(text).split())
    if len(text) <= max_chars:
        return text
    return text[: max(0, max_chars - 3)].rstrip() + "..."


#: Frames shorter than this get the compact HUD (label and the non-zero motions; no reason line).
COMPACT_HUD_BELOW_PX = 300


def near_field_text(looming: Any, corridor_occupancy: float | None) -> str:
    """One HUD line: the frame-wide time to contact (issue 10) and how much of the corridor is covered.

    >>> from flowavoid.types import Looming
    >>> near_field_text(Looming(ttc_s=1.25, confidence=0.9, valid=True, source="frame"), 0.62)
    'loom 1.2 s frame | corridor 62%'
    >>> near_field_text(None, None)
    ''
    """
    parts = []
    ttc = getattr(looming, "ttc_s", None)
    if looming is not None and getattr(looming, "valid", False):
        timed = ttc is not None and np.isfinite(ttc)
        parts.append(f"loom {ttc:.1f} s {getattr(looming, 'source', '') or '-'}" if timed else "loom -")
    if corridor_occupancy is not None:
        parts.append(f"corridor {100.0 * float(corridor_occupancy):.0f}%")
    return " | ".join(parts)


def _command_lines(command: Command, max_reason_chars: int, compact: bool = False,
                   extra: str = "") -> list[tuple[str, Color, float]]:
    label = command.label.value
    white = (255, 255, 255)
    lines: list[tuple[str, Color, float]] = [(label, LABEL_COLORS.get(label, white), 1.3 if compact else 1.5)]
    if extra:
        lines.append((extra, (120, 220, 255), 1.0))
    if compact:
        lines.append((f"fwd {format_signed(command.forward_mps, 2)} lat {format_signed(command.lateral_mps, 2)} m/s",
                      white, 1.0))
        more = [f"vert {format_signed(command.vertical_mps, 2)}" if command.vertical_mps else "",
                f"yaw {format_signed(command.yaw_rate_dps, 1)} dps" if command.yaw_rate_dps else ""]
        if any(more):
            lines.append((" ".join(m for m in more if m), white, 1.0))
        return lines
    lines.append((f"fwd {format_signed(command.forward_mps, 2)} lat {format_signed(command.lateral_mps, 2)} "
                  f"vert {format_signed(command.vertical_mps, 2)} m/s", white, 1.0))
    lines.append((f"yaw {format_signed(command.yaw_rate_dps, 1)} dps", white, 1.0))
    if command.reason:
        lines.append((_truncate(command.reason, max_reason_chars), (200, 200, 200), 0.9))
    return lines


def _panel(w: int, h: int, command: Command, corner: str, max_reason_chars: int,
           font_scale: float | None, extra: str = "") -> tuple[tuple[int, int, int, int], list[tuple[str, Color, float]], list, float, int]:
    base = label_font_scale(w, h) if font_scale is None else font_scale
    lines = _command_lines(command, max_reason_chars, compact=h < COMPACT_HUD_BELOW_PX, extra=extra)
    pad = max(3, int(round(6 * base / 0.5)))
    sizes = [text_size(text, base * rel, 2 if rel > 1 else 1) for text, _, rel in lines]
    panel_w = max(s[0] for s in sizes) + 2 * pad
    panel_h = sum(s[1] + s[2] + pad // 2 for s in sizes) + pad + pad // 2
    margin = max(2, int(round(6 * base / 0.5)))
    px0 = margin if corner[1] == "l" else w - panel_w - margin
    py0 = margin if corner[0] == "t" else h - panel_h - margin
    return (px0, py0, px0 + panel_w, py0 + panel_h), lines, sizes, base, pad


def command_panel_rect(frame_size: tuple[int, int], command: Command, *, corner: str = "tl",
                       max_reason_chars: int = 48, font_scale: float | None = None,
                       extra: str = "") -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)`` the command panel of :func:`draw_command` covers, clipped to the frame."""
    w, h = int(frame_size[0]), int(frame_size[1])
    (x0, y0, x1, y1), *_ = _panel(w, h, command, corner, max_reason_chars, font_scale, extra)
    return (max(0, x0), max(0, y0), min(w, x1), min(h, y1))


def command_inplace(canvas: np.ndarray, command: Command, *, corner: str, max_reason_chars: int,
                    font_scale: float | None, extra: str = "") -> np.ndarray:
    """The command panel into ``canvas`` (modified); see :func:`draw_command`.

    ``extra`` is one more line under the label (:func:`near_field_text`).
    """
    h, w = canvas.shape[:2]
    (px0, py0, px1, py1), lines, sizes, base, pad = _panel(w, h, command, corner, max_reason_chars, font_scale, extra)
    # darken the panel area (clipped to the image) so the text reads on any background
    cx0, cy0 = max(0, px0), max(0, py0)
    cx1, cy1 = min(w, px1), min(h, py1)
    if cx1 > cx0 and cy1 > cy0:
        region = canvas[cy0:cy1, cx0:cx1]
        np.multiply(region, 1.0 - _PANEL_ALPHA, out=region, casting="unsafe")
    y = py0 + pad
    for (text, color, rel), (_, th, base_line) in zip(lines, sizes):
        y += th
        put_text_inplace(canvas, text, (px0 + pad, y), color=color, scale=base * rel, thickness=2 if rel > 1 else 1)
        y += base_line + pad // 2
    return canvas


def draw_command(image: Any, command: Command | None, *, corner: str = "tl", max_reason_chars: int = 48,
                 font_scale: float | None = None) -> np.ndarray:
    """A copy of ``image`` with a compact command HUD in one corner.

    The panel reads, top to bottom: the label (coloured by :data:`LABEL_COLORS`), forward /
    lateral / vertical velocities in m/s, the yaw rate in degrees per second, and the reason
    (whitespace collapsed, truncated with ``...``).  On frames under
    :data:`COMPACT_HUD_BELOW_PX` rows the panel is compact: the label, forward / lateral speed,
    and vertical speed and yaw rate only when non-zero.  ``command=None`` returns a plain copy.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame); not modified.
    command:
        :class:`~flowavoid.types.Command` or None.
    corner:
        ``"tl"``, ``"tr"``, ``"bl"`` or ``"br"``.
    max_reason_chars:
        Longest reason shown, in characters (at least 4).
    font_scale:
        ``cv2.putText`` scale of the body text; None picks one from the image height.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    canvas = as_canvas(image)
    if command is None:
        return canvas
    if not isinstance(command, Command):
        raise ShapeError(f"command: expected a Command or None, got {type(command).__name__}")
    if corner not in _CORNERS:
        raise ConfigError(f"corner: expected one of {', '.join(_CORNERS)}, got {corner!r}", key="corner")
    if isinstance(max_reason_chars, bool) or not isinstance(max_reason_chars, (int, np.integer)) or max_reason_chars < 4:
        raise ConfigError(f"max_reason_chars: expected an integer >= 4, got {max_reason_chars!r}", key="max_reason_chars")
    if font_scale is not None and (not isinstance(font_scale, (int, float)) or not 0 < font_scale < 10):
        raise ConfigError(f"font_scale: expected a number in (0, 10) or None, got {font_scale!r}", key="font_scale")
    return command_inplace(canvas, command, corner=corner, max_reason_chars=int(max_reason_chars),
                            font_scale=None if font_scale is None else float(font_scale))
