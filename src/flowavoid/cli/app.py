"""The typer application behind ``flowavoid`` (see :func:`flowavoid.cli.main`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer
from rich.console import Console
from rich.table import Table

from flowavoid.cli.common import build_overrides, check_finite, make_pipeline, terminate_as_exit
from flowavoid.errors import ConfigError

app = typer.Typer(
    name="flowavoid",
    help="Unsupervised sense-and-avoid for small drones from optical flow. "
         "Add --debug anywhere for a traceback on errors.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # click's plain help: flags read as flags (typer's rich panels print "--quiet <bool>")
    rich_markup_mode=None,
)

console = Console()


_FLOW = typer.Option(None, "--flow", help="flow backend (see `flowavoid backends`)")
_DETECTOR = typer.Option(None, "--detector", help="detector name")
_EGO = typer.Option(None, "--egomotion", help="ego-motion estimator name")
_TRACKER = typer.Option(None, "--tracker", help="tracker name")
_PLANNER = typer.Option(None, "--planner", help="planner name")
_CONFIG = typer.Option(None, "--config", help="TOML config file (sections mirror the pipeline stages)")
_PIPELINE = typer.Option(None, "--pipeline", help="built-in preset to start from: default, baseline or hover")
_MAXW = typer.Option(None, "--max-width", help="process frames at most this wide (0 = native)")
_SET = typer.Option(None, "--set", help="any config field, e.g. --set flow.params.finest_scale=1 (repeatable)")
_VIEW = typer.Option("frame", "--view", help="background of the annotated video: frame, hsv or color")
#: The files ``flowavoid demo`` writes in its folder (an earlier demo's are kept unless --overwrite).
DEMO_OUTPUTS = ("annotated.mp4", "events.jsonl", "summary.json", "raw.mp4", "commands.jsonl", "flight.json",
                "plot.png", "snapshot.png")
_OVERWRITE = typer.Option(False, "--overwrite", help="replace output files that already exist (never symlinks or devices)")

__all__ = ["app", "build_overrides", "make_pipeline"]


_RERUN = typer.Option(None, "--rerun", help="Rerun log: FILE.rrd, or 'viewer' to spawn / connect a viewer "
                                             "(needs flowavoid[rerun])")
_MCAP = typer.Option(None, "--mcap", help="MCAP log with Foxglove schemas (needs flowavoid[mcap])")


@app.command()
def run(
    source: str = typer.Argument(..., help="video file, image folder, camera index, 'demo' or 'sim:SCENARIO'"),
    flow: Optional[str] = _FLOW,
    detector: Optional[str] = _DETECTOR,
    egomotion: Optional[str] = _EGO,
    tracker: Optional[str] = _TRACKER,
    planner: Optional[str] = _PLANNER,
    config: Optional[Path] = _CONFIG,
    pipeline: Optional[str] = _PIPELINE,
    max_width: Optional[int] = _MAXW,
    sets: Optional[list[str]] = _SET,
    out: Optional[Path] = typer.Option(None, "--out", help="annotated video to write (.mp4 H.264, or .avi MJPG)"),
    events: Optional[Path] = typer.Option(None, "--events", help="events file (JSON Lines, one line per frame)"),
    summary: Optional[Path] = typer.Option(None, "--summary", help="summary JSON file"),
    plot: Optional[Path] = typer.Option(None, "--plot", help="PNG plot of per-frame quantities"),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, help="stop after N frames"),
    view: str = _VIEW,
    out_width: Optional[int] = typer.Option(None, "--out-width", min=64, max=7680,
                                            help="width of the annotated video (default: the source's own size)"),
    rerun: Optional[str] = _RERUN,
    mcap: Optional[Path] = _MCAP,
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
    overwrite: bool = _OVERWRITE,
) -> None:
    """Run the pipeline on any source and write an annotated video, events and a summary.

    Without --out / --events / --summary / --plot, all go to flowavoid-out/<source name>/.
    """
    from flowavoid.frames.base import open_source
    from flowavoid.io.paths import check_outputs
    from flowavoid.runner import RunOutputs, run_pipeline

    _check_view(view)
    if out is None and events is None and summary is None and plot is None:
        folder = default_run_folder(source)
        out, events, summary = folder / "annotated.mp4", folder / "events.jsonl", folder / "summary.json"
        console.print(f"writing to [bold]{folder}[/bold]/ (choose with --out, --events, --summary)")
    check_outputs({"--out": out, "--events": events, "--summary": summary, "--plot": plot, "--mcap": mcap,
                   "--rerun": None if rerun in (None, "viewer") else Path(rerun)},
                  inputs=[source, config], overwrite=overwrite)
    pipe = make_pipeline(config, pipeline, build_overrides(flow=flow, detector=detector, egomotion=egomotion,
                                                           tracker=tracker, planner=planner, max_width=max_width,
                                                           sets=sets))
    for path in (out, events, summary, plot):
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
    outputs = RunOutputs(video=out, events=events, summary=summary, plot=plot, view=view, out_width=out_width)
    with terminate_as_exit(), open_source(source) as src, open_logs(rerun, mcap) as logs:
        result = run_pipeline(src, pipe, outputs, max_frames=max_frames, progress=not quiet, on_result=logs.log)
    _print_run(result)


def open_logs(rerun: str | None, mcap: Path | None):  # type: ignore[no-untyped-def]
    """The --rerun / --mcap logs as one context manager whose ``log(result)`` writes to each."""
    from flowavoid.logs import LogGroup, open_log

    return LogGroup([open_log(t) for t in (rerun, mcap) if t is not None])


def default_run_folder(source: str) -> Path:
    """``flowavoid-out/<source name>``: the file or folder's name, ``camera0``, ``sim-park``..."""
    import re

    text = str(source).rstrip("/\\")
    name = Path(text).stem if Path(text).suffix else Path(text).name
    if text.isdigit():
        name = f"camera{text}"
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-.") or "run"
    return Path("flowavoid-out") / name[:80]


