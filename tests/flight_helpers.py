"""Shared by the flight-loop and ground-station tests: a small real pipeline and spying vehicles."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from flowavoid.config import PipelineConfig, merge_config
from flowavoid.pipeline import Pipeline
from flowavoid.types import Command
from flowavoid.vehicles.dryrun import DryRunVehicle
from flowavoid.vehicles.tello import TelloVehicle

#: The flow backend of the flight tests (fast; what the default preset uses).
TEST_FLOW = "dis_fast"


def flow_backend_name() -> str:
    return TEST_FLOW


def make_pipeline(**overrides: Any) -> Pipeline:
    """Processing at 160 px wide, baseline detector, Kalman tracker, the threat planner."""
    cfg = {"name": "flight-test", "preprocess": {"max_width": 160}, "flow": {"name": flow_backend_name()},
           "detection": {"name": "baseline"}, "tracking": {"name": "kalman"}, "planner": {"name": "threat"}}
    return Pipeline(PipelineConfig.model_validate(merge_config(cfg, overrides)).check())


class _Spy:
    """Records, for every command, when it was sent and when the newest frame it had was captured.

    ``captured`` is taken from the vehicle's own report (``now - frame_age_s`` when a frame is
    first seen), so the check is independent of the flight loop's bookkeeping.
    """

    def _spy_init(self) -> None:
        self.spy_sent: list[tuple[float, Command, float]] = []  # (monotonic time, command, newest frame capture time)
        self._seen: Any = None
        self._captured = float("-inf")

    def _spy_observe(self, obs: Any) -> None:
        frame = obs.frame
        if frame is not None and frame is not self._seen:
            self._seen = frame
            self._captured = time.monotonic() - obs.frame_age_s

    def spy_motion_delays(self) -> list[float]:
        """Seconds between each motion command and the capture of the newest frame before it."""
        return [t - captured for t, c, captured in self.spy_sent if c.is_motion]


class SpyDryRun(DryRunVehicle, _Spy):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._spy_init()

    def _reset(self, seed):  # type: ignore[no-untyped-def]
        obs = super()._reset(seed)
        self._spy_observe(obs)
        return obs

    def _step(self, command):  # type: ignore[no-untyped-def]
        self.spy_sent.append((time.monotonic(), command, self._captured))
        result = super()._step(command)
        self._spy_observe(result.observation)
        return result


class SpyTello(TelloVehicle, _Spy):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._spy_init()

    def _reset(self, seed):  # type: ignore[no-untyped-def]
        obs = super()._reset(seed)
        self._spy_observe(obs)
        return obs

    def _step(self, command):  # type: ignore[no-untyped-def]
        # the newest frame the adapter holds right now, as the Tello would have it
        frame, received_s = self._link.newest_frame()
        if frame is not None and frame is not self._seen:
            self._seen, self._captured = frame, received_s
        self.spy_sent.append((time.monotonic(), command, self._captured))
        result = super()._step(command)
        self._spy_observe(result.observation)
        return result


def wait_for(predicate: Callable[[], bool], timeout_s: float = 2.0) -> bool:
    """Poll ``predicate`` every 10 ms until it holds or ``timeout_s`` passes; its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()
