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

__all__ = ["ConformanceError", "check_vehicle"]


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


def check_vehicle(factory: Callable[[], Vehicle], *, steps: int = 5, seed: int = 0,
                  check_determinism: bool = False, needs_frames: bool = True) -> None:
    """Run the conformance rules on vehicles made by ``factory``.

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
    """
    vehicle = factory()
    if not isinstance(vehicle, Vehicle):
        raise ConformanceError(f"factory must return a Vehicle, got {type(vehicle).__name__}")
    try:
        try:
            vehicle.step(Command.hover())
        except EnvironmentStateError:
            pass
        else:
            raise ConformanceError("step() before reset() must raise EnvironmentStateError")
        obs = _check_observation(vehicle.reset(seed=seed), "reset()")
        if needs_frames and obs.frame is None:
            raise ConformanceError("reset(): the first observation has no frame")
        try:
            vehicle.step("hover")  # type: ignore[arg-type]
        except TypeError:
            pass
        else:
            raise ConformanceError("step() must reject anything but a Command with TypeError")
        for i in range(steps):
            result = vehicle.step(Command(label=CommandLabel.HOVER, reason="conformance"))
            if not isinstance(result, StepResult):
                raise ConformanceError(f"step(): expected a StepResult, got {type(result).__name__}")
            _check_observation(result.observation, f"step() #{i}")
            if not isinstance(result.terminated, bool) or not isinstance(result.truncated, bool):
                raise ConformanceError("step(): terminated and truncated must be bools")
            if result.terminated or result.truncated:
                break
        if needs_frames:
            frames = [o.frame for o in (obs,) if o.frame is not None]
            if frames and frames[0].image.shape[2] != 3:
                raise ConformanceError("frames must be BGR (H, W, 3)")
        obs2 = _check_observation(vehicle.reset(seed=seed), "second reset()")
        if needs_frames and obs2.frame is None:
            raise ConformanceError("second reset(): no frame")
    finally:
        vehicle.close()
    vehicle.close()  # idempotent
    if not vehicle.is_closed:
        raise ConformanceError("close() must leave the vehicle closed")
    try:
        vehicle.step(Command.hover())
    except EnvironmentStateError:
        pass
    else:
        raise ConformanceError("step() after close() must raise EnvironmentStateError")
    with factory() as managed:
        managed.reset(seed=seed)
    if not managed.is_closed:
        raise ConformanceError("leaving a `with` block must close the vehicle")
    if check_determinism:
        import numpy as np

        a, b = factory(), factory()
        try:
            fa, fb = a.reset(seed=seed).frame, b.reset(seed=seed).frame
            if fa is None or fb is None or not np.array_equal(fa.image, fb.image):
                raise ConformanceError("two resets with the same seed gave different first frames")
        finally:
            a.close()
            b.close()
