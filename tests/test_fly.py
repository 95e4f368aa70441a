"""The flight loop: dry-run and Tello-emulator flights, video cuts, e-stop, keep-alive, recording."""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest

from flight_helpers import SpyDryRun, SpyTello, make_pipeline
from flowavoid.avoidance.supervisor import EmergencyStop, SafetySupervisor
from flowavoid.errors import ConfigError, VehicleTimeoutError
from flowavoid.fly import FlightStep, fly, watch_keyboard
from flowavoid.frames.base import SOURCES, open_source
from flowavoid.io.events import read_events
from flowavoid.types import Command, CommandLabel
from flowavoid.vehicles.dryrun import DryRunVehicle

SAFE = (CommandLabel.HOVER, CommandLabel.LAND, CommandLabel.STOP)
#: Slack for the independent spy's measurement, taken microseconds after the loop's own.
SPY_SLACK_S = 0.02


def demo(frames: int = 20, **kw):
    return SOURCES.create("demo", frames=frames, width=160, height=120, **kw)


def test_dry_run_flight_records_and_lands_when_the_source_ends(tmp_path):
    vehicle = SpyDryRun(source=demo(20), takeoff_height_m=0.2, land_speed_mps=3.0)
    summary = fly(vehicle, make_pipeline(), SafetySupervisor(), record_dir=tmp_path / "f1", control_rate_hz=None,
                  handle_signals=False, max_time_s=30)
    assert vehicle.is_closed
    assert summary.end_reason.startswith("vehicle terminated after LAND")
    assert summary.frames_processed == 19  # 20 frames make 19 pairs
    assert summary.motion_commands_on_stale_video == 0
    labels = [c.label for c in vehicle.commands]
    assert labels[0] is CommandLabel.HOVER  # waiting for the second frame
    assert any(c.is_motion for c in vehicle.commands)
    first_land = labels.index(CommandLabel.LAND)
    assert all(label is CommandLabel.LAND for label in labels[first_land:])
    # recording: raw video at the source size, replayable, one event per step, one line per command
    raw = tmp_path / "f1" / "raw.mp4"
    with open_source(str(raw)) as src:
        frames = list(src)
    assert len(frames) == 20 and frames[0].image.shape == (120, 160, 3)
    events = read_events(tmp_path / "f1" / "events.jsonl")
    assert len(events) == summary.steps
    processed = [e for e in events if "detections" in e]
    assert len(processed) == 19
    for e in events:
        assert {"supervisor", "telemetry", "sent", "frame_age_s", "step"} <= set(e)
        assert e["supervisor"]["state"] in ("NOMINAL", "LIMITED", "HOVER", "LANDING", "ESTOP")
    assert events[0]["supervisor"]["rule"] == "waiting"
    commands = read_events(tmp_path / "f1" / "commands.jsonl")
    assert [c["sent"]["label"] for c in commands] == [label.value for label in labels]
    saved = json.loads((tmp_path / "f1" / "summary.json").read_text())
    assert saved["steps"] == summary.steps and saved["commands"] == summary.commands
    meta = json.loads((tmp_path / "f1" / "flight.json").read_text())
    assert meta["vehicle"] == "dryrun" and meta["armed"] is False and meta["pipeline"]["planner"]["name"] == "threat"


def test_dry_run_video_cut_hovers_then_lands_never_moving_on_stale_video():
    sup = SafetySupervisor(max_frame_age_s=0.5, land_after_stale_s=0.4)
    vehicle = SpyDryRun(source=demo(15), takeoff_height_m=0.2, land_speed_mps=3.0)
    steps: list[FlightStep] = []
    summary = fly(vehicle, make_pipeline(tracking={"name": "none"}), sup, land_on_truncated=False,
                  control_rate_hz=100.0, handle_signals=False, max_time_s=20, on_step=steps.append)
    labels = [c.label for c in vehicle.commands]
    assert any(c.is_motion for c in vehicle.commands), "the flight must move before the cut for the test to mean anything"
    delays = vehicle.spy_motion_delays()
    assert max(delays) <= 0.5 + SPY_SLACK_S
    assert summary.motion_commands_on_stale_video == 0
    # after the cut: held command while fresh, then hover, then land
    rules = [s.supervised.rules for s in steps]
    assert ("stale_video",) in rules
    hover_at = next(i for i, s in enumerate(steps) if s.supervised.command.label is CommandLabel.HOVER
                    and "stale_video" in s.supervised.rules)
    land_at = labels.index(CommandLabel.LAND)
    assert hover_at < land_at
    assert steps[land_at].frame_age_s >= 0.5 + 0.4 - 1e-6
    assert all(label in SAFE for label in labels[hover_at:])
    assert summary.end_reason.startswith("vehicle terminated after LAND")


