"""``flowavoid bench``: end-to-end speed of whole pipelines, measured side by side.

Speed on a shared machine is noisy, so pipelines are never timed in separate runs: ``repeats``
rounds, in each of which every pipeline processes the whole clip, in an order that alternates
from round to round (A B, B A, A B, ...), so a burst of load from elsewhere hits all of them
alike.  Before the rounds each pipeline processes a few frames untimed (imports, allocations).

Per frame the clock covers **decode** (getting the frame from the source, plus the resize to the
requested size when the source has another) and every pipeline stage (``FrameResult.timings_ms``);
**total** is decode plus the whole ``Pipeline.process`` call.  The first frame of a pass gives no
result (flow needs two frames) and is not counted.  ``fps = 1000 / median(total)``.

Without a source the built-in demo scene is rendered at the requested size and encoded once to
a temporary H.264 file, which every pass decodes again, so "decode" is real video decoding (as
from a drone's stream) rather than rendering.  OpenCV runs on one thread by default.
"""

from __future__ import annotations

import json as _json
import logging
import math
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.config import PipelineConfig
from flowavoid.errors import ConfigError, SourceError
from flowavoid.pipeline import STAGES, Pipeline
from flowavoid.types import Frame

log = logging.getLogger(__name__)

__all__ = ["bench", "parse_size", "resolve_pipeline", "BENCH_STAGES", "write_json", "json_ready"]

#: Stages reported per pipeline, in order (decode and total are measured here).
BENCH_STAGES = ("decode", *STAGES, "total")
#: Frames each pipeline processes untimed before the rounds.
WARMUP_FRAMES = 3
#: Frame rate written into the temporary demo clip (only its timestamps depend on it).
DEMO_CLIP_FPS = 30.0
_MIN_SIDE_PX = 32
_MAX_SIDE_PX = 8192


def parse_size(text: str | Sequence[int]) -> tuple[int, int]:
    """``"640x480"`` (or ``(640, 480)``) -> ``(width, height)`` in pixels.

    Raises
    ------
    ConfigError
        Not ``WIDTHxHEIGHT`` with both sides from 32 to 8192 pixels.
    """
    if isinstance(text, str):
        parts = text.lower().replace(" ", "").split("x")
        try:
            if len(parts) != 2:
                raise ValueError
            w, h = int(parts[0]), int(parts[1])
        except ValueError:
            raise ConfigError(f"--size: expected WIDTHxHEIGHT in pixels, e.g. 640x480, got {text!r}", key="size") from None
    else:
        try:
            w, h = (int(v) for v in text)
        except (TypeError, ValueError):
            raise ConfigError(f"size: expected (width, height), got {text!r}", key="size") from None
    for side, value in (("width", w), ("height", h)):
        if not _MIN_SIDE_PX <= value <= _MAX_SIDE_PX:
            raise ConfigError(f"--size: expected a {side} from {_MIN_SIDE_PX} to {_MAX_SIDE_PX} px, got {value}", key="size")
    return w, h


def resolve_pipeline(spec: str | Path | PipelineConfig) -> tuple[str, PipelineConfig]:
    """A pipeline named by preset, by TOML config path, or given as a config: ``(label, config)``.

    The label is the preset's name, the config file's stem, or the config's ``name``.
    """
    from flowavoid.config import load_config
    from flowavoid.presets import PRESETS

    if isinstance(spec, PipelineConfig):
        return spec.name, spec.check()
    text = str(spec).strip()
    if text in PRESETS:
        return text, load_config(preset=text)
    path = Path(text).expanduser()
    if path.suffix.lower() == ".toml" or path.exists():
        if not path.is_file():
            raise ConfigError(f"pipeline {text!r}: config file not found")
        return path.stem, load_config(path)
    raise ConfigError(f"pipeline {text!r}: expected a preset ({', '.join(sorted(PRESETS))}) or a TOML config file")


def json_ready(value: Any) -> Any:
    """``value`` with NaN / infinity as None, numpy scalars as Python numbers, tuples as lists."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (non-finite numbers as null); parent folders are created.

    Written whole or not at all (a temporary file renamed into place), and never through a
    symlink or into a special file (:func:`flowavoid.io.paths.atomic_write_text`).
    """
    from flowavoid.io.paths import atomic_write_text

    text = _json.dumps(json_ready(data), indent=2, allow_nan=False) + "\n"
    return atomic_write_text(Path(path).expanduser(), text)


