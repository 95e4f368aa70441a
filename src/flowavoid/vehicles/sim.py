"""The simulator as a vehicle: ``VEHICLES.create("sim", scenario="park")``.

The class lives in :mod:`flowavoid.sim.env`; importing this module registers it without
importing PyBullet (that happens when a scene is built, at ``reset``).
"""

from __future__ import annotations

from flowavoid.sim.env import SimEnv
from flowavoid.vehicles.base import VEHICLES

__all__ = ["SimEnv"]

VEHICLES.register("sim", aliases=("simulator",))(SimEnv)
