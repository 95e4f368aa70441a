"""Visualisation: small pure drawing functions and per-frame annotators.

Estimators never draw; everything visual lives here.  Every function returns a new image and
leaves its inputs untouched.  Images are ``(H, W, 3)`` uint8 BGR; flow is ``(H, W, 2)``
float32 x-then-y in pixels per frame (or a :class:`~flowavoid.types.FlowField`).

* Flow colourings: :func:`flow_to_hsv` (the study's HSV), :func:`flow_to_color` (Middlebury
  wheel), :func:`color_wheel_legend`, :func:`with_legend`.
* Overlays: :func:`draw_flow_arrows`, :func:`draw_sparse`, :func:`draw_detections`,
  :func:`draw_tracks`, :func:`draw_threats`, :func:`draw_foe`, :func:`draw_residual`,
  :func:`draw_mask_overlay`, :func:`draw_roi_steering`, :func:`draw_command`, :func:`put_text`.
* Labels: one block per box, never overlapping (:func:`layout_labels`); one number format
  for video, HUD and ground station (:func:`format_ttc`, :func:`format_bearing`).  The
  ``*_inplace`` drawing functions of :mod:`flowavoid.viz.draw` and :mod:`flowavoid.viz.hud` are
  public, for callers that copy once and draw several layers.
* Layout: :func:`tile_grid`.  Plots (matplotlib, imported on use): :mod:`flowavoid.viz.plots`.
* :class:`Annotator`: layers chosen once, then ``annotate(image, result)`` per frame.
"""

from __future__ import annotations

from flowavoid.viz._common import put_text
from flowavoid.viz.annotate import DEFAULT_LAYERS, LAYERS, Annotator
from flowavoid.viz.labels import Label, PlacedLabel, format_bearing, label_font_scale, layout_labels
from flowavoid.viz.draw import (
    KIND_COLORS,
    MOVING_COLOR,
    STATIC_COLOR,
    color_for_id,
    draw_detections,
    draw_flow_arrows,
    draw_foe,
    draw_mask_overlay,
    draw_residual,
    draw_sparse,
    draw_threats,
    draw_tracks,
    format_ttc,
)
from flowavoid.viz.flowcolor import (
    color_wheel_legend,
    flow_hsv_channels,
    flow_to_color,
    flow_to_hsv,
    middlebury_wheel,
    with_legend,
)
from flowavoid.viz.grid import tile_grid
from flowavoid.viz.hud import LABEL_COLORS, draw_command, draw_roi_steering
from flowavoid.viz.plots import pareto_front, plot_pareto, plot_run_summary, plot_series

__all__ = [
    "Annotator",
    "LAYERS",
    "DEFAULT_LAYERS",
    "flow_to_hsv",
    "flow_hsv_channels",
    "flow_to_color",
    "middlebury_wheel",
    "color_wheel_legend",
    "with_legend",
    "draw_flow_arrows",
    "draw_sparse",
    "draw_detections",
    "draw_tracks",
    "draw_threats",
    "draw_foe",
    "draw_residual",
    "draw_mask_overlay",
    "draw_roi_steering",
    "draw_command",
    "put_text",
    "tile_grid",
    "plot_series",
    "plot_run_summary",
    "plot_pareto",
    "pareto_front",
    "color_for_id",
    "format_ttc",
    "format_bearing",
    "label_font_scale",
    "layout_labels",
    "Label",
    "PlacedLabel",
    "MOVING_COLOR",
    "STATIC_COLOR",
    "KIND_COLORS",
    "LABEL_COLORS",
]