def _fit(frame: Frame, size: tuple[int, int]) -> Frame:
    import cv2

    if frame.size == size:
        return frame
    shrink = size[0] * size[1] < frame.width * frame.height
    image = cv2.resize(frame.image, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return Frame(image, frame.timestamp_s, frame.index)


@contextmanager
def _clip(source: str | Path | None, size: tuple[int, int], frames: int) -> Iterator[Callable[[], Any]]:
    """Yield a function that opens the clip afresh (a frame source) for each pass."""
    from flowavoid.frames.base import SOURCES, open_source

    if source is not None:
        yield lambda: open_source(source)
        return
    from flowavoid.io.video import VideoWriter

    with tempfile.TemporaryDirectory(prefix="flowavoid-bench-") as tmp:
        path = Path(tmp) / "demo.mp4"
        with SOURCES.create("demo", width=size[0], height=size[1], frames=frames, fps=DEMO_CLIP_FPS) as demo, \
                VideoWriter(path, fps=DEMO_CLIP_FPS) as writer:
            for frame in demo:
                writer.write(frame.image)
        yield lambda: SOURCES.create("video", path=str(path))


def _one_pass(pipeline: Pipeline, open_clip: Callable[[], Any], size: tuple[int, int], n_frames: int,
              samples: dict[str, list[float]] | None, read_ahead: int = 0) -> int:
    """Run ``pipeline`` over the first ``n_frames`` frames; append times to ``samples``; return frames read.

    With ``read_ahead``, a background thread decodes (and resizes) that many frames ahead, as
    ``flowavoid run`` does for a recording: the decode time is then the wait for the next frame.
    """
    from contextlib import ExitStack

    from flowavoid.frames.base import ReadAhead

    pipeline.reset()
    read = 0
    with ExitStack() as stack:
        src = stack.enter_context(open_clip())
        fitted = (_fit(frame, size) for frame in src)
        iterator = iter(stack.enter_context(ReadAhead(fitted, read_ahead)) if read_ahead > 0 else fitted)
        while read < n_frames:
            t0 = time.perf_counter()
            try:
                frame = next(iterator)
            except StopIteration:
                break
            t1 = time.perf_counter()
            result = pipeline.process(frame)
            t2 = time.perf_counter()
            read += 1
            if result is None or samples is None:
                continue
            samples["decode"].append((t1 - t0) * 1e3)
            for stage in STAGES:
                samples[stage].append(result.timings_ms.get(stage, 0.0))
            samples["total"].append((t2 - t0) * 1e3)
    return read


def _check_counts(frames: int, repeats: int, threads: int) -> None:
    """Raise :class:`ConfigError` unless ``frames >= 2``, ``repeats >= 1`` and ``threads >= 1`` (integers)."""
    if not isinstance(frames, int) or frames < 2:
        raise ConfigError(f"--frames: expected an integer of at least 2, got {frames!r}", key="frames")
    if not isinstance(repeats, int) or repeats < 1:
        raise ConfigError(f"--repeats: expected a positive integer, got {repeats!r}", key="repeats")
    if not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"--threads: expected a positive integer, got {threads!r}", key="threads")


def _resolve_pipelines(pipelines: Sequence[str | Path | PipelineConfig] | str) -> list[tuple[str, PipelineConfig]]:
    """``(label, config)`` for each named pipeline; at least one, labels distinct."""
    specs = pipelines.split(",") if isinstance(pipelines, str) else list(pipelines)
    specs = [s.strip() if isinstance(s, str) else s for s in specs]
    specs = [s for s in specs if not (isinstance(s, str) and not s)]
    if not specs:
        raise ConfigError(f"--pipelines: expected at least one preset or config file, got {pipelines!r}", key="pipelines")
    resolved = [resolve_pipeline(s) for s in specs]
    labels = [label for label, _ in resolved]
    if len(set(labels)) != len(labels):
        dup = next(label for label in labels if labels.count(label) > 1)
        raise ConfigError(f"--pipelines: two pipelines share the label {dup!r}; name config files differently",
                          key="pipelines")
    return resolved


def _warm_up(built: dict[str, Pipeline], open_clip: Callable[[], Any], size: tuple[int, int], frames: int,
             source: str | Path | None) -> None:
    """A few untimed frames through every pipeline; :class:`SourceError` if the clip gives fewer than two."""
    for pipeline in built.values():
        got = _one_pass(pipeline, open_clip, size, min(frames, WARMUP_FRAMES + 1), None)
        if got < 2:
            raise SourceError(f"{source or 'demo clip'}: gave {got} frame(s); benchmarking needs at least 2")