def test_tello_emulator_video_cut_no_motion_after_half_a_second():
    from flowavoid.vehicles.tello_emulator import TelloEmulator

    with TelloEmulator(seed=0) as emu:
        vehicle = SpyTello(host="127.0.0.1", command_port=emu.command_port, local_host="127.0.0.1", state_port=0,
                           video_port=0, command_timeout_s=0.25, motion_timeout_s=0.5, retries=1,
                           video_timeout_s=4.0, arm=True)
        cut: dict[str, float] = {}

        def on_step(step: FlightStep) -> None:
            if "t" not in cut and step.t_s > 1.0:
                emu.stop_video()
                cut["t"] = step.t_s
                cut["mono"] = time.monotonic()

        sup = SafetySupervisor(max_frame_age_s=0.5, land_after_stale_s=0.5)
        summary = fly(vehicle, make_pipeline(tracking={"name": "none"}), sup, control_rate_hz=60.0,
                      handle_signals=False, max_time_s=10, on_step=on_step)
        commands = emu.commands
        received = list(emu.received)
    assert "takeoff" in commands and "land" in commands
    assert summary.motion_commands_on_stale_video == 0
    assert max(vehicle.spy_motion_delays()) <= 0.5 + SPY_SLACK_S
    moving = [r for r in received if r.text.startswith("rc ") and r.text != "rc 0 0 0 0"]
    assert moving, "the Tello must have been flying forward before the cut"
    # seen from the drone: no non-zero stick later than 0.5 s after the cut (+ transit slack)
    # (the frames still in flight at the cut arrive a little later; the spy above is the exact check)
    assert all(r.received_s <= cut["mono"] + 0.5 + 0.25 for r in moving)
    land_time = next(r.received_s for r in received if r.text == "land")
    assert land_time >= cut["mono"] + 0.5  # hovered first
    assert summary.end_reason.startswith("vehicle terminated after LAND")


def test_estop_makes_the_next_command_land():
    estop = EmergencyStop()
    vehicle = DryRunVehicle(source=demo(200), takeoff_height_m=0.1, land_speed_mps=3.0)
    seen: list[FlightStep] = []

    def on_step(step: FlightStep) -> None:
        seen.append(step)
        if step.index == 5:
            estop.trigger("test", "pressed")

    summary = fly(vehicle, make_pipeline(), SafetySupervisor(), estop=estop, control_rate_hz=None,
                  handle_signals=False, on_step=on_step)
    labels = [c.label for c in vehicle.commands]
    assert labels[6] is CommandLabel.LAND
    assert all(label is CommandLabel.LAND for label in labels[6:])
    assert seen[6].supervised.state.value == "ESTOP"
    assert summary.estop == {"triggered": True, "source": "test", "reason": "pressed"}
    assert len(labels) < 30


def test_estop_stop_reaches_an_armed_tello_as_emergency():
    from flowavoid.vehicles.tello_emulator import TelloEmulator

    estop = EmergencyStop()
    with TelloEmulator(seed=1) as emu:
        vehicle = SpyTello(host="127.0.0.1", command_port=emu.command_port, local_host="127.0.0.1", state_port=0,
                           video_port=0, command_timeout_s=0.25, motion_timeout_s=0.5, retries=1,
                           video_timeout_s=4.0, arm=True)

        def on_step(step: FlightStep) -> None:
            if step.index == 3:
                estop.trigger("test")

        fly(vehicle, make_pipeline(), SafetySupervisor(estop_action="stop"), estop=estop, control_rate_hz=60.0,
            handle_signals=False, max_time_s=10, on_step=on_step)
        commands = emu.commands
    assert "emergency" in commands and "land" not in commands


