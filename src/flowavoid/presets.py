"""Built-in pipeline presets.

``baseline`` is the original study's pipeline with the study's parameters: Farneback flow
(0.5, 3, 15, 3, 5, 1.2, 0), no ego-motion compensation, HSV -> gray -> Gaussian blur 7x7 ->
Otsu -> dilation (10x10, 4 iterations) -> connected components -> area filter, no tracking,
and left/right flow-balance steering in a region of interest.  It is kept unchanged so that
every improvement can be shown side by side with it.

``default`` is the best pipeline we have measured (see BENCHMARKS.md for the numbers that chose
it).
"""

from __future__ import annotations

from typing import Any

__all__ = ["PRESETS", "BASELINE", "DEFAULT"]

BASELINE: dict[str, Any] = {
    "name": "baseline",
    "preprocess": {"max_width": None, "normalize": "none"},
    "flow": {"name": "farneback"},
    "egomotion": {"name": "none"},
    "detection": {"name": "baseline"},
    "tracking": {"name": "none"},
    "looming": {"enabled": False},  # the study had no looming cue
    "planner": {"name": "baseline"},
}

DEFAULT: dict[str, Any] = {
    "name": "default",
    "preprocess": {"max_width": 320, "normalize": "none"},
    # DIS "fast" at finest scale 1, patch stride 6, without variational refinement: the best
    # J and F per millisecond measured on the DAVIS and CDnet samples (BENCHMARKS.md, trade-off).
    "flow": {"name": "dis_fast", "params": {"finest_scale": 1, "patch_stride": 6, "variational_refinement_iterations": 0}},
    "egomotion": {"name": "auto"},
    "detection": {"name": "residual"},
    "tracking": {"name": "kalman"},
    "planner": {"name": "threat"},
}

PRESETS: dict[str, dict[str, Any]] = {"baseline": BASELINE, "default": DEFAULT}
