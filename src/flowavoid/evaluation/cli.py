"""Command-line front ends of the measurements: ``flowavoid eval flow|detect|ttc`` and ``flowavoid bench``.

The main CLI mounts them::

    from flowavoid.evaluation.cli import bench_command, eval_app

    app.add_typer(eval_app, name="eval")
    app.command("bench")(bench_command)

Every command prints rich tables and, with ``--json FILE``, writes the same numbers as JSON
(non-finite values as null).  Bad input raises the package's errors (ConfigError, FormatError,
SourceError...), which the main CLI prints as one line with exit code 2.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Optional

import typer
from rich.console import Console
from rich.table import Table

from flowavoid.evaluation.visible import MIN_VISIBLE_MOTION_PX

__all__ = ["eval_app", "bench_command", "flow_command", "detect_command", "ttc_command"]

eval_app = typer.Typer(
    name="eval",
    help="Score flow backends and whole pipelines against ground truth (benchmark data sets).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

console = Console()


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return "nan" if value != value else f"{value:.{digits}f}"
    return str(value)


def _kind(name: str) -> str:
    from flowavoid.flow.base import FLOW_BACKENDS

    return getattr(FLOW_BACKENDS.get(name), "kind", "dense")


@eval_app.command("flow")
def flow_command(
    path: Path = typer.Argument(..., help="data set folder (Middlebury, Sintel training, KITTI or the folder layout)"),
    format: Optional[str] = typer.Option(None, "--format", help="middlebury, sintel, kitti or folder (default: detected)"),
    backends: Optional[str] = typer.Option(None, "--backends", help="comma-separated flow backends (default: every dense one)"),
    pass_name: Optional[str] = typer.Option(None, "--pass", help="Sintel pass: clean (default) or final"),
    sequences: Optional[str] = typer.Option(None, "--sequences", help="comma-separated sequences (default: all)"),
    max_pairs: Optional[int] = typer.Option(None, "--max-pairs", min=1, help="only the first N pairs (quick checks)"),
    repeats: int = typer.Option(1, "--repeats", min=1, help="timed calls per pair; ms is their median"),
    threads: int = typer.Option(1, "--threads", min=1, max=256, help="OpenCV threads while timing"),
    per_pair: bool = typer.Option(False, "--per-pair", help="also print one row per backend and pair"),
    json: Optional[Path] = typer.Option(None, "--json", help="write the results to this JSON file"),
) -> None:
    """Endpoint error (px) and time per call (ms, one thread) of flow backends on ground truth."""
    from flowavoid.evaluation.bench import write_json
    from flowavoid.evaluation.flow_eval import evaluate_flow, parse_names

    result = evaluate_flow(path, format, parse_names(backends, "--backends"), repeats=repeats, threads=threads,
                           pass_name=pass_name, sequences=parse_names(sequences, "--sequences"), max_pairs=max_pairs)
    n_pairs = len({row["sequence"] for row in result["rows"]})
    table = Table(title=f"optical flow on {path} ({n_pairs} pairs)")
    for column in ("backend", "kind", "EPE (px)", "ms per pair (median)"):
        table.add_column(column, justify="left" if column in ("backend", "kind") else "right")
    for name, s in result["summary"].items():
        kind = _kind(name)
        table.add_row(name, "sparse: EPE at tracked points" if kind == "sparse" else kind,
                      _fmt(s["epe"]), _fmt(s["ms"], 1))
    console.print(table)
    if per_pair:
        pairs = Table(title="per pair")
        for column in ("backend", "pair", "EPE (px)", "ms"):
            pairs.add_column(column, justify="left" if column in ("backend", "pair") else "right")
        for row in result["rows"]:
            pairs.add_row(row["backend"], row["sequence"], _fmt(row["epe"]), _fmt(row["ms"], 1))
        console.print(pairs)
    if json is not None:
        console.print(f"wrote {write_json(json, result)}")


@eval_app.command("detect")
def detect_command(
    path: Path = typer.Argument(..., help="DAVIS root, CDnet sequence (or category) folder, or the folder layout"),
    format: Optional[str] = typer.Option(None, "--format", help="davis, cdnet or folder (default: detected)"),
    detector: Optional[str] = typer.Option(None, "--detector", help="detector name (e.g. residual, baseline, knn, mog2)"),
    flow: Optional[str] = typer.Option(None, "--flow", help="flow backend (see `flowavoid backends`)"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML config file (sections mirror the pipeline stages)"),
    pipeline: Optional[str] = typer.Option(None, "--pipeline", help="built-in preset to start from: default or baseline"),
    max_width: Optional[int] = typer.Option(None, "--max-width", help="process frames at most this wide (0 = native)"),
    sets: Optional[list[str]] = typer.Option(None, "--set", help="any config field, e.g. --set detection.params.k_mad=3 (repeatable)"),
    every: int = typer.Option(1, "--every", min=1, help="score every N-th annotated frame (the pipeline sees all)"),
    sequences: Optional[str] = typer.Option(None, "--sequences", help="comma-separated sequences (default: all)"),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=2, help="stop each sequence after N frames"),
    min_visible_motion: float = typer.Option(MIN_VISIBLE_MOTION_PX, "--min-visible-motion", min=0.0,
                                             help="simulator exports: objects whose own image motion is below this "
                                                  "(px/frame) are don't care in that frame (0 = score every object)"),
    json: Optional[Path] = typer.Option(None, "--json", help="write the results to this JSON file"),
    rerun: Optional[str] = typer.Option(None, "--rerun", help="Rerun log, one entity tree per sequence: FILE.rrd "
                                                               "or 'viewer' (needs flowavoid[rerun])"),
    mcap: Optional[Path] = typer.Option(None, "--mcap", help="MCAP log, Foxglove schemas, topics per sequence "
                                                             "(needs flowavoid[mcap])"),
) -> None:
    """Moving-object detection quality of the configured pipeline on sequences with masks."""
    from flowavoid.cli.common import build_overrides, make_pipeline
    from flowavoid.evaluation.bench import write_json
    from flowavoid.evaluation.detect import evaluate_detection
    from flowavoid.evaluation.flow_eval import parse_names

    overrides = build_overrides(flow=flow, detector=detector, max_width=max_width, sets=sets)
    cfg = make_pipeline(config, pipeline, overrides).config  # built once here: config errors before any data is read
    from flowavoid.logs import LogGroup, open_log

    with LogGroup([open_log(t) for t in (rerun, mcap) if t is not None]) as logs:
        result = evaluate_detection(path, format, config=cfg, every=every,
                                    sequences=parse_names(sequences, "--sequences"), max_frames=max_frames,
                                    progress=sys.stderr.isatty(),  # a bar on a terminal only
                                    log=logs if logs.logs else None, min_visible_motion_px=min_visible_motion)
    from flowavoid.detection.base import DETECTORS

    image_only = getattr(DETECTORS.get(cfg.detection.name), "needs", "dense") == "image"
    stages = cfg.detection.name if image_only else f"{cfg.flow.name} + {cfg.detection.name}"
    table = Table(title=f"detection: pipeline {cfg.name} ({stages}) on {path}")
    columns = {"sequence": "sequence", "J": "J", "J_all_frames": "J all", "F": "F", "precision": "P", "recall": "R",
               "fragmentation_median": "frag", "id_switches_per_100": "IDsw", "idf1": "IDF1", "fps": "fps"}
    for key, title in columns.items():
        table.add_column(title, justify="left" if key == "sequence" else "right", no_wrap=key == "sequence")
    for row in result["rows"]:
        name = row["sequence"] + (" (no object)" if row.get("no_object") else "")
        table.add_row(name, *(_fmt(row.get(c), 1 if c in ("fps", "id_switches_per_100") else 3) for c in list(columns)[1:]))
    s = result["summary"]
    table.add_row("[bold]all[/bold]", *(_fmt(s.get(c), 1 if c in ("fps", "id_switches_per_100") else 3)
                                        for c in list(columns)[1:]))
    console.print(table)
    if s.get("J_spread"):
        sp = s["J_spread"]
        console.print(f"J over {sp['count']} sequences: mean {_fmt(sp['mean'])}, std {_fmt(sp['std'])}, "
                      f"min {_fmt(sp['min'])}, max {_fmt(sp['max'])}")
    console.print("J: frames with an object; J all: every frame (empty ones score 1 when nothing is found); "
                  "P / R: box precision / recall, IoU >= 0.5, all frames; frag: median detections on one object; "
                  "IDsw: ID switches per object per 100 frames")
    if json is not None:
        console.print(f"wrote {write_json(json, result)}")


@eval_app.command("ttc")
def ttc_command(
    path: Path = typer.Argument(..., help="simulator export (flowavoid sim export SCENARIO --out DIR), or one sequence"),
    flow: Optional[str] = typer.Option(None, "--flow", help="flow backend (see `flowavoid backends`)"),
    detector: Optional[str] = typer.Option(None, "--detector", help="detector name"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML config file (sections mirror the pipeline stages)"),
    pipeline: Optional[str] = typer.Option(None, "--pipeline", help="built-in preset to start from: default or baseline"),
    max_width: Optional[int] = typer.Option(None, "--max-width", help="process frames at most this wide (0 = native)"),
    sets: Optional[list[str]] = typer.Option(None, "--set", help="any config field, e.g. --set tracking.params.min_hits=3 (repeatable)"),
    horizon: float = typer.Option(3.0, "--horizon", help="score objects whose true time to contact is below this, s"),
    iou: float = typer.Option(0.3, "--iou", help="least box IoU between an object and the track that estimates it"),
    sequences: Optional[str] = typer.Option(None, "--sequences", help="comma-separated sequences (default: all)"),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=2, help="stop each sequence after N frames"),
    json: Optional[Path] = typer.Option(None, "--json", help="write the results to this JSON file"),
) -> None:
    """Time-to-contact accuracy of the configured pipeline against a simulator export's exact truth."""
    from flowavoid.cli.common import build_overrides, make_pipeline
    from flowavoid.evaluation.bench import write_json
    from flowavoid.evaluation.flow_eval import parse_names
    from flowavoid.evaluation.ttc import evaluate_ttc

    overrides = build_overrides(flow=flow, detector=detector, max_width=max_width, sets=sets)
    cfg = make_pipeline(config, pipeline, overrides).config  # config errors before any data is read
    result = evaluate_ttc(path, config=cfg, max_frames=max_frames, horizon_s=horizon, iou_threshold=iou,
                          sequences=parse_names(sequences, "--sequences"), progress=sys.stderr.isatty())
    table = Table(title=f"time to contact: pipeline {cfg.name} on {path} (true TTC < {horizon:g} s, IoU >= {iou:g})")
    columns = ("sequence", "cases", "estimated", "coverage", "median |rel. error|", "median est./true", "from looming")
    for column in columns:
        table.add_column(column, justify="left" if column == "sequence" else "right")

    def cells(r: dict[str, Any]) -> list[str]:
        return [str(r["n_truth"]), str(r["n_estimated"]), _fmt(r["coverage"]), _fmt(r["median_rel_error"]),
                _fmt(r["median_ratio"]), str(r["n_from_looming"])]

    for row in result["rows"]:
        table.add_row(row["sequence"], *cells(row))
    s = result["summary"]
    table.add_row("[bold]all[/bold]", *cells(s))
    table.add_row("  moving", *cells(s["moving"]))
    table.add_row("  static", *cells(s["static"]))
    console.print(table)
    if json is not None:
        console.print(f"wrote {write_json(json, result)}")


