"""Annotators: configured once, then ``annotate(image, result) -> image`` for every frame.

The result is duck-typed: any object with some of the attributes ``flow``, ``sparse``,
``ego``, ``detections``, ``tracks``, ``threats``, ``command``, ``roi``, ``balance``, ``debug``
and ``frame`` (the pipeline's ``FrameResult`` has them all).  Missing attributes and None
values are skipped.

The image may be larger than the frame the result was computed on (the source's own size while
the pipeline worked on a reduced copy): every coordinate is scaled to the image, so overlays
and text are drawn at the output resolution, sized to it.  Text beside boxes is one block per
box (track id and kind, bearing and time to contact together) placed by
:func:`~flowavoid.viz.labels.layout_labels`, clear of the other blocks, the HUD and the FOE.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

import cv2
import numpy as np
from pydantic import Field, field_validator

from flowavoid.errors import ShapeError
from flowavoid.settings import Configurable, Settings
from flowavoid.types import Command, Detections, EgoMotion, SparseFlow, Threat, Track
from flowavoid.viz._common import as_box, as_canvas, as_flow, as_image
from flowavoid.viz.draw import (
    INVALID_COLOR,
    KIND_COLORS,
    MOVING_COLOR,
    STATIC_COLOR,
    check_tracks,
    detection_labels,
    detections_inplace,
    flow_arrows_inplace,
    foe_inplace,
    foe_of,
    foe_rect,
    sparse_inplace,
    threat_labels,
    threats_inplace,
    track_labels,
    tracks_inplace,
)
from flowavoid.viz.flowcolor import color_wheel_legend, flow_to_color, flow_to_hsv, with_legend
from flowavoid.viz.hud import command_inplace, command_panel_rect, label_text, near_field_text, roi_steering_inplace
from flowavoid.viz.labels import PlacedLabel, Rect, draw_labels_inplace, layout_labels

__all__ = ["Annotator", "LAYERS", "DEFAULT_LAYERS", "ResultView"]

#: Every layer, in the order they are drawn (later layers on top).  ``"hsv"`` and ``"color"``
#: replace the view by a colour coding of the flow; the others draw over it.
LAYERS: tuple[str, ...] = ("hsv", "color", "residual", "arrows", "inconsistent", "roi", "sparse", "detections",
                           "tracks", "threats", "foe", "command")
#: Layers drawn when none are named: everything that overlays the camera image except arrows.
DEFAULT_LAYERS: tuple[str, ...] = ("sparse", "detections", "tracks", "foe", "roi", "command")
_VIEW_LAYERS = ("hsv", "color", "residual")
_FOE_RADIUS_PX = 12


def _resize_masks(masks: np.ndarray, w: int, h: int) -> np.ndarray:
    return np.stack([cv2.resize(m.view(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0 for m in masks])


@dataclass(frozen=True)
class ResultView:
    """The parts of a result the annotator draws, checked, in one image's pixels.

    Build it with :meth:`of` (validates a duck-typed result), then :meth:`scaled` to move every
    coordinate from the result's frame to a larger (or smaller) output image.
    """

    flow: np.ndarray | None = None
    sparse: SparseFlow | None = None
    ego: EgoMotion | None = None
    detections: Detections | None = None
    tracks: tuple[Track, ...] = ()
    threats: tuple[Threat, ...] = ()
    command: Command | None = None
    roi: tuple[float, float, float, float] | None = None
    balance: tuple[float | None, float | None] | None = None
    debug: dict[str, Any] | None = None
    frame_size: tuple[int, int] | None = None
    near_field: str = ""  # frame-wide looming and corridor occupancy, for the HUD

    @classmethod
    def of(cls, result: Any) -> ResultView:
        """Validate a duck-typed result (see the module docstring); raises ShapeError on a wrong type."""
        def get(name: str, kind: Any = None) -> Any:
            value = getattr(result, name, None)
            if value is not None and kind is not None and not isinstance(value, kind):
                raise ShapeError(f"result.{name}: expected {kind.__name__}, got {type(value).__name__}")
            return value

        flow = get("flow")
        threats = tuple(get("threats") or ())
        if not all(isinstance(t, Threat) for t in threats):
            raise ShapeError("result.threats: expected a sequence of Threat")
        roi = get("roi")
        frame = get("frame")
        size = (int(frame.width), int(frame.height)) if hasattr(frame, "width") else None
        debug = get("debug")
        return cls(flow=None if flow is None else as_flow(flow, "result.flow"), sparse=get("sparse", SparseFlow),
                   ego=get("ego", EgoMotion), detections=get("detections", Detections),
                   tracks=tuple(check_tracks(get("tracks"))), threats=threats, command=get("command", Command),
                   roi=None if roi is None else as_box(roi, "result.roi"), balance=_balance(get("balance")),
                   debug=debug if isinstance(debug, dict) else None, frame_size=size,
                   near_field=near_field_text(get("looming"), get("corridor_occupancy")))

    def scaled(self, width: int, height: int) -> ResultView:
        """This view with every coordinate (boxes, points, trails, FOE, masks) in a ``width x height`` image."""
        if self.frame_size is None or self.frame_size == (width, height):
            return self
        sx, sy = width / self.frame_size[0], height / self.frame_size[1]
        box = np.array([sx, sy, sx, sy])
        det = self.detections
        if det is not None:
            masks = None if det.masks is None or not len(det) else _resize_masks(det.masks, width, height)
            det = dataclasses.replace(det, xyxy=(det.xyxy * box).astype(det.xyxy.dtype), masks=masks)
        tracks = tuple(dataclasses.replace(t, box=np.asarray(t.box, np.float64) * box, mask=None,
                                           trail=tuple((x * sx, y * sy) for x, y in t.trail)) for t in self.tracks)
        threats = tuple(dataclasses.replace(t, box=tuple(float(v) for v in np.asarray(t.box) * box))
                        for t in self.threats)
        ego = self.ego
        if ego is not None and ego.foe is not None:
            ego = dataclasses.replace(ego, foe=(ego.foe[0] * sx, ego.foe[1] * sy))
        sparse = self.sparse
        if sparse is not None:
            xy = np.array([sx, sy], np.float32)
            sparse = dataclasses.replace(sparse, points=sparse.points * xy, next_points=sparse.next_points * xy)
        roi = None if self.roi is None else tuple(float(v) for v in np.asarray(self.roi) * box)
        return dataclasses.replace(self, detections=det, tracks=tracks, threats=threats, ego=ego, sparse=sparse,
                                   roi=roi, frame_size=(width, height))  # type: ignore[arg-type]


def _balance(balance: Any) -> tuple[float | None, float | None] | None:
    if balance is None:
        return None
    try:
        left, right = (None if v is None else float(v) for v in balance)
    except (TypeError, ValueError):
        raise ShapeError(f"result.balance: expected (left, right) numbers, got {balance!r}") from None
    return (left, right)


def _flow_scale(flow: np.ndarray, max_magnitude: float | None) -> float:
    """The flow magnitude (px/frame) the colour wheel's rim stands for: fixed, or this frame's largest."""
    if max_magnitude is not None:
        return float(max_magnitude)
    mag = np.hypot(flow[..., 0], flow[..., 1])
    finite = mag[np.isfinite(mag)]
    return float(finite.max()) if finite.size else 0.0


def _legend_scale_inplace(view: np.ndarray, scale_px: float, side: int, margin: int) -> None:
    """``"rim 4.2 px/f"`` just above the bottom-right legend (what full colour means)."""
    from flowavoid.viz._common import put_text_inplace, text_size
    from flowavoid.viz.labels import label_font_scale

    h, w = view.shape[:2]
    text = f"rim {scale_px:.1f} px/f"
    font = label_font_scale(w, h)
    tw, th, base = text_size(text, font)
    x = max(0, w - margin - max(side, tw))
    y = h - margin - side - base - 2
    if y - th >= 0:
        put_text_inplace(view, text, (x, y), scale=font)


def _score_mask(debug: dict[str, Any] | None, shape: tuple[int, int]) -> np.ndarray | None:
    """Pixels whose independent-motion score is above the detector's threshold, at ``shape``."""
    if debug is None or debug.get("score") is None:
        return None
    bad = (np.asarray(debug["score"]) > float(debug.get("threshold", np.inf))).astype(np.uint8)
    if bad.ndim != 2:
        return None
    if bad.shape != shape:
        bad = cv2.resize(bad, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
    return bad > 0


class Annotator(Configurable):
    """Draws a pipeline result over its frame, with layers chosen once.

    Examples
    --------
    >>> annotator = Annotator(layers=["hsv", "detections", "command"])   # doctest: +SKIP
    >>> for frame, result in zip(frames, results):                        # doctest: +SKIP
    ...     video.write(annotator.annotate(frame.image, result))
    """

    class Settings(Settings):
        layers: tuple[str, ...] = Field(DEFAULT_LAYERS, description=(
            "Layers to draw: " + ", ".join(LAYERS) + ". 'hsv' / 'color' replace the view by the flow "
            "coloured (study HSV / Middlebury wheel); at most one of them."))
        max_magnitude: float | None = Field(None, gt=0, description=(
            "Flow magnitude (px/frame) shown at full brightness / saturation in 'hsv' / 'color'; "
            "None normalises each frame to its own maximum."))
        study_hue_bug: bool = Field(False, description="Render 'hsv' with the study's overflowing hue mapping.")
        legend_px: int | None = Field(None, ge=0, description=(
            "Side of the colour-wheel legend added to the 'hsv' / 'color' views (None: a fifth of the "
            "frame's shorter side; 0: none)."))
        arrow_step_px: int = Field(16, ge=2, description="Grid spacing of 'arrows' in pixels.")
        arrow_scale: float = Field(1.0, gt=0, description="Arrow length per pixel of flow.")
        arrow_min_magnitude: float = Field(0.5, ge=0, description="Shortest vector drawn by 'arrows' (px/frame).")
        moving_threshold_px: float = Field(5.0, ge=0, description=(
            "'sparse': displacement (px/frame) above which a corner is drawn as moving (red)."))
        mask_alpha: float = Field(0.35, ge=0, le=1, description="'detections': tint weight of the masks.")
        show_scores: bool = Field(True, description="'detections': label boxes with kind and score.")
        show_trails: bool = Field(True, description="'tracks': draw each track's trail.")
        command_corner: str = Field("tl", pattern="^(tl|tr|bl|br)$", description="'command': HUD corner.")

        @field_validator("layers", mode="before")
        @classmethod
        def _split_layers(cls, value: Any) -> Any:
            if isinstance(value, str):  # "hsv,detections" from the command line
                return tuple(part.strip() for part in value.split(",") if part.strip())
            return value

        @field_validator("layers")
        @classmethod
        def _known_layers(cls, value: tuple[str, ...]) -> tuple[str, ...]:
            unknown = [name for name in value if name not in LAYERS]
            if unknown:
                raise ValueError(f"unknown layer {unknown[0]!r}; expected any of: {', '.join(LAYERS)}")
            if sum(v in value for v in _VIEW_LAYERS) > 1:
                raise ValueError("expected at most one of 'hsv', 'color' and 'residual' (each replaces the view)")
            return tuple(dict.fromkeys(value))

    settings: Annotator.Settings
    registry_name: ClassVar[str] = "annotator"

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self._legend: np.ndarray | None = None
        self._legend_key: tuple[str, int] | None = None
        self._legend_rect: Rect | None = None
        #: Where the last :meth:`annotate` placed its label blocks (for tests and layout checks).
        self.last_labels: list[PlacedLabel] = []
        #: Regions the last :meth:`annotate` kept clear of labels (HUD panel, FOE marker).
        self.last_keep_clear: list[Rect] = []

    @property
    def layers(self) -> tuple[str, ...]:
        """The layers this annotator draws, in drawing order."""
        return tuple(name for name in LAYERS if name in self.settings.layers)

    def _residual_view(self, image: np.ndarray, debug: dict[str, Any] | None) -> np.ndarray:
        score = None if debug is None else debug.get("score")
        if score is None:
            return as_canvas(image)
        thr = float(debug.get("threshold", 1.0)) or 1.0  # type: ignore[union-attr]
        # 0 (blue) .. the detection threshold (green) .. twice it and above (red).
        scaled = np.clip(np.asarray(score, np.float32) * (127.5 / thr), 0, 255).astype(np.uint8)
        view = cv2.applyColorMap(scaled, cv2.COLORMAP_JET)
        h, w = image.shape[:2]
        return view if view.shape[:2] == (h, w) else cv2.resize(view, (w, h), interpolation=cv2.INTER_NEAREST)

    def _view(self, image: np.ndarray, flow: np.ndarray | None, debug: dict[str, Any] | None) -> np.ndarray:
        """The base canvas: a copy of the frame, the flow coloured (with its legend), or the residual score."""
        s = self.settings
        self._legend_rect = None
        mode = next((v for v in _VIEW_LAYERS if v in s.layers), None)
        if mode == "residual":
            return self._residual_view(image, debug)
        if mode is None or flow is None:
            return as_canvas(image)
        if mode == "hsv":
            view = flow_to_hsv(flow, max_magnitude=s.max_magnitude, study_hue_bug=s.study_hue_bug)
        else:
            view = flow_to_color(flow, max_magnitude=s.max_magnitude)
        h, w = image.shape[:2]
        if view.shape[:2] != (h, w):
            view = cv2.resize(view, (w, h), interpolation=cv2.INTER_NEAREST)
        side = s.legend_px if s.legend_px is not None else min(h, w) // 5
        if side >= 16 and side < min(h, w):
            key = ("hsv" if mode == "hsv" else "middlebury", int(side))
            if self._legend is None or self._legend_key != key:
                self._legend = color_wheel_legend(key[1], coding=key[0])
                self._legend_key = key
            margin = max(2, side // 12)
            view = with_legend(view, self._legend, "br", margin_px=margin)
            _legend_scale_inplace(view, _flow_scale(flow, s.max_magnitude), side, margin)
            # the legend and its scale text: labels keep clear of them
            self._legend_rect = (max(0, w - margin - side - side // 2), max(0, h - margin - side - side // 3), w, h)
        return view

    def _draw_under(self, canvas: np.ndarray, view: ResultView) -> None:
        """Everything below the boxes: inconsistent pixels, arrows, the ROI and the corners."""
        s = self.settings
        layers = self.layers
        if "inconsistent" in layers:
            bad = _score_mask(view.debug, canvas.shape[:2])
            if bad is not None and bad.any():
                tint = canvas.copy()
                tint[bad] = (255, 0, 255)
                cv2.addWeighted(tint, 0.4, canvas, 0.6, 0, dst=canvas)
        if "arrows" in layers and view.flow is not None:
            flow_arrows_inplace(canvas, view.flow, step_px=s.arrow_step_px, scale=s.arrow_scale, color=(0, 255, 0),
                                min_magnitude=s.arrow_min_magnitude, thickness=1, tip_fraction=0.3)
        if "roi" in layers and view.roi is not None:
            left, right = view.balance if view.balance is not None else (None, None)
            label = label_text(view.command.label) if view.command is not None else ""
            roi_steering_inplace(canvas, view.roi, left, right, label, color=(0, 0, 0), thickness=2)
        if "sparse" in layers and view.sparse is not None:
            sparse_inplace(canvas, view.sparse, moving_threshold_px=s.moving_threshold_px, moving_color=MOVING_COLOR,
                           static_color=STATIC_COLOR, radius_px=3, thickness=1, only_valid=True)

    def _draw_boxes(self, canvas: np.ndarray, view: ResultView) -> list[Any]:
        """Masks and boxes (detections, then threats, then tracks on top, so a track keeps its own
        colour); returns the label blocks, most important first."""
        s = self.settings
        layers = self.layers
        drawn_tracks = view.tracks if "tracks" in layers else ()
        threats = view.threats if "threats" in layers else ()
        detection_blocks: list[Any] = []
        if "detections" in layers and view.detections is not None:
            detections_inplace(canvas, view.detections, show_scores=s.show_scores, mask_alpha=s.mask_alpha,
                               thickness=2, palette=KIND_COLORS, draw_labels=False)
            if s.show_scores:
                detection_blocks = detection_labels(view.detections, KIND_COLORS,
                                                    skip=[t.detection_index for t in drawn_tracks])
        threat_blocks: list[Any] = []
        if threats:
            threats_inplace(canvas, threats, thickness=1, draw_labels=False)
            threat_blocks = threat_labels(threats, skip_track_ids=[t.track_id for t in drawn_tracks])
        if drawn_tracks:
            tracks_inplace(canvas, drawn_tracks, show_trails=s.show_trails, show_ttc=True, thickness=2,
                           draw_labels=False)
        return track_labels(drawn_tracks, threats) + threat_blocks + detection_blocks

    def _keep_clear(self, size: tuple[int, int], view: ResultView) -> list[Rect]:
        rects: list[Rect] = [] if self._legend_rect is None else [self._legend_rect]
        if "foe" in self.layers and view.ego is not None:
            foe, _ = foe_of(view.ego)
            if foe is not None:
                rects.append(foe_rect(foe, size, radius_px=_FOE_RADIUS_PX))
        if "command" in self.layers and view.command is not None:
            rects.append(command_panel_rect(size, view.command, corner=self.settings.command_corner,
                                            extra=view.near_field))
        return rects

    def annotate(self, frame_image: Any, result: Any) -> np.ndarray:
        """A new image: ``frame_image`` (or the flow's colouring) with ``result`` drawn on it.

        Parameters
        ----------
        frame_image:
            ``(H, W, 3)`` uint8 BGR (or a Frame) the result belongs to, at any size: when it
            differs from ``result.frame``'s, every coordinate is scaled to it; not modified.
        result:
            Any object (or None) with optional attributes ``flow`` (FlowField or array),
            ``sparse`` (SparseFlow), ``ego`` (EgoMotion), ``detections`` (Detections),
            ``tracks`` (sequence of Track), ``threats`` (sequence of Threat), ``command``
            (Command), ``roi`` (xyxy or None), ``balance`` ((left, right) or None), ``debug``
            (dict) and ``frame`` (the Frame the coordinates refer to).  Whatever is present and
            enabled is drawn; the rest is skipped.

        Returns
        -------
        ``(H, W, 3)`` uint8 BGR, the size of ``frame_image``.
        """
        image = as_image(frame_image, "frame_image")
        h, w = image.shape[:2]
        view = ResultView.of(result).scaled(w, h)
        canvas = self._view(image, view.flow, view.debug)
        self._draw_under(canvas, view)
        labels = self._draw_boxes(canvas, view)
        keep_clear = self._keep_clear((w, h), view)
        placed = layout_labels(labels, (w, h), keep_clear=keep_clear)
        draw_labels_inplace(canvas, placed)
        foe, valid = foe_of(view.ego) if "foe" in self.layers else (None, False)
        if foe is not None:
            foe_inplace(canvas, foe, color=(255, 255, 0) if valid else INVALID_COLOR, radius_px=_FOE_RADIUS_PX,
                        thickness=2)
        if "command" in self.layers and view.command is not None:
            command_inplace(canvas, view.command, corner=self.settings.command_corner, max_reason_chars=48,
                            font_scale=None, extra=view.near_field)
        self.last_labels, self.last_keep_clear = placed, keep_clear
        return canvas

    __call__ = annotate
