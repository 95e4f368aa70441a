"""The one loop that feeds a sequence to a pipeline, shared by every evaluation.

``flowavoid eval detect`` and ``flowavoid eval ttc`` (and the tuning script) all need the same
thing: every frame of a sequence, in order, through a freshly reset pipeline, with what a drone's
IMU would give where the sequence records the camera's motion (``truth.jsonl`` of a simulator
export: body-frame velocity as telemetry, the gyro's rotation since the previous frame, and the
recorded timestamps), and the time the pipeline took.  :func:`feed_sequence` is that loop; the
evaluations only score what it yields.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Fed", "feed_sequence", "vehicle_motion"]


@dataclass(frozen=True)
class Fed:
    """One pipeline result and the seconds the pipeline spent on the frame that produced it."""

    result: Any
    seconds: float


def feed_sequence(pipeline: Any, seq: Any, *, max_frames: int | None = None, vehicle_state: bool = True,
                  timing: dict[str, float] | None = None) -> Iterator[Fed]:
    """Reset ``pipeline`` and give it the frames of ``seq`` in order; yield each result that comes.

    Parameters
    ----------
    pipeline:
        Anything with ``reset()`` and ``process(frame, telemetry, rotation=...)`` returning a
        result or None (the first frame of a sequence gives none: flow needs two).
    seq:
        A sequence with ``len()``, ``frame(i)`` and, for vehicle motion, a ``folder``.
    max_frames:
        Stop after this many frames.
    vehicle_state:
        Use the sequence's recorded camera motion (:func:`vehicle_motion`) where it has one.
    timing:
        If given, ``timing["frames"]`` and ``timing["seconds"]`` are set to the frames fed and the
        pipeline's total time (every frame, also those that gave no result), once the loop ends.

    Yields
    ------
    Fed
        Every non-None result, with the time its ``process`` call took.
    """
    from flowavoid.types import Frame

    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    motion = vehicle_motion(seq) if vehicle_state else None
    pipeline.reset()
    total = 0.0
    for i in range(n):
        frame = seq.frame(i)
        telemetry = rotation = None
        if motion is not None and i < len(motion):
            telemetry, rotation = motion[i]
            frame = Frame(frame.image, telemetry.timestamp_s, frame.index)
        t0 = time.perf_counter()
        result = pipeline.process(frame, telemetry, rotation=rotation)
        spent = time.perf_counter() - t0
        total += spent
        if timing is not None:
            timing["frames"], timing["seconds"] = float(i + 1), total
        if result is not None:
            yield Fed(result, spent)
    if timing is not None:
        timing["frames"], timing["seconds"] = float(n), total


def vehicle_motion(seq: Any) -> list[tuple[Any, np.ndarray | None]] | None:
    """Per frame ``(Telemetry, rotation since the previous frame)`` from a sequence's ``truth.jsonl``.

    The simulator writes the camera pose ``R_wc`` (columns: camera x right, y down, z forward in
    world coordinates) and the drone's world velocity for every frame.  Returns None when the
    sequence has no such file.
    """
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
