"""Many episodes: worker processes and Ray give the serial results; failed episodes are retried or
reported; failure videos; the benchmark protocol and its tables; `flowavoid sim bench`."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

# pybullet is a dependency, not an extra: a missing one is an error here, not a skip.
import pybullet  # noqa: F401
from typer.testing import CliRunner

from flowavoid.errors import ConfigError
from flowavoid.sim.batch import run_batch
from flowavoid.sim.cli import sim_app
from flowavoid.sim.closed_loop import EpisodeResult, EpisodeSpec, run_episode
from flowavoid.sim.executors import PipelineFactory, execute
from flowavoid.sim.protocol import PROTOCOLS, BenchProtocol, protocol_summary, run_protocol

from sim_fakes import DyingFactory, FakeFactory, Forward

TINY = (("width", 48), ("height", 36))
COURSE = {"course_length_m": 4.0}


def _specs(n_seeds: int = 2, max_time_s: float = 1.5) -> list[EpisodeSpec]:
    return [EpisodeSpec("pole", 1000 + s, planner, 2, sensors, max_time_s, TINY)
            for s in range(n_seeds) for planner in ("slow", "fast") for sensors in ("ideal", "tello")]


def _comparable(r: EpisodeResult) -> dict:
    row = r.to_json()
    row.pop("wall_s")
    return row


@pytest.mark.slow
def test_worker_processes_give_the_serial_results_in_order():
    specs = _specs()
    serial = execute(specs, FakeFactory())
    parallel = execute(specs, FakeFactory(), workers=2)
    assert [_comparable(r) for r in parallel] == [_comparable(r) for r in serial]
    assert [(r.seed, r.planner, r.sensors) for r in serial] == [(s.seed, s.planner, s.sensors) for s in specs]
    # the two planners really flew differently on the same worlds
    assert serial[0].progress != serial[2].progress and serial[0].world == serial[2].world


@pytest.mark.slow
def test_a_killed_worker_is_retried_and_a_dying_episode_is_reported(tmp_path):
    specs = _specs(max_time_s=1.0)
    (tmp_path / "once").mkdir()
    once = execute(specs, DyingFactory(str(tmp_path / "once"), seed=1001), workers=2, retries=1)
    assert len(once) == len(specs)
    assert all(r.ended_by != "error" for r in once)
    assert max(r.attempts for r in once if r.seed == 1001) == 2  # the one that died ran again
    # an innocent episode in flight when the worker beside it died may have been run again, never failed
    assert all(r.attempts <= 2 for r in once if r.seed == 1000)
    (tmp_path / "always").mkdir()
    always = execute(specs[:2] + specs[4:6], DyingFactory(str(tmp_path / "always"), seed=1001, always=True),
                     workers=2, retries=1)
    dead = [r for r in always if r.seed == 1001]
    assert len(always) == 4 and dead and all(r.ended_by == "error" and "died" in r.error for r in dead)
    # lost once with a shared pool (not counted against it), then alone: the first try and one retry
    assert all(r.attempts == 3 and not r.success for r in dead)
    assert all(r.ended_by != "error" for r in always if r.seed == 1000)


def test_an_exception_in_an_episode_is_retried_then_reported():
    class Broken(Forward):
        def process(self, frame, telemetry=None, *, rotation=None, goal_bearing_deg=None):
            raise RuntimeError("detector exploded")

    rows = execute(_specs(1)[:1], lambda name: Broken(), retries=2)
    assert rows[0].ended_by == "error" and rows[0].attempts == 3 and "detector exploded" in rows[0].error
    summary = protocol_summary(rows)["overall"][0]
    assert summary["errors"] == 1 and summary["success"]["trials"] == 1 and summary["success"]["successes"] == 0
    with pytest.raises(ConfigError):
        execute(_specs(1), FakeFactory(), workers=0)
    with pytest.raises(ConfigError, match="ray"):
        execute(_specs(1), FakeFactory(), executor="dask")


@pytest.mark.slow
def test_ray_tasks_give_the_serial_results():
    ray = pytest.importorskip("ray", reason="Ray is the optional extra flowavoid[ray] (about 250 MB); not installed")
    specs = _specs(1, max_time_s=1.0)[:2]
    serial = execute(specs, FakeFactory())
    from pathlib import Path

    # Ray's workers import the test's fakes by module name: give them the tests folder.
    tests = str(Path(__file__).resolve().parent)
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": tests}})
    try:
        remote = execute(specs, FakeFactory(), executor="ray")
    finally:
        ray.shutdown()
    assert [_comparable(r) for r in remote] == [_comparable(r) for r in serial]


def test_failure_videos_show_failed_episodes_with_their_cause(tmp_path):
    import av

    crash = run_episode("pole", 1000, Forward(), max_time_s=20.0, env_settings=dict(TINY),
                        failure_video_dir=tmp_path)
    assert crash.ended_by == "collision" and crash.failure_video is not None
    with av.open(crash.failure_video) as container:
        n = sum(1 for _ in container.decode(video=0))
    assert n == crash.steps + 15  # every step, then one second (15 fps) of the cause
    ok = run_episode("open", 1000, Forward(), max_time_s=10.0,
                     env_settings={**dict(TINY), "scenario_settings": COURSE}, failure_video_dir=tmp_path)
    assert ok.success and ok.failure_video is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pole_d2_s1000_default_ideal.mp4"]


def test_episode_rows_carry_difficulty_path_and_sensors():
    r = run_episode("open", 1000, Forward(), max_time_s=10.0, difficulty=3, sensors="tello",
                    env_settings={**dict(TINY), "scenario_settings": COURSE})
    assert r.success and r.difficulty == 3 and r.sensors == "tello"
    assert r.course_length_m == pytest.approx(4.0)
    assert r.path_length_m >= 4.0 - 1e-6 and 0.9 < r.path_optimality <= 1.0 + 1e-9
    assert r.world["gap_m"] == 6.0 and r.frames_delivered > 0
    back = EpisodeResult.from_json(json.loads(json.dumps(r.to_json())))
    assert back.to_json() == r.to_json()


def test_batch_flies_every_level_and_profile_on_the_same_seeds():
    report = run_batch("pole", 1, 1000, FakeFactory(), planners=("slow",), max_time_s=0.5,
                       env_settings=dict(TINY), difficulties=(1, 3), sensors=("ideal", "tello"))
    keys = [(r["sensors"], r["difficulty"], r["seed"]) for r in report["rows"]]
    assert keys == [("ideal", 1, 1000), ("ideal", 3, 1000), ("tello", 1, 1000), ("tello", 3, 1000)]


def test_protocols_use_validation_seeds_and_full_has_300_episodes():
    full = PROTOCOLS["full"]
    assert full.episodes(planners=2) >= 300 and full.difficulties == (1, 2, 3)
    assert min(full.seeds()) >= 1000 and PROTOCOLS["quick"].episodes(planners=2) >= 12
    with pytest.raises(ConfigError):
        BenchProtocol("bad", first_seed=10).seeds()  # tuning seeds are refused


def test_run_protocol_tables_have_wilson_intervals():
    protocol = BenchProtocol("test", difficulties=(1, 2), trials=2, scenarios=("pole",), max_time_s=0.5)
    report = run_protocol(protocol, FakeFactory(), planners=("slow", "fast"), sensors=("ideal",))
    assert report["episodes"] == 8 and report["split"] == "validation"
    overall = {row["planner"]: row for row in report["summary"]["overall"]}
    assert set(overall) == {"slow", "fast"} and overall["slow"]["episodes"] == 4
    ok = overall["slow"]["success"]
    assert ok["successes"] == 0 and ok["wilson_low"] == 0.0 and 0.4 < ok["wilson_high"] < 0.6  # 0 of 4
    levels = [(r["planner"], r["difficulty"]) for r in report["summary"]["by_difficulty"]]
    assert sorted(levels) == [("fast", 1), ("fast", 2), ("slow", 1), ("slow", 2)]
    measures = report["summary"]["difficulty_measures"]
    assert [(m["scenario"], m["difficulty"], m["worlds"]) for m in measures] == [("pole", 1, 2), ("pole", 2, 2)]
    json.dumps(report, allow_nan=False)


@pytest.mark.slow
def test_cli_bench_and_run_options(tmp_path):
    runner = CliRunner()
    out = tmp_path / "bench.json"
    result = runner.invoke(sim_app, ["bench", "--protocol", "quick", "--scenario", "pole", "--planner", "straight",
                                     "--also", "oracle", "--no-baseline", "--sensors", "ideal,tello", "--json", str(out)])
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    assert report["episodes"] == 4 and {r["sensors"] for r in report["rows"]} == {"ideal", "tello"}
    assert sorted(r["planner"] for r in report["rows"]) == ["oracle", "oracle", "straight", "straight"]  # same worlds
    assert all(r["seed"] >= 1000 for r in report["rows"])
    bad = runner.invoke(sim_app, ["run", "--scenario", "pole", "--sensors", "gopro"])
    assert bad.exit_code != 0 and isinstance(bad.exception, ConfigError)
    bad = runner.invoke(sim_app, ["run", "--scenario", "pole", "--difficulty", "4"])
    assert bad.exit_code != 0 and isinstance(bad.exception, ConfigError)


def test_pipeline_factory_is_picklable_and_builds_the_named_planners():
    import pickle

    factory = pickle.loads(pickle.dumps(PipelineFactory("default")))
    assert type(factory("baseline")).__name__ == "Pipeline"
    assert type(factory("oracle")).__name__ == "OraclePilot"


def test_the_stall_rule_is_a_protocol_option_carried_to_every_episode():
    assert PROTOCOLS["full"].stall_s is None  # the published protocol flies every episode to its limit
    protocol = BenchProtocol("test", difficulties=(2,), trials=1, scenarios=("open",), max_time_s=3.0)
    assert all(s.stall_s == 1.0 for s in replace(protocol, stall_s=1.0).specs(("hover",), ("ideal",)))
    report = run_protocol(protocol, FakeFactory(), planners=("hover",), sensors=("ideal",), stall_s=1.0)
    assert report["protocol"]["stall_s"] == 1.0
    row = report["rows"][0]
    assert row["ended_by"] == "stalled" and row["time_s"] == pytest.approx(1.0)
    assert report["summary"]["overall"][0]["stalled"] == 1
    with pytest.raises(ConfigError, match="stall_s"):
        run_protocol(protocol, FakeFactory(), planners=("hover",), sensors=("ideal",), stall_s=0.0)
    assert not PROTOCOLS["full"].end_unreachable
    report = run_protocol(replace(protocol, max_time_s=8.0), FakeFactory(), planners=("hover",), sensors=("ideal",),
                          end_unreachable=True)
    assert report["protocol"]["end_unreachable"] and report["rows"][0]["ended_by"] == "unreachable"
    assert report["summary"]["overall"][0]["unreachable"] == 1 and report["rows"][0]["time_s"] < 8.0


def test_the_summary_says_what_early_endings_would_have_changed():
    from dataclasses import replace as with_

    from flowavoid.sim.closed_loop import failed_result

    base = with_(failed_result(EpisodeSpec("pole", 1000), "x", 1), ended_by="time", error=None, collided=False,
                 progress=0.5, min_clearance_m=1.0, steps=10)
    rows = [with_(base, success=True, goal_reached=True, ended_by="goal", time_s=20.0, stalled_at_s=5.0),
            with_(base, time_s=40.0, stalled_at_s=10.0, unreachable_at_s=30.0),
            with_(base, collided=True, ended_by="collision", time_s=20.0, unreachable_at_s=15.0),
            with_(base, ended_by="error", time_s=float("nan"))]  # not flown: not counted
    [effect] = protocol_summary(rows)["early_endings"]
    assert effect["episodes"] == 3 and effect["stalled"] == 2 and effect["stalled_then_succeeded"] == 1
    assert effect["stalled_then_collided"] == 0 and effect["time_after_stall_share"] == pytest.approx(45.0 / 80.0)
    assert effect["unreachable"] == 2 and effect["unreachable_then_collided"] == 1
    assert effect["time_after_unreachable_share"] == pytest.approx(15.0 / 80.0)
