"""Annotators: configured once, then ``annotate(image, result) -> image`` for every frame.

The result is duck-typed: any object with some of the attributes ``flow``, ``sparse``,
``ego``, ``detections``, ``tracks``, ``threats``, ``command``, ``roi`` and ``balance`` (the
pipeline's ``FrameResult`` has them all).  Missing attributes and None values are skipped.
"""

from __future__ import annotations

from typing import Any, ClassVar

import cv2
import numpy as np
from pydantic import Field, field_validator

from flowavoid.errors import ShapeError
from flowavoid.settings import Configurable, Settings
from flowavoid.types import Command, Detections, EgoMotion, SparseFlow, Threat
from flowavoid.viz._common import as_box, as_canvas, as_flow, as_image
from flowavoid.viz.draw import (
    KIND_COLORS,
    MOVING_COLOR,
    STATIC_COLOR,
    _check_tracks,
    _detections_inplace,
    _flow_arrows_inplace,
    _foe_inplace,
    _foe_of,
    _INVALID_COLOR,
    _sparse_inplace,
    _threats_inplace,
    _tracks_inplace,
)
from flowavoid.viz.flowcolor import color_wheel_legend, flow_to_color, flow_to_hsv, with_legend
from flowavoid.viz.hud import _command_inplace, _label_text, _roi_steering_inplace

__all__ = ["Annotator", "LAYERS", "DEFAULT_LAYERS"]

#: Every layer, in the order they are drawn (later layers on top).  ``"hsv"`` and ``"color"``
#: replace the view by a colour coding of the flow; the others draw over it.
LAYERS: tuple[str, ...] = ("hsv", "color", "residual", "arrows", "inconsistent", "roi", "sparse", "detections",
                           "tracks", "threats", "foe", "command")
