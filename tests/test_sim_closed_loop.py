"""Closed-loop episodes and batches with small fake pipelines, and the `flowavoid sim` CLI."""

from __future__ import annotations

import json
import sys

import pytest

# pybullet is a dependency, not an extra: a missing one is an error here, not a skip.
import pybullet  # noqa: E402, F401

from typer.testing import CliRunner  # noqa: E402

from flowavoid.errors import ConfigError, UnknownNameError  # noqa: E402
from flowavoid.sim.cli import make_pipeline_factory, sim_app  # noqa: E402
from flowavoid.sim.batch import run_batch  # noqa: E402
from flowavoid.sim.closed_loop import benchmark_scenarios, run_episode  # noqa: E402
from sim_fakes import Forward, Hover  # noqa: E402

SMALL = {"width": 96, "height": 72}


def test_forward_into_a_pole_collides():
    r = run_episode("pole", 0, Forward(), planner_name="forward", max_time_s=20.0, env_settings=SMALL)
    assert r.collided and r.collided_with == "pole_0" and not r.success and r.ended_by == "collision"
    assert r.min_clearance_m == 0.0 and 0.2 < r.progress < 0.4
    assert r.max_command_mps == 1.0 and 0.9 < r.mean_command_mps < 1.0  # hover on the first frame
    assert r.to_json()["planner"] == "forward"


def test_hover_does_not_collide_and_makes_no_progress():
    r = run_episode("pole", 0, Hover(), planner_name="hover", max_time_s=1.0, env_settings=SMALL)
    assert not r.collided and r.progress == 0.0 and r.ended_by == "time" and r.steps == 15
    assert r.min_clearance_m > 4.0 and r.max_command_mps == 0.0


def test_goal_bearing_is_given_to_the_pipeline():
    seeker = Forward(goal_gain=2.0)
    r = run_episode("open", 0, seeker, max_time_s=25.0, env_settings={**SMALL, "scenario_settings": {}})
    assert r.success and r.goal_reached
    assert seeker.bearings[0] == pytest.approx(0.0, abs=1e-9)


def test_batch_json_shape_and_summary():
    report = run_batch("pole", 2, 0, lambda name: Forward() if name == "forward" else Hover(),
                       planners=("forward", "hover"), max_time_s=1.0, env_settings=SMALL)
    rows = report["rows"]
    assert [(r["seed"], r["planner"]) for r in rows] == [(0, "forward"), (0, "hover"), (1, "forward"), (1, "hover")]
    for row in rows:
        assert isinstance(row["scenario"], str) and isinstance(row["seed"], int)
        assert isinstance(row["collided"], bool) and isinstance(row["min_clearance_m"], float)
        assert 0.0 <= row["progress"] <= 1.0
    summary = report["summary"]
    assert set(summary) == {"forward", "hover"}
    assert summary["hover"]["episodes"] == 2 and summary["hover"]["success_rate"] == 0.0
    json.dumps(report, allow_nan=False)  # plain JSON
    with pytest.raises(UnknownNameError):
        run_batch("moon", 1, 0, lambda n: Hover())
    with pytest.raises(ConfigError):
        run_batch("pole", 0, 0, lambda n: Hover())
    assert set(benchmark_scenarios()) == {"forest", "crossing", "thrown_ball", "kite", "wall_gap", "park"}


def test_oracle_reference_flies_around_the_pole_and_video_is_written(tmp_path):
    video = tmp_path / "run.mp4"
    report = run_batch("pole", 1, 0, make_pipeline_factory(), planners=("oracle",), max_time_s=25.0,
                       video_path=video, env_settings=SMALL)
    row = report["rows"][0]
    assert not row["collided"] and row["progress"] == 1.0 and report["summary"]["oracle"]["success_rate"] == 1.0
    import av

    with av.open(str(video)) as container:
        n = sum(1 for _ in container.decode(video=0))
    assert n == row["steps"]


def test_bad_pipeline_output_is_reported():
    class Bad(Hover):
        def process(self, frame, telemetry=None, *, rotation=None, goal_bearing_deg=None):
            return "forward"

    with pytest.raises(ConfigError, match="Command"):
        run_episode("open", 0, Bad(), max_time_s=1.0, env_settings=SMALL)


# ---------------------------------------------------------------------------------- CLI
runner = CliRunner()


