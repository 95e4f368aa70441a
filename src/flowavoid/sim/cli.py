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
PRIVILEGED_PLANNERS = ("oracle", "straight", "hover")  # flowavoid.sim.pilots.PRIVILEGED_PILOTS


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
    append: bool = typer.Option(False, "--append", help="add these sequences to the export in --out (same camera; "
                                                        "a sequence already there needs --overwrite)"),
) -> None:
    """Write frames, exact .flo flow, occlusions, masks, depth and truth.jsonl for each seed."""
    from flowavoid.sim.export import export_dataset
    from flowavoid.sim.scenarios import parse_seeds

    seed_list = parse_seeds(seeds)
    _check_export_target(out, scenario, seed_list, overwrite=overwrite, append=append)
    console = _console()
    manifest = export_dataset(
        scenario, seed_list, out, frames=frames, pilot=pilot, speed_mps=speed, fps=fps, width=width,
        height=height, hfov_deg=hfov, sensors=_profiles(sensors)[0],
        on_sequence=lambda name, n: console.print(f"  {name}: {n} frames"))
    console.print(f"wrote {len(seed_list)} sequence(s); manifest: {manifest}")


def _check_export_target(out: Path, scenario: str, seeds: list[int], *, overwrite: bool, append: bool) -> None:
    """An earlier export in ``out`` is kept unless ``overwrite``; ``append`` adds to it, but
    replaces a sequence already there only with ``overwrite`` too."""
    from flowavoid.io.paths import check_output_dir
    from flowavoid.sim.export import existing_sequences, sequence_name
    from flowavoid.sim.scenarios import SCENARIOS

    check_output_dir(out, overwrite=overwrite or append, names=["manifest.json"])
    if append and not overwrite:
        name = SCENARIOS.resolve(scenario)
        clash = sorted({sequence_name(name, s) for s in seeds} & set(existing_sequences(out)))
        if clash:
            raise ConfigError(f"--append: {', '.join(clash)} already in {out / 'manifest.json'}; "
                              f"add --overwrite to replace them")


def _profiles(text: str) -> list[str]:
    """Sensor profiles from ``"tello"`` or ``"ideal,tello"``; unknown names fail listing the valid ones."""
    from flowavoid.sim.sensors import SENSOR_PROFILES

    names = [t.strip() for t in str(text).split(",") if t.strip()]
    bad = [n for n in names if n not in SENSOR_PROFILES]
    if not names or bad:
        raise ConfigError(f"--sensors: expected a comma list of {', '.join(SENSOR_PROFILES)}, got {text!r}",
                          key="sensors")
    return names


def _levels(text: str) -> list[int]:
    try:
        levels = [int(t) for t in str(text).split(",") if t.strip()]
    except ValueError:
        levels = []
    if not levels or any(v not in (1, 2, 3) for v in levels):
        raise ConfigError(f"--difficulty: expected a comma list of 1, 2, 3, got {text!r}", key="difficulty")
    return levels


def _outcome(r: Any) -> str:
    return {"goal": "[green]ok[/green]", "collision": "[red]collision[/red]", "landed": "[yellow]landed[/yellow]",
            "stalled": "[yellow]stalled[/yellow]", "unreachable": "[yellow]out of reach[/yellow]", "error": "[red]ERROR[/red]"}.get(r.ended_by, "[yellow]timeout[/yellow]")


def make_pipeline_factory(preset: str = "default", config: Path | None = None) -> Any:
    """``factory(planner_name) -> pipeline`` for :func:`~flowavoid.sim.batch.run_batch`.

    ``baseline`` is the study's pipeline (preset ``baseline``); ``default`` is ``preset`` as it
    is; any other name is ``preset`` with that avoidance planner; the names in
    :data:`PRIVILEGED_PLANNERS` fly from ground truth (:mod:`flowavoid.sim.pilots`).
    """

    from flowavoid.sim.executors import PipelineFactory

    return PipelineFactory(preset, None if config is None else str(config))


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
    sensors: str = typer.Option("ideal", "--sensors", help="sensor profiles, comma list: ideal, tello"),
    difficulty: str = typer.Option("2", "--difficulty", help="difficulty levels, comma list of 1 (easy), 2, 3 (hard)"),
    workers: int = typer.Option(1, "--workers", min=1, max=256, help="episodes in this many processes"),
    executor: str = typer.Option("process", "--executor", help="process (local workers) or ray"),
    ray_address: Optional[str] = typer.Option(None, "--ray", help="Ray cluster address (implies --executor ray)"),
    retries: int = typer.Option(1, "--retries", min=0, max=10, help="extra attempts for an episode whose run failed"),
    failure_videos: Optional[Path] = typer.Option(None, "--failure-videos",
                                                  help="write every failed episode as an annotated video here"),
) -> None:
    """Fly the full pipeline in closed loop; count collisions, clearance and progress per episode."""
    from flowavoid.sim.batch import run_batch

    planners = [planner] + (["baseline"] if baseline and planner != "baseline" else [])
    console = _console() if json_out is None or str(json_out) != "-" else None

    factory = make_pipeline_factory(preset, config)
    for name in planners:
        factory(name)  # a planner that cannot be built (no vision pipeline) fails before the progress bar starts
    from flowavoid.runner import ProgressBar
    from flowavoid.sim.closed_loop import benchmark_scenarios

    levels, profiles = _levels(difficulty), _profiles(sensors)
    n_scenarios = len(benchmark_scenarios()) if scenario == "all" else 1
    total = n_scenarios * len(levels) * len(profiles) * episodes * len(planners)
    with ProgressBar(console is not None, total, "sim run") as advance:  # a bar with an ETA on a terminal

        def show(r: Any) -> None:
            advance(1)
            if console is not None:
                console.print(f"  {r.scenario:<12} d{r.difficulty} seed {r.seed:<4} {r.planner:<10} {r.sensors:<6} "
                              f"{_outcome(r):<22} progress {r.progress:.2f} min clearance {r.min_clearance_m:.2f} m  "
                              f"{r.time_s:.1f} s")

        report = run_batch(scenario, episodes, seed, factory, planners=planners,
                           max_time_s=max_time, video_path=video, env_settings={"fps": fps}, on_episode=show,
                           difficulties=levels, sensors=profiles, workers=workers,
                           executor="ray" if ray_address else executor, ray_address=ray_address, retries=retries,
                           failure_video_dir=failure_videos)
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
                          _num(s["mean_progress"]), _num(s["mean_min_clearance_m"]))
        console.print(table)


