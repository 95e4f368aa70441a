"""Exact benchmark metrics: flow errors, mask overlap, CDnet's confusion counts, box matching, TTC.

Functions score one frame (or one pair); the ``*Score`` classes accumulate a data set the way
its benchmark does (``add`` per frame, properties for the totals).

Conventions for empty sets, used throughout: a ratio whose numerator and denominator are both
zero means "nothing to get wrong" and is 1 (precision with no predictions, recall with no
ground truth, IoU of two empty masks); so with neither predictions nor ground truth, precision,
recall and F-measure are all 1, and with predictions but no ground truth precision is 0.  Mean
errors over zero valid pixels are NaN (there is nothing to average; callers should not hide it).

Box convention: boxes are ``(N, 4)`` ``xyxy`` pixels with *inclusive* corners, as the detection
stage produces them: ``x_max`` is the last column of the object (so a one-pixel object is
``(x, y, x, y)``).  :func:`box_iou` therefore counts ``(x_max - x_min + 1) * (y_max - y_min + 1)``
pixels per box by default (``inclusive=False`` for continuous boxes).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flowavoid.errors import ShapeError

__all__ = [
    "endpoint_error",
    "endpoint_error_map",
    "angular_error",
    "angular_error_map",
    "kitti_outlier_map",
    "kitti_fl_all",
    "FlowErrors",
    "FlowScore",
    "mask_iou",
    "davis_j",
    "davis_j_recall",
    "MaskIoUScore",
    "precision",
    "recall",
    "f_measure",
    "Confusion",
    "cdnet_confusion",
    "mask_confusion",
    "CDnetScore",
    "boxes_from_labels",
    "box_iou",
    "BoxMatch",
    "match_boxes",
    "BoxScore",
    "ttc_relative_error",
    "median_ttc_relative_error",
    "KITTI_OUTLIER_PX",
    "KITTI_OUTLIER_FRACTION",
]

KITTI_OUTLIER_PX = 3.0
"""KITTI: a pixel is an outlier when its endpoint error exceeds this many pixels ..."""
KITTI_OUTLIER_FRACTION = 0.05
"""... and this fraction of the true flow's length."""


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------


