"""The study's detectors, kept as the named ``baseline``.

Dense (``baseline``): HSV flow image (hue = direction, value = min-max normalised magnitude)
-> gray -> Gaussian blur 7x7 -> Otsu -> dilation (10x10 kernel, 4 iterations) -> connected
components (4-connectivity) -> area filter -> boxes.  The study kept components with
``100000 < area < 300000`` pixels on 1920x1080 video; here the band is the same *fraction* of
the frame (4.8 % to 14.5 %) so it means the same thing at any resolution.

Sparse (``baseline_sparse``): corners whose displacement exceeds 5 px are moving (the study drew
them red, static ones yellow); nearby moving corners are grouped into one detection.

Known weakness, measured in BENCHMARKS.md: with a moving camera the whole image flows, so Otsu
plus four dilations turn most of the frame into one component that falls outside the area band.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from flowavoid.detection.base import DETECTORS, Detector, DetectorInput
from flowavoid.errors import ShapeError
from flowavoid.settings import Settings
from flowavoid.types import Detections

__all__ = ["BaselineDetector", "BaselineSparseDetector", "flow_hsv_gray", "components_to_detections"]

STUDY_FRAME_AREA_PX = 1920 * 1080
STUDY_MIN_AREA_PX = 100_000
STUDY_MAX_AREA_PX = 300_000


def flow_hsv_gray(flow: np.ndarray, *, study_hue: bool = False) -> np.ndarray:
    """The study's HSV rendering of ``flow`` converted to gray, ``(H, W)`` uint8.

    Hue = direction (OpenCV hue 0..180 = angle / 2), saturation 255, value = magnitude normalised
    to 0..255 over the frame.  ``study_hue=True`` reproduces the study's ``angle * 180 / (pi / 2)``
    mapping, which overflows the hue range and wraps as a uint8 cast does.
    """
    import cv2

    mag, ang = cv2.cartToPolar(flow[..., 0], flow[..., 1])
    hsv = np.empty((*flow.shape[:2], 3), np.uint8)
    if study_hue:
        hsv[..., 0] = np.mod(np.floor(ang * 180.0 / (np.pi / 2.0)), 256).astype(np.uint8)
    else:
        hsv[..., 0] = np.minimum(ang * (90.0 / np.pi), 179.0).astype(np.uint8)
    hsv[..., 1] = 255
    hsv[..., 2] = cv2.normalize(mag, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    bgr = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)


def components_to_detections(binary: np.ndarray, *, min_area_px: float, max_area_px: float,
                             connectivity: int = 4, score_image: np.ndarray | None = None,
                             flow: np.ndarray | None = None, core: np.ndarray | None = None) -> Detections:
    """Connected components of ``binary`` whose area lies strictly inside the band, as detections.

    ``score_image`` (float in [0, 1]) gives each component's score as its mean; ``flow`` its mean
    flow, over the component's ``core`` pixels (the foreground before dilation) when given.
    """
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary.astype(np.uint8), connectivity=connectivity,
                                                           ltype=cv2.CV_32S)
    keep = [i for i in range(1, n) if min_area_px < stats[i, cv2.CC_STAT_AREA] < max_area_px]
    h, w = binary.shape
    if not keep:
        return Detections.empty((h, w))
    boxes = np.array([[stats[i, 0], stats[i, 1], stats[i, 0] + stats[i, 2] - 1, stats[i, 1] + stats[i, 3] - 1]
                      for i in keep], np.float32)
    masks = np.stack([labels == i for i in keep])
    scores = np.ones(len(keep), np.float32)
    if score_image is not None:
        scores = np.array([float(score_image[m].mean()) for m in masks], np.float32).clip(0.0, 1.0)
    mean_flow = np.zeros((len(keep), 2), np.float32)
    if flow is not None:
        rows = []
        for m in masks:
            sel = m & core if core is not None and (m & core).any() else m
            rows.append(flow[sel].mean(axis=0))
        mean_flow = np.array(rows, np.float32)
    return Detections(boxes, scores, masks, mean_flow)


@DETECTORS.register("baseline")
class BaselineDetector(Detector):
    """The study's dense pipeline: HSV -> gray -> blur -> Otsu -> dilate -> components -> area band."""

    summary = "the study's HSV + Otsu + dilation + connected components (static camera assumed)"
    needs = "dense"

    class Settings(Settings):
        blur_kernel_px: int = Field(7, ge=1, le=63, description="Gaussian blur kernel size (odd)")
        threshold: int = Field(0, ge=0, le=255, description="fixed gray threshold; 0 = Otsu (the study's choice)")
        dilate_kernel_px: int = Field(10, ge=1, le=64, description="square dilation kernel side")
        dilate_iterations: int = Field(4, ge=0, le=20, description="dilation iterations")
        connectivity: Literal[4, 8] = Field(4, description="connected-component connectivity")
        min_area_frac: float = Field(STUDY_MIN_AREA_PX / STUDY_FRAME_AREA_PX, ge=0, le=1,
                                     description="smallest kept component, as a fraction of the frame area")
        max_area_frac: float = Field(STUDY_MAX_AREA_PX / STUDY_FRAME_AREA_PX, ge=0, le=1,
                                     description="largest kept component, as a fraction of the frame area")
        study_hue: bool = Field(False, description="reproduce the study's overflowing hue mapping")

    def __init__(self, settings=None, **overrides) -> None:  # type: ignore[no-untyped-def]
        super().__init__(settings, **overrides)
        s = self.settings
        if s.blur_kernel_px % 2 == 0:
            raise ShapeError(f"baseline.blur_kernel_px: expected an odd size, got {s.blur_kernel_px}")
        if s.min_area_frac >= s.max_area_frac:
            raise ShapeError(f"baseline: min_area_frac ({s.min_area_frac}) must be below max_area_frac ({s.max_area_frac})")
        self._kernel = np.ones((s.dilate_kernel_px, s.dilate_kernel_px), np.uint8)
        self.debug: dict = {}

    def update(self, inp: DetectorInput) -> Detections:
        import cv2

        if inp.flow is None:
            raise ShapeError("baseline detector: expected dense flow, got none")
        s = self.settings
        gray = flow_hsv_gray(inp.flow.flow, study_hue=s.study_hue)
        blurred = cv2.GaussianBlur(gray, (s.blur_kernel_px, s.blur_kernel_px), 0)
        if s.threshold == 0:
            _, binary = cv2.threshold(blurred, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        else:
            _, binary = cv2.threshold(blurred, s.threshold, 255, cv2.THRESH_BINARY)
        core = binary > 0
        if s.dilate_iterations:
            binary = cv2.dilate(binary, self._kernel, iterations=s.dilate_iterations)
        area = float(binary.shape[0] * binary.shape[1])
        self.debug = {"foreground_frac": float(np.count_nonzero(binary)) / area}
        return components_to_detections(
            binary > 0, min_area_px=s.min_area_frac * area, max_area_px=s.max_area_frac * area,
            connectivity=s.connectivity, score_image=blurred.astype(np.float32) / 255.0, flow=inp.flow.flow, core=core,
        )


@DETECTORS.register("baseline_sparse")
class BaselineSparseDetector(Detector):
    """The study's sparse view: corners moving more than 5 px, grouped by proximity."""

    summary = "the study's moving corners (displacement > 5 px), grouped into boxes"
    needs = "sparse"

    class Settings(Settings):
        moving_threshold_px: float = Field(5.0, gt=0, description="displacement above which a corner is moving")
        group_radius_frac: float = Field(0.05, gt=0, le=1, description="corners closer than this fraction of the frame width join one group")
        min_points: int = Field(2, ge=1, description="smallest group that becomes a detection")

    def update(self, inp: DetectorInput) -> Detections:
        import cv2

        if inp.sparse is None:
            raise ShapeError("baseline_sparse detector: expected sparse flow, got none")
        h, w = inp.frame.height, inp.frame.width
        s = self.settings
        v = inp.sparse.valid()
        disp = v.displacement
        moving = np.linalg.norm(disp, axis=1) > s.moving_threshold_px if len(v) else np.zeros(0, bool)
        pts = v.points[moving]
        self.debug = {"n_moving": int(moving.sum()), "n_points": len(v)}
        if len(pts) == 0:
            return Detections.empty((h, w))
        radius = max(1, int(round(s.group_radius_frac * w / 2)))
        canvas = np.zeros((h, w), np.uint8)
        for x, y in np.round(pts).astype(int):
            cv2.circle(canvas, (int(x), int(y)), radius, 255, -1)
        n, labels = cv2.connectedComponents(canvas, connectivity=8)
        xi = np.clip(np.round(pts[:, 0]).astype(int), 0, w - 1)
        yi = np.clip(np.round(pts[:, 1]).astype(int), 0, h - 1)
        group = labels[yi, xi]
        boxes, scores, flows, masks = [], [], [], []
        for g in range(1, n):
            sel = group == g
            if sel.sum() < s.min_points:
                continue
            gp = pts[sel]
            boxes.append([gp[:, 0].min(), gp[:, 1].min(), gp[:, 0].max(), gp[:, 1].max()])
            scores.append(min(1.0, float(sel.sum()) / max(1, len(v)) * 4.0))
            flows.append(disp[moving][sel].mean(axis=0))
            masks.append(labels == g)
        if not boxes:
            return Detections.empty((h, w))
        return Detections(np.array(boxes, np.float32), np.array(scores, np.float32), np.stack(masks),
                          np.array(flows, np.float32))
