"""The segmenter's input channels, computed from one frame pair as the deployed pipeline sees it.

The same function builds the training data (from simulator frames, through the configured flow
backend and ego-motion stage) and the detector's input at run time, so the two cannot drift
apart.  Every channel is normalised per frame so that it means the same at any resolution,
frame rate or flow magnitude:

==============  =============================================================================
``residual_x``  residual flow (what the ego-motion does not explain), in units of the frame's
``residual_y``  robust residual threshold (``max(floor, median + 2 MAD)``), clipped to +-8
``score``       the residual detector's independent-motion score in the same units, 0..8
``flow_x``      the flow minus its median (the dominant motion), in units of the median
``flow_y``      absolute deviation plus 1 px, clipped to +-8
``photo_own``   |next frame warped back by the flow - frame|, gray levels / 32, 0..4
``photo_bg``    the same for the background motion alone (flow - residual)
==============  =============================================================================
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from flowavoid.detection.base import DetectorInput
from flowavoid.detection.residual import residual_score, robust_threshold
from flowavoid.errors import ShapeError
from flowavoid.types import EgoMotion

__all__ = ["FEATURE_CHANNELS", "FEATURE_SIZE", "segmenter_features", "scaled_ego", "resize_flow"]

FEATURE_CHANNELS = ("residual_x", "residual_y", "score", "flow_x", "flow_y", "photo_own", "photo_bg")
#: The network's input size ``(width, height)``; the flow is resized to it.
FEATURE_SIZE = (128, 96)
#: Residual flow allowed per unit of FOE-consistent flow (as the residual detector's default).
RELATIVE_FLOW_ERROR = 0.15
#: Threshold floor in pixels per frame at 320 px width (scaled with the width).
FLOOR_PX_AT_320 = 0.4
CLIP = 8.0
PHOTO_SCALE_GRAY = 32.0


def resize_flow(flow: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(H, W, 2)`` flow resized to ``size = (w, h)`` with its vectors scaled to the new pixels."""
    import cv2

    h0, w0 = flow.shape[:2]
    w, h = size
    out = cv2.resize(flow, (w, h), interpolation=cv2.INTER_AREA if (w0 % w == 0 and h0 % h == 0) else cv2.INTER_LINEAR)
    out[..., 0] *= w / w0
    out[..., 1] *= h / h0
    return out


def scaled_ego(ego: EgoMotion | None, sx: float, sy: float) -> EgoMotion | None:
    """``ego`` for images scaled by ``(sx, sy)``: homography conjugated, FOE moved (pixel centres)."""
    if ego is None:
        return None
    S = np.diag([sx, sy, 1.0])
    matrix = None if ego.matrix is None else S @ ego.matrix @ np.linalg.inv(S)
    foe = None if ego.foe is None else ((ego.foe[0] + 0.5) * sx - 0.5, (ego.foe[1] + 0.5) * sy - 0.5)
    return replace(ego, matrix=matrix, foe=foe)


def _photometric(g0: np.ndarray, g1: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """|g1 sampled at x + flow(x) - g0(x)|, float32, lightly smoothed."""
    import cv2

    h, w = g0.shape
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    warped = cv2.remap(g1, gx + flow[..., 0], gy + flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return cv2.blur(np.abs(warped - g0), (3, 3))


def segmenter_features(inp: DetectorInput, size: tuple[int, int] = FEATURE_SIZE) -> np.ndarray:
    """The network's input for one frame pair, ``(C, h, w)`` float32 with ``C = len(FEATURE_CHANNELS)``.

    Parameters
    ----------
    inp:
        The pair as the detector receives it; ``inp.flow`` (dense) is required, ``inp.ego`` is
        used when valid (else the camera is taken as static: the flow is the residual).
    size:
        ``(w, h)`` of the output.
    """
    import cv2

    if inp.flow is None:
        raise ShapeError("segmenter_features: expected a dense flow (inp.flow), got None; use a dense flow backend")
    H0, W0 = inp.flow.shape
    w, h = size
    sx, sy = w / W0, h / H0
    flow = resize_flow(inp.flow.flow, size)
    score, residual, _ = residual_score(flow, scaled_ego(inp.ego, sx, sy), relative_error=RELATIVE_FLOW_ERROR)
    if residual is None:
        residual = flow
    thr, _ = robust_threshold(score, k_mad=2.0, floor_px=FLOOR_PX_AT_320 * w / 320.0, use_otsu=False, sample_step=2)
    thr = max(thr, 1e-3)
    med = np.median(flow.reshape(-1, 2)[::4], axis=0)
    dev = flow - med
    spread = float(np.median(np.abs(dev.reshape(-1, 2)[::4]))) + w / 320.0
    g0 = cv2.resize(inp.frame.gray, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    g1 = cv2.resize(inp.next_frame.gray, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    out = np.empty((len(FEATURE_CHANNELS), h, w), np.float32)
    out[0] = residual[..., 0] / thr
    out[1] = residual[..., 1] / thr
    out[2] = score / thr
    out[3] = dev[..., 0] / spread
    out[4] = dev[..., 1] / spread
    out[5] = _photometric(g0, g1, flow) / PHOTO_SCALE_GRAY
    out[6] = _photometric(g0, g1, flow - residual) / PHOTO_SCALE_GRAY
    np.clip(out[:5], -CLIP, CLIP, out=out[:5])
    np.clip(out[5:], 0.0, CLIP / 2, out=out[5:])
    return out