def _flow(name: str, value: Any) -> np.ndarray:
    arr = getattr(value, "flow", value)  # a FlowField or a FlowPair gives its .flow
    if not isinstance(arr, np.ndarray):
        raise ShapeError(f"{name}: expected an (H, W, 2) flow array, got {type(value).__name__}")
    if arr.ndim != 3 or arr.shape[2] != 2:
        raise ShapeError(f"{name}: expected shape (H, W, 2), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise ShapeError(f"{name}: expected a float flow array, got {arr.dtype}")
    return arr


def _flows(pred: Any, gt: Any) -> tuple[np.ndarray, np.ndarray]:
    p, g = _flow("pred", pred), _flow("gt", gt)
    if p.shape != g.shape:
        raise ShapeError(f"pred: expected the ground truth's shape {g.shape}, got {p.shape}")
    return p.astype(np.float64), g.astype(np.float64)


def _mask(name: str, value: Any, shape: tuple[int, ...] | None) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise ShapeError(f"{name}: expected an (H, W) numpy mask, got {type(value).__name__}")
    if value.ndim != 2:
        raise ShapeError(f"{name}: expected an (H, W) mask, got shape {value.shape}")
    if shape is not None and value.shape != tuple(shape):
        raise ShapeError(f"{name}: expected shape {tuple(shape)}, got {value.shape}")
    if value.dtype == bool:
        return value
    if not np.issubdtype(value.dtype, np.integer):
        raise ShapeError(f"{name}: expected a bool or integer mask (non-zero = True), got {value.dtype}; "
                         "threshold a score map first")
    return value != 0


def _valid(valid: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    return None if valid is None else _mask("valid", valid, shape)


def _ratio(num: float, den: float) -> float:
    """``num / den`` with ``0 / 0 = 1`` (nothing to get wrong)."""
    return 1.0 if den == 0 else num / den


def _mean_over(values: np.ndarray, valid: np.ndarray | None) -> float:
    sel = values if valid is None else values[valid]
    return float(sel.mean()) if sel.size else math.nan


# --------------------------------------------------------------------------------------------
# Optical flow
# --------------------------------------------------------------------------------------------


def endpoint_error_map(pred: Any, gt: Any) -> np.ndarray:
    """Per-pixel endpoint error ``|pred - gt|``, ``(H, W)`` float64, pixels.

    ``pred`` and ``gt`` are ``(H, W, 2)`` flow arrays (or :class:`~flowavoid.types.FlowField`).
    """
    p, g = _flows(pred, gt)
    return np.hypot(p[..., 0] - g[..., 0], p[..., 1] - g[..., 1])


def endpoint_error(pred: Any, gt: Any, valid: np.ndarray | None = None) -> float:
    """Mean endpoint error in pixels over the ``valid`` pixels (all when None); NaN if none."""
    epe = endpoint_error_map(pred, gt)
    return _mean_over(epe, _valid(valid, epe.shape))


def angular_error_map(pred: Any, gt: Any) -> np.ndarray:
    """Per-pixel Middlebury angular error, ``(H, W)`` float64, degrees.

    The angle between the space-time vectors ``(u, v, 1)`` of ``pred`` and ``gt`` (Barron et
    al. 1994; Baker et al. 2011), in ``[0, 180)``.
    """
    p, g = _flows(pred, gt)
    dot = 1.0 + p[..., 0] * g[..., 0] + p[..., 1] * g[..., 1]
    norm = np.sqrt(1.0 + p[..., 0] ** 2 + p[..., 1] ** 2) * np.sqrt(1.0 + g[..., 0] ** 2 + g[..., 1] ** 2)
    return np.degrees(np.arccos(np.clip(dot / norm, -1.0, 1.0)))


def angular_error(pred: Any, gt: Any, valid: np.ndarray | None = None) -> float:
    """Mean Middlebury angular error in degrees over the ``valid`` pixels; NaN if none."""
    ae = angular_error_map(pred, gt)
    return _mean_over(ae, _valid(valid, ae.shape))


def kitti_outlier_map(pred: Any, gt: Any) -> np.ndarray:
    """``(H, W)`` bool: KITTI flow outliers, endpoint error > 3 px **and** > 5 % of ``|gt|``."""
    p, g = _flows(pred, gt)
    epe = np.hypot(p[..., 0] - g[..., 0], p[..., 1] - g[..., 1])
    mag = np.hypot(g[..., 0], g[..., 1])
    return (epe > KITTI_OUTLIER_PX) & (epe > KITTI_OUTLIER_FRACTION * mag)


def kitti_fl_all(pred: Any, gt: Any, valid: np.ndarray | None = None) -> float:
    """KITTI "Fl-all": percentage (0 to 100) of valid pixels that are outliers; NaN if none valid."""
    out = kitti_outlier_map(pred, gt)
    v = _valid(valid, out.shape)
    n = out.size if v is None else int(v.sum())
    if n == 0:
        return math.nan
    return 100.0 * float(out.sum() if v is None else out[v].sum()) / n


@dataclass(frozen=True)
class FlowErrors:
    """Errors of one flow pair: mean EPE (px), mean angular error (deg), Fl-all (%), valid pixels."""

    name: str
    epe: float
    angular_deg: float
    fl_all_pct: float
    n_valid: int


class FlowScore:
    """Accumulates flow errors over a data set.

    ``epe``, ``angular_deg`` and ``fl_all`` weight every valid pixel of every pair equally
    (Sintel's and KITTI's data-set totals); ``mean_pair_epe`` averages the per-pair means
    (Middlebury-style tables).  Pairs with no valid pixel are recorded but add nothing.
    """

    def __init__(self) -> None:
        self.pairs: list[FlowErrors] = []
        self._sum_epe = 0.0
        self._sum_ae = 0.0
        self._outliers = 0
        self._n = 0

    def add(self, pred: Any, gt: Any, valid: np.ndarray | None = None, name: str = "") -> FlowErrors:
        """Score one pair; returns its :class:`FlowErrors`."""
        epe = endpoint_error_map(pred, gt)
        v = _valid(valid, epe.shape)
        if v is None:
            v = np.ones(epe.shape, bool)
        ae = angular_error_map(pred, gt)[v]
        out = kitti_outlier_map(pred, gt)[v]
        e = epe[v]
        n = int(e.size)
        errors = FlowErrors(name or str(len(self.pairs)),
                            float(e.mean()) if n else math.nan,
                            float(ae.mean()) if n else math.nan,
                            100.0 * float(out.mean()) if n else math.nan, n)
        self.pairs.append(errors)
        self._sum_epe += float(e.sum())
        self._sum_ae += float(ae.sum())
        self._outliers += int(out.sum())
        self._n += n
        return errors

    @property
    def n_pairs(self) -> int:
        return len(self.pairs)

    @property
    def n_pixels(self) -> int:
        """Valid pixels scored, all pairs together."""
        return self._n

    @property
    def epe(self) -> float:
        """Mean endpoint error over all valid pixels, pixels; NaN before any."""
        return self._sum_epe / self._n if self._n else math.nan

    @property
    def angular_deg(self) -> float:
        """Mean angular error over all valid pixels, degrees; NaN before any."""
        return self._sum_ae / self._n if self._n else math.nan

    @property
    def fl_all(self) -> float:
        """Percentage of all valid pixels that are KITTI outliers; NaN before any."""
        return 100.0 * self._outliers / self._n if self._n else math.nan

    @property
    def mean_pair_epe(self) -> float:
        """Mean of the per-pair mean EPEs (pairs without valid pixels left out); NaN if none."""
        vals = [p.epe for p in self.pairs if p.n_valid]
        return float(np.mean(vals)) if vals else math.nan


# --------------------------------------------------------------------------------------------
# Masks: IoU and DAVIS J
# --------------------------------------------------------------------------------------------


def mask_iou(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> float:
    """Intersection over union of two ``(H, W)`` masks (bool, or integer with non-zero = True).

    Only pixels where ``valid`` is True count (DAVIS 2017's void pixels are not valid).  An
    empty prediction on an empty ground truth scores 1.0.
    """
    g = _mask("gt", gt, None)
    p = _mask("pred", pred, g.shape)
    v = _valid(valid, g.shape)
    if v is not None:
        p, g = p & v, g & v
    union = int(np.count_nonzero(p | g))
    return _ratio(float(np.count_nonzero(p & g)), union)


def _per_sequence(sequences: Mapping[str, Iterable[float]] | Iterable[Iterable[float]]) -> list[tuple[str, np.ndarray]]:
    items = sequences.items() if isinstance(sequences, Mapping) else enumerate(sequences)
    out = []
    for key, values in items:
        arr = np.asarray(list(values), dtype=np.float64)
        if arr.ndim != 1 or arr.size == 0:
            raise ShapeError(f"sequence {key!r}: expected a non-empty list of per-frame IoUs, got {arr.size} values")
        if np.any(np.isnan(arr)) or np.any(arr < 0) or np.any(arr > 1):
            raise ShapeError(f"sequence {key!r}: expected IoUs in [0, 1], got values from {np.nanmin(arr)} to {np.nanmax(arr)}")
        out.append((str(key), arr))
    if not out:
        raise ShapeError("davis_j: expected at least one sequence, got none")
    return out


def davis_j(sequences: Mapping[str, Iterable[float]] | Iterable[Iterable[float]]) -> float:
    """DAVIS region similarity J (mean): per-frame IoUs averaged over frames, then over sequences.

    ``sequences`` is a mapping ``name -> per-frame IoUs`` or a list of per-frame IoU lists.
    Which frames count is the caller's choice (DAVIS's semi-supervised protocol drops the first
    and last frame; the unsupervised one keeps all).
    """
    return float(np.mean([vals.mean() for _, vals in _per_sequence(sequences)]))


def davis_j_recall(sequences: Mapping[str, Iterable[float]] | Iterable[Iterable[float]],
                   threshold: float = 0.5) -> float:
    """DAVIS J recall: fraction of frames with IoU > ``threshold``, per sequence, then averaged."""
    return float(np.mean([(vals > threshold).mean() for _, vals in _per_sequence(sequences)]))


class MaskIoUScore:
    """Accumulates per-frame mask IoUs by sequence; ``j`` is :func:`davis_j` of them."""

    def __init__(self) -> None:
        self.ious: dict[str, list[float]] = {}

    def add(self, sequence: str, pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> float:
        """Score one frame of ``sequence``; returns its IoU."""
        iou = mask_iou(pred, gt, valid)
        self.ious.setdefault(sequence, []).append(iou)
        return iou

    @property
    def n_frames(self) -> int:
        return sum(len(v) for v in self.ious.values())

    @property
    def j(self) -> float:
        """J mean over sequences; NaN before any frame."""
        return davis_j(self.ious) if self.ious else math.nan

    def recall(self, threshold: float = 0.5) -> float:
        """J recall over sequences; NaN before any frame."""
        return davis_j_recall(self.ious, threshold) if self.ious else math.nan

    def per_sequence(self) -> dict[str, float]:
        """Mean IoU of each sequence."""
        return {k: float(np.mean(v)) for k, v in self.ious.items()}


# --------------------------------------------------------------------------------------------
# Precision / recall / F-measure, and CDnet
# --------------------------------------------------------------------------------------------


def _counts(**counts: int) -> None:
    for k, v in counts.items():
        if v < 0:
            raise ShapeError(f"{k}: expected a count >= 0, got {v}")


def precision(tp: int, fp: int) -> float:
    """``tp / (tp + fp)``; 1.0 when nothing was predicted."""
    _counts(tp=tp, fp=fp)
    return _ratio(tp, tp + fp)


def recall(tp: int, fn: int) -> float:
    """``tp / (tp + fn)``; 1.0 when there was nothing to find."""
    _counts(tp=tp, fn=fn)
    return _ratio(tp, tp + fn)


def f_measure(tp: int, fp: int, fn: int) -> float:
    """Harmonic mean of precision and recall, ``2 tp / (2 tp + fp + fn)``; 1.0 when all are 0."""
    _counts(tp=tp, fp=fp, fn=fn)
    return _ratio(2 * tp, 2 * tp + fp + fn)


@dataclass(frozen=True)
class Confusion:
    """Pixel (or object) counts: true/false positives/negatives.  ``a + b`` adds them."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0

    def __add__(self, other: Confusion) -> Confusion:
        if not isinstance(other, Confusion):
            return NotImplemented
        return Confusion(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn, self.tn + other.tn)

    @property
    def total(self) -> int:
        return self.tp + self.fp + self.fn + self.tn

    @property
    def precision(self) -> float:
        return precision(self.tp, self.fp)

    @property
    def recall(self) -> float:
        return recall(self.tp, self.fn)

    @property
    def f_measure(self) -> float:
        return f_measure(self.tp, self.fp, self.fn)

    @property
    def specificity(self) -> float:
        """``tn / (tn + fp)``; 1.0 without negatives."""
        return _ratio(self.tn, self.tn + self.fp)

    @property
    def fpr(self) -> float:
        """False positive rate ``fp / (fp + tn)``; 0.0 without negatives."""
        return 1.0 - self.specificity

    @property
    def fnr(self) -> float:
        """False negative rate ``fn / (tp + fn)``; 0.0 without positives."""
        return 1.0 - self.recall

    @property
    def pwc(self) -> float:
        """CDnet's percentage of wrong classifications, ``100 (fp + fn) / total``; 0.0 if empty."""
        return 100.0 * (1.0 - _ratio(self.tp + self.tn, self.total))


def cdnet_confusion(pred: np.ndarray, gt_labels: np.ndarray, roi_mask: np.ndarray | None = None) -> Confusion:
    """CDnet's per-frame confusion counts.

    Parameters
    ----------
    pred:
        ``(H, W)`` bool (or integer, non-zero = moving) predicted foreground.
    gt_labels:
        ``(H, W)`` integer CDnet labels: 0 static, 50 shadow, 85 outside ROI, 170 unknown,
        255 moving.
    roi_mask:
        ``(H, W)`` bool (or integer, non-zero = inside) spatial ROI; None = the whole frame.

    Returns
    -------
    Confusion
        Counted only over pixels inside the ROI whose label is neither 85 nor 170; 255 is the
        positive class, 0 and 50 (shadow) the negative one.

    Raises
    ------
    ShapeError
        Mismatched shapes, or a label outside CDnet's five values.
    """
    from flowavoid.io.cdnet import CDNET_IGNORED_LABELS, CDNET_LABELS, CDNET_MOVING

    if not isinstance(gt_labels, np.ndarray) or gt_labels.ndim != 2 or not np.issubdtype(gt_labels.dtype, np.integer):
        raise ShapeError(f"gt_labels: expected an (H, W) integer label image, got "
                         f"{getattr(gt_labels, 'shape', type(gt_labels).__name__)} {getattr(gt_labels, 'dtype', '')}")
    bad = ~np.isin(gt_labels, CDNET_LABELS)
    if bad.any():
        raise ShapeError(f"gt_labels: expected only CDnet labels {list(CDNET_LABELS)}, got "
                         f"{np.unique(gt_labels[bad])[:5].tolist()}")
    p = _mask("pred", pred, gt_labels.shape)
    evaluated = ~np.isin(gt_labels, CDNET_IGNORED_LABELS)
    if roi_mask is not None:
        evaluated &= _mask("roi_mask", roi_mask, gt_labels.shape)
    positive = evaluated & (gt_labels == CDNET_MOVING)
    negative = evaluated & ~positive
    tp = int(np.count_nonzero(p & positive))
    fp = int(np.count_nonzero(p & negative))
    return Confusion(tp=tp, fp=fp, fn=int(np.count_nonzero(positive)) - tp, tn=int(np.count_nonzero(negative)) - fp)


def mask_confusion(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray | None = None) -> Confusion:
    """Pixel confusion counts of a predicted mask against a ground-truth mask.

    ``pred`` and ``gt`` are ``(H, W)`` bool (or integer, non-zero = True); only pixels where
    ``valid`` is True count.  For a CDnet frame, ``mask_confusion(pred, item.mask, item.valid)``
    equals ``cdnet_confusion(pred, item.labels, seq.roi)``.
    """
    g = _mask("gt", gt, None)
    p = _mask("pred", pred, g.shape)
    v = _valid(valid, g.shape)
    if v is not None:
        p, g = p & v, g & v
        n = int(np.count_nonzero(v))
    else:
        n = g.size
    tp = int(np.count_nonzero(p & g))
    fp = int(np.count_nonzero(p)) - tp
    fn = int(np.count_nonzero(g)) - tp
    return Confusion(tp=tp, fp=fp, fn=fn, tn=n - tp - fp - fn)


class CDnetScore:
    """Accumulates :func:`cdnet_confusion` over the frames of a CDnet sequence (or category).

    Add only the frames inside the temporal ROI (``seq.evaluated_indices``; iterating a
    :class:`~flowavoid.io.cdnet.CDnetSequence` gives ``mask is None`` outside it).  The scores
    are computed from the summed counts, as CDnet does per video.
    """

    def __init__(self) -> None:
        self.confusion = Confusion()
        self.n_frames = 0

    def add(self, pred: np.ndarray, gt: np.ndarray, roi: np.ndarray | None = None) -> Confusion:
        """Count one frame (``gt`` = raw CDnet labels); returns that frame's counts."""
        frame = cdnet_confusion(pred, gt, roi)
        self.confusion = self.confusion + frame
        self.n_frames += 1
        return frame

    tp = property(lambda self: self.confusion.tp)
    fp = property(lambda self: self.confusion.fp)
    fn = property(lambda self: self.confusion.fn)
    tn = property(lambda self: self.confusion.tn)

    @property
    def precision(self) -> float:
        return self.confusion.precision

    @property
    def recall(self) -> float:
        return self.confusion.recall

    @property
    def f_measure(self) -> float:
        return self.confusion.f_measure

    @property
    def pwc(self) -> float:
        return self.confusion.pwc


# --------------------------------------------------------------------------------------------
# Boxes
# --------------------------------------------------------------------------------------------


def boxes_from_labels(label_image: np.ndarray, *, min_area_px: int = 1, connectivity: int = 8,
                      return_ids: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Bounding boxes of the connected components of each object in a label image.

    Parameters
    ----------
    label_image:
        ``(H, W)`` bool mask (its components are the objects) or integer instance ids
        (0 = background; each id's components give one box each).
    min_area_px:
        Components with fewer pixels are dropped.
    connectivity:
        4 or 8.
    return_ids:
        Also return the id each box came from.

    Returns
    -------
    boxes:
        ``(N, 4)`` float32 inclusive ``xyxy`` pixels (``x_max`` = last column), ordered by id,
        then by each component's first pixel in raster order.
    ids:
        ``(N,)`` int64, only with ``return_ids``.
    """
    import cv2

    if not isinstance(label_image, np.ndarray) or label_image.ndim != 2:
        raise ShapeError(f"label_image: expected an (H, W) array, got {getattr(label_image, 'shape', type(label_image).__name__)}")
    if label_image.dtype != bool and not np.issubdtype(label_image.dtype, np.integer):
        raise ShapeError(f"label_image: expected bool or integer ids, got {label_image.dtype}")
    if connectivity not in (4, 8):
        raise ShapeError(f"connectivity: expected 4 or 8, got {connectivity}")
    if min_area_px < 0:
        raise ShapeError(f"min_area_px: expected >= 0, got {min_area_px}")
    if label_image.dtype != bool and label_image.size and label_image.min() < 0:
        raise ShapeError(f"label_image: expected ids >= 0, got {label_image.min()}")
    ids = [1] if label_image.dtype == bool else [int(i) for i in np.unique(label_image) if i != 0]
    boxes: list[list[int]] = []
    box_ids: list[int] = []
    for obj in ids:
        binary = (label_image if label_image.dtype == bool else label_image == obj).astype(np.uint8)
        n, _, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=connectivity, ltype=cv2.CV_32S)
        for k in range(1, n):
            x, y, w, h, area = (int(v) for v in stats[k])
            if area >= min_area_px:
                boxes.append([x, y, x + w - 1, y + h - 1])
                box_ids.append(obj)
    out = np.array(boxes, np.float32).reshape(-1, 4)
    return (out, np.array(box_ids, np.int64)) if return_ids else out


def _boxes(name: str, value: Any) -> np.ndarray:
    arr = getattr(value, "xyxy", value)  # Detections give their boxes
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape(0, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ShapeError(f"{name}: expected (N, 4) xyxy boxes, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name}: expected finite box coordinates")
    if np.any(arr[:, 2:] < arr[:, :2]):
        raise ShapeError(f"{name}: expected x_max >= x_min and y_max >= y_min")
    return arr


def box_iou(a: Any, b: Any, *, inclusive: bool = True) -> np.ndarray:
    """IoU of every box in ``a`` with every box in ``b``: ``(N, M)`` float64.

    ``a`` and ``b`` are ``(N, 4)`` / ``(M, 4)`` xyxy boxes (or
    :class:`~flowavoid.types.Detections`).  With ``inclusive`` (the package's convention) a box
    spans ``x_max - x_min + 1`` columns; otherwise ``x_max - x_min``.  Two boxes with no area
    have IoU 0.
    """
    A, B = _boxes("a", a), _boxes("b", b)
    extra = 1.0 if inclusive else 0.0
    iw = np.minimum(A[:, None, 2], B[None, :, 2]) - np.maximum(A[:, None, 0], B[None, :, 0]) + extra
    ih = np.minimum(A[:, None, 3], B[None, :, 3]) - np.maximum(A[:, None, 1], B[None, :, 1]) + extra
    inter = np.clip(iw, 0.0, None) * np.clip(ih, 0.0, None)
    area_a = (A[:, 2] - A[:, 0] + extra) * (A[:, 3] - A[:, 1] + extra)
    area_b = (B[:, 2] - B[:, 0] + extra) * (B[:, 3] - B[:, 1] + extra)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


@dataclass(frozen=True, eq=False)
class BoxMatch:
    """One frame's one-to-one matching.

    ``pairs`` is ``(K, 2)`` int ``(pred index, gt index)`` of the matches, ``ious`` their
    ``(K,)`` IoUs; ``tp = K``, ``fp`` unmatched predictions, ``fn`` unmatched ground truth.
    """

    tp: int
    fp: int
    fn: int
    pairs: np.ndarray
    ious: np.ndarray


def match_boxes(pred: Any, gt: Any, iou_threshold: float = 0.5, *, inclusive: bool = True) -> BoxMatch:
    """Match predicted to ground-truth boxes one to one.

    The assignment maximises the summed IoU (Hungarian algorithm,
    :func:`scipy.optimize.linear_sum_assignment`) over pairs whose IoU is at least
    ``iou_threshold`` (pairs below it are worth nothing and never count as matches).  A ground
    truth box covered by two predictions is matched once; the other prediction is a false
    positive.
    """
    from scipy.optimize import linear_sum_assignment

    if not 0.0 < iou_threshold <= 1.0:
        raise ShapeError(f"iou_threshold: expected a value in (0, 1], got {iou_threshold}")
    iou = box_iou(pred, gt, inclusive=inclusive)
    n, m = iou.shape
    if n == 0 or m == 0:
        return BoxMatch(0, n, m, np.zeros((0, 2), np.int64), np.zeros(0))
    gain = np.where(iou >= iou_threshold, iou, 0.0)
    rows, cols = linear_sum_assignment(gain, maximize=True)
    keep = gain[rows, cols] > 0.0
    rows, cols = rows[keep], cols[keep]
    k = int(rows.size)
    return BoxMatch(k, n - k, m - k, np.stack([rows, cols], axis=1).astype(np.int64), iou[rows, cols])


class BoxScore:
    """Accumulates :func:`match_boxes` over frames: object-level precision, recall, F-measure.

    Conventions: precision is 1 with no predictions at all, recall is 1 with no ground truth at
    all (so both are 1 on frames with neither).
    """

    def __init__(self, iou_threshold: float = 0.5, *, inclusive: bool = True) -> None:
        if not 0.0 < iou_threshold <= 1.0:
            raise ShapeError(f"iou_threshold: expected a value in (0, 1], got {iou_threshold}")
        self.iou_threshold = float(iou_threshold)
        self.inclusive = inclusive
        self.tp = self.fp = self.fn = 0
        self.n_frames = 0
        self._iou_sum = 0.0

    def add(self, pred: Any, gt: Any) -> BoxMatch:
        """Match one frame's boxes; returns its :class:`BoxMatch`."""
        match = match_boxes(pred, gt, self.iou_threshold, inclusive=self.inclusive)
        self.tp += match.tp
        self.fp += match.fp
        self.fn += match.fn
        self.n_frames += 1
        self._iou_sum += float(match.ious.sum())
        return match

    @property
    def precision(self) -> float:
        return precision(self.tp, self.fp)

    @property
    def recall(self) -> float:
        return recall(self.tp, self.fn)

    @property
    def f_measure(self) -> float:
        return f_measure(self.tp, self.fp, self.fn)

    @property
    def mean_matched_iou(self) -> float:
        """Mean IoU of the matched pairs; NaN before any match."""
        return self._iou_sum / self.tp if self.tp else math.nan


# --------------------------------------------------------------------------------------------
# Time to contact
# --------------------------------------------------------------------------------------------


def ttc_relative_error(pred_s: Any, true_s: Any) -> float | np.ndarray:
    """Relative time-to-contact error ``|pred - true| / true``.

    Parameters
    ----------
    pred_s:
        Estimated time to contact, seconds (scalar or array); ``inf`` = "no contact
        expected", NaN = "no estimate".
    true_s:
        True time to contact, seconds, > 0; ``inf`` = not on a collision course.

    Returns
    -------
    float or ndarray
        Broadcast over the inputs.  Both infinite: 0; exactly one infinite: ``inf``; a NaN
        estimate: NaN.
    """
    p = np.asarray(pred_s, dtype=np.float64)
    t = np.asarray(true_s, dtype=np.float64)
    if np.any(np.isnan(t)) or np.any(t <= 0):
        raise ShapeError("true_s: expected times to contact > 0 s (inf allowed), got NaN or a value <= 0")
    p, t = np.broadcast_arrays(p, t)
    with np.errstate(invalid="ignore"):
        err = np.abs(p - t) / t
    p_inf, t_inf = np.isinf(p), np.isinf(t)
    err = np.where(p_inf & t_inf, 0.0, err)
    err = np.where(t_inf & np.isfinite(p), np.inf, err)
    return float(err) if err.ndim == 0 else err


def median_ttc_relative_error(pred_s: Any, true_s: Any) -> float:
    """Median of :func:`ttc_relative_error` over the estimates that exist (NaN ones left out).

    Infinite errors take part (a missed or false contact ranks worst).  NaN when there is no
    estimate at all.
    """
    err = np.atleast_1d(ttc_relative_error(pred_s, true_s)).ravel()
    err = err[~np.isnan(err)]
    return float(np.median(err)) if err.size else math.nan
