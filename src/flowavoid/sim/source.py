"""The ``"sim"`` frame source: frames of a scripted flight through a scenario.

``open_source("sim:park")`` plays the park scenario flown by a pilot from
:mod:`flowavoid.sim.pilots` (by default the privileged ``oracle``, which avoids obstacles, so
the clip shows moving objects rather than a crash), until the goal, a collision or
``frames`` frames.  The ground truth of each frame is kept in :attr:`SimSource.truth` (the
latest :class:`~flowavoid.sim.truth.FrameTruth`) and :attr:`SimSource.flow_truth`.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from pydantic import Field

from flowavoid.frames.base import SOURCES, FrameSource
from flowavoid.settings import Settings

__all__ = ["SimSource"]


@SOURCES.register("sim", aliases=("simulator",))
class SimSource(FrameSource):
    """Frames rendered by the simulator along a scripted flight."""

    can_read_ahead = False  # truth and flow_truth are the newest frame's: read ahead, they would not match

    class Settings(Settings):
        scenario: str = Field("park", description="Scenario name (see `flowavoid sim list`)")
        seed: int = Field(0, ge=0, description="Scenario seed")
        frames: int = Field(300, ge=1, le=100000, description="Stop after this many frames")
        pilot: str = Field("oracle", description="Scripted flight: oracle, straight, weave or hover")
        speed_mps: float = Field(1.2, ge=0.0, le=5.0, description="Cruise speed of the pilot")
        width: int = Field(320, ge=16, le=4096, description="Image width in pixels")
        height: int = Field(240, ge=16, le=4096, description="Image height in pixels")
        hfov_deg: float = Field(82.6, ge=10.0, le=170.0, description="Horizontal field of view")
        fps: float = Field(15.0, gt=0.0, le=240.0, description="Frames per second (simulated)")
        truth: bool = Field(True, description="Compute the exact flow of every frame pair")

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        from flowavoid.sim.pilots import PILOTS
        from flowavoid.sim.scenarios import SCENARIOS

        SCENARIOS.resolve(self.settings.scenario)
        if self.settings.pilot not in PILOTS:
            from flowavoid.errors import ConfigError

            raise ConfigError(f"sim source pilot: expected one of {', '.join(PILOTS)}, got {self.settings.pilot!r}",
                              key="pilot")
        self.fps = self.settings.fps
        self.truth = None
        self.flow_truth = None
        self.last_info: dict[str, Any] = {}

    @property
    def name(self) -> str:
        s = self.settings
        return f"sim:{s.scenario} (seed {s.seed}, {s.pilot} pilot)"

    def _frames(self) -> Iterator[tuple[int, float, np.ndarray | None, str]]:
        from flowavoid.sim.env import SimEnv
        from flowavoid.sim.pilots import make_pilot

        s = self.settings
        env = SimEnv(scenario=s.scenario, width=s.width, height=s.height, hfov_deg=s.hfov_deg, fps=s.fps,
                     flow_truth=s.truth, max_time_s=s.frames / s.fps + 1.0)
        try:
            obs = env.reset(seed=s.seed)
            pilot = make_pilot(s.pilot, env, speed_mps=s.speed_mps)
            pilot.reset()
            for i in range(s.frames):
                if self._closed:
                    return
                self.truth = env.truth()
                self.flow_truth = env.flow_truth()
                self.last_info = env.episode_info()
                yield obs.frame.index, obs.frame.timestamp_s, obs.frame.image, "bgr"
                if i == s.frames - 1:
                    return
                result = env.step(pilot.process(obs.frame, obs.telemetry).command)
                obs = result.observation
                if result.terminated or result.truncated:
                    self.truth = env.truth()
                    self.flow_truth = env.flow_truth()
                    self.last_info = result.info
                    yield obs.frame.index, obs.frame.timestamp_s, obs.frame.image, "bgr"
                    return
        finally:
            env.close()