#: Layers drawn when none are named: everything that overlays the camera image except arrows.
DEFAULT_LAYERS: tuple[str, ...] = ("sparse", "detections", "tracks", "foe", "roi", "command")
_VIEW_LAYERS = ("hsv", "color", "residual")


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
        legend_px: int = Field(0, ge=0, description="Side of the colour-wheel legend added to 'color' (0: none).")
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

    @property
    def layers(self) -> tuple[str, ...]:
        """The layers this annotator draws, in drawing order."""
        return tuple(name for name in LAYERS if name in self.settings.layers)

    def _view(self, image: np.ndarray, flow: Any, debug: Any = None) -> np.ndarray:
        """The base canvas: a copy of the frame, the flow coloured, or the residual score."""
        s = self.settings
        mode = next((v for v in _VIEW_LAYERS if v in s.layers), None)
        if mode == "residual":
            score = debug.get("score") if isinstance(debug, dict) else None
            if score is None:
                return as_canvas(image)
            thr = float(debug.get("threshold", 1.0)) or 1.0
            # 0 (blue) .. the detection threshold (green) .. twice it and above (red).
            scaled = np.clip(np.asarray(score, np.float32) * (127.5 / thr), 0, 255).astype(np.uint8)
            view = cv2.applyColorMap(scaled, cv2.COLORMAP_JET)
            h, w = image.shape[:2]
            return view if view.shape[:2] == (h, w) else cv2.resize(view, (w, h), interpolation=cv2.INTER_NEAREST)
        if mode is None or flow is None:
            return as_canvas(image)
        if mode == "hsv":
            view = flow_to_hsv(flow, max_magnitude=s.max_magnitude, study_hue_bug=s.study_hue_bug)
        else:
            view = flow_to_color(flow, max_magnitude=s.max_magnitude)
        h, w = image.shape[:2]
        if view.shape[:2] != (h, w):
            view = cv2.resize(view, (w, h), interpolation=cv2.INTER_NEAREST)
        if mode == "color" and s.legend_px:
            if self._legend is None or self._legend.shape[0] != s.legend_px:
                self._legend = color_wheel_legend(max(16, s.legend_px))
            view = with_legend(view, self._legend, "br")
        return view

    def annotate(self, frame_image: Any, result: Any) -> np.ndarray:
        """A new image: ``frame_image`` (or the flow's colouring) with ``result`` drawn on it.

        Parameters
        ----------
        frame_image:
            ``(H, W, 3)`` uint8 BGR (or a Frame) the result belongs to; not modified.
        result:
            Any object (or None) with optional attributes ``flow`` (FlowField or array),
            ``sparse`` (SparseFlow), ``ego`` (EgoMotion), ``detections`` (Detections),
            ``tracks`` (sequence of Track), ``threats`` (sequence of Threat), ``command``
            (Command), ``roi`` (xyxy or None) and ``balance`` ((left, right) or None).
            Whatever is present and enabled is drawn; the rest is skipped.

        Returns
        -------
        ``(H, W, 3)`` uint8 BGR.
        """
        image = as_image(frame_image, "frame_image")
        s = self.settings
        layers = self.layers

        def get(name: str) -> Any:
            return getattr(result, name, None)

        flow = get("flow")
        if flow is not None:
            flow = as_flow(flow, "result.flow")
        debug = get("debug")
        canvas = self._view(image, flow, debug)
        if "inconsistent" in layers and isinstance(debug, dict) and debug.get("score") is not None:
            # Pixels that violate the camera model (independent-motion evidence above threshold).
            bad = np.asarray(debug["score"]) > float(debug.get("threshold", np.inf))
            if bad.shape == canvas.shape[:2] and bad.any():
                tint = canvas.copy()
                tint[bad] = (255, 0, 255)
                cv2.addWeighted(tint, 0.4, canvas, 0.6, 0, dst=canvas)
        if "arrows" in layers and flow is not None:
            _flow_arrows_inplace(canvas, flow, step_px=s.arrow_step_px, scale=s.arrow_scale, color=(0, 255, 0),
                                 min_magnitude=s.arrow_min_magnitude, thickness=1, tip_fraction=0.3)
        command = get("command")
        if command is not None and not isinstance(command, Command):
            raise ShapeError(f"result.command: expected a Command, got {type(command).__name__}")
        roi = get("roi")
        if "roi" in layers and roi is not None:
            balance = get("balance")
            left = right = None
            if balance is not None:
                try:
                    left, right = (None if v is None else float(v) for v in balance)
                except (TypeError, ValueError):
                    raise ShapeError(f"result.balance: expected (left, right) numbers, got {balance!r}") from None
            label = _label_text(command.label) if command is not None else ""
            _roi_steering_inplace(canvas, as_box(roi, "result.roi"), left, right, label, color=(0, 0, 0), thickness=2)
        sparse = get("sparse")
        if "sparse" in layers and sparse is not None:
            if not isinstance(sparse, SparseFlow):
                raise ShapeError(f"result.sparse: expected a SparseFlow, got {type(sparse).__name__}")
            _sparse_inplace(canvas, sparse, moving_threshold_px=s.moving_threshold_px, moving_color=MOVING_COLOR,
                            static_color=STATIC_COLOR, radius_px=3, thickness=1, only_valid=True)
        detections = get("detections")
        if "detections" in layers and detections is not None:
            if not isinstance(detections, Detections):
                raise ShapeError(f"result.detections: expected Detections, got {type(detections).__name__}")
            _detections_inplace(canvas, detections, show_scores=s.show_scores, mask_alpha=s.mask_alpha,
                                thickness=2, palette=KIND_COLORS)
        tracks = get("tracks")
        if "tracks" in layers and tracks is not None:
            _tracks_inplace(canvas, _check_tracks(tracks), show_trails=s.show_trails, show_ttc=True, thickness=2)
        threats = get("threats")
        if "threats" in layers and threats:
            items = list(threats)
            if not all(isinstance(t, Threat) for t in items):
                raise ShapeError("result.threats: expected a sequence of Threat")
            _threats_inplace(canvas, items, thickness=1)
        ego = get("ego")
        if "foe" in layers and ego is not None:
            if not isinstance(ego, EgoMotion):
                raise ShapeError(f"result.ego: expected an EgoMotion, got {type(ego).__name__}")
            foe, valid = _foe_of(ego)
            if foe is not None:
                _foe_inplace(canvas, foe, color=(255, 255, 0) if valid else _INVALID_COLOR, radius_px=12, thickness=2)
        if "command" in layers and command is not None:
            _command_inplace(canvas, command, corner=s.command_corner, max_reason_chars=48, font_scale=None)
        return canvas

    __call__ = annotate