def _timed_rounds(built: dict[str, Pipeline], open_clip: Callable[[], Any], size: tuple[int, int], frames: int,
                  repeats: int, samples: dict[str, dict[str, list[float]]], progress: bool, read_ahead: int) -> None:
    """``repeats`` rounds, every pipeline once per round in alternating order; times go to ``samples``."""
    from flowavoid.runner import ProgressBar

    labels = list(built)
    with ProgressBar(progress, repeats * len(labels), "bench") as advance:
        for round_index in range(repeats):
            order = labels if round_index % 2 == 0 else labels[::-1]
            for label in order:
                t0 = time.perf_counter()
                n = _one_pass(built[label], open_clip, size, frames, samples[label], read_ahead)
                advance(1)
                if progress:
                    from rich.console import Console

                    Console(stderr=True).print(f"round {round_index + 1}/{repeats} {label}: {n} frames in "
                                               f"{time.perf_counter() - t0:.1f} s")


def _report(samples: dict[str, dict[str, list[float]]], source: str | Path | None) -> dict[str, Any]:
    """The rows and the default-vs-baseline ratio that :func:`bench` returns, from the times taken."""
    from flowavoid.runner import summarise_timings

    rows = []
    fps_by_label: dict[str, float] = {}
    for label, times in samples.items():
        if not times["total"]:
            raise SourceError(f"pipeline {label!r} gave no result on {source or 'the demo clip'}; nothing to time")
        stats = summarise_timings(times)
        total = stats["total"]
        fps = 1000.0 / total["ms_p50"] if total["ms_p50"] > 0 else math.inf
        fps_by_label[label] = fps
        rows.append({"pipeline": label, "fps": round(fps, 2), "ms_p50": total["ms_p50"], "ms_p99": total["ms_p99"],
                     "stages": {stage: stats[stage] for stage in BENCH_STAGES}})
    ratio = None
    if "default" in fps_by_label and "baseline" in fps_by_label and fps_by_label["baseline"] > 0:
        ratio = round(fps_by_label["default"] / fps_by_label["baseline"], 3)
    return {"rows": rows, "ratio_default_vs_baseline": ratio}


def bench(source: str | Path | None = None, size: tuple[int, int] | str = (640, 480), frames: int = 120,
          pipelines: Sequence[str | Path | PipelineConfig] | str = ("default", "baseline"), repeats: int = 3, *,
          threads: int = 1, progress: bool = False, read_ahead: int = 2) -> dict[str, Any]:
    """Frames per second and per-stage times of pipelines, measured in one alternating run.

    Parameters
    ----------
    source:
        Anything :func:`~flowavoid.frames.base.open_source` opens (video file, image folder...),
        read again in every pass and resized to ``size``; None = the demo scene as H.264 video.
    size:
        ``(width, height)`` in pixels of the frames given to the pipelines (or ``"640x480"``).
    frames:
        Frames per pass (fewer if the source ends first); at least 2.
    pipelines:
        Presets (``"default"``, ``"baseline"``), TOML config paths or configs, or one
        comma-separated string.  Labels must be distinct.
    repeats:
        Rounds; in each every pipeline processes the clip once, the order alternating.
    threads:
        OpenCV threads during the run (restored afterwards).
    progress:
        Print one line per pass to stderr.
    read_ahead:
        Frames decoded ahead by a background thread, as ``flowavoid run`` reads a recording
        (0: decoding in line, between the pipeline's frames).

    Returns
    -------
    ``{"rows": [{"pipeline", "fps", "ms_p50", "ms_p99", "stages": {stage: {"ms_p50", "ms_p99"}}}],
    "ratio_default_vs_baseline": float | None}``; ``ms_*`` of the per-frame total, stages as in
    :data:`BENCH_STAGES`; the ratio is the ``default`` pipeline's fps over the ``baseline``'s
    (None unless both are measured).

    Raises
    ------
    ConfigError
        Bad size, frames, repeats, threads or pipeline names.
    SourceError
        The source cannot be opened or gives fewer than two frames.
    """
    import cv2

    wh = parse_size(size)
    _check_counts(frames, repeats, threads)
    resolved = _resolve_pipelines(pipelines)
    built = {label: Pipeline(config) for label, config in resolved}
    samples: dict[str, dict[str, list[float]]] = {label: {stage: [] for stage in BENCH_STAGES} for label in built}
    saved_threads = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    try:
        with _clip(source, wh, frames) as open_clip:
            _warm_up(built, open_clip, wh, frames, source)
            _timed_rounds(built, open_clip, wh, frames, repeats, samples, progress, read_ahead)
    finally:
        cv2.setNumThreads(saved_threads)
    return _report(samples, source)
