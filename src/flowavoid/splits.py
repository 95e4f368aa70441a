"""Tuning and validation data, declared in one place.

Every number this project publishes is measured on data its settings were not chosen on. This
module is the single place that says which data is which; benchmarks, the tuning script and
the training scripts ask it, and every results entry records the split it was measured on.

* **Simulator seeds.** Seeds in :data:`SIM_TUNING_SEEDS` are free for parameter sweeps and for
  generating training data (:data:`SIM_TRAINING_SEEDS`, a sub-range, keeps generated training
  clips apart from the worlds sweeps fly in). Seeds in :data:`SIM_VALIDATION_SEEDS` are only
  ever reported, never tuned or trained on.
* **Real footage.** No real sequence is used for training. :data:`TUNING_SEQUENCES` names the
  four DAVIS-2016 sequences the first release's detector sweeps were run on (blackswan,
  car-roundabout, dog, paragliding-launch): the residual detector's defaults were chosen on
  them, so they are tuning data and are reported apart. CDnet highway, the only static-camera
  sample, was swept on too (the residual detector's static-camera settings), so it is tuning data
  as well. The other DAVIS sequences, and any sequence a user adds, are validation data; the
  headlines use only those. DAVIS results are
  reported per sequence and as a mean with its spread over sequences.

>>> split_of_sim_seed(3)
'tuning'
>>> split_of_sim_seed(1005)
'validation'
>>> split_of_sequence("davis", "blackswan")
'tuning'
>>> split_of_sequence("davis", "parkour")
'validation'
>>> require_validation_seeds([1000, 1001])
[1000, 1001]
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Literal

from flowavoid.errors import ConfigError

__all__ = [
    "Split",
    "TUNING",
    "VALIDATION",
    "SIM_TUNING_SEEDS",
    "SIM_TRAINING_SEEDS",
    "SIM_VALIDATION_SEEDS",
    "TUNING_SEQUENCES",
    "split_of_sim_seed",
    "split_of_sequence",
    "sequences_in_split",
    "require_validation_seeds",
    "require_tuning_seeds",
    "validation_seeds",
    "tuning_seeds",
]

Split = Literal["tuning", "validation"]
TUNING: Split = "tuning"
VALIDATION: Split = "validation"

#: Simulator seeds that sweeps, tuning and training may use (the old sweeps used 0-9).
SIM_TUNING_SEEDS = range(0, 1000)
#: The part of the tuning seeds kept for generating training clips for learned models.
SIM_TRAINING_SEEDS = range(100, 1000)
#: Simulator seeds that are only ever reported.
SIM_VALIDATION_SEEDS = range(1000, 2000)

#: Real sequences used for tuning, by data set (the first release's sweeps); everything else is validation.
TUNING_SEQUENCES: dict[str, frozenset[str]] = {
    "davis": frozenset({"blackswan", "car-roundabout", "dog", "paragliding-launch"}),
    "cdnet": frozenset({"highway"}),
    "middlebury": frozenset(),
    "sintel": frozenset(),
}


def split_of_sim_seed(seed: int) -> Split:
    """The split a simulator seed belongs to; a seed in neither declared range is an error."""
    if seed in SIM_TUNING_SEEDS:
        return TUNING
    if seed in SIM_VALIDATION_SEEDS:
        return VALIDATION
    raise ConfigError(
        f"simulator seed {seed} is in no declared split: tuning seeds are "
        f"{SIM_TUNING_SEEDS.start}-{SIM_TUNING_SEEDS.stop - 1}, validation seeds "
        f"{SIM_VALIDATION_SEEDS.start}-{SIM_VALIDATION_SEEDS.stop - 1}",
        key="seeds",
    )


def split_of_sequence(dataset: str, sequence: str) -> Split:
    """The split of a real sequence: tuning only if :data:`TUNING_SEQUENCES` names it."""
    return TUNING if sequence in TUNING_SEQUENCES.get(dataset.lower(), frozenset()) else VALIDATION


def sequences_in_split(dataset: str, names: Iterable[str], split: Split) -> list[str]:
    """The sequences of ``names`` that belong to ``split``, sorted.

    >>> sequences_in_split("davis", ["parkour", "dog", "bmx-trees"], "validation")
    ['bmx-trees', 'parkour']
    """
    return sorted(n for n in names if split_of_sequence(dataset, n) == split)


def _require(seeds: Iterable[int], wanted: Split) -> list[int]:
    seed_list = [int(s) for s in seeds]
    wrong = [s for s in seed_list if split_of_sim_seed(s) != wanted]
    if wrong:
        raise ConfigError(
            f"expected {wanted} seeds only, got {len(wrong)} from another split (first: {wrong[0]})",
            key="seeds",
        )
    return seed_list


def require_validation_seeds(seeds: Iterable[int]) -> list[int]:
    """``seeds`` as a list, or :class:`ConfigError` if any of them is a tuning seed."""
    return _require(seeds, VALIDATION)


def require_tuning_seeds(seeds: Iterable[int]) -> list[int]:
    """``seeds`` as a list, or :class:`ConfigError` if any of them is a validation seed."""
    return _require(seeds, TUNING)


def validation_seeds(count: int, *, offset: int = 0) -> list[int]:
    """The first ``count`` validation seeds after ``offset``.

    >>> validation_seeds(3)
    [1000, 1001, 1002]
    """
    return _take(SIM_VALIDATION_SEEDS, count, offset)


def tuning_seeds(count: int, *, offset: int = 0) -> list[int]:
    """The first ``count`` tuning seeds after ``offset``.

    >>> tuning_seeds(2, offset=5)
    [5, 6]
    """
    return _take(SIM_TUNING_SEEDS, count, offset)


def _take(seeds: range, count: int, offset: int) -> list[int]:
    if count < 0 or offset < 0 or offset + count > len(seeds):
        raise ConfigError(f"expected 0 <= offset + count <= {len(seeds)}, got offset {offset}, count {count}")
    return list(seeds[offset : offset + count])