def test_sigint_during_the_flight_is_an_estop_not_a_crash():
    before = signal.getsignal(signal.SIGINT)
    vehicle = DryRunVehicle(source=demo(200), takeoff_height_m=0.1, land_speed_mps=3.0)

    def on_step(step: FlightStep) -> None:
        if step.index == 4:
            os.kill(os.getpid(), signal.SIGINT)

    summary = fly(vehicle, make_pipeline(), SafetySupervisor(), control_rate_hz=200.0, on_step=on_step)
    assert summary.estop is not None and summary.estop["source"] == "signal"
    assert vehicle.commands[-1].label is CommandLabel.LAND
    assert signal.getsignal(signal.SIGINT) is before


def test_max_time_lands_on_an_injected_clock():
    ticks = iter(np.arange(0.0, 1e6, 0.05))
    vehicle = DryRunVehicle(source=demo(500), takeoff_height_m=0.1, land_speed_mps=3.0)
    summary = fly(vehicle, make_pipeline(), SafetySupervisor(), max_time_s=2.0,
                  control_rate_hz=None, handle_signals=False, clock=lambda: float(next(ticks)))
    labels = [c.label for c in vehicle.commands]
    assert CommandLabel.LAND in labels
    first_land = labels.index(CommandLabel.LAND)
    assert "flight time limit" in vehicle.commands[first_land].reason
    assert 2.0 <= summary.duration_s < 4.0


class _KeepaliveVehicle(DryRunVehicle):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.keepalives = 0

    def needs_keepalive(self, now=None):
        return len(self.commands) % 4 == 0

    def keepalive(self):
        self.keepalives += 1


def test_the_loop_calls_keepalive_when_the_vehicle_needs_it():
    vehicle = _KeepaliveVehicle(source=demo(12), takeoff_height_m=0.1, land_speed_mps=3.0)
    summary = fly(vehicle, make_pipeline(), SafetySupervisor(), control_rate_hz=None, handle_signals=False)
    assert vehicle.keepalives == summary.keepalives == len(vehicle.commands) // 4
    assert vehicle.keepalives >= 2


class _TimeoutVehicle(DryRunVehicle):
    def __init__(self, *args, fail_at: int, **kwargs):
        super().__init__(*args, **kwargs)
        self.fail_at = fail_at
        self.attempts: list[Command] = []

    def _step(self, command):
        self.attempts.append(command)
        if len(self.attempts) >= self.fail_at:
            raise VehicleTimeoutError("no state packet for 2.1 s")
        return super()._step(command)


def test_vehicle_timeout_lands_closes_and_raises_a_clear_error(tmp_path):
    vehicle = _TimeoutVehicle(source=demo(50), fail_at=6)
    with pytest.raises(VehicleTimeoutError, match="flight aborted: no state packet") as info:
        fly(vehicle, make_pipeline(), SafetySupervisor(), record_dir=tmp_path, control_rate_hz=None,
            handle_signals=False)
    assert isinstance(info.value.__cause__, VehicleTimeoutError)
    assert vehicle.attempts[-1].label is CommandLabel.LAND  # a landing was tried
    assert vehicle.is_closed
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["end_reason"] == "vehicle link timed out" and "no state packet" in saved["error"]


class _BrokenPipeline:
    config = None

    def reset(self):
        pass

    def process(self, frame, telemetry=None, *, goal_bearing_deg=None, rotation=None):
        raise RuntimeError("pipeline bug")


def test_any_error_still_closes_the_vehicle():
    vehicle = DryRunVehicle(source=demo(5))
    with pytest.raises(RuntimeError, match="pipeline bug"):
        fly(vehicle, _BrokenPipeline(), SafetySupervisor(), control_rate_hz=None, handle_signals=False)
    assert vehicle.is_closed


