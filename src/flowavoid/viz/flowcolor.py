"""Colour codings of dense optical flow.

Two codings:

* :func:`flow_to_hsv`: the study's HSV rendering (OpenCV sample ``draw_hsv``): hue =
  direction, saturation 255, value = magnitude.  Black where nothing moves.
* :func:`flow_to_color`: the Middlebury colour wheel of Baker et al. (2011), the coding used
  by the flow benchmarks: hue = direction along a 55-entry wheel (red right, yellow-orange
  down, cyan left, violet up), saturation = magnitude, white where nothing moves.

Directions are in image coordinates (x right, y down), so "90 degrees" points *down*.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import cv2
import numpy as np

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.viz._common import as_canvas, as_color, as_flow, as_image, positive_number

__all__ = [
    "flow_hsv_channels",
    "flow_to_hsv",
    "flow_to_color",
    "middlebury_wheel",
    "color_wheel_legend",
    "with_legend",
    "CORNERS",
]

#: Segment lengths of the Middlebury colour wheel (Baker et al., "A Database and Evaluation
#: Methodology for Optical Flow", IJCV 2011): red-yellow, yellow-green, green-cyan,
#: cyan-blue, blue-magenta, magenta-red.
WHEEL_SEGMENTS = (("RY", 15), ("YG", 6), ("GC", 4), ("CB", 11), ("BM", 13), ("MR", 6))

#: Angular resolution of the colour LUT: 10 bins per degree.
_LUT_BINS_PER_DEG = 10
#: Saturation levels of the colour LUT for radii 0..1 (one more bin holds radii above 1).
_LUT_RADIUS_LEVELS = 255
#: Middlebury convention: vectors longer than the normalising radius are dimmed to 75 %.
_OVERFLOW_DIM = 0.75

CORNERS = ("tl", "tr", "bl", "br")


def middlebury_wheel() -> np.ndarray:
    """The Middlebury colour wheel, ``(55, 3)`` float64 **RGB** in 0..255.

    Entry 0 is pure red (flow pointing right); the entries run clockwise on screen (through
    yellow at flow pointing down, cyan pointing left, blue-magenta pointing up).
    """
    n = sum(length for _, length in WHEEL_SEGMENTS)
    wheel = np.zeros((n, 3))
    start = 0
    # (channel held at 255, channel ramped, ramp up?) for each segment, in RGB indices
    plan = ((0, 1, True), (1, 0, False), (1, 2, True), (2, 1, False), (2, 0, True), (0, 2, False))
    for (_, length), (held, ramped, rising) in zip(WHEEL_SEGMENTS, plan):
        ramp = np.floor(255.0 * np.arange(length) / length)
        wheel[start:start + length, held] = 255.0
        wheel[start:start + length, ramped] = ramp if rising else 255.0 - ramp
        start += length
    return wheel


@lru_cache(maxsize=1)
def _color_lut() -> np.ndarray:
    """``(A * (R + 2),)`` uint32: packed BGRA colour for (angle bin, radius bin); built once per process.

    Packing each colour into one 32-bit word lets :func:`flow_to_color` gather all three
    channels with a single ``np.take`` (about 6x faster than fancy-indexing ``(N, 3)`` rows).
    Angle bin ``a`` covers ``a / 10`` degrees (0..360 inclusive); radius bin ``r`` in
    ``0..R`` is the normalised radius ``r / R``; bin ``R + 1`` holds radii above 1.
    """
    wheel = middlebury_wheel()
    ncols = wheel.shape[0]
    deg = np.arange(360 * _LUT_BINS_PER_DEG + 1) / _LUT_BINS_PER_DEG
    # Baker's reference maps the full circle onto wheel positions 0..ncols-1 (fk = (a+1)/2*(ncols-1)),
    # with theta = 0 at the wheel's first entry; we keep that so our images match the benchmark tools.
    fk = deg / 360.0 * (ncols - 1)
    k0 = np.floor(fk).astype(np.intp)
    k1 = (k0 + 1) % ncols
    f = (fk - k0)[:, None]
    col = (1.0 - f) * wheel[k0 % ncols] + f * wheel[k1]  # (A, 3) RGB 0..255
    rad = (np.arange(_LUT_RADIUS_LEVELS + 1) / _LUT_RADIUS_LEVELS)[None, :, None]
    inside = 255.0 - rad * (255.0 - col[:, None, :])  # towards white at zero radius
    over = (col * _OVERFLOW_DIM)[:, None, :]
    lut = np.concatenate([inside, over], axis=1)  # (A, R + 2, 3)
    bgr = np.floor(lut + 1e-9).clip(0, 255).astype(np.uint8)[..., ::-1].reshape(-1, 3)  # RGB -> BGR
    bgra = np.zeros((bgr.shape[0], 4), np.uint8)
    bgra[:, :3] = bgr
    bgra[:, 3] = 255
    return bgra.view(np.uint32).reshape(-1)


def _polar(flow: np.ndarray, valid: np.ndarray | None, *,
           degrees: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Magnitude (px/frame), angle (degrees in [0, 360), or radians) and the usable-pixel mask (None: all)."""
    fx = flow[..., 0]
    fy = flow[..., 1]
    usable: np.ndarray | None = None
    if not np.isfinite(flow).all():  # fast path: one reduction; the per-pixel mask only when needed
        finite = np.isfinite(flow).all(axis=2)
        usable = finite
        fx = np.where(finite, fx, 0.0).astype(np.float32)
        fy = np.where(finite, fy, 0.0).astype(np.float32)
    if valid is not None:
        usable = valid if usable is None else (usable & valid)
    mag, ang = cv2.cartToPolar(np.ascontiguousarray(fx), np.ascontiguousarray(fy), angleInDegrees=degrees)
    return mag, ang, usable


