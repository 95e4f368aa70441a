"""Stage 5: tracking and threat. Obstacles keep their identity; each gets bearing and time to contact."""

from flowavoid.tracking.base import TRACKERS, Tracker

__all__ = ["TRACKERS", "Tracker"]
