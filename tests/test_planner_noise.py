"""The threat planner under a noisy view: many small boxes of unknown distance (issue 12)."""

from __future__ import annotations

import math

import pytest

from flowavoid.avoidance import PlannerInput
from flowavoid.avoidance.planner import ThreatPlanner, direction_costs
from flowavoid.types import CameraModel, CommandLabel, Threat

CAMERA = CameraModel(320, 240)
KW = dict(sigma_deg=15.0, ttc_horizon_s=4.0, unknown_ttc_urgency=0.15)


def blob(bearing=0.0, ttc=math.inf, corridor=True, confidence=1.0, size=4.0, tid=1) -> Threat:
    return Threat(bearing_deg=bearing, elevation_deg=0.0, ttc_s=ttc, in_corridor=corridor,
                  confidence=confidence, track_id=tid, size_deg=size)


def test_unknown_ttc_threats_count_once_per_direction_with_max():
    blobs = [blob(bearing=b, tid=i) for i, b in enumerate((-6.0, 0.0, 6.0, 10.0))]
    summed = direction_costs(blobs, {"forward": (0.0, 0.0)}, **KW)["forward"]
    once = direction_costs(blobs, {"forward": (0.0, 0.0)}, unknown_ttc_combine="max", **KW)["forward"]
    assert summed == pytest.approx(4 * 0.15)
    assert once == pytest.approx(0.15)


def test_threats_with_a_time_to_contact_still_add_up_under_max():
    timed = [blob(ttc=2.0, tid=1), blob(ttc=2.0, tid=2)]  # urgency 0.5 each
    unknown = blob(tid=3)
    costs = direction_costs([*timed, unknown], {"forward": (0.0, 0.0)}, unknown_ttc_combine="max", **KW)
    assert costs["forward"] == pytest.approx(0.5 + 0.5 + 0.15)


def test_max_keeps_the_largest_unknown_urgency_close_included():
    close = Threat(**{**blob(size=30.0).__dict__, "close": True})
    costs = direction_costs([blob(), close, blob(tid=4)], {"forward": (0.0, 0.0)}, close_urgency=0.7,
                            unknown_ttc_combine="max", **KW)
    assert costs["forward"] == pytest.approx(0.7)


def test_bad_combine_is_refused():
    with pytest.raises(ValueError, match="unknown_ttc_combine"):
        direction_costs([blob()], {"forward": (0.0, 0.0)}, unknown_ttc_combine="mean", **KW)


def test_the_max_combination_keeps_moving_through_a_cloud_of_small_unknown_blobs():
    """Eight small blobs of unknown distance, spread over the view (a compressed stream's
    residue): summed, the forward direction looked blocked and the drone stalled (no forward
    speed, escaping up and down); counted once, it keeps moving forward."""
    blobs = [blob(bearing=b, corridor=abs(b) < 18, tid=i) for i, b in enumerate((-30, -22, -14, -6, 6, 14, 22, 30))]
    old = ThreatPlanner(unknown_ttc_combine="sum")
    new = ThreatPlanner(unknown_ttc_combine="max")
    assert ThreatPlanner().settings.unknown_ttc_combine == "sum"  # the default: safer under tello (planner.py)
    for planner in (old, new):
        for k in range(30):
            cmd = planner.update(PlannerInput(threats=tuple(blobs), frame_shape=(240, 320), camera=CAMERA,
                                              timestamp_s=k / 15.0))
        planner.last = cmd
    assert old.last.forward_mps == 0.0 and "forward cost 0.60" in old.last.reason
    assert new.last.label is not CommandLabel.BRAKE and new.last.forward_mps > 0.2
