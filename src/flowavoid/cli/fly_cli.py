"""``flowavoid fly``: the flight loop from the command line (registered by :mod:`flowavoid.cli.app`).

Dry run unless ``--arm``: the vehicle is connected, the pipeline, planner and supervisor run and
every command is logged, but no motor starts.
"""

from __future__ import annotations

import inspect
import math
import sys
from pathlib import Path
from typing import Any, Optional

import typer
from rich.console import Console
from rich.panel import Panel

from flowavoid.cli.common import parse_toml_value
from flowavoid.errors import ConfigError

__all__ = ["fly_command", "build_vehicle", "VEHICLE_CHOICES"]

VEHICLE_CHOICES = ("dryrun", "tello", "mavlink", "sim")
#: What a flight writes in its --record folder (an earlier flight's are kept unless --overwrite).
FLIGHT_FILES = ("raw.mp4", "events.jsonl", "commands.jsonl", "flight.json", "summary.json")
#: Demo frames generated for a dry run without --max-time (30 s at 30 steps per second).
DEMO_FRAMES = 900
DEMO_FPS = 30.0

console = Console()


def _parse_vehicle_sets(items: list[str] | None) -> dict[str, Any]:
    """``--vehicle-set key=value`` -> ``{key: value}``; values are TOML literals, else bare strings."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--vehicle-set {item!r}: expected KEY=VALUE, e.g. command_timeout_s=2.0")
        key, raw = (part.strip() for part in item.split("=", 1))
        out[key] = parse_toml_value(raw, option=f"--vehicle-set {key[:40]}")  # bounded size and nesting
    return out


def build_vehicle(name: str, *, arm: bool = False, source: str | None = None, host: str | None = None,
                  connection: str | None = None, scenario: str | None = None, demo_frames: int = DEMO_FRAMES,
                  options: dict[str, Any] | None = None) -> tuple[Any, list[str]]:
    """The vehicle the CLI flies, and notes to print.

    ``arm`` is passed only to vehicles that have an ``arm`` setting (the real ones); ``source``
    opens a frame source for the dry run (default ``"demo"``, ``demo_frames`` long) and the MAVLink
    vehicle.
    """
    from flowavoid.frames.base import open_source
    from flowavoid.vehicles.base import VEHICLES

    cls = VEHICLES.get(name)
    fields = cls.Settings.model_fields  # type: ignore[attr-defined]
    params: dict[str, Any] = dict(options or {})
    notes: list[str] = []
    if arm:
        if "arm" in fields:
            params["arm"] = True
        else:
            notes.append(f"vehicle {name!r} has no motors: --arm changes nothing")
    for key, value, option in (("host", host, "--host"), ("connection", connection, "--connection"),
                               ("scenario", scenario, "--scenario")):
        if value is None:
            continue
        if key not in fields:
            raise ConfigError(f"{option}: vehicle {name!r} has no {key!r} setting", key=key)
        params[key] = value
    kwargs: dict[str, Any] = {}
    takes_source = "source" in inspect.signature(cls.__init__).parameters
    if source is not None and not takes_source:
        raise ConfigError(f"--source: vehicle {name!r} brings its own camera; --source is for dryrun and mavlink",
                          key="source")
    if takes_source and (source is not None or cls.registry_name == "dryrun"):  # type: ignore[attr-defined]
        spec = source or "demo"
        if spec == "demo":
            kwargs["source"] = open_source("demo", frames=max(2, int(demo_frames)), fps=DEMO_FPS)
        else:
            kwargs["source"] = open_source(spec)
    return cls(params, **kwargs), notes


def _banner(name: str, armed: bool, real: bool) -> Panel:
    if not real and name not in ("dryrun", "dry-run", "none"):
        return Panel(f"[bold black on cyan] SIMULATION [/] a simulated drone ({name}) flies; no real motor exists.",
                     title="flowavoid fly", border_style="cyan")
    if armed:
        text = (f"[bold white on red] ARMED [/] the {name} WILL TAKE OFF and fly on its own.\n"
                "Emergency stop (lands now): Ctrl-C, Enter in this terminal, or the ground-station button.\n"
                "Keep line of sight, a clear area and your hand on the vehicle's own controls.")
        return Panel(text, title="flowavoid fly", border_style="red")
    text = ("[bold black on green] DRY RUN [/] motors will not start: commands are computed, supervised and logged only.\n"
            "Pass --arm to fly for real.")
    return Panel(text, title="flowavoid fly", border_style="green")


def fly_command(
    vehicle: str = typer.Argument("dryrun", help="dryrun (default: moves nothing), tello, mavlink or sim"),
    arm: bool = typer.Option(False, "--arm", help="allow the motors to start (real vehicles); without it nothing moves"),
    yes: bool = typer.Option(False, "--yes", help="with --arm: skip the typed confirmation"),
    config: Optional[Path] = typer.Option(None, "--config", help="TOML config file (its supervisor.params table sets the safety rules)"),
    pipeline: Optional[str] = typer.Option(None, "--pipeline", help="built-in preset to start from"),
    planner: Optional[str] = typer.Option(None, "--planner", help="planner name (threat, baseline)"),
    sets: Optional[list[str]] = typer.Option(None, "--set", help="any config field, e.g. --set supervisor.params.max_height_m=3 (repeatable)"),
    record: Optional[Path] = typer.Option(None, "--record", help="folder for raw.mp4, events.jsonl, commands.jsonl, summary.json"),
    source: Optional[str] = typer.Option(None, "--source", help="frames for dryrun (default 'demo') or mavlink: video, folder, camera index"),
    host: Optional[str] = typer.Option(None, "--host", help="Tello IP address (default 192.168.10.1)"),
    connection: Optional[str] = typer.Option(None, "--connection", help="MAVLink connection, e.g. udpin:0.0.0.0:14550"),
    scenario: Optional[str] = typer.Option(None, "--scenario", help="simulator scenario"),
    sensors: Optional[str] = typer.Option(None, "--sensors", help="simulator sensor profile: ideal (default) or tello"),
    vehicle_sets: Optional[list[str]] = typer.Option(None, "--vehicle-set", help="any vehicle setting KEY=VALUE (repeatable)"),
    port: int = typer.Option(8765, "--port", min=0, max=65535, help="ground-station port on 127.0.0.1 (0 = any free port)"),
    no_groundstation: bool = typer.Option(False, "--no-groundstation", help="do not start the ground-station web page"),
    max_time: Optional[float] = typer.Option(None, "--max-time", min=0.1, max=86_400.0, help="land after S seconds"),
    goal_bearing: Optional[float] = typer.Option(None, "--goal-bearing", help="head this many degrees right of the nose when clear"),
    goal: Optional[str] = typer.Option(None, "--goal", help="head for X,Y metres from take-off (x forward / north, y right / east); without a reported position (Tello, sim --sensors tello) by dead reckoning of the reported velocity"),
    rate: float = typer.Option(30.0, "--rate", min=1.0, max=200.0, help="control loop rate, Hz"),
    rerun: Optional[str] = typer.Option(None, "--rerun", help="Rerun log of the flight: FILE.rrd, or 'viewer' "
                                                               "(needs flowavoid[rerun])"),
    mcap: Optional[Path] = typer.Option(None, "--mcap", help="MCAP log of the flight, Foxglove schemas "
                                                             "(needs flowavoid[mcap])"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an earlier flight's files in the --record folder"),
) -> None:
    """Fly a vehicle with the pipeline under the safety supervisor (a dry run unless --arm)."""
    from flowavoid.avoidance.supervisor import SafetySupervisor
    from flowavoid.cli.common import build_overrides, make_pipeline
    if goal is not None and goal_bearing is not None:
        raise ConfigError("--goal and --goal-bearing: expected one of them, got both")
    if record is not None:
        from flowavoid.io.paths import check_output_dir

        check_output_dir(record, what="--record", inputs=[config, source], overwrite=overwrite, names=FLIGHT_FILES)
    heading = _heading(goal, goal_bearing)
    pipe = make_pipeline(config, pipeline, build_overrides(planner=planner, sets=sets))
    cfg = pipe.config
    if cfg.planner.name in ("threat", "default") and cfg.tracking.name == "none":
        console.print("[yellow]note:[/] the threat planner gets its threats from tracks, but tracking is 'none': "
                      "it will see no obstacle (choose a tracker, e.g. --set tracking.name=kalman)")
    supervisor = SafetySupervisor(cfg.supervisor.params)
    drone, notes = build_vehicle(vehicle, arm=arm, source=source, host=host, connection=connection,
                                 scenario=scenario,
                                 options={**_parse_vehicle_sets(vehicle_sets), **({"sensors": sensors} if sensors else {})},
                                 # the dry run takes one frame per step: enough frames for the whole flight
                                 demo_frames=DEMO_FRAMES if max_time is None else int(math.ceil(max_time * rate * 1.5)) + 30)
    armed = bool(getattr(drone.settings, "arm", False)) and bool(getattr(drone, "real", False))
    console.print(_banner(vehicle, armed, bool(getattr(drone, "real", False))))
    for note in notes:
        console.print(f"[yellow]note:[/] {note}")
    if armed and not yes:
        _confirm_arm()
    _run_flight(drone, pipe, supervisor, record=record, heading=heading, max_time=max_time, rate=rate,
                groundstation_port=None if no_groundstation else port, logs=(rerun, mcap))


def _run_flight(drone: Any, pipe: Any, supervisor: Any, *, record: Path | None, heading: Any, max_time: float | None,
                rate: float, groundstation_port: int | None, logs: tuple[Any, ...]) -> None:
    """Start the ground station and the logs, fly, and print the summary whichever way the flight ends."""
    from flowavoid.fly import FlightLoop, FlightOptions, watch_keyboard
    from flowavoid.logs import LogGroup, open_log

    groundstation = None
    loop: Any = None
    log_group = LogGroup([open_log(t) for t in logs if t is not None])
    try:
        if groundstation_port is not None:
            from flowavoid.groundstation import GroundStation

            groundstation = GroundStation(port=groundstation_port).start()
            console.print(f"ground station: [bold]{groundstation.url}[/bold]  (open it in a browser)")
        if sys.stdin.isatty():
            watch_keyboard(supervisor.estop)
            console.print("press Enter here (or Ctrl-C) for an emergency landing")
        options = FlightOptions(record_dir=record, groundstation=groundstation, max_time_s=max_time,
                                goal_bearing_deg=heading, control_rate_hz=rate,
                                # the logs get each processed frame with the command actually sent
                                on_step=lambda step: log_group.log(step.result, step.supervised.command))
        loop = FlightLoop(drone, pipe, supervisor, options)
        loop.run()
    finally:
        log_group.close()
        if groundstation is not None:
            groundstation.close()
        frames = getattr(drone, "source", None)
        if frames is not None and callable(getattr(frames, "close", None)):
            frames.close()
        if loop is not None:  # on every exit path (a second Ctrl-C, an error): what flew, before the error line
            _print_summary(loop.summary, record)


def _heading(goal: str | None, goal_bearing: float | None) -> Any:
    """``goal_bearing_deg`` for the flight: the --goal-bearing number, or a function toward --goal X,Y."""
    from flowavoid.fly import goal_bearing_toward

    if goal is None:
        return goal_bearing
    try:
        gx, gy = (float(v) for v in goal.split(","))
    except ValueError:
        raise ConfigError(f"--goal: expected X,Y in metres, e.g. 20,0, got {goal!r}", key="goal") from None
    return goal_bearing_toward((gx, gy))


def _confirm_arm() -> None:
    """The typed confirmation an armed flight needs (raises typer.Exit(1) when refused)."""
    if not sys.stdin.isatty():
        raise ConfigError("--arm without a terminal to confirm on: add --yes to confirm that the vehicle may fly")
    answer = typer.prompt("Type ARM to take off")
    if answer.strip() != "ARM":
        console.print("not confirmed: nothing was sent")
        raise typer.Exit(1)


def _print_summary(summary: Any, record: Path | None) -> None:
    console.print(f"flight ended: {summary.end_reason or 'interrupted'} ({summary.steps} steps, "
                  f"{summary.frames_processed} frames, {summary.duration_s:.1f} s)")
    if summary.commands:
        console.print("commands sent: " + ", ".join(f"{k} {v}" for k, v in sorted(summary.commands.items())))
    if summary.interventions:
        console.print("supervisor: " + ", ".join(f"{k} {v}" for k, v in sorted(summary.interventions.items())))
    outcome = {k: summary.vehicle_info[k] for k in ("collided", "collided_with", "goal_reached", "progress",
                                                     "min_clearance_m") if k in summary.vehicle_info}
    if outcome:
        console.print("vehicle: " + ", ".join(f"{k} {round(v, 3) if isinstance(v, float) else v}"
                                               for k, v in outcome.items()))
    if summary.estop:
        console.print(f"[red]emergency stop[/] from {summary.estop['source']}: {summary.estop['reason']}")
    for kind, path in summary.outputs.items():
        console.print(f"{kind:>9}: {path}")
    if record is not None and (record / "raw.mp4").exists():
        console.print(f"replay offline: flowavoid run {record / 'raw.mp4'}")
