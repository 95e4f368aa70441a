"""Stage 6: avoidance. Planners turn threats into commands, under a safety supervisor."""

from flowavoid.avoidance.base import PLANNERS, Planner, PlannerInput

__all__ = ["PLANNERS", "Planner", "PlannerInput"]
