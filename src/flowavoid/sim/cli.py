"""``flowavoid sim``: list scenarios, export datasets, fly closed-loop batches.

The main CLI mounts :data:`sim_app` as the ``sim`` sub-command.  Errors are raised as
:class:`~flowavoid.errors.FlowavoidError` (the main CLI prints them on one line, exit code 2).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Optional

import typer

from flowavoid.errors import ConfigError

__all__ = ["sim_app", "make_pipeline_factory", "PRIVILEGED_PLANNERS"]

sim_app = typer.Typer(
    name="sim",
    help="Simulated flights with exact ground truth: scenarios, dataset export, closed-loop collision statistics.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

#: Planner names that fly from the simulator's ground truth instead of the vision pipeline
#: (references: what perfect perception achieves, or what flying blind costs).
PRIVILEGED_PLANNERS = ("oracle", "straight", "hover")


def _console() -> Any:
    from rich.console import Console

    return Console()


@sim_app.command("list")
def list_scenarios(
    as_json: bool = typer.Option(False, "--json", help="print JSON instead of a table"),
) -> None:
    """Show the scenarios: name, category, what is in them and their settings."""
    from flowavoid.settings import describe_settings
    from flowavoid.sim.scenarios import SCENARIOS

    rows = []
    for name, cls in SCENARIOS.items():
        settings = {n: d for n, _t, d, _desc in describe_settings(cls.Settings)}
        rows.append({"name": name, "category": cls.category, "summary": cls.summary, "settings": settings})
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    from rich.table import Table

    table = Table(title="simulator scenarios (flowavoid sim run --scenario NAME)")
    table.add_column("name", style="bold")
    table.add_column("category")
    table.add_column("what")
    table.add_column("settings")
    for row in rows:
        table.add_row(row["name"], row["category"], row["summary"],
                      ", ".join(f"{k}={v}" for k, v in row["settings"].items()))
    _console().print(table)


@sim_app.command("export")
def export(
    scenario: str = typer.Argument(..., help="scenario name (flowavoid sim list)"),
    out: Path = typer.Option(..., "--out", help="output folder (one sub-folder per sequence + manifest.json)"),
    seeds: str = typer.Option("0", "--seeds", help="seeds: N, A-B or a comma list"),
    frames: int = typer.Option(60, "--frames", min=2, max=100_000, help="frames per sequence"),
    pilot: str = typer.Option("oracle", "--pilot", help="scripted flight: oracle, straight, weave, hover"),
    speed: float = typer.Option(1.2, "--speed", min=0.0, max=20.0, help="pilot cruise speed, m/s"),
    fps: float = typer.Option(15.0, "--fps", min=1.0, max=240.0, help="frames per second"),
    width: int = typer.Option(320, "--width", min=16, max=4096, help="image width"),
    height: int = typer.Option(240, "--height", min=16, max=4096, help="image height"),
    hfov: float = typer.Option(82.6, "--hfov", help="horizontal field of view, degrees"),
    sensors: str = typer.Option("ideal", "--sensors", help="sensor profile the frames go through: ideal, tello"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an earlier export in --out"),
) -> None:
    """Write frames, exact .flo flow, occlusions, masks, depth and truth.jsonl for each seed."""
    from flowavoid.io.paths import check_output_dir
    from flowavoid.sim.export import export_dataset
    from flowavoid.sim.scenarios import parse_seeds

    seed_list = parse_seeds(seeds)
    check_output_dir(out, overwrite=overwrite, names=["manifest.json"])  # an earlier export is kept
    console = _console()
    manifest = export_dataset(
        scenario, seed_list, out, frames=frames, pilot=pilot, speed_mps=speed, fps=fps, width=width,
        height=height, hfov_deg=hfov,
        on_sequence=lambda name, n: console.print(f"  {name}: {n} frames"))
    console.print(f"wrote {len(seed_list)} sequence(s); manifest: {manifest}")


def make_pipeline_factory(preset: str = "default", config: Path | None = None) -> Any:
    """``factory(planner_name) -> pipeline`` for :func:`~flowavoid.sim.batch.run_batch`.

    ``baseline`` is the study's pipeline (preset ``baseline``); ``default`` is ``preset`` as it
    is; any other name is ``preset`` with that avoidance planner; the names in
    :data:`PRIVILEGED_PLANNERS` fly from ground truth (:mod:`flowavoid.sim.pilots`).
    """

    def factory(planner: str) -> Any:
        if planner in PRIVILEGED_PLANNERS:
            from flowavoid.sim.pilots import make_pilot

            return make_pilot(planner)
        try:
            from flowavoid.pipeline import Pipeline
        except ModuleNotFoundError as exc:
            if exc.name not in ("flowavoid.pipeline", "flowavoid.config"):
                raise
            raise ConfigError(f"planner {planner!r} needs the vision pipeline (flowavoid.pipeline), which is not "
                              f"part of this installation; use one of {', '.join(PRIVILEGED_PLANNERS)}") from None
        if planner == "baseline":
            return Pipeline.from_preset("baseline")
        overrides = None if planner == "default" else {"planner": {"name": planner}}
        if config is not None:
            return Pipeline.from_file(str(config), overrides=overrides)
        return Pipeline.from_preset(preset, overrides=overrides)

    return factory


@sim_app.command("run")
def run(
    scenario: str = typer.Option("all", "--scenario", help="scenario name, or 'all' (the benchmark scenarios)"),
    episodes: int = typer.Option(5, "--episodes", min=1, max=100_000, help="episodes (seeds) per scenario"),
    seed: int = typer.Option(0, "--seed", help="first seed"),
    planner: str = typer.Option("default", "--planner",
                                help="avoidance planner of the default pipeline, 'default', or a privileged "
                                     "reference: oracle, straight, hover"),
    baseline: bool = typer.Option(True, "--baseline/--no-baseline", help="also fly the study's baseline pipeline"),
    preset: str = typer.Option("default", "--pipeline", help="pipeline preset the planner plugs into"),
    config: Optional[Path] = typer.Option(None, "--config", help="pipeline TOML config instead of a preset"),
    max_time: float = typer.Option(40.0, "--max-time", min=0.1, max=86_400.0, help="time limit per episode, simulated seconds"),
    fps: float = typer.Option(15.0, "--fps", min=1.0, max=240.0, help="simulated camera frame rate"),
    video: Optional[Path] = typer.Option(None, "--video", help="record the first planner's episodes (.mp4)"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write rows and summary as JSON ('-' = stdout)"),
) -> None:
    """Fly the full pipeline in closed loop; count collisions, clearance and progress per episode."""
    from flowavoid.sim.batch import run_batch

    planners = [planner] + (["baseline"] if baseline and planner != "baseline" else [])
    console = _console() if json_out is None or str(json_out) != "-" else None

    def show(r: Any) -> None:
        if console is not None:
            mark = "[green]ok[/green]" if r.success else ("[red]collision[/red]" if r.collided else "[yellow]timeout[/yellow]")
            console.print(f"  {r.scenario:<12} seed {r.seed:<3} {r.planner:<10} {mark:<22} progress {r.progress:.2f} "
                          f"min clearance {r.min_clearance_m:.2f} m  {r.time_s:.1f} s")

    report = run_batch(scenario, episodes, seed, make_pipeline_factory(preset, config), planners=planners,
                       max_time_s=max_time, video_path=video, env_settings={"fps": fps}, on_episode=show)
    text = json.dumps(report, indent=2, allow_nan=False)
    if json_out is not None:
        if str(json_out) == "-":
            sys.stdout.write(text + "\n")
        else:
            from flowavoid.io.paths import atomic_write_text

            atomic_write_text(json_out, text + "\n")  # whole or not at all, never through a symlink
    if console is not None:
        from rich.table import Table

        table = Table(title="closed-loop summary")
        for col in ("planner", "episodes", "success", "collisions", "progress", "min clearance (m)"):
            table.add_column(col)
        for name, s in report["summary"].items():
            table.add_row(name, str(s["episodes"]), f"{s['success_rate']:.0%}", f"{s['collision_rate']:.0%}",
                          f"{s['mean_progress']:.2f}", f"{s['mean_min_clearance_m']:.2f}")
        console.print(table)
