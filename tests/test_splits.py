"""flowavoid.splits: one declaration of tuning and validation data, and every committed result names its split."""

import json
from pathlib import Path

import pytest

from flowavoid.errors import ConfigError
from flowavoid.splits import (
    SIM_TRAINING_SEEDS,
    SIM_TUNING_SEEDS,
    SIM_VALIDATION_SEEDS,
    TUNING_SEQUENCES,
    sequences_in_split,
    require_tuning_seeds,
    require_validation_seeds,
    split_of_sequence,
    split_of_sim_seed,
    tuning_seeds,
    validation_seeds,
)

RESULTS = Path(__file__).resolve().parent.parent / "benchmarks" / "results"


def test_the_seed_ranges_are_disjoint_and_training_lies_inside_tuning():
    assert not set(SIM_TUNING_SEEDS) & set(SIM_VALIDATION_SEEDS)
    assert set(SIM_TRAINING_SEEDS) <= set(SIM_TUNING_SEEDS)
    assert split_of_sim_seed(0) == split_of_sim_seed(999) == "tuning"
    assert split_of_sim_seed(1000) == split_of_sim_seed(1999) == "validation"
    for seed in (-1, 2000):
        with pytest.raises(ConfigError):
            split_of_sim_seed(seed)


def test_only_the_swept_sequences_are_tuning_data():
    assert TUNING_SEQUENCES["davis"] == {"blackswan", "car-roundabout", "dog", "paragliding-launch"}
    assert TUNING_SEQUENCES["cdnet"] == {"highway"}
    assert all(not names for key, names in TUNING_SEQUENCES.items() if key not in ("davis", "cdnet"))
    for dataset, seq in (("davis", "parkour"), ("cdnet", "pedestrians"), ("DAVIS", "bmx-trees"), ("kitti", "x")):
        assert split_of_sequence(dataset, seq) == "validation"
    assert split_of_sequence("DAVIS", "dog") == split_of_sequence("cdnet", "highway") == "tuning"
    names = ["blackswan", "bmx-trees", "breakdance", "car-roundabout", "car-shadow", "dog", "paragliding-launch",
             "parkour"]
    assert sequences_in_split("davis", names, "validation") == ["bmx-trees", "breakdance", "car-shadow", "parkour"]
    assert len(sequences_in_split("davis", names, "tuning")) == 4


def test_require_refuses_seeds_of_the_other_split():
    assert require_validation_seeds(range(1000, 1003)) == [1000, 1001, 1002]
    assert require_tuning_seeds([5]) == [5]
    with pytest.raises(ConfigError, match="validation"):
        require_validation_seeds([1000, 3])
    with pytest.raises(ConfigError, match="tuning"):
        require_tuning_seeds([1500])
    assert validation_seeds(2, offset=100) == [1100, 1101] and tuning_seeds(1) == [0]
    with pytest.raises(ConfigError):
        validation_seeds(1001)


def _results():
    return [(p.name, json.loads(p.read_text())) for p in sorted(RESULTS.glob("*.json"))]


def test_every_result_written_with_the_protocol_names_a_split_and_a_commit():
    """Files written since the protocol (they carry ``git_commit``) must name a real split."""
    recorded = [(name, doc) for name, doc in _results() if "git_commit" in doc]
    for name, doc in recorded:
        assert doc["split"] in ("tuning", "validation"), name
        assert doc.get("split_detail"), name


def test_simulator_results_on_validation_seeds_only_use_validation_seeds():
    for name, doc in _results():
        if doc.get("split") != "validation":
            continue
        settings = doc.get("settings") or {}
        seeds = list(settings.get("seeds") or [])
        if "first_seed" in settings:
            seeds += list(range(settings["first_seed"], settings["first_seed"] + settings.get("episodes", 1)))
        seeds += list(settings.get("check_seeds") or [])
        assert all(split_of_sim_seed(int(s)) == "validation" for s in seeds), name
