"""benchmarks/bench_closed_loop.py writes the results format; make_report.py renders its section."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_closed_loop  # noqa: E402
import make_report  # noqa: E402
from run_all import Suite  # noqa: E402

from flowavoid.sim.protocol import BenchProtocol, run_protocol  # noqa: E402
from sim_fakes import FakeFactory  # noqa: E402


@pytest.mark.slow
def test_results_file_and_report_section(tmp_path):
    protocol = BenchProtocol("quick", difficulties=(1, 3), trials=1, scenarios=("pole",), max_time_s=0.5)
    report = run_protocol(protocol, FakeFactory(), planners=("default", "baseline"), sensors=("tello",))
    report["ran_on_commit"] = "0123456789abcdef"
    suite = Suite(None, tmp_path, True, ["--protocol", "quick"])
    path = bench_closed_loop.write(suite, report, "quick", ["tello"], 1, None, ["pole"])
    doc = json.loads(path.read_text())
    assert doc["kind"] == "closed_loop_protocol" and doc["split"] == "validation"
    assert doc["settings"]["ran_on_commit"] == "0123456789abcdef" and len(doc["result"]["rows"]) == 4
    text = "\n".join(make_report._closed_loop_protocol_section(doc))
    assert "0 % [0-79 %]" in text  # 0 of 1 with its Wilson interval
    assert "| tello | default | pole | 3 |" in text and "ran on commit 0123456789" in text
    assert "free gap (m)" in text


def test_a_stopped_run_is_reported_from_its_finished_episodes(tmp_path):
    protocol = BenchProtocol("quick", difficulties=(2,), trials=1, scenarios=("pole",), max_time_s=0.5)
    report = run_protocol(protocol, FakeFactory(), planners=("default",), sensors=("ideal",))
    partial = tmp_path / "partial.jsonl"
    partial.write_text(json.dumps(report["rows"][0]) + "\n")
    back = bench_closed_loop.from_partial(partial, "quick", ["ideal"], None, ["pole"], wall_s=12.0)
    assert back["episodes"] == 1 and back["protocol"]["planned_episodes"] == 2 and back["protocol"]["stopped_early"]
    assert back["rows"] == report["rows"][:1]
