"""Drawing the pipeline's typed values onto images.

Every ``draw_*`` function returns a **new** image and leaves its inputs untouched.  Each has a
public ``*_inplace`` twin that draws into a canvas the caller owns (its name says so) and takes
already validated values; the :class:`~flowavoid.viz.annotate.Annotator` copies the frame once
and uses those.  Text beside boxes goes through :mod:`flowavoid.viz.labels` (one block per box,
never overlapping); the ``*_labels`` functions give the blocks, so a caller drawing several
layers can lay them out together.

Coordinates are image pixels (x right, y down), the same as the typed values carry; nothing
here loops over pixels in Python (loops run over points, boxes and tracks only).
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.types import Detections, EgoMotion, SparseFlow, Threat, Track
from flowavoid.viz._common import (
    Color,
    as_canvas,
    as_color,
    as_flow,
    as_image,
    positive_number,
    put_text_inplace,
    text_size,
)
from flowavoid.viz.flowcolor import flow_to_color
from flowavoid.viz.labels import (
    Label,
    Rect,
    draw_labels_inplace,
    format_bearing,
    format_ttc,
    label_font_scale,
    layout_labels,
)

__all__ = [
    "MOVING_COLOR",
    "STATIC_COLOR",
    "KIND_COLORS",
    "color_for_id",
    "format_ttc",
    "draw_flow_arrows",
    "draw_sparse",
    "draw_detections",
    "draw_tracks",
    "draw_threats",
    "draw_foe",
    "draw_residual",
    "draw_mask_overlay",
    "INVALID_COLOR",
    "check_tracks",
    "foe_of",
    "foe_rect",
    "flow_arrows_inplace",
    "sparse_inplace",
    "mask_overlay_inplace",
    "detections_inplace",
    "detection_labels",
    "tracks_inplace",
    "track_labels",
    "threats_inplace",
    "threat_labels",
    "foe_inplace",
]

#: The study's colours for tracked corners (BGR): moving corners red, static ones yellow.
MOVING_COLOR: Color = (0, 0, 255)
STATIC_COLOR: Color = (0, 255, 255)
#: Detection colours by ``Detections.kinds`` entry (BGR); other kinds are drawn grey.
KIND_COLORS: dict[str, Color] = {"moving": (0, 140, 255), "looming": (255, 0, 255)}
_OTHER_KIND_COLOR: Color = (200, 200, 200)
_FOE_COLOR: Color = (255, 255, 0)
#: Colour of estimates that cannot be trusted (an invalid FOE, a threat outside the corridor).
INVALID_COLOR: Color = (160, 160, 160)
_THREAT_COLOR: Color = (0, 0, 255)
#: Sub-pixel bits for cv2 line drawing (coordinates are multiplied by 2**4).
_SHIFT_BITS = 4
_SHIFT_SCALE = float(1 << _SHIFT_BITS)
#: Golden-ratio step between successive track hues, so neighbouring IDs differ strongly.
_GOLDEN_RATIO_CONJUGATE = 0.618033988749895


def _fixed(points: np.ndarray) -> np.ndarray:
    """Float pixel coordinates as int32 fixed point for cv2's ``shift`` argument."""
    return np.rint(np.asarray(points, np.float64) * _SHIFT_SCALE).astype(np.int32)


def _int_point(x: float, y: float) -> tuple[int, int]:
    return (int(round(x)), int(round(y)))


# --------------------------------------------------------------------------------------------
# Colours
# --------------------------------------------------------------------------------------------


def color_for_id(track_id: int) -> Color:
    """A bright BGR colour that stays the same for a track ID across frames and runs.

    Successive IDs step the hue by the golden ratio, so tracks born one after the other get
    clearly different colours.
    """
    hue = (int(track_id) * _GOLDEN_RATIO_CONJUGATE) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.85, 1.0)
    return (int(round(b * 255)), int(round(g * 255)), int(round(r * 255)))


# --------------------------------------------------------------------------------------------
# Flow
# --------------------------------------------------------------------------------------------


