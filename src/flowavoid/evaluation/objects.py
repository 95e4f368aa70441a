"""Object-level metrics: fragmentation, track identity (ID switches, IDF1), time to first track.

Pixel and box scores say how much of the moving area was found; they do not say whether a
person became three boxes or one object got sixty identities in a hundred frames.  These do.

* **Fragmentation** of a ground-truth object in a frame: how many detections lie mostly on it
  (at least ``min_cover`` of a detection's box inside the object's box).  Counted for the
  objects at least one detection lies on; an object split into three boxes scores 3.
* **ID switches** (CLEAR MOT, Bernardin and Stiefelhagen 2008): per frame, ground-truth objects
  and identified detections are matched one to one at box IoU >= ``iou_threshold``; a switch is
  an object matched to another identity than the last one it was matched to.  Reported per
  ground-truth object per 100 frames in which it is visible.
* **IDF1** (Ristani et al. 2016): identities are matched to ground-truth objects once for the whole
  sequence (the assignment that maximises the frames in which they coincide); IDF1 =
  2 IDTP / (2 IDTP + IDFP + IDFN).
* **Time to first track**: frames from an object's first visible frame to the first frame in
  which an identified detection matches it.

>>> frag = fragmentation_counts([[0, 0, 4, 9], [5, 0, 9, 9], [20, 20, 25, 25]], [[0, 0, 9, 9]])
>>> frag.tolist()
[2]
>>> ids = IdentityScore()
>>> for t, track in enumerate([1, 1, 2, 2, 3]):
...     _ = ids.add(t, [7], [[0, 0, 9, 9]], [track], [[0, 0, 9, 9]])
>>> ids.id_switches, ids.switches_per_100
(2, 40.0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from flowavoid.errors import ShapeError
from flowavoid.evaluation.metrics import box_iou, match_boxes

__all__ = ["fragmentation_counts", "FragmentationScore", "IdentityScore", "object_boxes", "percentile"]


def percentile(values: Sequence[float], q: float) -> float | None:
    """The ``q``-th percentile (linear interpolation) of ``values``; None for none."""
    return float(np.percentile(np.asarray(values, np.float64), q)) if len(values) else None


def object_boxes(instances: np.ndarray, *, min_area_px: float = 1) -> tuple[np.ndarray, np.ndarray]:
    """One box per object id (all its pixels, whatever its components): ``(ids (N,), boxes (N, 4))``.

    ``instances`` is ``(H, W)`` integer ids (0 = background); ids with fewer than
    ``min_area_px`` pixels are left out.  Boxes are inclusive ``xyxy`` pixels.
    """
    if not isinstance(instances, np.ndarray) or instances.ndim != 2:
        raise ShapeError(f"instances: expected an (H, W) id image, got {getattr(instances, 'shape', type(instances).__name__)}")
    ids, boxes = [], []
    for obj in np.unique(instances):
        if obj == 0:
            continue
        ys, xs = np.nonzero(instances == obj)
        if ys.size < min_area_px:
            continue
        ids.append(int(obj))
        boxes.append([xs.min(), ys.min(), xs.max(), ys.max()])
    return np.array(ids, np.int64), np.array(boxes, np.float64).reshape(-1, 4)


def fragmentation_counts(pred: Any, gt: Any, *, min_cover: float = 0.5) -> np.ndarray:
    """For each ground-truth box, how many predicted boxes lie mostly on it: ``(M,)`` int.

    A prediction lies on an object when at least ``min_cover`` of its (inclusive) box area is
    inside the object's box.  A prediction can lie on two overlapping objects.
    """
    if not 0.0 < min_cover <= 1.0:
        raise ShapeError(f"min_cover: expected a fraction in (0, 1], got {min_cover}")
    P = np.asarray(pred, np.float64).reshape(-1, 4)
    G = np.asarray(gt, np.float64).reshape(-1, 4)
    if not len(P) or not len(G):
        return np.zeros(len(G), np.int64)
    box_iou(P, G)  # validates both
    iw = np.minimum(P[:, None, 2], G[None, :, 2]) - np.maximum(P[:, None, 0], G[None, :, 0]) + 1.0
    ih = np.minimum(P[:, None, 3], G[None, :, 3]) - np.maximum(P[:, None, 1], G[None, :, 1]) + 1.0
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    area = (P[:, 2] - P[:, 0] + 1.0) * (P[:, 3] - P[:, 1] + 1.0)
    return (inter / area[:, None] >= min_cover).sum(axis=0).astype(np.int64)


class FragmentationScore:
    """Accumulates :func:`fragmentation_counts` over frames (objects with at least one detection)."""

    def __init__(self, *, min_cover: float = 0.5) -> None:
        self.min_cover = float(min_cover)
        self.counts: list[int] = []

    def add(self, pred: Any, gt: Any) -> np.ndarray:
        counts = fragmentation_counts(pred, gt, min_cover=self.min_cover)
        self.counts += [int(c) for c in counts if c > 0]
        return counts

    @property
    def median(self) -> float | None:
        return percentile(self.counts, 50)

    @property
    def p90(self) -> float | None:
        return percentile(self.counts, 90)

    def as_dict(self) -> dict[str, Any]:
        return {"fragmentation_median": _round(self.median), "fragmentation_p90": _round(self.p90),
                "fragmentation_max": max(self.counts) if self.counts else None,
                "fragmented_cases": len(self.counts)}


class IdentityScore:
    """Accumulates identities over one sequence: ID switches, IDF1 and time to first track.

    Call :meth:`add` once per scored frame with that frame's ground-truth objects (id and box)
    and identified detections (identity and box), boxes as inclusive ``xyxy`` pixels.
    """

    def __init__(self, iou_threshold: float = 0.5) -> None:
        if not 0.0 < iou_threshold <= 1.0:
            raise ShapeError(f"iou_threshold: expected a value in (0, 1], got {iou_threshold}")
        self.iou_threshold = float(iou_threshold)
        self.id_switches = 0
        self.gt_frames = 0  # object-frames: each visible object counts once per frame
        self.pred_frames = 0
        self._last: dict[int, int] = {}
        self._coincide: dict[tuple[int, int], int] = {}
        self._first_seen: dict[int, int] = {}
        self._first_found: dict[int, int] = {}

    def add(self, frame: int, gt_ids: Any, gt_boxes: Any, pred_ids: Any, pred_boxes: Any) -> int:
        """Score one frame; returns its ID switches."""
        g_ids = [int(i) for i in np.asarray(gt_ids).reshape(-1)]
        p_ids = [int(i) for i in np.asarray(pred_ids).reshape(-1)]
        G = np.asarray(gt_boxes, np.float64).reshape(-1, 4)
        P = np.asarray(pred_boxes, np.float64).reshape(-1, 4)
        if len(g_ids) != len(G) or len(p_ids) != len(P):
            raise ShapeError(f"expected one id per box, got {len(g_ids)} ids for {len(G)} ground-truth boxes and "
                             f"{len(p_ids)} for {len(P)} predicted boxes")
        self.gt_frames += len(G)
        self.pred_frames += len(P)
        for g in g_ids:
            self._first_seen.setdefault(g, int(frame))
        if len(G) and len(P):
            iou = box_iou(P, G)
            for pi, gi in zip(*np.nonzero(iou >= self.iou_threshold)):
                key = (g_ids[gi], p_ids[pi])
                self._coincide[key] = self._coincide.get(key, 0) + 1
        switches = 0
        for pi, gi in match_boxes(P, G, self.iou_threshold).pairs:
            g, p = g_ids[gi], p_ids[pi]
            if g in self._last and self._last[g] != p:
                switches += 1
            self._last[g] = p
            self._first_found.setdefault(g, int(frame))
        self.id_switches += switches
        return switches

    @property
    def switches_per_100(self) -> float | None:
        """ID switches per ground-truth object per 100 frames it is visible; None without objects."""
        return 100.0 * self.id_switches / self.gt_frames if self.gt_frames else None

    @property
    def idtp(self) -> int:
        """Frames in which an identity coincides with the object it is assigned to, summed."""
        from scipy.optimize import linear_sum_assignment

        if not self._coincide:
            return 0
        gts = sorted({g for g, _ in self._coincide})
        preds = sorted({p for _, p in self._coincide})
        gain = np.zeros((len(gts), len(preds)))
        for (g, p), n in self._coincide.items():
            gain[gts.index(g), preds.index(p)] = n
        rows, cols = linear_sum_assignment(gain, maximize=True)
        return int(gain[rows, cols].sum())

    @property
    def idf1(self) -> float | None:
        """IDF1; None when there is neither a ground-truth object nor a prediction."""
        denominator = self.gt_frames + self.pred_frames
        return 2.0 * self.idtp / denominator if denominator else None

    def first_track_frames(self) -> dict[int, int | None]:
        """Per object id: frames from its first visible frame to its first match (None: never)."""
        return {g: (self._first_found[g] - first if g in self._first_found else None)
                for g, first in sorted(self._first_seen.items())}

    def as_dict(self, fps_hz: float | None = None) -> dict[str, Any]:
        delays = self.first_track_frames()
        found = [d for d in delays.values() if d is not None]
        median = percentile(found, 50)
        return {"id_switches": self.id_switches, "gt_object_frames": self.gt_frames,
                "id_switches_per_100": _round(self.switches_per_100), "idf1": _round(self.idf1),
                "objects": len(delays), "objects_tracked": len(found),
                "first_track_frames_median": median,
                "first_track_s_median": _round(median / fps_hz) if median is not None and fps_hz else None}


def _round(value: float | None, digits: int = 4) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), digits)