def _check_valid(valid: Any, shape: tuple[int, int]) -> np.ndarray | None:
    if valid is None:
        return None
    if not isinstance(valid, np.ndarray) or valid.shape != shape:
        got = valid.shape if isinstance(valid, np.ndarray) else type(valid).__name__
        raise ShapeError(f"valid: expected a bool array of shape {shape}, got {got}")
    return valid.astype(bool, copy=False)


def _max_magnitude(value: Any) -> float | None:
    return None if value is None else positive_number(value, "max_magnitude")


def flow_hsv_channels(flow: Any, *, max_magnitude: float | None = None, study_hue_bug: bool = False,
                      valid: np.ndarray | None = None) -> np.ndarray:
    """The HSV image of :func:`flow_to_hsv` before conversion to BGR.

    Parameters
    ----------
    flow:
        :class:`~flowavoid.types.FlowField` or ``(H, W, 2)`` float array, x then y, px/frame.
    max_magnitude:
        None: value = magnitude min-max normalised over the frame (``cv2.NORM_MINMAX``, so the
        largest vector gets 255 and the smallest 0).  A number (px/frame): value =
        ``255 * magnitude / max_magnitude``, clipped to 255; comparable across frames.
    study_hue_bug:
        False (default): hue = direction in degrees / 2, OpenCV's 8-bit hue range 0..179.
        True: the study's mapping ``angle_rad * 180 / (pi / 2)`` (four times too large),
        reproduced exactly: truncated and wrapped mod 256 as numpy's cast into the study's
        uint8 array did on x86.  The hue channel then holds 0..255 as the study's array did;
        ``cv2.cvtColor(HSV2BGR)`` reads values of 180 and more as hue - 180 (its own rounding
        differs from an exact mod 180 by one level in some pixels, so we leave the wrap to it).
        Use it only to render the study's baseline as it looked.
    valid:
        Optional ``(H, W)`` bool; False pixels (and non-finite flow) get value 0 and are left
        out of the normalisation.

    Returns
    -------
    ``(H, W, 3)`` uint8 HSV: hue 0..179 (0..255 with ``study_hue_bug``), saturation 255, value 0..255.  Hue and the min-max
    value are truncated, as the study's uint8 assignment truncated; a fixed ``max_magnitude``
    value is rounded.
    """
    arr = as_flow(flow)
    h, w = arr.shape[:2]
    valid_mask = _check_valid(valid, (h, w))
    max_mag = _max_magnitude(max_magnitude)
    mag, ang, usable = _polar(arr, valid_mask, degrees=not study_hue_bug)
    hsv = np.empty((h, w, 3), np.uint8)
    if study_hue_bug:
        # The study's float32 arithmetic, verbatim: radians * 180 / (pi / 2) = 4 x degrees.
        raw = np.floor((ang * 180) / (np.pi / 2))
        # uint8 wrap (mod 256) as the study's assignment did on x86; values >= 180 stay, because
        # cv2's HSV2BGR wraps them itself, with its own rounding (not exactly mod 180)
        hsv[..., 0] = raw.astype(np.int64) % 256
    else:
        hsv[..., 0] = np.minimum(ang * np.float32(0.5), np.float32(179.0)).astype(np.uint8)
    hsv[..., 1] = 255
    if max_mag is None:
        mask_u8 = None if usable is None else usable.astype(np.uint8)
        if mask_u8 is not None and not mask_u8.any():
            value = np.zeros((h, w), np.float32)
        else:
            value = cv2.normalize(mag, None, 0.0, 255.0, cv2.NORM_MINMAX, mask=mask_u8)
    else:
        # rounded, not truncated, so a vector of exactly max_magnitude reaches 255 despite float error
        value = np.rint(np.minimum(mag * np.float32(255.0 / max_mag), np.float32(255.0)))
    if usable is not None:
        value = np.where(usable, value, 0.0)
    hsv[..., 2] = value.astype(np.uint8)
    return hsv


