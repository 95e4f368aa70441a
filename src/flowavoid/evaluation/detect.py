"""``flowavoid eval detect``: the whole pipeline, as configured, scored against moving-object masks.

The pipeline sees every frame of every sequence in order (so its temporal state is honest) and
its result for frame ``t`` (available once ``t + 1`` arrives) is scored against the ground truth
of frame ``t``.  The last frame of a sequence has no successor and is therefore not scored.

* DAVIS / folder: region similarity J (mask IoU; mean over frames, then over sequences).
* CDnet: F-measure with the official protocol (temporal ROI, ROI mask, 85 and 170 ignored,
  50 counted as background), from the counts summed over the sequence.
* All formats: box precision and recall at IoU >= 0.5 with one-to-one matching, against the
  bounding boxes of the ground-truth connected components larger than ``gt_min_area_frac`` of
  the frame (smaller fragments, such as a paraglider's loose lines, are not objects to avoid).

What is scored is the pipeline's output, :meth:`~flowavoid.pipeline.FrameResult.obstacles`: the
detections that confirmed tracks took up in that frame (every detection when the pipeline has
no tracker), of kind ``"moving"`` only: looming (static) obstacles are not in these data sets'
ground truth.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.config import PipelineConfig
from flowavoid.evaluation.metrics import BoxScore, CDnetScore, MaskIoUScore, boxes_from_labels

__all__ = ["evaluate_detection", "DETECT_FORMATS"]

DETECT_FORMATS = ("davis", "cdnet", "folder")


def evaluate_detection(path: str | Path, format: str | None = None, *, config: PipelineConfig,
                       every: int = 1, sequences: Sequence[str] | None = None, max_frames: int | None = None,
                       gt_min_area_frac: float = 0.001, progress: bool = False,
                       vehicle_state: bool = True) -> dict[str, Any]:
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
    vehicle_state:
        Where a sequence carries the camera's own motion (``truth.jsonl`` of a simulator
        export), give the pipeline what a drone's IMU would: its body-frame velocity as
        telemetry and the camera rotation since the previous frame (the gyro).  Frames then use
        the recorded timestamps.

    Returns
    -------
    ``{"rows": [{"sequence", "J", "F", "precision", "recall", "fps"}], "summary": {...}}``; J is
    None for CDnet and F is None for DAVIS / folder.
    """
    from flowavoid.errors import ConfigError
    from flowavoid.io.datasets import detect_format, open_mask_dataset
    from flowavoid.pipeline import Pipeline

    if every < 1:
        raise ConfigError(f"--every: expected a positive integer, got {every}")
    fmt = format or detect_format(path)
    if fmt not in DETECT_FORMATS:
        raise ConfigError(f"--format: expected one of {', '.join(DETECT_FORMATS)}, got {fmt!r}")
    dataset = open_mask_dataset(path, fmt, **({"sequences": list(sequences)} if sequences else {}))
    pipeline = Pipeline(config)
    rows: list[dict[str, Any]] = []
    total_boxes = BoxScore(0.5)
    total_time = 0.0
    total_frames = 0
    j_per_sequence: list[float] = []
    f_per_sequence: list[float] = []
    for seq in dataset:
        pipeline.reset()
        ious = MaskIoUScore()
        cdnet = CDnetScore() if fmt == "cdnet" else None
        boxes = BoxScore(0.5)
        n = len(seq) if max_frames is None else min(len(seq), max_frames)
        h0, w0 = seq.frame_shape
        min_area = gt_min_area_frac * h0 * w0
        evaluated = set(seq.evaluated_indices)
        scored = 0
        seq_time = 0.0
        motion = vehicle_motion(seq) if vehicle_state else None
        for i in range(n):
            frame = seq.frame(i)
            telemetry = rotation = None
            if motion is not None and i < len(motion):
                from flowavoid.types import Frame

                telemetry, rotation = motion[i]
                frame = Frame(frame.image, telemetry.timestamp_s, frame.index)
            t0 = time.perf_counter()
            result = pipeline.process(frame, telemetry, rotation=rotation)
            seq_time += time.perf_counter() - t0
            if result is None:
                continue
            idx = result.source_index
            if idx not in evaluated:
                continue
            scored += 1
            if (scored - 1) % every:
                continue
            gt_mask, gt_instances, gt_valid = seq.ground_truth(idx)
            if gt_mask is None:
                continue
            moving = result.obstacles("moving")
            shape = (h0, w0)
            pred = _mask_at(moving, result, shape)
            if cdnet is not None:
                cdnet.add(pred, seq.labels_for(idx), seq.roi)
            else:
                ious.add(seq.name, pred, gt_mask, gt_valid)
            gt_boxes = boxes_from_labels(gt_instances if gt_instances is not None else gt_mask.astype(np.int32),
                                         min_area_px=min_area)
            pred_boxes = moving.xyxy * np.float32(result.scale)
            boxes.add(pred_boxes, gt_boxes)
            total_boxes.add(pred_boxes, gt_boxes)
        frames = n
        total_frames += frames
        total_time += seq_time
        row = {
            "sequence": seq.name,
            "J": None if cdnet is not None else _round(ious.j),
            "F": _round(cdnet.f_measure) if cdnet is not None else None,
            "precision": _round(boxes.precision),
            "recall": _round(boxes.recall),
            "fps": _round(frames / seq_time if seq_time > 0 else float("nan"), 2),
        }
        if cdnet is not None:
            f_per_sequence.append(float(cdnet.f_measure))
        else:
            j_per_sequence.append(float(ious.j))
        rows.append(row)
        if progress:
            from rich.console import Console

            Console(stderr=True).print(f"{seq.name}: " + ", ".join(f"{k} {v}" for k, v in row.items() if k != "sequence"))
    summary = {
        "J": _round(float(np.mean(j_per_sequence))) if j_per_sequence else None,
        "F": _round(float(np.mean(f_per_sequence))) if f_per_sequence else None,
        "precision": _round(total_boxes.precision),
        "recall": _round(total_boxes.recall),
        "fps": _round(total_frames / total_time if total_time > 0 else float("nan"), 2),
    }
    return {"rows": rows, "summary": summary, "pipeline": config.name, "format": fmt}


