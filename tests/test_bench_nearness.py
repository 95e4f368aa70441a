"""The nearness benchmark's bookkeeping (benchmarks/bench_nearness.py): the truth per bin, what counts as false."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from bench_nearness import summarise, true_bins  # noqa: E402

from flowavoid.types import CameraModel  # noqa: E402

CAM = CameraModel(80, 60, 90.0)
EDGES = np.asarray(CAM.bearing_deg(np.linspace(0.0, 80.0, 9)), np.float64)


def test_a_frontal_wall_reads_its_distance_along_the_rays():
    depth = np.full((60, 80), 2.0, np.float32)  # a wall 2 m ahead, square to the axis
    depth[:, :40] = np.inf  # the left half is open sky
    bins = true_bins(depth, CAM, EDGES, band_deg=15.0)
    assert np.isinf(bins[:4]).all()
    # the ray to a bin's middle meets the wall 2 m / cos(bearing) away (the band's rows add a little)
    mids = np.radians(0.5 * (EDGES[4:-1] + EDGES[5:]))
    np.testing.assert_allclose(bins[4:], 2.0 / np.cos(mids), rtol=0.03)


def test_false_near_counts_runs_and_their_repeats():
    far, near = np.full(8, 5.0), np.full(8, 0.5)
    est_false = np.full(8, np.inf)
    est_false[2:5] = 0.5  # 3 bins of 11.25 deg read 0.5 m where the truth is 5 m
    est_seen = np.full(8, np.inf)
    est_seen[:] = 0.7  # a true near wall read at 0.7 m
    reach = np.full(8, 3.0)
    rows = [(est_false, far, True, reach), (est_false, far, True, reach), (np.full(8, np.inf), far, True, reach),
            (est_false, far, True, reach), (est_seen, near, True, reach)]
    s = summarise(rows, EDGES)
    assert s["frames"] == 5
    assert s["frames_false_near_run"]["successes"] == 3
    assert s["frames_false_near_run_twice"]["successes"] == 1  # only the second frame follows a false run
    assert s["false_near_bins"]["successes"] == 9 and s["false_near_bins"]["trials"] == 9 + 8
    assert s["seen_bins"]["successes"] == 8 and s["seen_bins"]["trials"] == 8
    assert s["median_rel_error"] == pytest.approx(0.4)


def test_false_clear_counts_near_bins_within_reach_that_read_far():
    near = np.full(8, 0.5)
    est = np.full(8, 0.6)
    est[:3] = np.inf  # three bins see through a wall 0.5 m away
    est[3] = 1.2  # one reads it at more than twice its distance
    reach = np.full(8, 3.0)
    reach[6:] = 1.0  # 0.5 m x 3 > 1 m: these two could not have seen it either way
    s = summarise([(est, near, True, reach)], EDGES)
    assert s["false_clear_bins"]["successes"] == 4 and s["false_clear_bins"]["trials"] == 6


def test_the_report_shows_every_profiles_rates():
    from make_report import _nearness_section

    def r(k, n):
        return {"successes": k, "trials": n, "rate": k / n, "wilson_low": 0.0, "wilson_high": 1.0}

    doc = {"title": "Nearness", "split": "validation", "commands": ["python benchmarks/bench_nearness.py"],
           "result": {"profiles": {"tello": {"frames": 10, "false_near_bins": r(1, 50), "frames_false_near_run": r(2, 10),
                                             "frames_false_near_run_twice": r(1, 10), "seen_bins": r(3, 9),
                                             "false_clear_bins": r(1, 4), "median_rel_error": 0.26}}}}
    text = "\n".join(_nearness_section(doc))
    assert "| tello | 10 | 2 % " in text and "25 % [0-100 %]" in text and "0.26" in text
    assert "python benchmarks/bench_nearness.py" in text
