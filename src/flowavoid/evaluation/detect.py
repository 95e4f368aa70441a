"""``flowavoid eval detect``: the whole pipeline, as configured, scored against moving-object masks.

The pipeline sees every frame of every sequence in order (so its temporal state is honest;
:func:`~flowavoid.evaluation.feed.feed_sequence`) and its result for frame ``t`` (available once
``t + 1`` arrives) is scored against the ground truth of frame ``t``.  The last frame of a
sequence has no successor and is therefore not scored.

An *object* is a ground-truth connected component larger than ``gt_min_area_frac`` of the frame
(smaller fragments, such as a paraglider's loose lines, are not objects to avoid).  Scores that
an empty prediction on an empty frame would flatter are kept apart from those it cannot:

* DAVIS / folder: region similarity **J** (mask IoU) over the frames that **contain an object**,
  mean over frames, then over sequences (with its spread over sequences).  ``J_all_frames``
  averages every scored frame, as the old protocol did (an empty frame with no detection scores
  1 there).  A sequence with no object in any scored frame is flagged (``no_object``) and left
  out of the mean J.
* CDnet: F-measure with the official protocol (temporal ROI, ROI mask, 85 and 170 ignored,
  50 counted as background), from the counts summed over the sequence.
* All formats, over **all** scored frames: box precision and recall at IoU >= 0.5 with
  one-to-one matching against the objects' boxes; how often a frame without an object gets a
  detection anyway (``empty_frame_false_alarm``); fragmentation (detections lying on one
  object, median and p90; :mod:`~flowavoid.evaluation.objects`).
* Folder data sets label object identities: an object's box covers all its pixels, however an
  occluder splits it (DAVIS and CDnet: one box per connected component, as before).
* Simulator exports (a folder data set with ``truth.jsonl``, depth and exact flow): an object
  whose own motion moves its image by less than ``min_visible_motion_px`` in a frame (stopped,
  waiting to be thrown, or walking straight at the camera far away; see
  :mod:`~flowavoid.evaluation.visible`) is *don't care* there: not a miss, a detection on it no
  false alarm, its pixels left out of J.  ``precision_all_objects`` / ``recall_all_objects``
  keep the old count (every labelled object, one box per component) beside them.
* DAVIS / folder (which label object identities): ID switches per object per 100 frames, IDF1,
  and the time from an object's first frame to its first identified detection, the identities
  being the pipeline's confirmed tracks (without a tracker every detection is a new identity).

What is scored is the pipeline's output, :meth:`~flowavoid.pipeline.FrameResult.obstacles`: the
detections that confirmed tracks took up in that frame (every detection when the pipeline has
no tracker), of kind ``"moving"`` only: looming (static) obstacles are not in these data sets'
ground truth.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.config import PipelineConfig
from flowavoid.evaluation.feed import feed_sequence, vehicle_motion
from flowavoid.evaluation.metrics import BoxScore, CDnetScore, box_iou, boxes_from_labels, mask_iou
from flowavoid.evaluation.objects import FragmentationScore, IdentityScore, object_boxes
from flowavoid.evaluation.stats import spread
from flowavoid.evaluation.visible import MIN_VISIBLE_MOTION_PX, open_sim_motion

__all__ = ["evaluate_detection", "identified_obstacles", "DETECT_FORMATS", "vehicle_motion"]

DETECT_FORMATS = ("davis", "cdnet", "folder")
#: Formats whose annotations give object identities (DAVIS 2016: its one primary object).
IDENTITY_FORMATS = ("davis", "folder")


def evaluate_detection(path: str | Path, format: str | None = None, *, config: PipelineConfig | None = None,
                       every: int = 1, sequences: Sequence[str] | None = None, max_frames: int | None = None,
                       gt_min_area_frac: float = 0.001, progress: bool = False,
                       vehicle_state: bool = True, pipeline: Any = None, log: Any = None,
                       min_visible_motion_px: float = MIN_VISIBLE_MOTION_PX) -> dict[str, Any]:
    """Run the configured pipeline on a mask data set and score it.

    Parameters
    ----------
    path:
        A DAVIS root, a CDnet sequence (or category) folder, or a "folder" data set.
    format:
        ``"davis"``, ``"cdnet"`` or ``"folder"``; None detects it.
    config:
        The pipeline configuration (the same one ``flowavoid run`` would use).
    every:
        Score every ``every``-th annotated frame (the pipeline still sees every frame).
    sequences:
        Only these sequences.
    max_frames:
        Stop each sequence after this many frames (for quick checks).
    gt_min_area_frac:
        Ground-truth components smaller than this fraction of the frame are not objects.
    vehicle_state:
        Where a sequence carries the camera's own motion (``truth.jsonl`` of a simulator
        export), give the pipeline what a drone's IMU would (see
        :func:`~flowavoid.evaluation.feed.feed_sequence`).
    pipeline:
        Instead of ``config``: an already built pipeline (``reset()`` and ``process(...)``).
    log:
        A :class:`flowavoid.logs.ResultLog` (Rerun, MCAP) that gets every frame's result, each
        sequence under its own name.
    min_visible_motion_px:
        Simulator exports only: objects whose independent image motion is below this (source
        pixels per frame) are don't care in that frame; 0 scores every labelled object.

    Returns
    -------
    ``{"rows": [per sequence], "summary": {...}, "pipeline", "format"}``.  Each row has
    ``sequence``, ``J`` (frames with an object; None for CDnet and for a sequence without
    objects), ``J_all_frames``, ``F`` (CDnet only), ``precision``, ``recall``, ``frames_scored``,
    ``frames_with_object``, ``no_object``, ``empty_frame_false_alarm``, the fragmentation and
    identity numbers, ``fps`` and (simulator exports) ``dont_care_object_frames``,
    ``precision_all_objects`` and ``recall_all_objects``; the summary pools them (J: mean over sequences, with
    ``J_spread``; box and identity counts summed over sequences).
    """
    from flowavoid.io.datasets import open_mask_dataset

    fmt = _checked_format(path, format, every=every, config=config, pipeline=pipeline)
    if not min_visible_motion_px >= 0:
        from flowavoid.errors import ConfigError

        raise ConfigError(f"--min-visible-motion: expected pixels per frame >= 0, got {min_visible_motion_px}")
    dataset = open_mask_dataset(path, fmt, **({"sequences": list(sequences)} if sequences else {}))
    if pipeline is None:
        pipeline = _build_pipeline(config)
    name = getattr(getattr(pipeline, "config", None), "name", None) or getattr(pipeline, "name", None)
    scores = []
    from flowavoid.runner import ProgressBar

    total = sum(len(seq) if max_frames is None else min(len(seq), max_frames) for seq in dataset)
    with ProgressBar(progress, total, f"eval detect ({fmt})") as advance:
        for seq in dataset:
            score = _score_sequence(pipeline, seq, fmt, gt_min_area_frac, every=every, max_frames=max_frames,
                                    vehicle_state=vehicle_state, log=log, advance=advance,
                                    min_visible_motion_px=min_visible_motion_px)
            scores.append(score)
            if progress:
                _print_row(score)
    return {"rows": [s.row() for s in scores], "summary": _summary(scores, fmt), "pipeline": name, "format": fmt}


def _checked_format(path: str | Path, format: str | None, *, every: int, config: PipelineConfig | None,
                    pipeline: Any) -> str:
    """The data set's format (given or detected), after checking :func:`evaluate_detection`'s arguments."""
    from flowavoid.errors import ConfigError
    from flowavoid.io.datasets import detect_format

    if every < 1:
        raise ConfigError(f"--every: expected a positive integer, got {every}")
    if (config is None) == (pipeline is None):
        raise ConfigError("evaluate_detection: expected exactly one of config= and pipeline=, got "
                          + ("neither" if config is None else "both"))
    fmt = format or detect_format(path)
    if fmt not in DETECT_FORMATS:
        raise ConfigError(f"--format: expected one of {', '.join(DETECT_FORMATS)}, got {fmt!r}")
    return fmt


def _build_pipeline(config: PipelineConfig) -> Any:
    from flowavoid.pipeline import Pipeline

    return Pipeline(config)


def _score_sequence(pipeline: Any, seq: Any, fmt: str, gt_min_area_frac: float, *, every: int,
                    max_frames: int | None, vehicle_state: bool, log: Any, advance: Any,
                    min_visible_motion_px: float = MIN_VISIBLE_MOTION_PX) -> _SequenceScore:
    """Feed one sequence through ``pipeline`` and score every ``every``-th evaluated frame."""
    score = _SequenceScore(seq, fmt, gt_min_area_frac, min_visible_motion_px)
    timing: dict[str, float] = {}
    scored = 0
    for fed in feed_sequence(pipeline, seq, max_frames=max_frames, vehicle_state=vehicle_state, timing=timing):
        advance(1)
        if log is not None:  # a flowavoid.logs ResultLog: each sequence under its own name
            log.log(fed.result, scope=seq.name)
        idx = fed.result.source_index
        if idx not in score.evaluated:
            continue
        scored += 1
        if (scored - 1) % every == 0:
            score.add(idx, fed.result)
    score.finish(timing)
    return score


def _print_row(score: _SequenceScore) -> None:
    """One progress line to stderr with a sequence's headline scores."""
    from rich.console import Console

    row = score.row()
    Console(stderr=True).print(f"{score.seq.name}: " + ", ".join(f"{k} {v}" for k, v in row.items()
                                                               if k in ("J", "F", "precision", "recall", "fps")))