def vehicle_motion(seq: Any) -> list[tuple[Any, np.ndarray | None]] | None:
    """Per frame ``(Telemetry, rotation since the previous frame)`` from a sequence's ``truth.jsonl``.

    The simulator writes the camera pose ``R_wc`` (columns: camera x right, y down, z forward in
    world coordinates) and the drone's world velocity for every frame.  Returns None when the
    sequence has no such file.
    """
    import json

    from flowavoid.types import Telemetry

    folder = getattr(seq, "folder", None)
    if folder is None or not (Path(folder) / "truth.jsonl").is_file():
        return None
    out: list[tuple[Any, np.ndarray | None]] = []
    prev_R = None
    for line in (Path(folder) / "truth.jsonl").read_text().splitlines():
        if not line.strip():
            continue
        rec = json.loads(line)
        R = np.array(rec["camera"]["rotation"], np.float64)
        v = np.array(rec["drone"]["velocity_mps"], np.float64)
        telemetry = Telemetry(timestamp_s=float(rec["timestamp_s"]), forward_mps=float(v @ R[:, 2]),
                              lateral_mps=float(v @ R[:, 0]), vertical_mps=float(-(v @ R[:, 1])),
                              position_m=tuple(float(x) for x in rec["drone"]["position_m"]))
        # A point P in the earlier camera is R_rel @ P (+ t) in the later one: R_rel = R_wc1^T R_wc0.
        rotation = None if prev_R is None else R.T @ prev_R
        out.append((telemetry, rotation))
        prev_R = R
    return out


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