@app.command()
def demo(
    out: Path = typer.Option(Path("flowavoid-out"), "--out", help="output folder"),
    seconds: float = typer.Option(12.0, "--seconds", min=1.0, help="simulated flight time"),
    scenario: str = typer.Option("park", "--scenario", help="simulator scenario (flowavoid sim list)"),
    seed: int = typer.Option(0, "--seed", min=0, help="scenario seed"),
    pipeline: str = typer.Option("default", "--pipeline", help="preset: default, baseline or hover"),
    view: str = _VIEW,
    out_width: Optional[int] = typer.Option(None, "--out-width", min=64, max=7680,
                                            help="width of annotated.mp4 (default: the camera's own size)"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
    overwrite: bool = _OVERWRITE,
) -> None:
    """Fly the pipeline in a simulated park (generated in code: no download, no data folder)."""
    from flowavoid.demo import run_demo
    from flowavoid.io.paths import check_output_dir

    _check_view(view)
    seconds = check_finite(seconds, "--seconds")
    check_output_dir(out, overwrite=overwrite, names=DEMO_OUTPUTS)
    result = run_demo(out, max_time_s=seconds, scenario=scenario, seed=seed, pipeline=pipeline, view=view,
                      progress=not quiet, out_width=out_width)
    info = result.get("vehicle_info", {})
    console.print(f"[bold]{result['pipeline']}[/bold] flew {scenario} (seed {seed}) for "
                  f"{info.get('time_s', 0.0):.1f} s: progress {info.get('progress', 0.0):.0%}, "
                  f"min clearance {info.get('min_clearance_m', float('nan')):.2f} m, "
                  f"{'COLLISION' if info.get('collided') else 'no collision'}; {result['frames']} frames, "
                  f"{result['detections']} detections")
    fps = result.get("pipeline_fps_p50")
    if fps:
        console.print(f"pipeline speed: {fps:.1f} fps (median, this machine)")
    for kind, path in sorted(result["outputs"].items()):
        console.print(f"{kind:>9}: {path}")


@app.command()
def compare(
    source: str = typer.Argument(..., help="video file, image folder, camera index or 'demo'"),
    flows: str = typer.Option("farneback,dense_lk,rlof,dis_fast", "--flows", help="comma-separated dense backends"),
    out: Path = typer.Option(Path("compare.mp4"), "--out", help="side-by-side video to write"),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, help="stop after N frames"),
    max_width: int = typer.Option(320, "--max-width", help="process frames at most this wide (0 = native)"),
    colors: str = typer.Option("hsv", "--colors", help="flow colouring: hsv (the study's) or middlebury"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
    overwrite: bool = _OVERWRITE,
) -> None:
    """Render several dense backends side by side with titles in one video."""
    from flowavoid.compare import compare_backends
    from flowavoid.io.paths import check_outputs

    check_outputs({"--out": out}, inputs=[source], overwrite=overwrite)
    names = [n.strip() for n in flows.split(",") if n.strip()]
    with terminate_as_exit():  # SIGTERM closes the video like Ctrl-C does, so it stays playable
        result = compare_backends(source, names, out, max_frames=max_frames, max_width=max_width or None,
                                  colors=colors, progress=not quiet)
    console.print(f"wrote [bold]{out}[/bold]: {result['frames']} frames, backends {', '.join(result['backends'])}")
    table = Table("backend", "median ms per frame")
    for name, ms in result["ms_p50"].items():
        table.add_row(name, f"{ms:.1f}")
    console.print(table)


@app.command()
def backends(
    role: str = typer.Argument("flow", help="flow, detection, egomotion, tracking, planner, vehicle, source or all"),
) -> None:
    """List every registered backend with its settings and defaults."""
    from flowavoid.settings import describe_settings, search_space

    by_role = registries()
    roles = list(by_role) if role == "all" else [role]
    for r in roles:
        if r not in by_role:
            raise ConfigError(f"unknown role {r!r}; expected one of: {', '.join(by_role)}, all")
        registry = by_role[r]
        table = Table(title=f"{r} ({registry.role})", show_lines=True)
        table.add_column("name", style="bold")
        table.add_column("what")
        table.add_column("settings (default)")
        for name, cls in registry.items():
            rows = describe_settings(cls.Settings)  # type: ignore[attr-defined]
            space = search_space(cls.Settings)  # type: ignore[attr-defined]
            settings = "\n".join(setting_text(n, d) + (f" (tuned over {space[n].describe()})" if n in space else "")
                                  for n, _, d, _ in rows) or "-"
            what = plain_text(getattr(cls, "summary", "") or (cls.__doc__ or "").strip().split("\n")[0])
            kind = getattr(cls, "kind", None)
            if r == "flow":
                what = f"[{kind}{', reference only' if getattr(cls, 'reference_only', False) else ''}] {what}"
            table.add_row(name, what, settings)
        console.print(table)


def _short_float(value: float) -> str:
    text = f"{value:.4g}"
    return text + ".0" if text.lstrip("-").isdigit() else text


def setting_text(name: str, default: Any) -> str:
    """One setting as ``backends`` shows it: ``name = 0.05``, ``path (required)``, ``flag: on``."""
    from pydantic_core import PydanticUndefined

    if default is PydanticUndefined:
        return f"{name} (required)"
    if isinstance(default, bool):
        return f"{name}: {'on' if default else 'off'}"
    if isinstance(default, float):
        return f"{name} = {_short_float(default)}"
    if isinstance(default, tuple) and default and all(isinstance(v, float) for v in default):
        return f"{name} = ({', '.join(_short_float(v) for v in default)})"
    if isinstance(default, str):
        return f"{name} = '{default}'"
    return f"{name} = {default}"


def plain_text(text: str) -> str:
    """Docstring text without Sphinx roles and literals (``:func:`x``` and ````x```` read as ``x``)."""
    import re

    text = re.sub(r":[a-z]+:`~?([^`<]*?)(?:\s*<[^>]*>)?`", lambda m: m.group(1).split(".")[-1] if "." in m.group(1)
                  and " " not in m.group(1) else m.group(1), text)
    return text.replace("``", "")


def _mount() -> None:
    """Sub-commands that live with their stage (imported here; each imports its heavy parts lazily)."""
    from flowavoid.evaluation.cli import bench_command, eval_app

    app.add_typer(eval_app, name="eval", help="Score flow backends and whole pipelines on benchmark data.")
    app.command("bench", help="Frames per second and per-stage milliseconds, default vs baseline.")(bench_command)
    from flowavoid.sim.cli import sim_app

    app.add_typer(sim_app, name="sim", help="Simulated flights with exact ground truth: list, export, run.")
    from flowavoid.cli.fly_cli import fly_command

    app.command("fly", help="Fly: dry-run (default), the simulator, a DJI Tello or a MAVLink autopilot.")(fly_command)


def registries() -> dict[str, Any]:
    from flowavoid.avoidance.base import PLANNERS
    from flowavoid.detection.base import DETECTORS
    from flowavoid.egomotion.base import EGOMOTION
    from flowavoid.flow.base import FLOW_BACKENDS
    from flowavoid.frames.base import SOURCES
    from flowavoid.tracking.base import TRACKERS
    from flowavoid.vehicles.base import VEHICLES

    return {"flow": FLOW_BACKENDS, "detection": DETECTORS, "egomotion": EGOMOTION, "tracking": TRACKERS,
            "planner": PLANNERS, "vehicle": VEHICLES, "source": SOURCES}


def _check_view(view: str) -> None:
    if view not in ("frame", "hsv", "color"):
        raise ConfigError(f"--view: expected frame, hsv or color, got {view!r}")


def _print_run(summary: dict[str, Any]) -> None:
    console.print(f"[bold]{summary['pipeline']}[/bold] on {summary['source']}: "
                  f"{summary['frames_processed']} frame pairs, {summary['detections']} detections, "
                  f"{summary['frames_skipped']} skipped frames")
    fps = summary.get("pipeline_fps_p50")
    if fps:
        console.print(f"pipeline speed: {fps:.1f} fps (median, this machine)")
    if summary["commands"]:
        console.print("commands: " + ", ".join(f"{k} {v}" for k, v in sorted(summary["commands"].items())))
    for kind, path in summary["outputs"].items():
        console.print(f"{kind:>8}: {path}")


_mount()
