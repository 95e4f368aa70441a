"""A vehicle that moves nothing: it logs every command and integrates a kinematic state.

The dry-run vehicle is the default everywhere a real drone could be named.  It lets the whole
pipeline run (planner, supervisor, events log) against a video file, a camera or no video at
all, and shows what *would* have been sent::

    with DryRunVehicle(source=open_source("clip.mp4")) as vehicle:
        obs = vehicle.reset(seed=0)
        result = vehicle.step(Command(forward_mps=0.5, label=CommandLabel.FORWARD))
        vehicle.commands  # [Command(...)]

Kinematics: each step moves a point by the commanded body-frame velocity for ``dt_s`` seconds
(no inertia), in a world frame whose x axis is the heading at reset, y to the right of it and z
up.  ``reset`` "takes off" to ``takeoff_height_m``; ``LAND`` and ``STOP`` end the episode.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from pydantic import Field

from flowavoid.errors import ShapeError
from flowavoid.settings import Settings
from flowavoid.types import Command, CommandLabel, Telemetry
from flowavoid.vehicles.base import VEHICLES, FrameFeed, Observation, StepResult, Vehicle

log = logging.getLogger(__name__)

__all__ = ["DryRunVehicle"]


@VEHICLES.register("dryrun", aliases=("dry-run", "none"))
class DryRunVehicle(Vehicle):
    """Log commands, integrate a simple kinematic state, optionally replay a frame source.

    Parameters
    ----------
    settings, **overrides:
        See :class:`DryRunVehicle.Settings`.
    source:
        Optional :class:`~flowavoid.frames.base.FrameSource` (or any iterable of
        :class:`~flowavoid.types.Frame`); each ``reset`` starts iterating it again and each
        ``step`` hands over its next frame.  When it runs out the step is ``truncated``.
        Without a source observations carry no frame (``frame_age_s`` is ``inf``).

    Attributes
    ----------
    commands:
        Every command given to :meth:`step` since the last :meth:`reset`, in order.
    """

    summary = "Dry run: logs commands, moves nothing, optional frames from a source"
    real = False

    class Settings(Settings):
        dt_s: float = Field(1.0 / 30.0, gt=0.0, le=10.0,
                            description="Simulated seconds per step for the kinematic integration")
        takeoff_height_m: float = Field(1.0, ge=0.0, le=100.0,
                                        description="Height reached at reset (a simulated take-off)")
        battery_pct: float = Field(100.0, ge=0.0, le=100.0, description="Battery charge at reset")
        battery_drain_pct_per_s: float = Field(0.0, ge=0.0,
                                               description="Battery drain per simulated second")
        max_steps: int = Field(0, ge=0, description="Truncate the episode after this many steps (0: never)")
        land_speed_mps: float = Field(0.5, gt=0.0, description="Descent speed after a LAND command")

    def __init__(self, settings: Any = None, *, source: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        if source is not None and not hasattr(source, "__iter__"):
            raise ShapeError(f"DryRunVehicle: expected source to be a FrameSource or an iterable of Frames, "
                             f"got {type(source).__name__}")
        self.source = source
        self.commands: list[Command] = []
        self._feed = FrameFeed("DryRunVehicle")
        self._steps = 0
        self._time_s = 0.0
        self._position = [0.0, 0.0, 0.0]
        self._yaw_deg = 0.0
        self._velocity = (0.0, 0.0, 0.0)
        self._battery_pct = self.settings.battery_pct
        self._flying = False
        self._landing = False

    # ------------------------------------------------------------------ lifecycle

    def _reset(self, seed: int | None) -> Observation:
        s = self.settings
        self.commands = []
        self._steps = 0
        self._time_s = 0.0
        self._position = [0.0, 0.0, s.takeoff_height_m]
        self._yaw_deg = 0.0
        self._velocity = (0.0, 0.0, 0.0)
        self._battery_pct = s.battery_pct
        self._flying = s.takeoff_height_m > 0.0
        self._landing = False
        self._feed.start(self.source)
        return self._observation()

    def _step(self, command: Command) -> StepResult:
        s = self.settings
        self.commands.append(command)
        log.info("dry run: %s", command.to_json())
        self._steps += 1
        self._time_s += s.dt_s
        self._battery_pct = max(0.0, self._battery_pct - s.battery_drain_pct_per_s * s.dt_s)
        terminated = False
        if command.label is CommandLabel.STOP:
            self._velocity = (0.0, 0.0, 0.0)
            self._position[2] = 0.0
            self._flying = False
            terminated = True
        elif command.label is CommandLabel.LAND or self._landing:
            self._landing = True
            self._velocity = (0.0, 0.0, -s.land_speed_mps)
            self._position[2] = max(0.0, self._position[2] - s.land_speed_mps * s.dt_s)
            if self._position[2] <= 0.0:
                self._velocity = (0.0, 0.0, 0.0)
                self._flying = False
                terminated = True
        elif command.label in (CommandLabel.HOVER, CommandLabel.BRAKE):
            self._velocity = (0.0, 0.0, 0.0)
        else:
            self._integrate(command, s.dt_s)
        truncated = False
        if self._feed.active:
            truncated = not self._feed.advance()
        if s.max_steps and self._steps >= s.max_steps:
            truncated = True
        info = {"steps": self._steps, "landed": not self._flying}
        return StepResult(self._observation(), terminated=terminated, truncated=truncated and not terminated,
                          info=info)

    def _close(self) -> None:
        self._feed.stop()
        self._flying = False

    # ------------------------------------------------------------------ keep-alive parity

    def needs_keepalive(self, now: float | None = None) -> bool:
        """Always False: nothing on the other end times out.  Same method as the real adapters."""
        return False

    def keepalive(self) -> None:
        """Nothing to keep alive; present so a supervisor can treat every vehicle alike."""

    # ------------------------------------------------------------------ internals

    def _integrate(self, command: Command, dt_s: float) -> None:
        yaw_mid = math.radians(self._yaw_deg + 0.5 * command.yaw_rate_dps * dt_s)
        fwd, right = command.forward_mps, command.lateral_mps
        self._position[0] += (fwd * math.cos(yaw_mid) - right * math.sin(yaw_mid)) * dt_s
        self._position[1] += (fwd * math.sin(yaw_mid) + right * math.cos(yaw_mid)) * dt_s
        self._position[2] = max(0.0, self._position[2] + command.vertical_mps * dt_s)
        self._yaw_deg = (self._yaw_deg + command.yaw_rate_dps * dt_s + 180.0) % 360.0 - 180.0
        self._velocity = (fwd, right, command.vertical_mps if self._position[2] > 0.0 else 0.0)
        if self._position[2] > 0.0:
            self._flying = True

    def _observation(self) -> Observation:
        telemetry = Telemetry(
            timestamp_s=self._time_s,
            battery_pct=self._battery_pct,
            height_m=self._position[2],
            roll_deg=0.0,
            pitch_deg=0.0,
            yaw_deg=self._yaw_deg,
            forward_mps=self._velocity[0],
            lateral_mps=self._velocity[1],
            vertical_mps=self._velocity[2],
            position_m=(self._position[0], self._position[1], self._position[2]),
            armed=self._flying,
            flying=self._flying,
            mode="dryrun",
        )
        return Observation(self._feed.frame, telemetry, self._feed.age_s(), {"dry_run": True})
