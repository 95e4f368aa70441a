"""Moving-camera detection with the learned segmenter: a network's mask, grouped into objects.

Per frame pair:

1. **Features** (:func:`flowavoid.learn.features.segmenter_features`): the residual flow after
   ego-motion, the independent-motion score, the flow's deviation from its dominant motion and
   two photometric residuals, at 128 x 96, normalised per frame.
2. **Network**: a small U-Net trained only on domain-randomised simulator clips
   (``benchmarks/train_segmenter.py``; weights and model card in ``flowavoid/models``), run with
   OpenCV's DNN module (no torch), gives the probability that each pixel moves independently.
   With ``network_every = n > 1`` it runs on every n-th frame only; between runs the last
   probability is carried one frame along the current flow (:func:`carry_probability`).
3. **Objects**: the probability, upsampled (bilinear) to the working size, thresholded; small
   specks opened away, holes filled; connected components above a minimum area (and a fraction of
   the largest).  Components whose gap is small and whose mean residual flow agrees are merged
   (flow coherence), so one object moving as one gives one detection even when the mask breaks.
4. **Time to contact** per object from the expansion of its flow
   (:func:`flowavoid.detection.residual.expansion_ttc_frames`), as the residual detector does.

It reports ``"moving"`` objects only: static obstacles that loom (no independent motion) are the
residual detector's ``looming`` step, which this detector does not repeat.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field

from flowavoid.detection.base import DETECTORS, Detector, DetectorInput
from flowavoid.detection.residual import expansion_ttc_frames
from flowavoid.settings import Settings
from flowavoid.types import Detections

__all__ = ["LearnedDetector", "group_components", "carry_probability"]


def carry_probability(prob: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """``prob`` (h, w) of the previous frame moved one frame along ``flow`` (H, W, 2) of the current one.

    Constant velocity: what is at ``x`` now was at ``x - flow(x)`` a frame ago (the flow is
    resized to the probability's grid with its vectors scaled).
    """
    import cv2

    from flowavoid.learn.features import resize_flow

    h, w = prob.shape
    f = resize_flow(flow, (w, h))
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(prob, gx - f[..., 0], gy - f[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)


def group_components(mask: np.ndarray, flow: np.ndarray, *, min_area_px: int, keep_frac: float, gap_px: float,
                     max_flow_diff_px: float) -> list[np.ndarray]:
    """Objects in a binary ``mask`` (H, W): components merged when near and moving alike.

    Two components are merged when their boxes, grown by ``gap_px``, overlap and their mean
    ``flow`` (H, W, 2) differs by less than ``max_flow_diff_px``.  Components below
    ``min_area_px`` or ``keep_frac`` of the largest are dropped.  Returns one bool mask per
    object, largest first.
    """
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return []
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = [i + 1 for i in range(n - 1) if areas[i] >= max(min_area_px, keep_frac * areas.max())]
    if not keep:
        return []
    mean_flow = {i: flow[labels == i].mean(axis=0) for i in keep}
    parent = {i: i for i in keep}

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for a_pos, a in enumerate(keep):
        xa, ya, wa, ha = stats[a, :4]
        for b in keep[a_pos + 1:]:
            xb, yb, wb, hb = stats[b, :4]
            near = (xa - gap_px <= xb + wb and xb - gap_px <= xa + wa and ya - gap_px <= yb + hb and yb - gap_px <= ya + ha)
            if near and float(np.linalg.norm(mean_flow[a] - mean_flow[b])) < max_flow_diff_px:
                parent[root(b)] = root(a)
    groups: dict[int, list[int]] = {}
    for i in keep:
        groups.setdefault(root(i), []).append(i)
    lut = np.zeros(n, np.int32)
    for g, members in enumerate(groups.values(), start=1):
        lut[members] = g
    grouped = lut[labels]
    objects = [grouped == g for g in range(1, len(groups) + 1)]
    return sorted(objects, key=lambda m: -int(m.sum()))


@DETECTORS.register("learned", aliases=("segmenter",))
class LearnedDetector(Detector):
    """Independently moving objects from a small network trained on simulator data (no torch at run time)."""

    summary = "learned motion segmenter (simulator-trained U-Net on residual flow, OpenCV DNN), grouped into objects"
    needs = "dense"

    class Settings(Settings):
        model_path: str = Field("", description="ONNX weights ('' = the packaged flowavoid/models/segmenter.onnx)")
        runtime: Literal["opencv", "onnxruntime"] = Field("opencv", description="inference runtime: opencv (faster here) or onnxruntime")
        threshold: float = Field(0.5, gt=0, lt=1, description="a pixel is moving above this probability")
        work_scale: float = Field(0.5, gt=0.1, le=1.0, description="group objects at this fraction of the processing resolution; masks come back at full size")
        morph_frac: float = Field(0.01, ge=0, le=0.1, description="opening kernel as a fraction of the width")
        min_area_frac: float = Field(0.002, ge=0, le=1, description="smallest object, fraction of the frame area")
        keep_frac: float = Field(0.05, ge=0, le=1, description="drop components smaller than this fraction of the largest")
        merge_gap_frac: float = Field(0.03, ge=0, le=1, description="merge components whose boxes come this close (fraction of the width) ...")
        merge_flow_px: float = Field(1.5, ge=0, description="... and whose mean flow differs by less than this (pixels per frame at the processing resolution)")
        fill_holes: bool = Field(True, description="fill holes inside objects")
        network_every: int = Field(1, ge=1, le=4, description="run the network every n-th frame; between, its last probability is carried along the flow")

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self._model: Any = None
        self.debug: dict[str, Any] = {}
        self._last_prob: np.ndarray | None = None
        self._since_network = 0

    def reset(self) -> None:
        self._last_prob = None
        self._since_network = 0

    @property
    def model(self) -> Any:
        """The loaded network (loaded on first use, so constructing the detector is cheap)."""
        if self._model is None:
            from flowavoid.learn.infer import SegmenterModel

            s = self.settings
            self._model = SegmenterModel(s.model_path or None, runtime=s.runtime)
        return self._model

    def probability(self, inp: DetectorInput) -> np.ndarray:
        """``(h, w)`` float32 probability of independent motion at the network's output size."""
        from flowavoid.learn.features import segmenter_features

        return self.model.probability(segmenter_features(inp))

    def _probability_now(self, inp: DetectorInput) -> np.ndarray:
        """The network's probability, or (between ``network_every`` runs) the last one carried forward."""
        last = self._last_prob
        if last is None or self._since_network + 1 >= self.settings.network_every:
            self._last_prob, self._since_network = self.probability(inp), 0
            return self._last_prob
        self._since_network += 1
        self._last_prob = carry_probability(last, inp.flow.flow)  # type: ignore[union-attr]
        return self._last_prob

    def update(self, inp: DetectorInput) -> Detections:
        import cv2

        from flowavoid.learn.features import resize_flow

        s = self.settings
        if inp.flow is None:
            from flowavoid.errors import ShapeError

            raise ShapeError("learned detector: expected a dense flow, got None; use a dense flow backend")
        H, W = inp.flow.shape
        w, h = max(8, int(round(W * s.work_scale))), max(8, int(round(H * s.work_scale)))
        prob = cv2.resize(self._probability_now(inp), (w, h), interpolation=cv2.INTER_LINEAR)
        self.debug = {"probability": prob}
        fg = (prob > s.threshold).astype(np.uint8)
        k = max(1, int(round(s.morph_frac * w)))
        if k > 1:
            fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((k, k), np.uint8))
        flow = resize_flow(inp.flow.flow, (w, h))
        objects = group_components(fg, flow, min_area_px=int(s.min_area_frac * w * h), keep_frac=s.keep_frac,
                                   gap_px=s.merge_gap_frac * w, max_flow_diff_px=s.merge_flow_px * w / W)
        if not objects:
            return Detections.empty((H, W))
        return self._detections(objects, prob, flow, inp, (H, W))

    def _detections(self, objects: list[np.ndarray], prob: np.ndarray, flow: np.ndarray, inp: DetectorInput,
                    shape: tuple[int, int]) -> Detections:
        """Full-size boxes, masks, scores, mean flows and expansion TTC for each object mask."""
        import cv2

        H, W = shape
        h, w = prob.shape
        dt = inp.next_frame.timestamp_s - inp.frame.timestamp_s
        if not (0 < dt < 1.0):
            dt = 1.0 / 30.0  # timestamps that do not advance: assume a video rate
        boxes, scores, masks, flows, ttcs = [], [], [], [], []
        for m in objects:
            m8 = m.astype(np.uint8)
            if self.settings.fill_holes:
                contours, _ = cv2.findContours(m8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                m8 = np.zeros_like(m8)
                cv2.drawContours(m8, contours, -1, 1, -1)
            full = cv2.resize(m8 * 255, (W, H), interpolation=cv2.INTER_LINEAR) > 127
            if not full.any():
                continue
            ys, xs = np.nonzero(full)
            boxes.append([xs.min(), ys.min(), xs.max(), ys.max()])
            small = m8 > 0
            scores.append(float(prob[small].mean()))
            masks.append(full)
            flows.append(flow[small].mean(axis=0) * np.array([W / w, H / h], np.float32))
            ttcs.append(expansion_ttc_frames(flow, small) * dt)
        if not boxes:
            return Detections.empty((H, W))
        return Detections(np.array(boxes, np.float32), np.array(scores, np.float32), np.stack(masks),
                          np.array(flows, np.float32), ("moving",) * len(boxes), np.array(ttcs, np.float32))
