"""How a flight ends from the command line: SIGTERM, a second Ctrl-C, a drone that never answers, an
earlier flight's folder. Every path leaves summary.json and prints what flew; the last line is the cause."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flight_helpers import make_pipeline
from flowavoid.avoidance.supervisor import SafetySupervisor
from flowavoid.cli import main
from flowavoid.fly import FlightStep, fly
from flowavoid.frames.base import SOURCES
from flowavoid.vehicles.dryrun import DryRunVehicle

SRC = str(Path(__file__).resolve().parents[1] / "src")
PIPELINE_SETS = ["--set", "flow.name=dis_fast", "--set", "preprocess.max_width=160", "--set", "tracking.name=kalman"]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_sigterm_lands_and_writes_the_summary(tmp_path):
    record = tmp_path / "flight"
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "flowavoid", "fly", "dryrun", "--record", str(record),
                             "--no-groundstation", "--max-time", "60", "--rate", "30", *PIPELINE_SETS],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 60
        events = record / "events.jsonl"
        while not (events.exists() and events.stat().st_size > 2000):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the flight never started"
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    summary = json.loads((record / "summary.json").read_text())
    assert summary["estop"] == {"triggered": True, "source": "signal", "reason": "SIGTERM received"}
    assert summary["end_reason"].startswith("vehicle terminated after LAND")
    assert "flight ended" in out and "emergency stop" in out and "Traceback" not in err


def test_a_second_ctrl_c_still_writes_the_summary(tmp_path):
    def on_step(step: FlightStep) -> None:
        if step.index == 5:
            raise KeyboardInterrupt  # what the second SIGINT does (estop_signal_handlers)

    vehicle = DryRunVehicle(source=SOURCES.create("demo", frames=200, width=160, height=120))
    with pytest.raises(KeyboardInterrupt):
        fly(vehicle, make_pipeline(), SafetySupervisor(), record_dir=tmp_path, control_rate_hz=None,
            handle_signals=False, on_step=on_step)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["steps"] == 6 and summary["error"].startswith("KeyboardInterrupt")
    assert vehicle.is_closed


def test_a_tello_that_never_answers_ends_with_that_cause(capsys):
    port = _free_udp_port()  # nobody listens there
    code = main(["fly", "tello", "--host", "127.0.0.1", "--no-groundstation", "--vehicle-set", f"command_port={port}",
                 "--vehicle-set", "local_host=127.0.0.1", "--vehicle-set", "command_timeout_s=0.2",
                 "--vehicle-set", "retries=0", *PIPELINE_SETS])
    captured = capsys.readouterr()
    last = captured.err.strip().splitlines()[-1]
    assert code == 2
    assert last.startswith("error: no flight: Tello: no reply to 'command'"), captured.err
    assert "before reset" not in captured.err and "Traceback" not in captured.err
    assert "flight ended: the vehicle did not answer while connecting" in captured.out


def test_an_earlier_flight_is_not_overwritten_without_overwrite(tmp_path, capsys):
    (tmp_path / "summary.json").write_text("{}")
    args = ["fly", "dryrun", "--record", str(tmp_path), "--no-groundstation", "--max-time", "0.3", "--rate", "60",
            *PIPELINE_SETS]
    assert main(args) == 2
    assert "summary.json" in capsys.readouterr().err and (tmp_path / "summary.json").read_text() == "{}"
    assert main([*args, "--overwrite"]) == 0
    assert json.loads((tmp_path / "summary.json").read_text())["vehicle"] == "dryrun"
