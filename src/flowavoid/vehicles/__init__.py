"""Stage 7: vehicles. Dry-run, the simulator, a DJI Tello or a MAVLink autopilot, behind one interface."""

from flowavoid.vehicles.base import VEHICLES, Observation, StepResult, Vehicle

__all__ = ["VEHICLES", "Observation", "StepResult", "Vehicle"]