def test_goal_bearing_callable_gets_the_telemetry_and_steers():
    calls = []

    def goal(telemetry):
        calls.append(telemetry)
        return 25.0

    vehicle = DryRunVehicle(source=demo(30), takeoff_height_m=0.1, land_speed_mps=3.0)
    fly(vehicle, make_pipeline(tracking={"name": "none"}), SafetySupervisor(), goal_bearing_deg=goal,
        control_rate_hz=None, handle_signals=False)
    assert len(calls) == 30 and calls[0].mode == "dryrun"
    forward = [c for c in vehicle.commands if c.label is CommandLabel.FORWARD]
    # The planner rate-limits its commands, so after an escape the yaw turns toward the goal over
    # a few steps: the goal is the one the callable gave once the clear stretch settles.
    assert len(forward) >= 5 and all("goal +25.0 deg" in c.reason for c in forward)
    assert all(c.yaw_rate_dps > 0 for c in forward[-5:])


def test_bad_arguments_are_refused():
    sup = SafetySupervisor()
    with pytest.raises(TypeError, match="Vehicle"):
        fly("tello", make_pipeline(), sup)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="SafetySupervisor"):
        fly(DryRunVehicle(), make_pipeline(), object())  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="max_time_s"):
        fly(DryRunVehicle(), make_pipeline(), sup, max_time_s=0)
    with pytest.raises(ConfigError, match="control_rate_hz"):
        fly(DryRunVehicle(), make_pipeline(), sup, control_rate_hz=-1)


def test_no_video_at_all_hovers_then_lands():
    sup = SafetySupervisor(land_after_stale_s=0.2)
    vehicle = DryRunVehicle(takeoff_height_m=0.1, land_speed_mps=3.0)  # no source: no frames
    summary = fly(vehicle, make_pipeline(), sup, control_rate_hz=100.0, handle_signals=False, max_time_s=10)
    labels = [c.label for c in vehicle.commands]
    assert labels[0] is CommandLabel.HOVER and CommandLabel.LAND in labels
    assert all(label in SAFE for label in labels)
    assert summary.frames_processed == 0


def test_keyboard_watch_triggers_on_a_line():
    import io

    estop = EmergencyStop()
    watch_keyboard(estop, io.StringIO("\n")).join(2.0)
    assert estop.triggered and estop.source == "keyboard"
    quiet = EmergencyStop()
    watch_keyboard(quiet, io.StringIO("")).join(2.0)
    assert not quiet.triggered


# ============================================================================================
# flowavoid fly (the CLI function the integrator registers)
# ============================================================================================


def _cli():
    import typer

    from flowavoid.cli.fly_cli import fly_command

    app = typer.Typer()
    app.command("fly")(fly_command)
    app.command("other")(lambda: None)  # two commands: typer keeps "fly" as a sub-command
    return app


def _pipeline_sets():
    from flight_helpers import flow_backend_name

    return ["--set", f"flow.name={flow_backend_name()}", "--set", "preprocess.max_width=160",
            "--set", "tracking.name=kalman", "--planner", "threat"]


def test_cli_dry_run_prints_the_banner_and_records(tmp_path):
    from typer.testing import CliRunner

    result = CliRunner().invoke(_cli(), ["fly", "dryrun", "--max-time", "1.0", "--no-groundstation",
                                         "--record", str(tmp_path / "rec"), "--rate", "60", *_pipeline_sets()])
    assert result.exit_code == 0, result.output
    assert "DRY RUN" in result.output and "ARMED" not in result.output
    assert "flight ended" in result.output and "flowavoid run" in result.output
    assert (tmp_path / "rec" / "raw.mp4").exists() and (tmp_path / "rec" / "events.jsonl").exists()
    saved = json.loads((tmp_path / "rec" / "summary.json").read_text())
    assert "flight time limit" in json.dumps(read_events(tmp_path / "rec" / "commands.jsonl")[-1])
    assert saved["vehicle"] == "dryrun" and saved["armed"] is False


