"""The conformance checker's named checks: each one catches a vehicle that breaks exactly its rule."""

from __future__ import annotations

from typing import Any

import pytest

from flowavoid.errors import EnvironmentStateError
from flowavoid.types import Command
from flowavoid.vehicles.base import Observation, StepResult, Vehicle
from flowavoid.vehicles.checker import (
    CHECKS,
    ConformanceError,
    check_close_is_final,
    check_context_manager_closes,
    check_reset_observation,
    check_step_before_reset,
    check_step_rejects_non_commands,
    check_step_results,
    check_vehicle,
)


class Good(Vehicle):
    summary = "a vehicle that follows every rule"

    def _reset(self, seed: int | None) -> Observation:
        return Observation(None)

    def _step(self, command: Command) -> StepResult:
        return StepResult(Observation(None))

    def _close(self) -> None:
        pass


class StepsBeforeReset(Good):
    def step(self, command: Any) -> StepResult:
        return self._step(command)


class BadObservation(Good):
    def _reset(self, seed: int | None) -> Observation:
        return "frame"  # type: ignore[return-value]


class FiniteAgeWithoutFrame(Good):
    def _reset(self, seed: int | None) -> Observation:
        return Observation(None, frame_age_s=0.1)


class TakesStrings(Good):
    def step(self, command: Any) -> StepResult:
        if self.is_closed or not self.is_ready:
            raise EnvironmentStateError("not ready")
        return self._step(command)


class IntFlags(Good):
    def _step(self, command: Command) -> StepResult:
        return StepResult(Observation(None), terminated=0)  # type: ignore[arg-type]


class NeverCloses(Good):
    def close(self) -> None:
        pass


def test_a_vehicle_that_follows_every_rule_passes() -> None:
    check_vehicle(Good, needs_frames=False)
    assert len(CHECKS) == len({c.__name__ for c in CHECKS}) and all(c.__name__.startswith("check_") for c in CHECKS)


@pytest.mark.parametrize(("cls", "check", "match"), [
    (StepsBeforeReset, lambda v: check_step_before_reset(v), "before reset"),
    (BadObservation, lambda v: check_reset_observation(v, seed=0, needs_frames=False), "expected an Observation"),
    (FiniteAgeWithoutFrame, lambda v: check_reset_observation(v, seed=0, needs_frames=False), "must be inf"),
    (Good, lambda v: check_reset_observation(v, seed=0, needs_frames=True), "no frame"),
    (TakesStrings, lambda v: (v.reset(), check_step_rejects_non_commands(v)), "TypeError"),
    (IntFlags, lambda v: (v.reset(), check_step_results(v, steps=2)), "bools"),
    (NeverCloses, lambda v: check_close_is_final(v), "closed"),
])
def test_each_check_names_the_rule_broken(cls: type[Vehicle], check: Any, match: str) -> None:
    with pytest.raises(ConformanceError, match=match):
        check(cls())
    with pytest.raises(ConformanceError):
        check_vehicle(cls, needs_frames=match == "no frame")


def test_context_manager_check() -> None:
    check_context_manager_closes(Good, seed=0)
    with pytest.raises(ConformanceError, match="with"):
        check_context_manager_closes(NeverCloses, seed=0)
