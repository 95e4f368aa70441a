"""The false-threat benchmark's bookkeeping (benchmarks/bench_false_threats.py): which box is false."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from bench_false_threats import CourseFrame, false_caution, is_false, summarise, variant_sensors  # noqa: E402


def truth():
    seg = np.full((60, 80), -1, np.int32)  # sky
    seg[30:] = 0  # ground
    seg[10:40, 10:20] = 3  # a tree 2 m away
    seg[10:40, 60:70] = 4  # a tree 20 m away
    depth = np.where(seg == 3, 2.0, 20.0).astype(np.float32)
    moving = np.zeros((60, 80), np.uint8)
    moving[40:50, 30:40] = 1  # a dog
    return seg, depth, moving


def test_a_box_on_a_near_object_or_a_mover_is_real_and_on_sky_or_far_things_false():
    t = truth()
    assert not is_false((10, 10, 19, 39), t, 6.0)  # the near tree
    assert not is_false((30, 40, 39, 49), t, 6.0)  # the dog
    assert is_false((30, 0, 50, 20), t, 6.0)  # sky
    assert is_false((60, 10, 69, 39), t, 6.0)  # the far tree
    assert not is_false((60, 10, 69, 39), t, 30.0)  # ... unless far counts as near
    assert is_false((0, 31, 9, 59), t, 6.0)  # bare ground
    assert is_false((100, 100, 120, 120), t, 6.0)  # outside the image


def test_variants_name_their_sensor_settings():
    assert variant_sensors("ideal") == ("ideal", {})
    assert variant_sensors("tello-drift") == ("tello", {"exposure_drift": 0.0})
    assert variant_sensors("+h264")[0] == "ideal" and variant_sensors("+h264")[1]["h264_bitrate_kbps"] > 0
    with pytest.raises(SystemExit):
        variant_sensors("tello-wind")


def test_a_frame_wide_looming_over_nothing_near_is_a_false_caution_and_it_holds():
    from flowavoid.avoidance.planner import ThreatPlanner
    from flowavoid.types import Looming

    planner = ThreatPlanner(looming_caution_confidence=0.2, caution_hold_s=0.3)
    s = planner.settings
    sky = Looming(ttc_s=1.2, confidence=0.3, valid=True, region=(30.0, 0.0, 50.0, 20.0))  # on the sky
    tree = Looming(ttc_s=1.2, confidence=0.3, valid=True, region=(10.0, 10.0, 19.0, 39.0))  # on the near tree
    weak = Looming(ttc_s=1.2, confidence=0.1, valid=True, region=(30.0, 0.0, 50.0, 20.0))
    t = truth()
    assert false_caution(CourseFrame(0.0, (), sky, 1.0, t), s, 6.0)
    assert not false_caution(CourseFrame(0.0, (), sky, 1.0, t), ThreatPlanner().settings, 6.0)  # the default: off
    assert not false_caution(CourseFrame(0.0, (), tree, 1.0, t), s, 6.0)
    assert not false_caution(CourseFrame(0.0, (), weak, 1.0, t), s, 6.0)
    assert false_caution(CourseFrame(0.0, (), Looming(ttc_s=1.2, confidence=0.3, valid=True, region=(15, 0, 25, 10)),
                                     2.0, t), s, 6.0)  # (15, 0, 25, 10) x 2 is the sky box
    # One false caution at 1.0 s caps the frames up to caution_hold_s later, not after; a new course starts free.
    frames = [CourseFrame(1.0 + k / 15.0, (), sky if k == 0 else None, 1.0, t) for k in range(15)]
    frames += [CourseFrame(0.6 + k / 15.0, (), None, 1.0, t) for k in range(5)]
    held = sum(1 + k / 15.0 <= 1.0 + s.caution_hold_s for k in range(15))
    assert summarise(frames, near_m=6.0, planner=planner)["frames_capped_by_false"] == round(held / 20, 3)