def test_cli_ground_station_url_and_arm_on_a_dry_run(tmp_path):
    from typer.testing import CliRunner

    result = CliRunner().invoke(_cli(), ["fly", "dryrun", "--arm", "--max-time", "0.5", "--port", "0",
                                         "--rate", "60", *_pipeline_sets()])
    assert result.exit_code == 0, result.output
    assert "ground station: http://127.0.0.1:" in result.output
    assert "has no motors" in result.output and "DRY RUN" in result.output


def test_cli_refuses_arm_without_confirmation_and_bad_options():
    from typer.testing import CliRunner

    from flowavoid.cli.fly_cli import build_vehicle
    from flowavoid.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="expected one of"):
        build_vehicle("zeppelin")
    with pytest.raises(ConfigError, match="--host"):
        build_vehicle("dryrun", host="192.168.10.1")
    with pytest.raises(ConfigError, match="--source"):
        build_vehicle("tello", source="demo")
    vehicle, notes = build_vehicle("tello", arm=True, host="127.0.0.1", options={"command_timeout_s": 0.5})
    assert vehicle.settings.arm is True and vehicle.settings.host == "127.0.0.1" and notes == []
    assert vehicle.settings.command_timeout_s == 0.5
    # --arm on a real vehicle without a terminal and without --yes: refused before anything connects
    result = CliRunner().invoke(_cli(), ["fly", "tello", "--arm", "--host", "127.0.0.1", "--no-groundstation",
                                         *_pipeline_sets()])
    assert result.exit_code != 0
    assert isinstance(result.exception, ConfigError) and "--yes" in str(result.exception)
    assert "ARMED" in result.output


def test_simulated_flight_ends_after_one_land_when_the_episode_is_truncated():
    from flowavoid.vehicles.base import VEHICLES  # the sim vehicle is built in (pybullet is a dependency)

    env = VEHICLES.create("sim", scenario="open", width=160, height=120, fps=15, max_time_s=2.0, flow_truth=False)
    infos = []
    summary = fly(env, make_pipeline(tracking={"name": "none"}), SafetySupervisor(geofence_radius_m=None),
                  control_rate_hz=None, handle_signals=False, max_time_s=60,
                  on_step=lambda s: infos.append(s.step.info))
    labels = [s for s in summary.commands]
    assert summary.commands["LAND"] == 1 and "FORWARD" in labels
    assert "LAND" in summary.end_reason  # the simulated drone sets down: the episode ends at once
    assert not any(i["collided"] for i in infos)
    assert infos[-1]["progress"] > 0.0  # it flew forward along the course
    assert summary.vehicle_info["collided"] is False and summary.vehicle_info["progress"] == infos[-1]["progress"]
    assert env.is_closed


class _SlowSupervisor(SafetySupervisor):
    """Decides on a fresh frame, then takes longer than the frame-age limit to return."""

    def update(self, command, **kw):
        out = super().update(command, **kw)
        time.sleep(0.06)
        return out


def test_motion_that_would_go_out_on_stale_video_is_a_hover_at_sending():
    # The frame was fresh when the supervisor judged it and is 60 ms older (over the 40 ms
    # limit) when the command is sent: no motion goes out on it.
    vehicle = DryRunVehicle(source=demo(40), takeoff_height_m=0.1, land_speed_mps=3.0)
    steps = []
    summary = fly(vehicle, make_pipeline(), _SlowSupervisor(max_frame_age_s=0.04, land_after_stale_s=30.0),
                  max_time_s=1.0, control_rate_hz=None, handle_signals=False, on_step=steps.append)
    assert summary.motion_commands_on_stale_video == 0
    assert not [s for s in steps if s.supervised.command.is_motion]
    hovers = [s for s in steps if "old at sending" in s.supervised.command.reason]
    assert hovers and all(s.supervised.command.label is CommandLabel.HOVER for s in hovers)
    assert summary.interventions.get("stale_video", 0) >= len(hovers)
