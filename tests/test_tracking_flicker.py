"""Flickers are not objects that stopped: ``hold_min_hits`` (issue 12, the tello sensor profile)."""

import numpy as np

from flowavoid.tracking.kalman import KalmanTracker
from flowavoid.types import Detections

DT = 1 / 15


def dets(*boxes):
    if not boxes:
        return Detections.empty()
    b = np.array(boxes, np.float32)
    return Detections(b, np.ones(len(b), np.float32))


def box(cx, cy, w, h):
    return [cx - (w - 1) / 2, cy - (h - 1) / 2, cx + (w - 1) / 2, cy + (h - 1) / 2]


def alive_after_vanishing(tracker, hits, misses=8):
    """Tracks left ``misses`` frames after a box seen ``hits`` frames in a row disappears."""
    for k in range(hits):
        tracker.update(dets(box(80, 60, 20, 20)), k * DT)
    out = ()
    for k in range(hits, hits + misses):
        out = tracker.update(dets(), k * DT)
    return out


def test_a_flicker_confirmed_by_a_few_frames_dies_instead_of_being_held():
    held_by_default = alive_after_vanishing(KalmanTracker(hold_s=2.0), hits=3)
    assert len(held_by_default) == 1 and held_by_default[0].held  # the old behaviour: held 2 s
    assert alive_after_vanishing(KalmanTracker(hold_s=2.0, hold_min_hits=8), hits=3) == ()


def test_an_established_track_is_still_held_through_a_stop():
    out = alive_after_vanishing(KalmanTracker(hold_s=2.0, hold_min_hits=8), hits=10)
    assert len(out) == 1 and out[0].held and out[0].track_id == 1


def test_hold_min_hits_below_min_hits_changes_nothing():
    a = alive_after_vanishing(KalmanTracker(hold_s=2.0, min_hits=2, hold_min_hits=1), hits=3)
    b = alive_after_vanishing(KalmanTracker(hold_s=2.0, min_hits=2), hits=3)
    assert [t.track_id for t in a] == [t.track_id for t in b] == [1]