def _arrow_segments(start: np.ndarray, end: np.ndarray, tip_fraction: float) -> np.ndarray:
    """``(3N, 2, 2)`` float segments: shaft plus two head strokes per arrow."""
    d = end - start
    head = d * tip_fraction
    cos, sin = math.cos(math.radians(25.0)), math.sin(math.radians(25.0))
    # rotate -head by +-25 degrees
    hx, hy = -head[:, 0], -head[:, 1]
    left = np.stack([end[:, 0] + cos * hx - sin * hy, end[:, 1] + sin * hx + cos * hy], axis=1)
    right = np.stack([end[:, 0] + cos * hx + sin * hy, end[:, 1] - sin * hx + cos * hy], axis=1)
    shafts = np.stack([start, end], axis=1)
    heads_l = np.stack([end, left], axis=1)
    heads_r = np.stack([end, right], axis=1)
    return np.concatenate([shafts, heads_l, heads_r], axis=0)


def flow_arrows_inplace(canvas: np.ndarray, flow: np.ndarray, *, step_px: int, scale: float, color: Color,
                         min_magnitude: float, thickness: int, tip_fraction: float) -> np.ndarray:
    h, w = canvas.shape[:2]
    fh, fw = flow.shape[:2]
    sx, sy = w / fw, h / fh
    xs = np.arange(step_px // 2, w, step_px, dtype=np.float64)
    ys = np.arange(step_px // 2, h, step_px, dtype=np.float64)
    if xs.size == 0 or ys.size == 0:
        return canvas
    gx, gy = np.meshgrid(xs, ys)
    fxi = np.clip(np.floor(gx / sx).astype(np.intp), 0, fw - 1)
    fyi = np.clip(np.floor(gy / sy).astype(np.intp), 0, fh - 1)
    vec = flow[fyi, fxi].astype(np.float64)  # (rows, cols, 2) px/frame in flow pixels
    mag = np.hypot(vec[..., 0], vec[..., 1])
    keep = np.isfinite(mag) & (mag >= min_magnitude) & (mag > 0)
    if not keep.any():
        return canvas
    start = np.stack([gx[keep], gy[keep]], axis=1)
    end = start + np.stack([vec[keep][:, 0] * sx, vec[keep][:, 1] * sy], axis=1) * scale
    segments = _fixed(_arrow_segments(start, end, tip_fraction))
    cv2.polylines(canvas, list(segments), False, color, thickness, cv2.LINE_AA, _SHIFT_BITS)
    return canvas


def draw_flow_arrows(image: Any, flow: Any, *, step_px: int = 16, scale: float = 1.0,
                     color: Sequence[int] = (0, 255, 0), min_magnitude: float = 0.5, thickness: int = 1,
                     tip_fraction: float = 0.3) -> np.ndarray:
    """A copy of ``image`` with flow vectors drawn as arrows on a regular grid.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame); not modified.
    flow:
        :class:`~flowavoid.types.FlowField` or ``(h, w, 2)`` float array, px/frame.  When its
        size differs from the image's (flow computed at a reduced resolution), positions and
        vectors are scaled to image pixels.
    step_px:
        Grid spacing in image pixels; one arrow per cell, sampled at the cell centre.
    scale:
        Arrow length per pixel of flow (1.0 draws the true displacement).
    color:
        BGR.
    min_magnitude:
        Vectors shorter than this (px/frame, in flow pixels) are not drawn.
    thickness:
        Line thickness in pixels.
    tip_fraction:
        Arrowhead length as a fraction of the arrow length.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    canvas = as_canvas(image)
    arr = as_flow(flow)
    if isinstance(step_px, bool) or not isinstance(step_px, (int, np.integer)) or step_px < 2:
        raise ConfigError(f"step_px: expected an integer >= 2, got {step_px!r}", key="step_px")
    return flow_arrows_inplace(
        canvas, arr, step_px=int(step_px), scale=positive_number(scale, "scale"), color=as_color(color),
        min_magnitude=positive_number(min_magnitude, "min_magnitude", allow_zero=True),
        thickness=max(1, int(thickness)), tip_fraction=positive_number(tip_fraction, "tip_fraction"),
    )


def sparse_inplace(canvas: np.ndarray, sparse: SparseFlow, *, moving_threshold_px: float, moving_color: Color,
                    static_color: Color, radius_px: int, thickness: int, only_valid: bool) -> np.ndarray:
    pts = sparse.points
    nxt = sparse.next_points
    if only_valid:
        pts, nxt = pts[sparse.status], nxt[sparse.status]
    if len(pts) == 0:
        return canvas
    disp = np.hypot(nxt[:, 0] - pts[:, 0], nxt[:, 1] - pts[:, 1])
    finite = np.isfinite(disp) & np.isfinite(pts).all(axis=1) & np.isfinite(nxt).all(axis=1)
    pts, nxt, disp = pts[finite], nxt[finite], disp[finite]
    moving = disp > moving_threshold_px
    for group, color in ((~moving, static_color), (moving, moving_color)):
        if not group.any():
            continue
        segments = _fixed(np.stack([pts[group], nxt[group]], axis=1))
        cv2.polylines(canvas, list(segments), False, color, thickness, cv2.LINE_AA, _SHIFT_BITS)
    # markers last, with exact (non-antialiased) centres, so the point's own pixel has its colour
    for (x, y), is_moving in zip(nxt, moving):
        cv2.circle(canvas, _int_point(x, y), radius_px, moving_color if is_moving else static_color, -1, cv2.LINE_8)
    return canvas


def draw_sparse(image: Any, sparse: SparseFlow, *, moving_threshold_px: float = 5.0,
                moving_color: Sequence[int] = MOVING_COLOR, static_color: Sequence[int] = STATIC_COLOR,
                radius_px: int = 3, thickness: int = 1, only_valid: bool = True) -> np.ndarray:
    """A copy of ``image`` with tracked corners, as in the study: moving red, static yellow.

    Each point gets a filled dot at its new position (``next_points``, i.e. in the later frame)
    and a line back to where it came from.  A point is *moving* when its displacement length
    is strictly greater than ``moving_threshold_px``.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame) of the later frame; not modified.
    sparse:
        :class:`~flowavoid.types.SparseFlow`, coordinates in this image's pixels.
    moving_threshold_px:
        Displacement (pixels per frame) above which a point counts as moving.
    moving_color, static_color:
        BGR; the study's red ``(0, 0, 255)`` and yellow ``(0, 255, 255)`` by default.
    radius_px:
        Dot radius in pixels (0 draws the single pixel).
    thickness:
        Displacement line thickness in pixels.
    only_valid:
        Skip points whose ``status`` is False (lost by the tracker).

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    canvas = as_canvas(image)
    if not isinstance(sparse, SparseFlow):
        raise ShapeError(f"sparse: expected a SparseFlow, got {type(sparse).__name__}")
    return sparse_inplace(
        canvas, sparse, moving_threshold_px=positive_number(moving_threshold_px, "moving_threshold_px", allow_zero=True),
        moving_color=as_color(moving_color, "moving_color"), static_color=as_color(static_color, "static_color"),
        radius_px=max(0, int(radius_px)), thickness=max(1, int(thickness)), only_valid=bool(only_valid),
    )


# --------------------------------------------------------------------------------------------
# Masks
# --------------------------------------------------------------------------------------------


def _alpha(value: Any, name: str = "alpha") -> float:
    a = positive_number(value, name, allow_zero=True)
    if a > 1.0:
        raise ConfigError(f"{name}: expected a value in [0, 1], got {value!r}", key=name)
    return a


def _as_mask(mask: Any, shape: tuple[int, int], name: str = "mask") -> np.ndarray:
    if not isinstance(mask, np.ndarray):
        raise ShapeError(f"{name}: expected a numpy array, got {type(mask).__name__}")
    if mask.shape != shape:
        raise ShapeError(f"{name}: expected shape {shape} (the image's H, W), got {mask.shape}")
    return mask if mask.dtype == bool else mask != 0


def _mask_u8(mask: np.ndarray) -> np.ndarray:
    """A bool mask as uint8 0/1 for cv2 (a zero-copy view when it is contiguous)."""
    return np.ascontiguousarray(mask).view(np.uint8)


def _tint_inplace(canvas: np.ndarray, covered_u8: np.ndarray, layer: np.ndarray, alpha: float) -> np.ndarray:
    """Blend ``layer`` into ``canvas`` with weight ``alpha`` where ``covered_u8`` is non-zero."""
    if alpha <= 0 or not cv2.countNonZero(covered_u8):
        return canvas
    blended = cv2.addWeighted(canvas, 1.0 - alpha, layer, alpha, 0.0)
    cv2.copyTo(blended, covered_u8, canvas)
    return canvas


def mask_overlay_inplace(canvas: np.ndarray, mask: np.ndarray, color: Color, alpha: float,
                          contour_thickness: int) -> np.ndarray:
    layer = np.empty_like(canvas)
    layer[:] = color
    mask_u8 = _mask_u8(mask)
    _tint_inplace(canvas, mask_u8, layer, alpha)
    if contour_thickness > 0 and cv2.countNonZero(mask_u8):
        contours, _ = cv2.findContours(mask_u8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(canvas, contours, -1, color, contour_thickness, cv2.LINE_8)
    return canvas


def draw_mask_overlay(image: Any, mask: np.ndarray, color: Sequence[int] = (0, 0, 255), alpha: float = 0.5, *,
                      contour_thickness: int = 0) -> np.ndarray:
    """A copy of ``image`` tinted with ``color`` where ``mask`` is set.

    For example the pixels whose flow is inconsistent with the epipolar geometry, or a
    detector's foreground.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame); not modified.
    mask:
        ``(H, W)`` bool (or any dtype; non-zero counts as set).
    color:
        BGR tint.
    alpha:
        Tint weight in ``[0, 1]``: 0 leaves the image, 1 paints the colour.
    contour_thickness:
        When > 0, also outline the mask's regions with lines of this thickness.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    canvas = as_canvas(image)
    m = _as_mask(mask, canvas.shape[:2])
    return mask_overlay_inplace(canvas, m, as_color(color), _alpha(alpha), max(0, int(contour_thickness)))


def draw_residual(residual: Any, *, max_magnitude: float | None = None, image: Any = None, alpha: float = 0.6,
                  valid: np.ndarray | None = None) -> np.ndarray:
    """The residual flow (what the camera's own motion does not explain), colour-coded.

    Uses the Middlebury coding of :func:`~flowavoid.viz.flowcolor.flow_to_color`: white where
    the background is perfectly explained, coloured where something moves on its own.

    Parameters
    ----------
    residual:
        :class:`~flowavoid.types.FlowField` or ``(H, W, 2)`` float array, px/frame.
    max_magnitude:
        Normalising radius in px/frame (None: the frame's largest residual).  A fixed value
        keeps colours comparable across frames.
    image:
        Optional ``(H, W, 3)`` uint8 BGR to blend under the colours; not modified.
    alpha:
        Weight of the colour coding when blending over ``image``, in ``[0, 1]``.
    valid:
        Optional ``(H, W)`` bool; False pixels are black.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    colors = flow_to_color(residual, max_magnitude=max_magnitude, valid=valid)
    if image is None:
        return colors
    base = as_image(image)
    if base.shape != colors.shape:
        raise ShapeError(f"image: expected shape {colors.shape} (the residual's H, W), got {base.shape}")
    return cv2.addWeighted(base, 1.0 - _alpha(alpha), colors, _alpha(alpha), 0.0)


# --------------------------------------------------------------------------------------------
# Detections, tracks, threats
# --------------------------------------------------------------------------------------------


def _kind_color(kind: str, palette: Mapping[str, Color]) -> Color:
    return palette.get(kind, _OTHER_KIND_COLOR)


def detection_labels(detections: Detections, palette: Mapping[str, Color] = KIND_COLORS, *,
                     skip: Iterable[int] = ()) -> list[Label]:
    """One ``"<kind> <score>"`` block per detection (except the indices in ``skip``)."""
    skipped = set(skip)
    return [Label((f"{kind} {float(score):.2f}",), _kind_color(kind, palette), tuple(float(v) for v in box))
            for i, (box, score, kind) in enumerate(zip(detections.xyxy, detections.scores, detections.kinds))
            if i not in skipped]


def detections_inplace(canvas: np.ndarray, detections: Detections, *, show_scores: bool, mask_alpha: float,
                       thickness: int, palette: Mapping[str, Color], draw_labels: bool = True) -> np.ndarray:
    """Masks and boxes into ``canvas`` (modified); labels too unless ``draw_labels`` is False."""
    n = len(detections)
    if n == 0:
        return canvas
    h, w = canvas.shape[:2]
    colors = [_kind_color(k, palette) for k in detections.kinds]
    if detections.masks is not None and mask_alpha > 0:
        if detections.masks.shape[1:] != (h, w):
            raise ShapeError(f"detections.masks: expected masks of the image's size {(h, w)}, "
                             f"got {detections.masks.shape[1:]}")
        # cv2 with uint8 views of the bool masks: about twice as fast as numpy boolean indexing
        layer = np.zeros_like(canvas)
        covered = np.zeros((h, w), np.uint8)
        solid = np.empty_like(canvas)
        filled: Color | None = None
        for mask, color in zip(detections.masks, colors):
            if color != filled:
                solid[:] = color
                filled = color
            mask_u8 = _mask_u8(mask)
            cv2.copyTo(solid, mask_u8, layer)
            cv2.bitwise_or(covered, mask_u8, covered)
        _tint_inplace(canvas, covered, layer, mask_alpha)
    for (x0, y0, x1, y1), color in zip(detections.xyxy, colors):
        cv2.rectangle(canvas, _int_point(x0, y0), _int_point(x1, y1), color, thickness, cv2.LINE_8)
    if show_scores and draw_labels:
        draw_labels_inplace(canvas, layout_labels(detection_labels(detections, palette), (w, h)))
    return canvas


def _palette(kind_colors: Mapping[str, Sequence[int]] | None) -> dict[str, Color]:
    palette = dict(KIND_COLORS)
    if kind_colors is not None:
        for kind, color in kind_colors.items():
            palette[str(kind)] = as_color(color, f"kind_colors[{kind!r}]")
    return palette


def draw_detections(image: Any, detections: Detections, *, show_scores: bool = True, mask_alpha: float = 0.35,
                    thickness: int = 2, kind_colors: Mapping[str, Sequence[int]] | None = None) -> np.ndarray:
    """A copy of ``image`` with detection boxes, score labels and tinted masks.

    Colours follow the detection's kind (:data:`KIND_COLORS`: ``"moving"`` orange,
    ``"looming"`` magenta, anything else grey).

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame); not modified.
    detections:
        :class:`~flowavoid.types.Detections` in this image's pixels; masks, when present, must
        be of the image's size.
    show_scores:
        Label each box with ``"<kind> <score>"``.
    mask_alpha:
        Tint weight of the masks in ``[0, 1]`` (0: no tint).
    thickness:
        Box line thickness in pixels.
    kind_colors:
        Optional BGR colours by kind, overriding :data:`KIND_COLORS`.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    canvas = as_canvas(image)
    if not isinstance(detections, Detections):
        raise ShapeError(f"detections: expected Detections, got {type(detections).__name__}")
    return detections_inplace(canvas, detections, show_scores=bool(show_scores), mask_alpha=_alpha(mask_alpha, "mask_alpha"),
                               thickness=max(1, int(thickness)), palette=_palette(kind_colors))


def check_tracks(tracks: Any) -> list[Track]:
    if tracks is None:
        return []
    if isinstance(tracks, Track):
        return [tracks]
    items = list(tracks)
    for t in items:
        if not isinstance(t, Track):
            raise ShapeError(f"tracks: expected a sequence of Track, got an element of type {type(t).__name__}")
    return items


def _finite_box(box: Any) -> tuple[float, float, float, float] | None:
    arr = np.asarray(box, np.float64).reshape(-1)
    if arr.size != 4 or not np.isfinite(arr).all():
        return None
    return (float(arr[0]), float(arr[1]), float(arr[2]), float(arr[3]))


def track_labels(tracks: Iterable[Track], threats: Iterable[Threat] = (), *, show_ttc: bool = True) -> list[Label]:
    """One block per track: ``"#3 moving"`` then ``"+14 deg TTC 1.8 s"``.

    The bearing comes from the track's :class:`Threat` (matched by ``track_id``) when there is
    one; the TTC is the threat's when there is one, else the track's own.
    """
    by_id = {t.track_id: t for t in threats if t.track_id >= 0}
    out = []
    for track in tracks:
        box = _finite_box(track.box)
        if box is None:
            continue
        threat = by_id.get(track.track_id)
        lines = [f"#{track.track_id} {track.kind}" if track.kind else f"#{track.track_id}"]
        if threat is not None:
            lines.append(f"{format_bearing(threat.bearing_deg)} {format_ttc(threat.ttc_s)}")
        elif show_ttc:
            lines.append(format_ttc(track.ttc_s))
        out.append(Label(tuple(lines), color_for_id(track.track_id), box))
    return out


def tracks_inplace(canvas: np.ndarray, tracks: Iterable[Track], *, show_trails: bool, show_ttc: bool,
                   thickness: int, draw_labels: bool = True) -> np.ndarray:
    """Trails and boxes into ``canvas`` (modified); labels too unless ``draw_labels`` is False."""
    tracks = list(tracks)
    for track in tracks:
        color = color_for_id(track.track_id)
        if show_trails and len(track.trail) >= 2:
            trail = np.asarray(track.trail, np.float64).reshape(-1, 2)
            trail = trail[np.isfinite(trail).all(axis=1)]
            if len(trail) >= 2:
                cv2.polylines(canvas, [_fixed(trail)], False, color, max(1, thickness - 1), cv2.LINE_AA, _SHIFT_BITS)
        box = _finite_box(track.box)
        if box is None:
            continue
        x0, y0, x1, y1 = box
        # tentative tracks are drawn thin, confirmed ones at full thickness
        cv2.rectangle(canvas, _int_point(x0, y0), _int_point(x1, y1), color,
                      thickness if track.confirmed else 1, cv2.LINE_8)
    if draw_labels:
        h, w = canvas.shape[:2]
        draw_labels_inplace(canvas, layout_labels(track_labels(tracks, show_ttc=show_ttc), (w, h)))
    return canvas


def draw_tracks(image: Any, tracks: Sequence[Track] | Track, *, show_trails: bool = True, show_ttc: bool = True,
                thickness: int = 2) -> np.ndarray:
    """A copy of ``image`` with tracks: box, ``#id``, time to contact and trail.

    Each track keeps one colour for its whole life (:func:`color_for_id`).  Confirmed tracks
    are drawn at ``thickness``, tentative ones thin.  Each box gets one label block (placed by
    :func:`~flowavoid.viz.labels.layout_labels`: beside the box, inside the frame, never over
    another block): ``"#3 moving"`` over ``"TTC 1.8 s"``, or ``"TTC -"`` when the track is
    not approaching.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame); not modified.
    tracks:
        :class:`~flowavoid.types.Track` objects (boxes and ``trail`` in this image's pixels).
    show_trails:
        Draw the polyline through ``track.trail`` (past box centres).
    show_ttc:
        Add the time to contact to the label.
    thickness:
        Box line thickness in pixels for confirmed tracks.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    canvas = as_canvas(image)
    return tracks_inplace(canvas, check_tracks(tracks), show_trails=bool(show_trails), show_ttc=bool(show_ttc),
                           thickness=max(1, int(thickness)))


def _threat_box(threat: Threat) -> tuple[float, float, float, float] | None:
    box = threat.box
    if not all(math.isfinite(v) for v in box) or (box[2] <= box[0] and box[3] <= box[1]):
        return None  # the baseline's raw-flow threat has no box
    return (float(box[0]), float(box[1]), float(box[2]), float(box[3]))


def _threat_color(threat: Threat) -> Color:
    return _THREAT_COLOR if threat.in_corridor else INVALID_COLOR


def threat_labels(threats: Iterable[Threat], *, skip_track_ids: Iterable[int] = ()) -> list[Label]:
    """One ``"+14 deg TTC 1.8 s"`` block per boxed threat (except those of ``skip_track_ids``)."""
    skipped = set(skip_track_ids)
    out = []
    for threat in threats:
        box = _threat_box(threat)
        if box is None or (threat.track_id >= 0 and threat.track_id in skipped):
            continue
        out.append(Label((f"{format_bearing(threat.bearing_deg)} {format_ttc(threat.ttc_s)}",),
                         _threat_color(threat), box))
    return out


def threats_inplace(canvas: np.ndarray, threats: Iterable[Threat], *, thickness: int,
                    draw_labels: bool = True) -> np.ndarray:
    """Threat boxes into ``canvas`` (modified); labels too unless ``draw_labels`` is False."""
    threats = list(threats)
    for threat in threats:
        box = _threat_box(threat)
        if box is not None:
            cv2.rectangle(canvas, _int_point(box[0], box[1]), _int_point(box[2], box[3]), _threat_color(threat),
                          thickness, cv2.LINE_8)
    if draw_labels:
        h, w = canvas.shape[:2]
        draw_labels_inplace(canvas, layout_labels(threat_labels(threats), (w, h)))
    return canvas


def draw_threats(image: Any, threats: Sequence[Threat], *, thickness: int = 1) -> np.ndarray:
    """A copy of ``image`` with each threat's box and one ``"+14 deg TTC 1.8 s"`` label block.

    Threats in the flight corridor are red, the others grey.  Threats without a box (all
    zeros, e.g. the baseline's raw-flow threat) are skipped.

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame); not modified.
    threats:
        :class:`~flowavoid.types.Threat` objects.
    thickness:
        Box line thickness in pixels.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    canvas = as_canvas(image)
    items = list(threats or ())
    for t in items:
        if not isinstance(t, Threat):
            raise ShapeError(f"threats: expected a sequence of Threat, got an element of type {type(t).__name__}")
    return threats_inplace(canvas, items, thickness=max(1, int(thickness)))


# --------------------------------------------------------------------------------------------
# Focus of expansion
# --------------------------------------------------------------------------------------------


def foe_of(ego: Any) -> tuple[tuple[float, float] | None, bool]:
    """``(foe or None, valid)`` from an EgoMotion, an ``(x, y)`` pair or None."""
    if ego is None:
        return None, False
    if isinstance(ego, EgoMotion):
        foe, valid = ego.foe, ego.valid
    else:
        foe, valid = ego, True
    if foe is None:
        return None, valid
    try:
        x, y = (float(v) for v in foe)
    except (TypeError, ValueError):
        raise ShapeError(f"ego: expected an EgoMotion or an (x, y) pair, got {ego!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        return None, valid
    return (x, y), valid


def _foe_layout(foe: tuple[float, float], w: int, h: int, r: int) -> dict[str, Any]:
    """Where the FOE marker goes: inside (a circled cross) or an arrow at the border, and its text."""
    x, y = foe
    scale = label_font_scale(w, h)
    tw, th, base = text_size("FOE", scale)
    if -r <= x <= w - 1 + r and -r <= y <= h - 1 + r:
        # the text right of the marker, or left of it near the right edge; never above the top
        tx = x + r + 3 if x + r + 3 + tw <= w else x - r - 3 - tw
        text_org = (max(0.0, tx), max(float(th), y - r))
        x0, x1 = min(x - r, text_org[0]), max(x + r + 1, text_org[0] + tw)
        return {"inside": True, "centre": _int_point(x, y), "text_org": text_org, "scale": scale,
                "rect": (int(x0), int(min(y - r, text_org[1] - th)), int(x1) + 1, int(y + r + 1))}
    # outside: an arrow at the border, on the line from the image centre towards the FOE
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    dx, dy = x - cx, y - cy
    margin = min(r + 4, (min(w, h) - 1) / 2.0)
    half_w, half_h = max(cx - margin, 0.0), max(cy - margin, 0.0)
    t = min(half_w / abs(dx) if dx else math.inf, half_h / abs(dy) if dy else math.inf)
    tip = (cx + t * dx, cy + t * dy)
    norm = math.hypot(dx, dy)
    length = min(2.5 * r, t * norm, 0.3 * min(w, h))
    tail = (tip[0] - dx / norm * length, tip[1] - dy / norm * length)
    lx = min(max(tail[0] - tw / 2.0, 0.0), w - tw - 1.0)
    ly = min(max(tail[1] - dy / norm * (th + 4) + th / 2.0, th + 1.0), h - 2.0)
    xs, ys = (tail[0], tip[0], lx, lx + tw), (tail[1], tip[1], ly - th, ly + base)
    return {"inside": False, "tail": _int_point(*tail), "tip": _int_point(*tip), "text_org": (lx, ly),
            "scale": scale, "rect": (int(min(xs)) - 2, int(min(ys)) - 2, int(max(xs)) + 3, int(max(ys)) + 3)}


def foe_rect(foe: tuple[float, float], frame_size: tuple[int, int], *, radius_px: int = 12) -> Rect:
    """The rectangle the FOE marker and its text cover (labels keep clear of it), clipped to the frame."""
    w, h = int(frame_size[0]), int(frame_size[1])
    x0, y0, x1, y1 = _foe_layout(foe, w, h, radius_px)["rect"]
    return (max(0, x0), max(0, y0), min(w, x1), min(h, y1))


def foe_inplace(canvas: np.ndarray, foe: tuple[float, float], *, color: Color, radius_px: int,
                thickness: int) -> np.ndarray:
    """The FOE marker into ``canvas`` (modified); see :func:`draw_foe`."""
    h, w = canvas.shape[:2]
    r = radius_px
    g = _foe_layout(foe, w, h, r)
    if g["inside"]:
        c = g["centre"]
        cv2.circle(canvas, c, r, color, thickness, cv2.LINE_AA)
        cv2.line(canvas, (c[0] - r, c[1]), (c[0] + r, c[1]), color, thickness, cv2.LINE_AA)
        cv2.line(canvas, (c[0], c[1] - r), (c[0], c[1] + r), color, thickness, cv2.LINE_AA)
    else:
        cv2.arrowedLine(canvas, g["tail"], g["tip"], color, thickness + 1, cv2.LINE_AA, 0, 0.4)
    put_text_inplace(canvas, "FOE", g["text_org"], color=color, scale=g["scale"])
    return canvas


def draw_foe(image: Any, ego: EgoMotion | tuple[float, float] | None, *, color: Sequence[int] = _FOE_COLOR,
             radius_px: int = 12, thickness: int = 2) -> np.ndarray:
    """A copy of ``image`` marking the focus of expansion.

    Inside the image (or within ``radius_px`` of it) the FOE gets a cross in a circle; farther
    out, an arrow at the image border points towards it (along the line from the image centre).
    An invalid :class:`~flowavoid.types.EgoMotion` is drawn grey; without a FOE (None or
    non-finite) the image is returned unchanged (as a copy).

    Parameters
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR (or a Frame); not modified.
    ego:
        :class:`~flowavoid.types.EgoMotion` (its ``foe``), an ``(x, y)`` pair in pixels, or None.
    color:
        BGR of a valid estimate.
    radius_px:
        Marker radius in pixels.
    thickness:
        Line thickness in pixels.

    Returns
    -------
    ``(H, W, 3)`` uint8 BGR.
    """
    canvas = as_canvas(image)
    foe, valid = foe_of(ego)
    if foe is None:
        return canvas
    return foe_inplace(canvas, foe, color=as_color(color) if valid else INVALID_COLOR,
                        radius_px=max(2, int(radius_px)), thickness=max(1, int(thickness)))

