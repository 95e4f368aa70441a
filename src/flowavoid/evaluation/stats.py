"""Uncertainty of reported numbers: Wilson intervals for rates, spread over sequences.

>>> wilson_interval(0, 0)
(0.0, 1.0)
>>> low, high = wilson_interval(18, 20)
>>> round(low, 3), round(high, 3)
(0.699, 0.972)
>>> spread([0.5, 0.7, 0.6]).mean
0.6
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from flowavoid.errors import ConfigError

__all__ = ["Rate", "Spread", "wilson_interval", "rate", "spread"]

Z_95 = 1.959963984540054


def wilson_interval(successes: int, trials: int, *, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (Wilson 1927; Brown, Cai and DasGupta 2001).

    Parameters
    ----------
    successes, trials : int
        Counts, ``0 <= successes <= trials``. With no trials the interval is ``(0, 1)``.
    z : float
        Normal quantile; the default gives a 95 % interval.

    Returns
    -------
    (low, high) : tuple of float
        Bounds in ``[0, 1]``.
    """
    if trials < 0 or successes < 0 or successes > trials:
        raise ConfigError(f"expected 0 <= successes <= trials, got {successes} of {trials}")
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class Rate:
    """A proportion with its count and 95 % Wilson interval."""

    successes: int
    trials: int
    value: float
    low: float
    high: float

    def as_dict(self) -> dict[str, float | int]:
        return {"successes": self.successes, "trials": self.trials, "rate": self.value,
                "wilson_low": self.low, "wilson_high": self.high}


def rate(successes: int, trials: int) -> Rate:
    """:class:`Rate` of ``successes`` in ``trials`` (value 0 with no trials)."""
    low, high = wilson_interval(successes, trials)
    return Rate(successes, trials, successes / trials if trials else 0.0, low, high)


@dataclass(frozen=True)
class Spread:
    """Mean, standard deviation, min and max of a per-sequence score."""

    count: int
    mean: float
    std: float
    min: float
    max: float

    def as_dict(self) -> dict[str, float | int]:
        return {"count": self.count, "mean": self.mean, "std": self.std, "min": self.min, "max": self.max}


def spread(values: Sequence[float]) -> Spread:
    """:class:`Spread` of finite ``values`` (NaN ones are left out); all NaN for none."""
    finite = [float(v) for v in values if math.isfinite(float(v))]
    if not finite:
        nan = float("nan")
        return Spread(0, nan, nan, nan, nan)
    mean = sum(finite) / len(finite)
    std = math.sqrt(sum((v - mean) ** 2 for v in finite) / len(finite))
    return Spread(len(finite), round(mean, 12), std, min(finite), max(finite))
