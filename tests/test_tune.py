"""benchmarks/tune.py and the search-space mechanism: declared ranges, a seeded (reproducible) search,
the tuned-values file the default preset reads."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from flowavoid.errors import ConfigError
from flowavoid.settings import SearchDim, Settings, describe_settings, search_space, tunable

REPO_ROOT = Path(__file__).resolve().parent.parent


def _tune():
    spec = importlib.util.spec_from_file_location("_tune_script", REPO_ROOT / "benchmarks" / "tune.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Example(Settings):
    k: float = tunable(2.0, low=1.0, high=6.0, ge=0, le=50, description="threshold factor")
    area: float = tunable(0.002, low=0.0005, high=0.008, log=True, ge=0)
    hits: int = tunable(2, low=1, high=4, ge=1)
    flag: bool = tunable(True)
    mode: str = tunable("a", choices=("a", "b"))
    fixed: float = 3.0


def test_tunable_keeps_the_field_a_normal_validated_field():
    assert Example().k == 2.0 and Example(k=5.0).k == 5.0
    with pytest.raises(ValueError):
        Example(k=-1.0)  # the ge=0 constraint still applies
    space = search_space(Example)
    assert set(space) == {"k", "area", "hits", "flag", "mode"}
    assert space["k"] == SearchDim("float", 1.0, 6.0, False)
    assert space["area"].log and space["hits"].kind == "int" and space["flag"].choices == (False, True)
    rows = {r[0]: r[3] for r in describe_settings(Example)}
    assert rows["k"] == "threshold factor [tuned over 1 to 6]" and rows["fixed"] == ""


def test_samples_stay_in_their_ranges_and_follow_the_seed():
    space = search_space(Example)
    for dim in space.values():
        draws = [dim.sample(np.random.default_rng(s)) for s in range(50)]
        if dim.kind == "choice":
            assert set(draws) <= set(dim.choices)
        else:
            assert all(dim.low <= d <= dim.high for d in draws)
    assert all(isinstance(space["hits"].sample(np.random.default_rng(s)), int) for s in range(5))
    assert space["k"].sample(np.random.default_rng(3)) == space["k"].sample(np.random.default_rng(3))


@pytest.mark.parametrize("kwargs", [{}, {"low": 2.0, "high": 1.0}, {"low": 0.0, "high": 1.0, "log": True}])
def test_tunable_rejects_a_bad_range(kwargs):
    with pytest.raises(ConfigError):
        tunable(1.0, **kwargs)


def test_search_is_seeded_starts_from_the_defaults_and_keeps_the_best():
    tune = _tune()
    space = {("detection", n): d for n, d in search_space(Example).items()}
    start = {("detection", "k"): 2.0, ("detection", "area"): 0.002, ("detection", "hits"): 2,
             ("detection", "flag"): True, ("detection", "mode"): "a"}

    def score(values):  # a known optimum: k = 4.5
        return -abs(values[("detection", "k")] - 4.5)

    runs = [tune.search(space, start, score, trials=6, seed=7, log=lambda _: None) for _ in range(2)]
    assert runs[0] == runs[1]  # same seed, same candidates, same scores
    assert runs[0][0]["values"] == start and runs[0][0]["phase"] == "defaults"
    assert [t["phase"] for t in runs[0]] == ["defaults"] + ["random"] * 6 + ["local"] * 6
    best = tune.best_trial(runs[0])
    assert best["score"] == max(t["score"] for t in runs[0]) and best["score"] > score(start)
    other = tune.search(space, start, score, trials=6, seed=8, log=lambda _: None)
    assert other != runs[0]
    # a tie goes to the earliest trial, so the code defaults win against an equal candidate
    flat = tune.search(space, start, lambda v: 1.0, trials=3, seed=0, log=lambda _: None)
    assert tune.best_trial(flat)["trial"] == 0


def test_local_candidates_stay_in_range():
    tune = _tune()
    space = {("detection", n): d for n, d in search_space(Example).items()}
    centre = {("detection", "k"): 6.0, ("detection", "area"): 0.0005, ("detection", "hits"): 4,
              ("detection", "flag"): True, ("detection", "mode"): "b"}
    rng = np.random.default_rng(0)
    for _ in range(30):
        c = tune.near_candidate(space, centre, rng)
        assert 1.0 <= c[("detection", "k")] <= 6.0 and 0.0005 <= c[("detection", "area")] <= 0.008
        assert c[("detection", "hits")] in (1, 2, 3, 4)


def test_detection_score_cannot_be_gamed_by_finding_nothing():
    tune = _tune()
    nothing = {"J": 0.0, "precision": 1.0, "recall": 0.0, "idf1": 0.0}
    assert tune.detection_score(nothing) == 0.0
    assert tune.detection_score({"J": 0.6, "precision": 0.5, "recall": 0.5, "idf1": 0.3}) == pytest.approx(1.4 / 3)


def test_tuned_file_round_trips_and_the_default_preset_carries_it(tmp_path):
    from flowavoid.presets import DEFAULT, TUNED_PATH, read_tuned

    tune = _tune()
    path = tune.write_tuned(tmp_path / "t.toml", {"detection": {"k_mad": 2.5, "otsu": False},
                                                 "tracking": {"min_hits": 3}}, ["a header"])
    assert path.read_text().startswith("# a header\n")
    assert read_tuned(path) == {"detection": {"k_mad": 2.5, "otsu": False}, "tracking": {"min_hits": 3}}
    assert read_tuned(tmp_path / "missing.toml") == {}
    with pytest.raises(ConfigError, match="missing"):
        read_tuned(tmp_path / "missing.toml", required=True)
    (tmp_path / "bad.toml").write_text("[detection]\nk_mad = 2\n")
    with pytest.raises(ConfigError):
        read_tuned(tmp_path / "bad.toml")
    committed = read_tuned(TUNED_PATH)
    for section, params in committed.items():
        assert DEFAULT[section]["params"].items() >= params.items()


def test_committed_tuned_values_cover_exactly_the_declared_space_and_validate():
    from flowavoid.config import load_config
    from flowavoid.presets import TUNED_PATH, read_tuned

    tune = _tune()
    committed = read_tuned(TUNED_PATH)
    if not committed:
        pytest.skip("no presets/tuned.toml committed yet (python benchmarks/tune.py writes it)")
    space = tune.space_of(tune.DETECTION_SECTIONS + tune.PLANNER_SECTIONS)
    assert {(s, n) for s, p in committed.items() for n in p} <= set(space)
    for section in tune.DETECTION_SECTIONS:
        assert set(committed.get(section, {})) == {n for s, n in space if s == section}
    config = load_config(preset="default")
    assert config.detection.params.items() >= committed["detection"].items()


def test_the_space_is_declared_on_the_default_pipelines_components():
    tune = _tune()
    space = tune.space_of(tune.DETECTION_SECTIONS)
    assert ("detection", "k_mad") in space and ("detection", "min_area_frac") in space
    defaults = tune.code_defaults(space)
    assert defaults[("detection", "k_mad")] == tune.component("detection").Settings().k_mad
    assert tune.overrides_of({("detection", "k_mad"): 3.0, ("tracking", "min_hits"): 1}) == \
        {"detection": {"params": {"k_mad": 3.0}}, "tracking": {"params": {"min_hits": 1}}}
