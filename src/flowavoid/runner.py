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
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.frames.base import FrameSource
from flowavoid.pipeline import STAGES, FrameResult, Pipeline
from flowavoid.types import Frame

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
                 on_result: Callable[[FrameResult], None] | None = None, read_ahead: int = 2) -> dict[str, Any]:
    """Process every frame of ``source``; return the run summary (also written to ``outputs.summary``).

    The summary is written on every exit path: the end of the source, an error, Ctrl-C or
    SIGTERM (as ``SystemExit``, see :func:`flowavoid.cli.common.terminate_as_exit`).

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
    read_ahead:
        Frames a background thread decodes ahead of the pipeline
        (:class:`~flowavoid.frames.base.ReadAhead`; 0: none), where the source allows it
        (``FrameSource.can_read_ahead``: not a live one).
    """
    from contextlib import ExitStack

    outputs = outputs or RunOutputs()
    pipeline.reset()
    tally = _Tally(time.perf_counter())
    with ExitStack() as stack:
        files = _RunFiles(outputs, stack, source.fps or 30.0)
        bar = stack.enter_context(ProgressBar(progress, _length(source, max_frames), source.name))
        frames: Any = source
        if read_ahead > 0 and source.can_read_ahead:
            from flowavoid.frames.base import ReadAhead

            frames = stack.enter_context(ReadAhead(source, read_ahead))
        try:
            _loop(frames, source, pipeline, max_frames, tally, files, bar, on_result)
        except BaseException as exc:  # Ctrl-C and SIGTERM too: recorded in the summary, then re-raised
            _write_summary(outputs, _summary(source, pipeline, tally, outputs, _describe_stop(exc)))
            raise
    summary = _summary(source, pipeline, tally, outputs, None)
    _write_summary(outputs, summary)
    if outputs.plot is not None and tally.series:
        from flowavoid.viz.plots import plot_run_summary

        plot_run_summary(tally.series, outputs.plot)
    return summary


def _loop(frames: Iterable[Frame], source: FrameSource, pipeline: Pipeline, max_frames: int | None, tally: _Tally,
          files: _RunFiles, bar: Callable[[int], None], on_result: Callable[[FrameResult], None] | None) -> None:
    """Read (``frames``: the source's, perhaps read ahead), process, count and write frame by
    frame until the source ends or ``max_frames``."""
    iterator = iter(frames)
    last_source = None  # the source-resolution frame the next result refers to
    while max_frames is None or tally.n_read < max_frames:
        t0 = time.perf_counter()
        try:
            frame = next(iterator)
        except StopIteration:
            break
        t1 = time.perf_counter()
        tally.n_read += 1
        # a source that carries a gyro / velocity (a ROS bag) hands them over with the frame
        sensors = getattr(source, "sensors_for", None)
        telemetry, rotation = sensors(frame.index) if callable(sensors) else (None, None)
        result = pipeline.process(frame, telemetry, rotation=rotation)
        t2 = time.perf_counter()
        prev_source, last_source = last_source, frame
        bar(1)
        if result is None:
            continue
        event = tally.add(result, decode_ms=(t1 - t0) * 1e3, total_ms=(t2 - t1) * 1e3)
        files.write(result, event, prev_source)
        if on_result is not None:
            on_result(result)


@dataclass
class _Tally:
    """What a run counts: frames, results, detections, commands, per-stage times, the events."""

    started: float
    n_read: int = 0
    n_results: int = 0
    n_detections: int = 0
    labels: Counter[str] = field(default_factory=Counter)
    timings: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in ("decode", *STAGES, "total")})
    series: list[dict[str, Any]] = field(default_factory=list)

    def add(self, result: FrameResult, *, decode_ms: float, total_ms: float) -> dict[str, Any]:
        """Count one result; return its event record."""
        self.n_results += 1
        self.timings["decode"].append(decode_ms)
        for stage, ms in result.timings_ms.items():
            self.timings[stage].append(ms)
        self.timings["total"].append(total_ms)
        self.labels[result.command.label.value] += 1
        self.n_detections += len(result.detections)
        event = result.to_event()
        self.series.append(event)
        return event


class _RunFiles:
    """The events file, the annotated video (opened at the first result) and the snapshot."""

    def __init__(self, outputs: RunOutputs, stack: Any, fps: float) -> None:
        self.outputs, self.stack, self.fps = outputs, stack, fps
        self.events = None
        self.writer: Any = None
        self.snapshot_written = False
        self.annotator = None
        if outputs.events is not None:
            from flowavoid.io.events import EventsWriter

            self.events = stack.enter_context(EventsWriter(outputs.events))
        if outputs.video is not None or outputs.snapshot is not None:
            from flowavoid.viz import Annotator

            layers = tuple(outputs.layers)
            if outputs.view != "frame":
                layers = ("hsv" if outputs.view == "hsv" else "color", *layers)
            self.annotator = Annotator(layers=layers)

    def write(self, result: FrameResult, event: dict[str, Any], source_frame: Any) -> None:
        if self.events is not None:
            self.events.write(event)
        if self.annotator is None:
            return
        from flowavoid.viz.output import output_image

        outputs = self.outputs
        view = self.annotator.annotate(output_image(source_frame, result, outputs.out_width), result)
        if outputs.video is not None:
            if self.writer is None:
                from flowavoid.io.video import VideoWriter

                self.writer = self.stack.enter_context(VideoWriter(outputs.video, fps=self.fps))
            self.writer.write(view, timestamp_s=result.frame.timestamp_s)
        if outputs.snapshot is not None and not self.snapshot_written and (
                outputs.snapshot_index is None or result.frame.index >= outputs.snapshot_index):
            import cv2

            outputs.snapshot.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(outputs.snapshot), view)
            self.snapshot_written = True


def _summary(source: FrameSource, pipeline: Pipeline, tally: _Tally, outputs: RunOutputs,
             error: str | None) -> dict[str, Any]:
    wall = time.perf_counter() - tally.started
    stage_stats = summarise_timings(tally.timings)
    total = stage_stats.get("total", {}).get("ms_p50")
    n_results = tally.n_results
    return {
        "source": source.name,
        "pipeline": pipeline.name,
        "config": pipeline.config.model_dump(mode="json"),
        "frames_read": tally.n_read,
        "frames_processed": n_results,
        "frames_skipped": source.skipped,
        "skipped_indices": list(source.skipped_indices),
        "detections": tally.n_detections,
        "detections_per_frame": round(tally.n_detections / n_results, 4) if n_results else 0.0,
        "commands": dict(tally.labels),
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

