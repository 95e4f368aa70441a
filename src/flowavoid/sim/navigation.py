"""Where the goal lies, from what the drone reports: its position, or dead reckoning without one.

A Tello reports no position, only its body velocity (in whole dm/s) and yaw.  On the drone the
goal bearing then comes from integrating the reported velocity from the take-off point, which
drifts with the velocity's quantisation and delay; :class:`DeadReckoning` does exactly that, so
the closed loop under the ``tello`` sensor profile steers as the real drone would.

>>> from flowavoid.types import Telemetry
>>> nav = DeadReckoning()
>>> for t in (0.0, 1.0, 2.0):  # 1 m/s forward along the take-off heading
...     p = nav.update(Telemetry(timestamp_s=t, yaw_deg=0.0, forward_mps=1.0, lateral_mps=0.0))
>>> [round(float(v), 3) for v in p]
[2.0, 0.0]
>>> round(bearing_deg((2.0, 0.0), 0.0, (2.0, 5.0)), 1)  # goal straight to the right
90.0
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from flowavoid.types import Telemetry

__all__ = ["DeadReckoning", "bearing_deg"]


def bearing_deg(position_m: Sequence[float], yaw_deg: float, goal_m: Sequence[float]) -> float:
    """Bearing of ``goal_m`` from ``position_m`` (both ``(x forward at take-off, y right)``),
    in degrees from the nose of a drone heading ``yaw_deg`` (clockwise), positive right."""
    b = math.degrees(math.atan2(float(goal_m[1]) - float(position_m[1]), float(goal_m[0]) - float(position_m[0])))
    return (b - yaw_deg + 180.0) % 360.0 - 180.0


class DeadReckoning:
    """Position in the take-off frame from reported body velocity and yaw.

    Uses ``Telemetry.position_m`` where the vehicle reports one; otherwise integrates
    ``(forward_mps, lateral_mps)`` rotated by ``yaw_deg`` (trapezoidal in the velocity, the
    yaw at each report) over the telemetry timestamps.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._position = np.zeros(2)
        self._last: tuple[float, np.ndarray] | None = None
        self.measured = False

    @property
    def position_m(self) -> np.ndarray:
        """``(2,)`` current estimate, ``(x forward at take-off, y right)``."""
        return self._position.copy()

    def update(self, telemetry: Telemetry) -> np.ndarray:
        """Take one report; return the position estimate ``(2,)``."""
        if telemetry.position_m is not None:
            self._position = np.asarray(telemetry.position_m[:2], np.float64).copy()
            self.measured = True
            self._last = None
            return self.position_m
        self.measured = False
        t = float(telemetry.timestamp_s)
        if not (math.isfinite(t) and math.isfinite(telemetry.yaw_deg)):
            return self.position_m
        yaw = math.radians(telemetry.yaw_deg)
        f = telemetry.forward_mps if math.isfinite(telemetry.forward_mps) else 0.0
        r = telemetry.lateral_mps if math.isfinite(telemetry.lateral_mps) else 0.0
        # Forward along the heading, right at 90 degrees clockwise of it (y is to the right).
        velocity = np.array([f * math.cos(yaw) - r * math.sin(yaw), f * math.sin(yaw) + r * math.cos(yaw)])
        if self._last is not None and t > self._last[0]:
            self._position = self._position + 0.5 * (velocity + self._last[1]) * (t - self._last[0])
        self._last = (t, velocity)
        return self.position_m
