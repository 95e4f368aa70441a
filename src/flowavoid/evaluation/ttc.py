"""``flowavoid eval ttc``: the pipeline's time to contact scored against a simulator export.

The simulator's ``truth.jsonl`` gives, for every frame and every scene object, its visible
box (``xyxy`` pixel edges, origin at the top-left pixel's centre) and its exact time to
contact (``ttc_s``: when the drone's collision sphere would touch it if both kept their
velocities; null = never).  The pipeline sees every frame of every sequence in order, with
the telemetry and gyro rotation a drone would have (:func:`~flowavoid.evaluation.detect.vehicle_motion`)
and the recorded timestamps, exactly as ``flowavoid eval detect`` runs it.  Its result for
frame ``t`` (available once ``t + 1`` arrives) is compared with the truth of frame ``t``.

A *truth case* is one visible object (a box with pixels) in one frame that has a successor,
with a finite true time to contact ``0 < ttc_s < horizon_s``.  Its *estimate*, when there is
one, comes from the candidate that overlaps its box best with IoU >= ``iou_threshold`` (in
source pixels):

* every track with a finite ``ttc_s`` (what the threat assessor hands the planner);
* for static objects only, also every ``"looming"`` detection, whose time to contact is the
  residual detector's median ``distance to the FOE / radial flow`` over its pixels
  (``FrameResult.debug["looming_ttc_frames"]``, in frames, one per looming detection in
  order) times the frame interval.

Each case is matched independently (one estimate may serve two overlapping objects).  The
error of a case is :func:`~flowavoid.evaluation.metrics.ttc_relative_error`; coverage is the
fraction of cases that got an estimate.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.config import PipelineConfig
from flowavoid.errors import ConfigError, FormatError
from flowavoid.evaluation.metrics import box_iou, median_ttc_relative_error

__all__ = ["evaluate_ttc", "truth_cases", "estimates", "DEFAULT_HORIZON_S", "DEFAULT_TTC_IOU"]

#: Truth cases: objects whose true time to contact is below this (seconds).
DEFAULT_HORIZON_S = 3.0
#: An estimate's box must overlap the object's box at least this much (IoU, source pixels).
DEFAULT_TTC_IOU = 0.3


def evaluate_ttc(path: str | Path, *, config: PipelineConfig | None = None, pipeline: Any = None,
                 max_frames: int | None = None, horizon_s: float = DEFAULT_HORIZON_S,
                 iou_threshold: float = DEFAULT_TTC_IOU, sequences: Sequence[str] | None = None,
                 progress: bool = False) -> dict[str, Any]:
    """Run the configured pipeline on a simulator export and score its time-to-contact estimates.

    Parameters
    ----------
    path:
        A ``flowavoid sim export`` folder (``<seq>/frames/*.png`` + ``<seq>/truth.jsonl``), or
        one sequence folder.
    config:
        The pipeline configuration (the same one ``flowavoid run`` would use).
    pipeline:
        Instead of ``config``: an already built pipeline (anything with ``reset()`` and
        ``process(frame, telemetry, rotation=...)`` returning a
        :class:`~flowavoid.pipeline.FrameResult`-like object or None).
    max_frames:
        Stop each sequence after this many frames (for quick checks).
    horizon_s:
        Only objects with a true time to contact below this many seconds are cases.
    iou_threshold:
        Least box IoU between an object and the track / looming detection that estimates it.
    sequences:
        Only these sequences (folder names).
    progress:
        Print one line per sequence to stderr.

    Returns
    -------
    ``{"rows": [{"sequence", "frames", "n_truth", "n_estimated", "median_rel_error",
    "median_ratio", "coverage", "n_from_looming"}], "summary": {the same numbers, "fps",
    "moving": {...}, "static": {...}}, "pipeline", "horizon_s", "iou_threshold"}``.
    ``median_rel_error`` is the median relative error over the cases with an estimate and
    ``median_ratio`` the median of estimate / truth there (> 1: contact predicted too late;
    both None when no case has an estimate), ``coverage`` the fraction of cases with an
    estimate (None without cases), ``n_from_looming`` how many estimates came from looming
    detections rather than tracks; ``moving`` / ``static`` give the same numbers for
    independently moving and static objects.

    Raises
    ------
    ConfigError
        Neither or both of ``config`` and ``pipeline``; a bad ``horizon_s``, ``iou_threshold``
        or ``max_frames``.
    FormatError
        No sequence with ``frames/`` and ``truth.jsonl``, or a malformed ``truth.jsonl``.
    """
    from flowavoid.io.folder import FolderSequence

    _check_arguments(config, pipeline, horizon_s=horizon_s, iou_threshold=iou_threshold, max_frames=max_frames)
    if pipeline is None:
        pipeline = _build_pipeline(config)
    name = getattr(getattr(pipeline, "config", None), "name", None) or getattr(pipeline, "name", None)
    listed = [(seq, folder, FolderSequence(folder, seq)) for seq, folder in _sequences(Path(path), sequences)]
    rows, summary = _score_sequences(pipeline, listed, max_frames=max_frames, horizon_s=horizon_s,
                                     iou_threshold=iou_threshold, progress=progress)
    return {"rows": rows, "summary": summary, "pipeline": name, "horizon_s": float(horizon_s),
            "iou_threshold": float(iou_threshold)}


def _build_pipeline(config: PipelineConfig) -> Any:
    from flowavoid.pipeline import Pipeline

    return Pipeline(config)


def _score_sequences(pipeline: Any, listed: list[tuple[str, Path, Any]], *, max_frames: int | None,
                     horizon_s: float, iou_threshold: float,
                     progress: bool) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Every ``(name, folder, sequence)`` through ``pipeline``: ``(rows, summary)`` of :func:`evaluate_ttc`."""
    rows: list[dict[str, Any]] = []
    all_cases: list[tuple[bool, float, float, bool]] = []  # (moving, true s, estimate s or NaN, from looming)
    total_frames = 0
    total_time = 0.0
    from flowavoid.runner import ProgressBar

    total = sum(len(seq) if max_frames is None else min(len(seq), max_frames) for _, _, seq in listed)
    with ProgressBar(progress, total, "eval ttc") as advance:
        for seq_name, folder, seq in listed:
            n, seq_time, cases = _sequence_cases(pipeline, seq, folder, max_frames=max_frames, horizon_s=horizon_s,
                                                 iou_threshold=iou_threshold, advance=advance)
            all_cases += cases
            total_frames += n
            total_time += seq_time
            row = {"sequence": seq_name, "frames": n, **_score(cases)}
            rows.append(row)
            if progress:
                _print_row(row)
    summary = {**_score(all_cases),
               "fps": _round(total_frames / total_time if total_time > 0 else math.nan, 2),
               "moving": _score([c for c in all_cases if c[0]]),
               "static": _score([c for c in all_cases if not c[0]])}
    return rows, summary


def _check_arguments(config: PipelineConfig | None, pipeline: Any, *, horizon_s: float, iou_threshold: float,
                     max_frames: int | None) -> None:
    """Raise :class:`ConfigError` on the arguments of :func:`evaluate_ttc` it names as bad."""
    if (config is None) == (pipeline is None):
        raise ConfigError("evaluate_ttc: expected exactly one of config= and pipeline=, got "
                          + ("neither" if config is None else "both"))
    if not (isinstance(horizon_s, (int, float)) and math.isfinite(horizon_s) and horizon_s > 0):
        raise ConfigError(f"--horizon: expected a positive number of seconds, got {horizon_s}", key="horizon_s")
    if not (isinstance(iou_threshold, (int, float)) and 0.0 < iou_threshold <= 1.0):
        raise ConfigError(f"--iou: expected an IoU in (0, 1], got {iou_threshold}", key="iou_threshold")
    if max_frames is not None and max_frames < 2:
        raise ConfigError(f"--max-frames: expected at least 2 (flow needs pairs), got {max_frames}", key="max_frames")


def _sequence_cases(pipeline: Any, seq: Any, folder: Path, *, max_frames: int | None, horizon_s: float,
                    iou_threshold: float, advance: Any) -> tuple[int, float, list[tuple[bool, float, float, bool]]]:
    """Feed one sequence through ``pipeline``: ``(frames, seconds spent, cases)``.

    Each case is ``(moving, true ttc s, estimated ttc s or NaN, estimate from a looming detection)``.
    """
    from flowavoid.evaluation.feed import feed_sequence, vehicle_motion

    truth = _read_truth(folder / "truth.jsonl")
    try:
        motion = vehicle_motion(seq)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise FormatError(f"{folder / 'truth.jsonl'}: expected per frame 'timestamp_s', camera 'rotation' and "
                          f"drone 'velocity_mps' / 'position_m', got a record without them ({exc!r})") from None
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    timing: dict[str, float] = {}
    found = {}
    for fed in feed_sequence(pipeline, seq, max_frames=max_frames, timing=timing):
        advance(1)
        found[int(fed.result.source_index)] = estimates(fed.result, fallback_dt_s=1.0 / seq.fps_hz)
    seq_time = timing.get("seconds", 0.0)
    return n, seq_time, _match_cases(truth, found, n, horizon_s=horizon_s, iou_threshold=iou_threshold)


def _match_cases(truth: dict[int, dict[str, Any]], found: dict[int, dict[str, np.ndarray]], n: int, *,
                 horizon_s: float, iou_threshold: float) -> list[tuple[bool, float, float, bool]]:
    """The truth cases of a sequence's first ``n - 1`` frames, each with its best estimate (NaN: none)."""
    cases: list[tuple[bool, float, float, bool]] = []
    for i in range(n - 1):  # the last frame has no successor: never scored
        record = truth.get(i)
        if record is None:
            continue
        candidates = found.get(i)
        for obj in truth_cases(record, horizon_s):
            estimate, looming = math.nan, False
            if candidates is not None:
                estimate, looming = _best_estimate(obj, candidates, iou_threshold)
            cases.append((bool(obj.get("moving", False)), float(obj["ttc_s"]), estimate, looming))
    return cases


def _print_row(row: dict[str, Any]) -> None:
    """One progress line to stderr with a sequence's numbers."""
    from rich.console import Console

    Console(stderr=True).print(f"{row['sequence']}: " + ", ".join(f"{k} {v}" for k, v in row.items()
                                                                 if k != "sequence"))


def truth_cases(record: dict[str, Any], horizon_s: float = DEFAULT_HORIZON_S) -> list[dict[str, Any]]:
    """The objects of one ``truth.jsonl`` record that are cases: visible, ``0 < ttc_s < horizon_s``.

    Objects in contact (``ttc_s == 0``) are left out: there is nothing left to predict.
    """
    out = []
    for obj in record.get("objects", []):
        ttc = obj.get("ttc_s")
        box = obj.get("box")
        if ttc is None or box is None or not obj.get("pixels", 1):
            continue
        ttc = float(ttc)
        if math.isfinite(ttc) and 0.0 < ttc < horizon_s:
            out.append(obj)
    return out


def estimates(result: Any, *, fallback_dt_s: float | None = None) -> dict[str, np.ndarray]:
    """The time-to-contact estimates of one pipeline result, boxes in source pixel edges.

    Parameters
    ----------
    result:
        A :class:`~flowavoid.pipeline.FrameResult` (or an object with ``tracks``,
        ``detections``, ``debug``, ``scale``, ``frame`` and ``next_frame``).
    fallback_dt_s:
        Seconds per frame when the two frames' timestamps do not give a positive interval.

    Returns
    -------
    ``{"track_boxes": (T, 4) float64, "track_ttc_s": (T,), "looming_boxes": (L, 4),
    "looming_ttc_s": (L,)}``: tracks with a finite ``ttc_s`` and looming detections with the
    detector's time to contact (none when the detector reports no ``looming_ttc_frames`` or
    reports a different number than it detected).  Boxes are ``xyxy`` pixel edges of the
    source frame (origin at the top-left pixel's centre), like the simulator's truth.
    """
    scale = float(result.scale)
    tracks = [t for t in result.tracks if math.isfinite(float(t.ttc_s)) and float(t.ttc_s) > 0]
    track_boxes = _edges(np.array([np.asarray(t.box, np.float64) for t in tracks]).reshape(-1, 4), scale)
    track_ttc = np.array([float(t.ttc_s) for t in tracks], np.float64)

    dets = result.detections
    looming_idx = [i for i, k in enumerate(dets.kinds) if k == "looming"]
    frames_ttc = (getattr(result, "debug", None) or {}).get("looming_ttc_frames")
    dt = float(result.next_frame.timestamp_s) - float(result.frame.timestamp_s)
    if not dt > 0:
        dt = fallback_dt_s if fallback_dt_s is not None else math.nan
    if looming_idx and frames_ttc is not None and len(frames_ttc) == len(looming_idx) and math.isfinite(dt):
        ttc = np.asarray(frames_ttc, np.float64) * dt
        keep = np.isfinite(ttc) & (ttc > 0)
        looming_boxes = _edges(np.asarray(dets.xyxy, np.float64)[looming_idx][keep], scale)
        looming_ttc = ttc[keep]
    else:
        looming_boxes, looming_ttc = np.zeros((0, 4)), np.zeros(0)
    return {"track_boxes": track_boxes, "track_ttc_s": track_ttc,
            "looming_boxes": looming_boxes, "looming_ttc_s": looming_ttc}


# --------------------------------------------------------------------------------------------


def _edges(boxes: np.ndarray, scale: float) -> np.ndarray:
    """Inclusive pixel corners at the processing size -> pixel edges in source pixels.

    With the origin at the top-left pixel's centre, processing pixel ``x`` has edges
    ``x - 0.5`` and ``x + 0.5``, and an edge ``e`` lies at ``(e + 0.5) * scale - 0.5`` in the
    source: a box ``[x0, x1]`` covers ``[x0 * scale - 0.5, (x1 + 1) * scale - 0.5]``.
    """
    out = np.asarray(boxes, np.float64).reshape(-1, 4).copy()
    out[:, :2] = out[:, :2] * scale - 0.5
    out[:, 2:] = (out[:, 2:] + 1.0) * scale - 0.5
    return out


def _best_estimate(obj: dict[str, Any], cand: dict[str, np.ndarray], iou_threshold: float) -> tuple[float, bool]:
    """(time to contact of the best-overlapping candidate or NaN, whether it is a looming detection)."""
    truth_box = np.asarray(obj["box"], np.float64).reshape(1, 4)
    boxes = [cand["track_boxes"]]
    ttcs = [cand["track_ttc_s"]]
    if not obj.get("moving", False):
        boxes.append(cand["looming_boxes"])
        ttcs.append(cand["looming_ttc_s"])
    b = np.concatenate(boxes)
    t = np.concatenate(ttcs)
    if not len(b):
        return math.nan, False
    iou = box_iou(truth_box, b, inclusive=False)[0]
    best = int(np.argmax(iou))  # ties: the first, so tracks before looming detections
    if iou[best] < iou_threshold:
        return math.nan, False
    return float(t[best]), best >= len(cand["track_boxes"])


def _score(cases: list[tuple[bool, float, float, bool]]) -> dict[str, Any]:
    n = len(cases)
    est = np.array([c[2] for c in cases], np.float64)
    true = np.array([c[1] for c in cases], np.float64)
    has = ~np.isnan(est)
    n_est = int(np.count_nonzero(has))
    med = median_ttc_relative_error(est, true) if n_est else math.nan
    ratio = float(np.median(est[has] / true[has])) if n_est else math.nan
    return {"n_truth": n, "n_estimated": n_est, "median_rel_error": _round(med), "median_ratio": _round(ratio),
            "coverage": _round(n_est / n) if n else None, "n_from_looming": sum(1 for c in cases if c[3])}


def _sequences(root: Path, names: Sequence[str] | None) -> list[tuple[str, Path]]:
    if not root.is_dir():
        raise FormatError(f"{root}: not a folder; expected a simulator export (flowavoid sim export)")
    if (root / "frames").is_dir():
        found = {root.name: root}
    else:
        found = {d.name: d for d in sorted(root.iterdir()) if d.is_dir() and (d / "frames").is_dir()}
    found = {k: v for k, v in found.items() if (v / "truth.jsonl").is_file()}
    if not found:
        raise FormatError(f"{root}: no sequence with frames/ and truth.jsonl; expected a simulator export "
                          "(flowavoid sim export SCENARIO --out DIR)")
    if names is None:
        return list(found.items())
    missing = [n for n in names if n not in found]
    if missing:
        raise FormatError(f"{root}: no sequence {missing[0]!r} with frames/ and truth.jsonl; "
                          f"found: {', '.join(found)}")
    return [(n, found[n]) for n in names]


def _read_truth(path: Path) -> dict[int, dict[str, Any]]:
    """``truth.jsonl`` records by frame number."""
    out: dict[int, dict[str, Any]] = {}
    for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            index = int(rec["frame"])
            objects = rec["objects"]
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise FormatError(f"{path}:{lineno}: expected a JSON object with 'frame' and 'objects', got "
                              f"{line[:60]!r} ({type(exc).__name__})") from None
        if not isinstance(objects, list):
            raise FormatError(f"{path}:{lineno}: 'objects': expected a list, got {type(objects).__name__}")
        out[index] = rec
    return out


def _round(value: float | None, digits: int = 4) -> float | None:
    if value is None:
        return None
    value = float(value)
    return None if not math.isfinite(value) else round(value, digits)