def test_cli_list_shows_the_scenarios():
    result = runner.invoke(sim_app, ["list", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.output)
    names = [r["name"] for r in rows]
    assert {"forest", "crossing", "thrown_ball", "park", "wall_gap", "kite"} <= set(names)
    assert all(r["summary"] for r in rows)
    table = runner.invoke(sim_app, ["list"])
    assert table.exit_code == 0 and "thrown_ball" in table.output


def test_cli_export(tmp_path):
    result = runner.invoke(sim_app, ["export", "pole", "--seeds", "0-1", "--out", str(tmp_path), "--frames", "3",
                                     "--width", "64", "--height", "48"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "pole_s1" / "flow" / "00001.flo").exists()
    assert json.loads((tmp_path / "manifest.json").read_text())["seeds"] == [0, 1]


def test_cli_run_with_a_reference_planner_prints_json():
    result = runner.invoke(sim_app, ["run", "--scenario", "pole", "--episodes", "1", "--planner", "hover",
                                     "--no-baseline", "--max-time", "0.5", "--json", "-"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert report["rows"][0]["planner"] == "hover" and report["summary"]["hover"]["episodes"] == 1


def test_cli_run_without_the_vision_pipeline_fails_clearly(monkeypatch):
    monkeypatch.setitem(sys.modules, "flowavoid.pipeline", None)  # as if the module were absent
    factory = make_pipeline_factory()
    with pytest.raises(ConfigError, match="vision pipeline"):
        factory("default")
    result = runner.invoke(sim_app, ["run", "--scenario", "pole", "--episodes", "1", "--max-time", "0.5"])
    assert result.exit_code != 0 and isinstance(result.exception, ConfigError)


def test_cli_export_appends_scenarios_to_one_folder(tmp_path):
    small = ["--frames", "2", "--width", "64", "--height", "48", "--pilot", "hover"]
    assert runner.invoke(sim_app, ["export", "pole", "--out", str(tmp_path), *small]).exit_code == 0
    again = runner.invoke(sim_app, ["export", "open", "--seeds", "3", "--out", str(tmp_path), *small])
    assert again.exit_code != 0 and "manifest.json" in str(again.exception)  # an earlier export is kept
    result = runner.invoke(sim_app, ["export", "open", "--seeds", "3", "--out", str(tmp_path), "--append", *small])
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert [s["name"] for s in manifest["sequences"]] == ["open_s3", "pole_s0"] and manifest["scenario"] == "mixed"
    assert {s["pilot"] for s in manifest["sequences"]} == {"hover"}
    assert (tmp_path / "pole_s0" / "frames" / "00001.png").exists() and (tmp_path / "open_s3" / "flow").is_dir()
    # a sequence already there is replaced only with --overwrite as well
    clash = runner.invoke(sim_app, ["export", "pole", "--out", str(tmp_path), "--append", *small])
    assert clash.exit_code != 0 and "pole_s0" in str(clash.exception) and "--overwrite" in str(clash.exception)
    assert runner.invoke(sim_app, ["export", "pole", "--out", str(tmp_path), "--append", "--overwrite",
                                   *small]).exit_code == 0
    # one manifest describes one camera
    other = runner.invoke(sim_app, ["export", "kite", "--out", str(tmp_path), "--append", "--frames", "2",
                                    "--width", "96", "--height", "72"])
    assert other.exit_code != 0 and "one camera" in str(other.exception)
    assert len(json.loads((tmp_path / "manifest.json").read_text())["sequences"]) == 2


def test_stall_and_unreachable_times_are_recorded_and_the_rules_end_episodes_only_when_asked():
    from flowavoid.sim.closed_loop import STALL_WINDOW_S

    TINY = {"width": 48, "height": 36}

    full = run_episode("open", 0, Hover(), max_time_s=12.0, env_settings=TINY)
    assert full.ended_by == "time" and full.time_s == pytest.approx(12.0)  # without the rule: the whole flight
    assert full.stalled_at_s == pytest.approx(STALL_WINDOW_S, abs=1e-6)
    # the goal is out of reach once the course left exceeds 3 m/s (the top speed) times the time left
    assert full.unreachable_at_s == pytest.approx(12.0 - full.course_length_m / 3.0, abs=1.0 / 15.0 + 1e-6)
    stalled = run_episode("open", 0, Hover(), max_time_s=12.0, env_settings=TINY, stall_s=2.0)
    assert stalled.ended_by == "stalled" and not stalled.success and stalled.time_s == pytest.approx(2.0)
    assert stalled.to_json()["stalled_at_s"] == pytest.approx(2.0)
    out_of_reach = run_episode("open", 0, Hover(), max_time_s=12.0, env_settings=TINY, end_unreachable=True)
    assert out_of_reach.ended_by == "unreachable" and out_of_reach.time_s == pytest.approx(full.unreachable_at_s)
    flying = run_episode("open", 0, Forward(goal_gain=2.0), max_time_s=6.0, env_settings=TINY, stall_s=2.0)
    assert flying.ended_by == "time" and flying.stalled_at_s is None and flying.progress > 0.2  # it kept going