def flow_to_hsv(flow: Any, *, max_magnitude: float | None = None, study_hue_bug: bool = False,
                valid: np.ndarray | None = None) -> np.ndarray:
    """The study's HSV rendering of dense flow, as a BGR image.

    Hue is the flow direction (OpenCV 8-bit hue = degrees / 2, i.e. ``angle * 90 / pi``:
    red = right, yellow-green = down, cyan = left, violet = up), saturation is 255, value is
    the magnitude.

    The study's own code computed ``angle * 180 / (np.pi / 2)``, which is four times the
    correct hue and overflows OpenCV's 0..180 range (so colours cycle about four times around
    the circle).  We use the correct mapping; pass ``study_hue_bug=True`` to reproduce the
    study's images exactly for the ``baseline`` pipeline.

    Parameters
    ----------
    flow:
        :class:`~flowavoid.types.FlowField` or ``(H, W, 2)`` float array, x then y, px/frame.
    max_magnitude:
        None: magnitude normalised min-max over the frame (``cv2.NORM_MINMAX``), as the study
        did.  A number: magnitude / max_magnitude, clipped (px/frame).
    study_hue_bug:
        Reproduce the study's overflowing hue mapping (see :func:`flow_hsv_channels`).
    valid:
        Optional ``(H, W)`` bool; False pixels are drawn black.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    hsv = flow_hsv_channels(flow, max_magnitude=max_magnitude, study_hue_bug=study_hue_bug, valid=valid)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def flow_to_color(flow: Any, *, max_magnitude: float | None = None, valid: np.ndarray | None = None) -> np.ndarray:
    """Middlebury colour coding of dense flow (Baker et al. 2011), as a BGR image.

    Direction picks the hue on the 55-entry Middlebury wheel (right = red, down = yellow-orange,
    left = cyan, up = blue-violet); the length picks the saturation, from white at zero flow to
    the full wheel colour at ``max_magnitude``.  Longer vectors keep their colour dimmed to
    75 %, and unknown vectors (``valid`` False or non-finite) are black, as in the reference
    ``flowToColor``.  Colours come from a lookup table (0.1 degree, 1/255 radius steps) built
    once per process on first use.

    Parameters
    ----------
    flow:
        :class:`~flowavoid.types.FlowField` or ``(H, W, 2)`` float array, x then y, px/frame.
    max_magnitude:
        Normalising radius in px/frame; None uses the largest valid vector of this frame.
    valid:
        Optional ``(H, W)`` bool; False pixels are drawn black.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    arr = as_flow(flow)
    h, w = arr.shape[:2]
    valid_mask = _check_valid(valid, (h, w))
    max_mag = _max_magnitude(max_magnitude)
    mag, ang_deg, usable = _polar(arr, valid_mask)
    if max_mag is None:
        if usable is None:
            biggest = float(mag.max())
        else:
            biggest = float(mag[usable].max()) if usable.any() else 0.0
        max_mag = biggest + 1e-5  # Baker's epsilon: zero flow stays white instead of 0/0
    levels = _LUT_RADIUS_LEVELS
    rad_bin = np.minimum(mag * np.float32(levels / max_mag) + np.float32(0.5), np.float32(levels + 1)).astype(np.intp)
    rad_bin[mag > max_mag] = levels + 1  # strictly longer than the radius: dimmed
    ang_bin = (ang_deg * np.float32(_LUT_BINS_PER_DEG) + np.float32(0.5)).astype(np.intp)
    np.minimum(ang_bin, 360 * _LUT_BINS_PER_DEG, out=ang_bin)
    index = ang_bin * (levels + 2) + rad_bin
    packed = np.take(_color_lut(), index)
    out = cv2.cvtColor(packed.view(np.uint8).reshape(h, w, 4), cv2.COLOR_BGRA2BGR)
    if usable is not None:
        out[~usable] = 0
    return out