def bench_command(
    source: Optional[str] = typer.Argument(None, help="video file or image folder (default: the demo scene, as H.264 video)"),
    size: str = typer.Option("640x480", "--size", help="frame size given to the pipelines, WIDTHxHEIGHT"),
    frames: int = typer.Option(120, "--frames", min=2, help="frames per pass"),
    pipelines: str = typer.Option("default,baseline", "--pipelines", help="comma-separated presets or TOML config files"),
    repeats: int = typer.Option(3, "--repeats", min=1, help="rounds; each pipeline processes the clip once per round"),
    threads: int = typer.Option(1, "--threads", min=1, max=256, help="OpenCV threads"),
    read_ahead: int = typer.Option(2, "--read-ahead", min=0, max=64,
                                   help="frames a background thread decodes ahead, as flowavoid run reads a recording (0: in line)"),
    json: Optional[Path] = typer.Option(None, "--json", help="write the results to this JSON file"),
) -> None:
    """Frames per second of whole pipelines, side by side (alternating rounds, one thread)."""
    from flowavoid.evaluation.bench import BENCH_STAGES, bench, parse_size, write_json

    wh = parse_size(size)
    result = bench(source, wh, frames, pipelines, repeats, threads=threads, progress=sys.stderr.isatty(),
                   read_ahead=read_ahead)
    table = Table(title=f"pipeline speed at {wh[0]}x{wh[1]} on {source or 'the demo clip (H.264)'}, "
                        f"{frames} frames x {repeats} rounds, {threads} thread(s)")
    table.add_column("pipeline")
    table.add_column("fps", justify="right")
    table.add_column("ms per frame p50", justify="right")
    table.add_column("ms per frame p99", justify="right")
    for row in result["rows"]:
        table.add_row(row["pipeline"], _fmt(row["fps"], 1), _fmt(row["ms_p50"], 2), _fmt(row["ms_p99"], 2))
    console.print(table)
    stages = Table(title="per stage, ms p50 / p99")
    stages.add_column("stage")
    for row in result["rows"]:
        stages.add_column(row["pipeline"], justify="right")
    for stage in BENCH_STAGES:
        stages.add_row(stage, *(f"{_fmt(row['stages'][stage]['ms_p50'], 2)} / {_fmt(row['stages'][stage]['ms_p99'], 2)}"
                                for row in result["rows"]))
    console.print(stages)
    ratio = result["ratio_default_vs_baseline"]
    if ratio is not None:
        console.print(f"default is {ratio:.2f}x the baseline's frame rate (same run, same machine)")
    if json is not None:
        console.print(f"wrote {write_json(json, result)}")
