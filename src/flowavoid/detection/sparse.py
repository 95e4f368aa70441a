"""Sparse mode: the residual chain on tracked corners alone, for the slowest computers.

Corners tracked by the sparse backend serve both for ego-motion and for detection: a corner
moves independently when the camera model does not explain it (its distance to the homography
prediction, or for the essential model its departure from the FOE line), by more than a robust
threshold relative to the frame's own residual statistics.  Moving corners are clustered on
(position, residual flow), so two objects moving differently stay two detections; each cluster's
convex hull is its mask.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from flowavoid.detection.base import DETECTORS, Detector, DetectorInput
from flowavoid.errors import ShapeError
from flowavoid.settings import Settings
from flowavoid.types import Detections, EgoMotion

__all__ = ["SparseResidualDetector", "sparse_residuals"]


def sparse_residuals(points: np.ndarray, next_points: np.ndarray, ego: EgoMotion | None) -> tuple[np.ndarray, np.ndarray]:
    """Per-corner independent-motion score (px) and residual vector ``(N, 2)``."""
    import cv2

    disp = next_points - points
    if ego is None or not ego.valid or ego.matrix is None or len(points) == 0:
        return np.linalg.norm(disp, axis=1), disp
    pred = cv2.perspectiveTransform(points[None].astype(np.float64), ego.matrix)[0].astype(np.float32)
    derot = next_points - pred
    if ego.model != "essential" or ego.foe is None:
        return np.linalg.norm(derot, axis=1), derot
    radial = points - np.array(ego.foe, np.float32)
    rn = np.linalg.norm(radial, axis=1, keepdims=True) + 1e-6
    u = radial / rn
    along = np.sum(derot * u, axis=1)
    sign = -1.0 if (ego.translation is not None and ego.translation[2] < 0) else 1.0
    perp = derot[:, 0] * (-u[:, 1]) + derot[:, 1] * u[:, 0]
    score = np.abs(perp) + np.maximum(0.0, -sign * along)
    residual = derot - np.maximum(0.0, sign * along)[:, None] * u
    return score.astype(np.float32), residual.astype(np.float32)


@DETECTORS.register("residual_sparse")
class SparseResidualDetector(Detector):
    """Moving corners after ego-motion compensation, clustered into objects."""

    summary = "sparse mode: corners the camera model does not explain, clustered on position and flow"
    needs = "sparse"

    class Settings(Settings):
        k_mad: float = Field(4.0, ge=0, description="moving when the score exceeds median + k * MAD")
        floor_px: float = Field(1.0, ge=0, description="... and at least this many pixels per frame")
        cluster_radius_frac: float = Field(0.08, gt=0, le=1, description="corners closer than this fraction of the width may join one object")
        flow_similarity_px: float = Field(2.0, gt=0, description="... if their residual flows differ by less than this")
        min_points: int = Field(3, ge=1, description="smallest cluster that becomes a detection")
        max_moving_frac: float = Field(0.6, gt=0, le=1, description="more of the corners moving: ego-motion failure, no detections")

    def __init__(self, settings=None, **overrides) -> None:  # type: ignore[no-untyped-def]
        super().__init__(settings, **overrides)
        self.debug: dict = {}

    def update(self, inp: DetectorInput) -> Detections:
        import cv2

        if inp.sparse is None:
            raise ShapeError("residual_sparse detector: expected sparse flow, got none")
        s = self.settings
        h, w = inp.frame.height, inp.frame.width
        v = inp.sparse.valid()
        self.debug = {"n_points": len(v)}
        if len(v) == 0:
            return Detections.empty((h, w))
        score, residual = sparse_residuals(v.points, v.next_points, inp.ego)
        med = float(np.median(score))
        mad = float(np.median(np.abs(score - med))) * 1.4826
        thr = max(s.floor_px, med + s.k_mad * mad)
        moving = score > thr
        self.debug.update({"threshold": thr, "n_moving": int(moving.sum())})
        if moving.mean() > s.max_moving_frac:
            self.debug["state"] = f"{moving.mean():.0%} of corners unexplained: ego-motion failure"
            return Detections.empty((h, w))
        idx = np.nonzero(moving)[0]
        if len(idx) < s.min_points:
            return Detections.empty((h, w))
        labels = _cluster(v.points[idx], residual[idx], s.cluster_radius_frac * w, s.flow_similarity_px)
        boxes, scores, masks, flows = [], [], [], []
        for lab in np.unique(labels):
            sel = idx[labels == lab]
            if len(sel) < s.min_points:
                continue
            pts = v.points[sel]
            boxes.append([pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max()])
            scores.append(float(np.clip(np.mean(score[sel]) / (2.0 * thr), 0.0, 1.0)))
            mask = np.zeros((h, w), np.uint8)
            hull = cv2.convexHull(np.round(pts).astype(np.int32))
            cv2.fillConvexPoly(mask, hull, 1)
            masks.append(mask.astype(bool))
            flows.append(residual[sel].mean(axis=0))
        if not boxes:
            return Detections.empty((h, w))
        return Detections(np.array(boxes, np.float32), np.array(scores, np.float32), np.stack(masks),
                          np.array(flows, np.float32))


def _cluster(points: np.ndarray, flows: np.ndarray, radius_px: float, similarity_px: float) -> np.ndarray:
    """Single-linkage clusters: linked when close in the image *and* similar in residual flow."""
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(points)
    if n == 1:
        return np.zeros(1, int)
    pairs = cKDTree(points).query_pairs(radius_px, output_type="ndarray")
    if len(pairs):
        similar = np.linalg.norm(flows[pairs[:, 0]] - flows[pairs[:, 1]], axis=1) < similarity_px
        pairs = pairs[similar]
    from scipy.sparse import coo_matrix

    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else coo_matrix((n, n))
    _, labels = connected_components(graph, directed=False)
    return labels
