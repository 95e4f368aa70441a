"""The tuning-split comparison's bookkeeping (benchmarks/compare_tuning.py)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from compare_tuning import changes, main, outcome, reference_rows, reproduces, summary  # noqa: E402

from flowavoid.errors import ConfigError  # noqa: E402


def _row(seed, success=False, collided_with=None, progress=0.5, ended_by="time"):
    return {"scenario": "park", "seed": seed, "difficulty": 2, "success": success, "collided": collided_with is not None,
            "collided_with": collided_with, "progress": progress, "ended_by": "collision" if collided_with else ended_by}


def test_summary_and_changes_name_the_episodes_that_moved():
    before = [_row(6, success=True, progress=1.0), _row(7, collided_with="tree_1", progress=0.3), _row(8)]
    after = [_row(6, progress=0.9), _row(7, success=True, progress=1.0), _row(8)]
    assert summary(before) == {"episodes": 3, "goals": 1, "collisions": 1, "progress": 0.6}
    assert outcome(before[1]) == "collision:tree_1" and outcome(before[2]) == "time"
    assert changes(before, after) == ["park 6 2: goal -> time", "park 7 2: collision:tree_1 -> goal"]


def test_validation_seeds_are_refused():
    with pytest.raises(ConfigError, match="tuning seeds"):
        main(["--seeds", "1000", "--sensors", "ideal", "--workers", "1"])


def test_a_reference_gives_the_first_configs_rows_in_the_specs_order(tmp_path):
    from flowavoid.sim.closed_loop import EpisodeSpec

    rows = [{**_row(seed), "time_s": 40.0} for seed in (8, 6, 7)]
    path = tmp_path / "earlier.json"
    path.write_text(__import__("json").dumps({"profiles": {"tello": {"default": {"rows": rows}}}}))
    specs = [EpisodeSpec("park", seed, "default", 2, "tello", 40.0) for seed in (6, 7, 8)]
    assert [r["seed"] for r in reference_rows(path, "default", "tello", specs)] == [6, 7, 8]
    with pytest.raises(SystemExit, match="missing"):
        reference_rows(path, "default", "tello", [*specs, EpisodeSpec("park", 9, "default", 2, "tello", 40.0)])
    with pytest.raises(SystemExit, match="no rows"):
        reference_rows(path, "default", "ideal", specs)


def test_an_episode_reproduces_only_with_the_same_outcome_progress_and_time():
    old = {**_row(6, progress=0.5), "time_s": 40.0}
    assert reproduces(old, dict(old))
    assert not reproduces(old, {**old, "progress": 0.52})
    assert not reproduces(old, {**old, "time_s": 39.0})
    assert not reproduces(old, {**old, "success": True})