def identified_obstacles(result: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(track ids (N,), boxes (N, 4) source pixels)`` of the moving obstacles of one result.

    The confirmed tracks that took up a ``"moving"`` detection this frame, with that
    detection's box (the boxes :meth:`~flowavoid.pipeline.FrameResult.obstacles` scores).
    """
    dets = result.detections
    ids, boxes = [], []
    for t in result.tracks:
        i = int(t.detection_index)
        if t.confirmed and 0 <= i < len(dets) and dets.kinds[i] == "moving":
            ids.append(int(t.track_id))
            boxes.append(np.asarray(dets.xyxy[i], np.float64) * float(result.scale))
    return np.array(ids, np.int64), np.array(boxes, np.float64).reshape(-1, 4)


class _SequenceScore:
    """Every score of one sequence, frame by frame."""

    def __init__(self, seq: Any, fmt: str, gt_min_area_frac: float,
                 min_visible_motion_px: float = MIN_VISIBLE_MOTION_PX) -> None:
        self.seq = seq
        self.shape = tuple(seq.frame_shape)
        self.min_area = gt_min_area_frac * self.shape[0] * self.shape[1]
        self.evaluated = frozenset(seq.evaluated_indices)
        self.cdnet = CDnetScore() if fmt == "cdnet" else None
        self.identity = IdentityScore(0.5) if fmt in IDENTITY_FORMATS else None
        self.per_object_boxes = fmt == "folder"  # instance ids: an object split by an occluder is one object
        self.motion = open_sim_motion(seq) if fmt == "folder" and min_visible_motion_px > 0 else None
        self.min_visible_motion_px = float(min_visible_motion_px)
        self.dont_care = 0
        self.boxes_all = BoxScore(0.5)  # the old count: every labelled object, one box per component
        self.boxes = BoxScore(0.5)
        self.fragments = FragmentationScore()
        self.iou_object: list[float] = []
        self.iou_all: list[float] = []
        self.empty_frames = 0
        self.empty_alarms = 0
        self.frames = 0
        self.seconds = 0.0

    def add(self, idx: int, result: Any) -> None:
        gt_mask, gt_instances, gt_valid = self.seq.ground_truth(idx)
        if gt_mask is None:
            return
        moving = result.obstacles("moving")
        pred = _mask_at(moving, result, self.shape)
        instances = gt_instances if gt_instances is not None else gt_mask.astype(np.int32)
        pred_boxes = moving.xyxy * np.float32(result.scale)
        self.boxes_all.add(pred_boxes, boxes_from_labels(instances, min_area_px=self.min_area))
        instances, ignored, ignored_boxes = self._visible(idx, instances)
        if ignored is not None:
            gt_mask = gt_mask & ~ignored
            gt_valid = ~ignored if gt_valid is None else gt_valid & ~ignored
        gt_ids, gt_obj_boxes = object_boxes(instances, min_area_px=self.min_area)
        gt_boxes = (gt_obj_boxes if self.per_object_boxes
                    else boxes_from_labels(instances, min_area_px=self.min_area))
        if self.cdnet is not None:
            self.cdnet.add(pred, self.seq.labels_for(idx), self.seq.roi)
        else:
            iou = mask_iou(pred, gt_mask, gt_valid)
            self.iou_all.append(iou)
            if len(gt_boxes):
                self.iou_object.append(iou)
        pred_boxes = pred_boxes[_outside_keep(pred_boxes, ignored_boxes, gt_boxes)]
        if not len(gt_boxes):
            self.empty_frames += 1
            self.empty_alarms += int(len(pred_boxes) > 0)
        self.boxes.add(pred_boxes, gt_boxes)
        self.fragments.add(pred_boxes, gt_boxes)
        if self.identity is not None:
            track_ids, track_boxes = identified_obstacles(result)
            keep = _outside_keep(track_boxes, ignored_boxes, gt_boxes)
            self.identity.add(idx, gt_ids, gt_obj_boxes, track_ids[keep], track_boxes[keep])

    def _visible(self, idx: int, instances: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """``(instances without the objects that do not visibly move, their pixels, their boxes)``;
        ``(instances, None, None)`` where every object moves or the data have no motion truth."""
        if self.motion is None:
            return instances, None, None
        motion = self.motion.visible_motion(idx, instances)
        still = [g for g, px in (motion or {}).items() if px < self.min_visible_motion_px]
        if not still:
            return instances, None, None
        ignored = np.isin(instances, still)
        ignored_boxes = object_boxes(np.where(ignored, instances, 0))[1]
        self.dont_care += len(object_boxes(np.where(ignored, instances, 0), min_area_px=self.min_area)[0])
        return np.where(ignored, 0, instances), ignored, ignored_boxes

    def finish(self, timing: dict[str, float]) -> None:
        self.frames = int(timing.get("frames", 0))
        self.seconds = float(timing.get("seconds", 0.0))

    def row(self) -> dict[str, Any]:
        no_object = self.cdnet is None and not self.iou_object
        row: dict[str, Any] = {
            "sequence": self.seq.name,
            "J": None if self.cdnet is not None or no_object else _round(float(np.mean(self.iou_object))),
            "J_all_frames": _round(float(np.mean(self.iou_all))) if self.iou_all else None,
            "F": _round(self.cdnet.f_measure) if self.cdnet is not None else None,
            "precision": _round(self.boxes.precision),
            "recall": _round(self.boxes.recall),
            "frames_scored": self.boxes.n_frames,
            "frames_with_object": self.boxes.n_frames - self.empty_frames,
            "no_object": bool(no_object or (self.boxes.n_frames > 0 and self.empty_frames == self.boxes.n_frames)),
            "empty_frame_false_alarm": _round(self.empty_alarms / self.empty_frames) if self.empty_frames else None,
            **self.fragments.as_dict(),
            **_identity_dict(self.identity, getattr(self.seq, "fps_hz", None)),
            "fps": _round(self.frames / self.seconds if self.seconds > 0 else float("nan"), 2),
        }
        if self.motion is not None:
            row.update(dont_care_object_frames=self.dont_care, precision_all_objects=_round(self.boxes_all.precision),
                       recall_all_objects=_round(self.boxes_all.recall))
        return row


def _identity_dict(identity: IdentityScore | None, fps_hz: float | None) -> dict[str, Any]:
    keys = ("id_switches", "gt_object_frames", "id_switches_per_100", "idf1", "objects", "objects_tracked",
            "first_track_frames_median", "first_track_s_median")
    return identity.as_dict(fps_hz) if identity is not None else dict.fromkeys(keys)


def _summary(scores: list[_SequenceScore], fmt: str) -> dict[str, Any]:
    boxes = BoxScore(0.5)
    fragments = FragmentationScore()
    for s in scores:
        boxes.tp, boxes.fp, boxes.fn = boxes.tp + s.boxes.tp, boxes.fp + s.boxes.fp, boxes.fn + s.boxes.fn
        fragments.counts += s.fragments.counts
    j_values = [r["J"] for r in (s.row() for s in scores) if r["J"] is not None]
    j_all = [float(np.mean(s.iou_all)) for s in scores if s.iou_all]
    f_values = [float(s.cdnet.f_measure) for s in scores if s.cdnet is not None]
    frames = sum(s.frames for s in scores)
    seconds = sum(s.seconds for s in scores)
    empty = sum(s.empty_frames for s in scores)
    j_spread = spread(j_values)
    summary: dict[str, Any] = {
        "J": _round(j_spread.mean) if j_values else None,
        "J_spread": {k: _round(v) if isinstance(v, float) else v for k, v in j_spread.as_dict().items()}
        if j_values else None,
        "J_all_frames": _round(float(np.mean(j_all))) if j_all else None,
        "F": _round(float(np.mean(f_values))) if f_values else None,
        "precision": _round(boxes.precision),
        "recall": _round(boxes.recall),
        "sequences": len(scores),
        "sequences_without_object": [s.seq.name for s in scores if s.row()["no_object"]],
        "frames_without_object": empty,
        "empty_frame_false_alarm": _round(sum(s.empty_alarms for s in scores) / empty) if empty else None,
        **fragments.as_dict(),
        **_pooled_identity([s.identity for s in scores if s.identity is not None], fmt),
        "fps": _round(frames / seconds if seconds > 0 else float("nan"), 2),
    }
    with_motion = [s for s in scores if s.motion is not None]
    if with_motion:
        every_object = BoxScore(0.5)
        for s in with_motion:
            every_object.tp += s.boxes_all.tp
            every_object.fp += s.boxes_all.fp
            every_object.fn += s.boxes_all.fn
        summary.update(dont_care_object_frames=sum(s.dont_care for s in with_motion),
                       precision_all_objects=_round(every_object.precision),
                       recall_all_objects=_round(every_object.recall))
    return summary


def _pooled_identity(identities: list[IdentityScore], fmt: str) -> dict[str, Any]:
    """Identity numbers summed over sequences (identities never carry from one to the next)."""
    if fmt not in IDENTITY_FORMATS or not identities:
        return _identity_dict(None, None)
    switches = sum(i.id_switches for i in identities)
    gt_frames = sum(i.gt_frames for i in identities)
    both = gt_frames + sum(i.pred_frames for i in identities)
    delays = [d for i in identities for d in i.first_track_frames().values()]
    found = [d for d in delays if d is not None]
    return {"id_switches": switches, "gt_object_frames": gt_frames,
            "id_switches_per_100": _round(100.0 * switches / gt_frames) if gt_frames else None,
            "idf1": _round(2.0 * sum(i.idtp for i in identities) / both) if both else None,
            "objects": len(delays), "objects_tracked": len(found),
            "first_track_frames_median": float(np.median(found)) if found else None,
            "first_track_s_median": None}


def _outside_keep(pred_boxes: np.ndarray, ignored_boxes: np.ndarray | None, gt_boxes: np.ndarray) -> np.ndarray:
    """Which predictions count: all but those lying mostly on a don't-care object (at least half
    of the prediction's box inside the object's box, as for fragmentation) that match no scored
    object (IoU >= 0.5)."""
    keep = np.ones(len(pred_boxes), bool)
    if ignored_boxes is None or not len(ignored_boxes) or not len(pred_boxes):
        return keep
    P, G = np.asarray(pred_boxes, np.float64), np.asarray(ignored_boxes, np.float64)
    iw = np.minimum(P[:, None, 2], G[None, :, 2]) - np.maximum(P[:, None, 0], G[None, :, 0]) + 1.0
    ih = np.minimum(P[:, None, 3], G[None, :, 3]) - np.maximum(P[:, None, 1], G[None, :, 1]) + 1.0
    area = (P[:, 2] - P[:, 0] + 1.0) * (P[:, 3] - P[:, 1] + 1.0)
    on_ignored = (np.clip(iw, 0, None) * np.clip(ih, 0, None) / area[:, None] >= 0.5).any(axis=1)
    matches = (box_iou(P, gt_boxes) >= 0.5).any(axis=1) if len(gt_boxes) else np.zeros(len(P), bool)
    return ~on_ignored | matches


def _mask_at(detections: Any, result: Any, shape: tuple[int, int]) -> np.ndarray:
    import cv2

    h, w = result.frame.height, result.frame.width
    proc = detections.union_mask((h, w))
    if proc.shape == shape:
        return proc
    return cv2.resize(proc.astype(np.uint8), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST).astype(bool)


def _round(value: float | None, digits: int = 4) -> float | None:
    if value is None:
        return None
    value = float(value)
    return None if not np.isfinite(value) else round(value, digits)