def _num(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


@sim_app.command("bench")
def bench(
    protocol: str = typer.Option("quick", "--protocol", help="quick (development) or full (>= 300 episodes)"),
    sensors: str = typer.Option("tello", "--sensors", help="sensor profiles, comma list: ideal, tello"),
    planner: str = typer.Option("default", "--planner", help="planner of the default pipeline, or 'default'"),
    baseline: bool = typer.Option(True, "--baseline/--no-baseline", help="also fly the study's baseline on the same worlds"),
    also: str = typer.Option("", "--also", help="more presets (or planners) flown on the same worlds, comma list"),
    preset: str = typer.Option("default", "--pipeline", help="pipeline preset the planner plugs into"),
    config: Optional[Path] = typer.Option(None, "--config", help="pipeline TOML config instead of a preset"),
    trials: Optional[int] = typer.Option(None, "--trials", min=1, max=1000, help="seeds per scenario and level (overrides the protocol's)"),
    scenario: Optional[str] = typer.Option(None, "--scenario", help="only these scenarios (comma list)"),
    workers: int = typer.Option(1, "--workers", min=1, max=256, help="episodes in this many processes"),
    executor: str = typer.Option("process", "--executor", help="process (local workers) or ray"),
    ray_address: Optional[str] = typer.Option(None, "--ray", help="Ray cluster address (implies --executor ray)"),
    retries: int = typer.Option(1, "--retries", min=0, max=10, help="extra attempts for an episode whose run failed"),
    failure_videos: Optional[Path] = typer.Option(None, "--failure-videos",
                                                  help="write every failed episode as an annotated video here"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write the protocol, rows and tables as JSON"),
    stall_s: Optional[float] = typer.Option(None, "--stall-s", min=0.1, max=3600.0,
                                            help="end an episode as stalled (a failure) after S seconds without "
                                                 "0.5 m of progress: a change of the protocol (default: off)"),
    end_unreachable: bool = typer.Option(False, "--end-unreachable",
                                         help="end an episode once its goal is out of reach in the time left "
                                              "(a failure either way; a change of the protocol, default: off)"),
) -> None:
    """The closed-loop benchmark protocol on validation seeds: success against difficulty, both planners."""
    from flowavoid.sim.protocol import run_protocol

    console = _console()
    names = None if scenario is None else tuple(t.strip() for t in scenario.split(",") if t.strip())
    extra = [t.strip() for t in also.split(",") if t.strip()]
    # Each pipeline once, in the order asked for (an --also baseline is not flown twice).
    planners = list(dict.fromkeys([planner, *extra, *(["baseline"] if baseline else [])]))

    def show(r: Any) -> None:
        console.print(f"  {r.scenario:<12} d{r.difficulty} seed {r.seed:<4} {r.planner:<9} {r.sensors:<6} "
                      f"{_outcome(r):<22} progress {_num(r.progress)}  {_num(r.time_s, 1)} s")

    report = run_protocol(protocol, make_pipeline_factory(preset, config), planners=planners,
                          sensors=_profiles(sensors), trials=trials, scenarios=names, workers=workers,
                          executor="ray" if ray_address else executor, ray_address=ray_address, retries=retries,
                          failure_video_dir=failure_videos, on_episode=show, stall_s=stall_s,
                          end_unreachable=end_unreachable)
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(report, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    from rich.table import Table

    table = Table(title=f"closed-loop benchmark ({report['protocol']['name']}, validation seeds, "
                        f"{report['episodes']} episodes, {report['wall_s']:.0f} s)")
    for col in ("sensors", "planner", "level", "episodes", "success [95 % CI]", "collisions", "progress",
                "path optimality"):
        table.add_column(col)
    for row in report["summary"]["overall"] + report["summary"]["by_difficulty"]:
        ok = row["success"]
        table.add_row(row["sensors"], row["planner"], str(row.get("difficulty", "all")), str(row["episodes"]),
                      f"{ok['rate']:.0%} [{ok['wilson_low']:.0%}, {ok['wilson_high']:.0%}]",
                      str(row["collision"]["successes"]), _num(row["mean_progress"]),
                      _num(row["mean_path_optimality"]))
    console.print(table)