def color_wheel_legend(size_px: int = 96, *, background: Any = (40, 40, 40),
                       ring_color: Any = (255, 255, 255), axes_color: Any = (128, 128, 128),
                       coding: str = "middlebury") -> np.ndarray:
    """A legend for a flow colouring: a disc coloured by it, with a ring and axes.

    The centre is zero flow (white for ``"middlebury"``, black for ``"hsv"``); the rim is flow
    of the normalising magnitude pointing from the centre towards that pixel (image
    coordinates: right, down, left, up).  ``coding`` is ``"middlebury"`` (:func:`flow_to_color`)
    or ``"hsv"`` (:func:`flow_to_hsv`, the study's colouring).

    Parameters
    ----------
    size_px:
        Side of the square legend in pixels (at least 16).
    background, ring_color, axes_color:
        BGR colours outside the disc, of the rim circle and of the x / y axes.

    Returns
    -------
    ``(size_px, size_px, 3)`` uint8 BGR.
    """
    if isinstance(size_px, bool) or not isinstance(size_px, (int, np.integer)) or size_px < 16:
        raise ConfigError(f"size_px: expected an integer >= 16, got {size_px!r}", key="size_px")
    size = int(size_px)
    bg, ring, axes = as_color(background, "background"), as_color(ring_color, "ring_color"), as_color(axes_color, "axes_color")
    centre = (size - 1) / 2.0
    radius = size / 2.0 - 2.0
    coords = np.arange(size, dtype=np.float32) - np.float32(centre)
    flow = np.empty((size, size, 2), np.float32)
    flow[..., 0] = coords[None, :]
    flow[..., 1] = coords[:, None]
    if coding == "middlebury":
        legend = flow_to_color(flow, max_magnitude=radius)
    elif coding == "hsv":
        legend = flow_to_hsv(flow, max_magnitude=radius)
    else:
        raise ConfigError(f"coding: expected 'middlebury' or 'hsv', got {coding!r}", key="coding")
    outside = np.hypot(flow[..., 0], flow[..., 1]) > radius
    legend[outside] = bg
    c = int(round(centre))
    r = int(round(radius))
    cv2.line(legend, (c - r, c), (c + r, c), axes, 1, cv2.LINE_AA)
    cv2.line(legend, (c, c - r), (c, c + r), axes, 1, cv2.LINE_AA)
    cv2.circle(legend, (c, c), r, ring, 1, cv2.LINE_AA)
    return legend


def with_legend(image: Any, legend: Any, corner: str = "br", *, margin_px: int = 8) -> np.ndarray:
    """A copy of ``image`` with ``legend`` pasted into one corner.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame); not modified.
    legend:
        ``(h, w, 3)`` uint8 BGR, e.g. from :func:`color_wheel_legend`.  A legend larger than a
        third of the image's shorter side is shrunk to that size (aspect kept).
    corner:
        ``"tl"``, ``"tr"``, ``"bl"`` or ``"br"``.
    margin_px:
        Gap between the legend and the image border in pixels.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    if corner not in CORNERS:
        raise ConfigError(f"corner: expected one of {', '.join(CORNERS)}, got {corner!r}", key="corner")
    canvas = as_canvas(image)
    patch = as_image(legend, "legend")
    h, w = canvas.shape[:2]
    margin = max(0, int(margin_px))
    limit = max(1, min(h, w) // 3)
    ph, pw = patch.shape[:2]
    if max(ph, pw) > limit:
        scale = limit / max(ph, pw)
        patch = cv2.resize(patch, (max(1, int(pw * scale)), max(1, int(ph * scale))), interpolation=cv2.INTER_AREA)
        ph, pw = patch.shape[:2]
    margin = min(margin, max(0, (h - ph) // 2), max(0, (w - pw) // 2))
    y0 = margin if corner[0] == "t" else h - ph - margin
    x0 = margin if corner[1] == "l" else w - pw - margin
    canvas[y0:y0 + ph, x0:x0 + pw] = patch
    return canvas
