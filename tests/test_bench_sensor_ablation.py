"""The closed-loop sensor ablation's bookkeeping (benchmarks/bench_sensor_ablation.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from bench_sensor_ablation import SCENARIOS, episode_specs, summarise  # noqa: E402


def test_every_variant_flies_the_same_worlds_with_its_own_sensors():
    specs = episode_specs(["tello", "tello-h264", "tello-position"], [1000, 1001], [1, 3], 40.0)
    assert len(specs) == 3 * len(SCENARIOS) * 2 * 2
    per = len(specs) // 3
    worlds = [[(s.scenario, s.difficulty, s.seed) for s in specs[k * per:(k + 1) * per]] for k in range(3)]
    assert worlds[0] == worlds[1] == worlds[2]
    assert {s.sensors for s in specs} == {"tello"}
    assert specs[0].env_settings == ()
    assert dict(specs[per].env_settings)["sensor_settings"] == {"h264_bitrate_kbps": 0.0}
    assert dict(specs[2 * per].env_settings)["sensor_settings"] == {"position": True}


def test_unknown_variant_is_refused():
    with pytest.raises(SystemExit, match="unknown variant"):
        episode_specs(["tello-everything"], [1000], [2], 40.0)


def test_summary_counts_goals_collisions_and_timeouts():
    rows = [{"success": True, "collided": False, "ended_by": "goal", "progress": 1.0},
            {"success": False, "collided": True, "ended_by": "collision", "progress": 0.5},
            {"success": False, "collided": False, "ended_by": "time", "progress": 0.3},
            {"success": False, "collided": False, "ended_by": "error", "progress": None}]
    s = summarise(rows)
    assert (s["episodes"], s["collisions"], s["timeouts"], s["errors"]) == (4, 1, 1, 1)
    assert s["success"]["successes"] == 1 and s["success"]["rate"] == pytest.approx(0.25)
    assert 0.0 < s["success"]["wilson_low"] < 0.25 < s["success"]["wilson_high"] < 1.0
    assert s["mean_progress"] == pytest.approx(0.6)
