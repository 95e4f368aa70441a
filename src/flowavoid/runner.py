"""Run a pipeline over a frame source and write the outputs (annotated video, events, summary).

Used by ``flowavoid run`` and ``flowavoid demo``.  Outputs written so far stay valid whatever
happens: the video is finalised and the events file holds whole lines even when the run stops
on an error.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.frames.base import FrameSource
from flowavoid.pipeline import STAGES, FrameResult, Pipeline

log = logging.getLogger(__name__)

__all__ = ["RunOutputs", "run_pipeline", "summarise_timings", "ProgressBar"]


@dataclass
class RunOutputs:
    """Where a run writes (each optional)."""

    video: Path | None = None
    events: Path | None = None
    summary: Path | None = None
    plot: Path | None = None
    snapshot: Path | None = None
    view: str = "frame"  # frame | hsv | color
    layers: tuple[str, ...] = ("sparse", "detections", "tracks", "foe", "roi", "command")
    snapshot_index: int | None = None
    #: Width of the annotated video and snapshot (None: the source's own size).
    out_width: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def summarise_timings(samples: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    """Median and 99th percentile per stage, in milliseconds."""
    out = {}
    for stage, values in samples.items():
        if values:
            arr = np.asarray(values)
            out[stage] = {"ms_p50": round(float(np.median(arr)), 4), "ms_p99": round(float(np.percentile(arr, 99)), 4)}
    return out


def run_pipeline(source: FrameSource, pipeline: Pipeline, outputs: RunOutputs | None = None, *,
                 max_frames: int | None = None, progress: bool = True,
                 on_result: Callable[[FrameResult], None] | None = None) -> dict[str, Any]:
    """Process every frame of ``source``; return the run summary (also written to ``outputs.summary``).

    Parameters
    ----------
    source:
        An opened frame source (closed by the caller).
    pipeline:
        The configured pipeline (reset here first).
    outputs:
        Files to write.
    max_frames:
        Stop after this many source frames.
    progress:
        Show a progress bar on a terminal.
    on_result:
        Called with every :class:`FrameResult`.
    """
    from contextlib import ExitStack

    outputs = outputs or RunOutputs()
    pipeline.reset()
    annotator = None
    if outputs.video is not None or outputs.snapshot is not None:
        from flowavoid.viz import Annotator

        layers = tuple(outputs.layers)
        if outputs.view != "frame":
            layers = ("hsv" if outputs.view == "hsv" else "color", *layers)
        annotator = Annotator(layers=layers)
    timings: dict[str, list[float]] = {s: [] for s in ("decode", *STAGES, "total")}
    labels: Counter[str] = Counter()
    n_read = n_results = n_detections = 0
    series: list[dict[str, Any]] = []
    error: str | None = None
    started = time.perf_counter()
    fps = source.fps or 30.0
    snapshot_written = False
    with ExitStack() as stack:
        writer = None
        events = None
        if outputs.events is not None:
            from flowavoid.io.events import EventsWriter

            events = stack.enter_context(EventsWriter(outputs.events))
        total = _length(source, max_frames)
        bar = stack.enter_context(ProgressBar(progress, total, source.name))
        iterator = iter(source)
        last_source = None  # the source-resolution frame the next result refers to
        try:
            while max_frames is None or n_read < max_frames:
                t0 = time.perf_counter()
                try:
                    frame = next(iterator)
                except StopIteration:
                    break
                t1 = time.perf_counter()
                n_read += 1
                # a source that carries a gyro / velocity (a ROS bag) hands them over with the frame
                sensors = getattr(source, "sensors_for", None)
                telemetry, rotation = sensors(frame.index) if callable(sensors) else (None, None)
                result = pipeline.process(frame, telemetry, rotation=rotation)
                t2 = time.perf_counter()
                prev_source, last_source = last_source, frame
                bar(1)
                if result is None:
                    continue
                n_results += 1
                timings["decode"].append((t1 - t0) * 1e3)
                for stage, ms in result.timings_ms.items():
                    timings[stage].append(ms)
                timings["total"].append((t2 - t1) * 1e3)
                labels[result.command.label.value] += 1
                n_detections += len(result.detections)
                event = result.to_event()
                series.append(event)
                if events is not None:
                    events.write(event)
                if annotator is not None:
                    from flowavoid.viz.output import output_image

                    view = annotator.annotate(output_image(prev_source, result, outputs.out_width), result)
                    if outputs.video is not None:
                        if writer is None:
                            from flowavoid.io.video import VideoWriter

                            writer = stack.enter_context(VideoWriter(outputs.video, fps=fps))
                        writer.write(view, timestamp_s=result.frame.timestamp_s)
                    if outputs.snapshot is not None and not snapshot_written and (
                            outputs.snapshot_index is None or result.frame.index >= outputs.snapshot_index):
                        import cv2

                        outputs.snapshot.parent.mkdir(parents=True, exist_ok=True)
                        cv2.imwrite(str(outputs.snapshot), view)
                        snapshot_written = True
                if on_result is not None:
                    on_result(result)
        except BaseException as exc:  # Ctrl-C and SIGTERM too: recorded in the summary, then re-raised
            error = _describe_stop(exc)
            _write_summary(outputs, _summary(source, pipeline, n_read, n_results, n_detections, labels, timings,
                                             started, outputs, error))
            raise
    summary = _summary(source, pipeline, n_read, n_results, n_detections, labels, timings, started, outputs, error)
    _write_summary(outputs, summary)
    if outputs.plot is not None and series:
        from flowavoid.viz.plots import plot_run_summary

        plot_run_summary(series, outputs.plot)
    return summary


def _summary(source: FrameSource, pipeline: Pipeline, n_read: int, n_results: int, n_detections: int,
             labels: Counter[str], timings: dict[str, list[float]], started: float, outputs: RunOutputs,
             error: str | None) -> dict[str, Any]:
    wall = time.perf_counter() - started
    stage_stats = summarise_timings(timings)
    total = stage_stats.get("total", {}).get("ms_p50")
    return {
        "source": source.name,
        "pipeline": pipeline.name,
        "config": pipeline.config.model_dump(mode="json"),
        "frames_read": n_read,
        "frames_processed": n_results,
        "frames_skipped": source.skipped,
        "skipped_indices": list(source.skipped_indices),
        "detections": n_detections,
        "detections_per_frame": round(n_detections / n_results, 4) if n_results else 0.0,
        "commands": dict(labels),
        "timing_ms": stage_stats,
        "pipeline_fps_p50": round(1000.0 / total, 2) if total else None,
        "wall_s": round(wall, 3),
        "outputs": {k: str(v) for k, v in (("video", outputs.video), ("events", outputs.events),
                                            ("summary", outputs.summary), ("plot", outputs.plot),
                                            ("snapshot", outputs.snapshot)) if v is not None},
        "error": error,
        **outputs.extra,
    }


def _describe_stop(exc: BaseException) -> str:
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (Ctrl-C)"
    if isinstance(exc, SystemExit):
        return f"stopped (exit status {exc.code})"
    return f"{type(exc).__name__}: {exc}"


def _write_summary(outputs: RunOutputs, summary: dict[str, Any]) -> None:
    if outputs.summary is None:
        return
    from flowavoid.io.paths import atomic_write_text

    # Through a temporary file in the same folder, never renamed over a symlink or a device.
    atomic_write_text(outputs.summary, json.dumps(summary, indent=2, default=_json_default) + "\n")


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, tuple):
        return list(value)
    return str(value)


def _length(source: FrameSource, max_frames: int | None) -> int | None:
    n = getattr(source, "length", None)
    n = n() if callable(n) else n
    if n is None:
        return max_frames
    return n if max_frames is None else min(n, max_frames)


class ProgressBar:
    """A rich progress bar on a terminal; nothing elsewhere (CI logs stay clean)."""

    def __init__(self, enabled: bool, total: int | None, description: str) -> None:
        self.enabled = enabled
        self.total = total
        self.description = description
        self._progress: Any = None
        self._task: Any = None

    def __enter__(self) -> Callable[[int], None]:
        if self.enabled:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            console = Console(stderr=True)
            if console.is_terminal:
                columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
                if self.total:  # an ETA only where the total is known
                    columns += [TextColumn("eta"), TimeRemainingColumn()]
                self._progress = Progress(*columns, console=console, transient=True)
                self._progress.__enter__()
                self._task = self._progress.add_task(self.description, total=self.total)
        return self.advance

    def advance(self, n: int) -> None:
        if self._progress is not None:
            self._progress.advance(self._task, n)

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.__exit__(*exc)

