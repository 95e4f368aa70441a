"""Difficulty: measured on hand-built worlds with a known answer, and the scenarios' levels."""

from __future__ import annotations

import pytest

from flowavoid.errors import ConfigError
from flowavoid.sim.difficulty import world_difficulty
from flowavoid.sim.scenarios import build_scene, person, pole, wall_segment
from flowavoid.sim.spec import SceneSpec
from flowavoid.sim.trajectories import Linear

BENCHMARK = ("forest", "crossing", "thrown_ball", "kite", "wall_gap", "park")


def _spec(*objects) -> SceneSpec:
    return SceneSpec("test", 0, (0.0, 0.0, 1.5), (20.0, 0.0, 1.5), objects)


def test_a_wall_with_a_gap_measures_the_gap():
    walls = (wall_segment("left", 10.0, 1.0, 12.0), wall_segment("right", 10.0, -12.0, -1.0))
    d = world_difficulty(_spec(*walls))
    assert d["gap_m"] == pytest.approx(2.0, abs=0.06)
    assert d["line_blocked"] == 0.0  # the gap is on the line, 1 m each side: flying straight is free
    shifted = (wall_segment("left", 10.0, 2.5, 12.0), wall_segment("right", 10.0, -12.0, 1.5))
    s = world_difficulty(_spec(*shifted))
    assert s["gap_m"] == pytest.approx(1.0, abs=0.06) and s["line_blocked"] > 0.0


def test_a_pole_on_the_line_blocks_it_and_counts_in_the_density():
    d = world_difficulty(_spec(pole("p", 8.0, 0.0, radius_m=0.1)))
    # blocked within 0.5 m of the surface: 2 x (0.5 + 0.1) m of the 20 m line
    assert d["line_blocked"] == pytest.approx(1.2 / 20.0, abs=0.01)
    assert d["density_per_100m2"] == pytest.approx(100.0 / (20.0 * 6.0), abs=1e-3)
    assert d["gap_m"] == pytest.approx(6.0 - 3.1, abs=0.06)  # the wider side of the slice through the pole
    assert d["moving"] == 0 and d["max_speed_mps"] == 0.0


def test_moving_objects_report_their_speed():
    import numpy as np

    walker = person("w", Linear((10.0, 3.0, 0.0), (0.0, -1.7, 0.0), t_ref_s=5.0), np.random.default_rng(0),
                    speed_mps=1.7)
    d = world_difficulty(_spec(walker))
    assert d["moving"] == 1 and d["max_speed_mps"] == pytest.approx(1.7, rel=0.02)
    assert d["gap_m"] == 6.0  # moving objects do not narrow the static corridor


def test_levels_make_worlds_harder():
    gaps = [world_difficulty(build_scene("wall_gap", 1003, difficulty=k))["gap_m"] for k in (1, 2, 3)]
    assert gaps[0] > gaps[1] > gaps[2]
    trees = [len(build_scene("forest", 1003, difficulty=k).objects) for k in (1, 2, 3)]
    assert trees[0] < trees[1] < trees[2]
    speeds = [world_difficulty(build_scene("crossing", 1003, difficulty=k))["max_speed_mps"] for k in (1, 2, 3)]
    assert speeds[0] < speeds[1] < speeds[2]
    throws = [sum(o.kind == "ball" for o in build_scene("thrown_ball", 1003, difficulty=k).objects) for k in (1, 2, 3)]
    assert throws == [2, 3, 5]


@pytest.mark.parametrize("name", BENCHMARK)
def test_every_benchmark_scenario_has_three_levels_and_level_2_is_the_default(name):
    default = build_scene(name, 1001)
    same = build_scene(name, 1001, difficulty=2)
    assert [o.name for o in default.objects] == [o.name for o in same.objects]
    for level in (1, 3):
        assert world_difficulty(build_scene(name, 1001, difficulty=level))  # builds and measures
    with pytest.raises(ConfigError):
        build_scene(name, 1001, difficulty=4)
