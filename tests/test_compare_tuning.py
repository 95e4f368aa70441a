"""The tuning-split comparison's bookkeeping (benchmarks/compare_tuning.py)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from compare_tuning import changes, main, outcome, summary  # noqa: E402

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
