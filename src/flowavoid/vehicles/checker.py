"""Conformance check that every environment and vehicle must pass.

Like Gymnasium's ``env_checker``: it drives a fresh instance through its lifecycle and raises
:class:`ConformanceError` naming the first rule broken.  The simulator, the dry-run vehicle and
the real-vehicle adapters (against their loopback emulators) all run it in the tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from flowavoid.errors import EnvironmentStateError, FlowavoidError
from flowavoid.types import Command, CommandLabel, Frame, Telemetry
from flowavoid.vehicles.base import Observation, StepResult, Vehicle

__all__ = [
    "CHECKS",
    "ConformanceError",
    "check_close_is_final",
    "check_context_manager_closes",
    "check_reset_observation",
    "check_reset_seed_determinism",
    "check_step_before_reset",
    "check_step_rejects_non_commands",
    "check_step_results",
    "check_vehicle",
]


class ConformanceError(FlowavoidError, AssertionError):
    """A vehicle broke the shared interface's contract."""


def _check_observation(obs: object, where: str) -> Observation:
    if not isinstance(obs, Observation):
        raise ConformanceError(f"{where}: expected an Observation, got {type(obs).__name__}")
    if obs.frame is not None and not isinstance(obs.frame, Frame):
        raise ConformanceError(f"{where}: observation.frame must be a Frame or None, got {type(obs.frame).__name__}")
    if not isinstance(obs.telemetry, Telemetry):
        raise ConformanceError(f"{where}: observation.telemetry must be a Telemetry")
    if not (obs.frame_age_s >= 0.0 or math.isinf(obs.frame_age_s)):
        raise ConformanceError(f"{where}: frame_age_s must be >= 0, got {obs.frame_age_s}")
    if obs.frame is None and math.isfinite(obs.frame_age_s):
        raise ConformanceError(f"{where}: frame_age_s must be inf when there is no frame")
    return obs


def check_step_before_reset(vehicle: Vehicle) -> None:
    """``step()`` on a fresh vehicle raises EnvironmentStateError."""
    try:
        vehicle.step(Command.hover())
    except EnvironmentStateError:
        return
    raise ConformanceError("step() before reset() must raise EnvironmentStateError")


def check_reset_observation(vehicle: Vehicle, *, seed: int, needs_frames: bool, where: str = "reset()") -> Observation:
    """``reset()`` returns a well-formed Observation (with a BGR frame when the vehicle has video)."""
    obs = _check_observation(vehicle.reset(seed=seed), where)
    if needs_frames and obs.frame is None:
        raise ConformanceError(f"{where}: the first observation has no frame")
    if obs.frame is not None and (obs.frame.image.ndim != 3 or obs.frame.image.shape[2] != 3):
        raise ConformanceError(f"{where}: frames must be BGR (H, W, 3), got {obs.frame.image.shape}")
    return obs


def check_step_rejects_non_commands(vehicle: Vehicle) -> None:
    """``step()`` refuses anything but a Command with TypeError."""
    try:
        vehicle.step("hover")  # type: ignore[arg-type]
    except TypeError:
        return
    raise ConformanceError("step() must reject anything but a Command with TypeError")


def check_step_results(vehicle: Vehicle, *, steps: int) -> None:
    """Hover steps return StepResults with well-formed observations and bool flags."""
    for i in range(steps):
        result = vehicle.step(Command(label=CommandLabel.HOVER, reason="conformance"))
        if not isinstance(result, StepResult):
            raise ConformanceError(f"step(): expected a StepResult, got {type(result).__name__}")
        _check_observation(result.observation, f"step() #{i}")
        if not isinstance(result.terminated, bool) or not isinstance(result.truncated, bool):
            raise ConformanceError("step(): terminated and truncated must be bools")
        if not isinstance(result.info, dict):
            raise ConformanceError(f"step(): info must be a dict, got {type(result.info).__name__}")
        if result.terminated or result.truncated:
            return


def check_close_is_final(vehicle: Vehicle) -> None:
    """``close()`` is idempotent, leaves the vehicle closed, and ``step()`` afterwards raises."""
    vehicle.close()
    vehicle.close()
    if not vehicle.is_closed:
        raise ConformanceError("close() must leave the vehicle closed")
    try:
        vehicle.step(Command.hover())
    except EnvironmentStateError:
        return
    raise ConformanceError("step() after close() must raise EnvironmentStateError")


def check_context_manager_closes(factory: Callable[[], Vehicle], *, seed: int) -> None:
    """Leaving a ``with`` block closes the vehicle."""
    with factory() as managed:
        managed.reset(seed=seed)
    if not managed.is_closed:
        raise ConformanceError("leaving a `with` block must close the vehicle")


def check_reset_seed_determinism(factory: Callable[[], Vehicle], *, seed: int) -> None:
    """Two instances reset with the same seed give identical first frames (simulators)."""
    import numpy as np

    a, b = factory(), factory()
    try:
        fa, fb = a.reset(seed=seed).frame, b.reset(seed=seed).frame
        if fa is None or fb is None or not np.array_equal(fa.image, fb.image):
            raise ConformanceError("two resets with the same seed gave different first frames")
    finally:
        a.close()
        b.close()


#: The named checks :func:`check_vehicle` runs, in order (each can also be run on its own).
CHECKS = (check_step_before_reset, check_reset_observation, check_step_rejects_non_commands, check_step_results,
          check_close_is_final, check_context_manager_closes, check_reset_seed_determinism)


def check_vehicle(factory: Callable[[], Vehicle], *, steps: int = 5, seed: int = 0,
                  check_determinism: bool = False, needs_frames: bool = True) -> None:
    """Run the named checks (:data:`CHECKS`) on vehicles made by ``factory``.

    Parameters
    ----------
    factory:
        Makes a fresh, un-reset vehicle.
    steps:
        Steps to take with a hover command.
    check_determinism:
        Also check that two instances reset with the same seed give identical first frames
        (simulators only).
    needs_frames:
        Require a frame in the observation after reset (False for vehicles without video,
        such as a MAVLink autopilot whose camera is elsewhere).

    Raises
    ------
    ConformanceError
        Naming the first rule broken.
    """
    vehicle = factory()
    if not isinstance(vehicle, Vehicle):
        raise ConformanceError(f"factory must return a Vehicle, got {type(vehicle).__name__}")
    try:
        check_step_before_reset(vehicle)
        check_reset_observation(vehicle, seed=seed, needs_frames=needs_frames)
        check_step_rejects_non_commands(vehicle)
        check_step_results(vehicle, steps=steps)
        check_reset_observation(vehicle, seed=seed, needs_frames=needs_frames, where="second reset()")
    finally:
        vehicle.close()
    check_close_is_final(vehicle)
    check_context_manager_closes(factory, seed=seed)
    if check_determinism:
        check_reset_seed_determinism(factory, seed=seed)
