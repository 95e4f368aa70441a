"""The residual detector's noise floors (issue 12): noisy, compressed video invents no looming."""

import numpy as np
import pytest

from flowavoid.detection.base import DetectorInput
from flowavoid.detection.residual import ResidualDetector, robust_sigma
from flowavoid.types import FlowField

from test_residual import CAM, H, W, _essential, _forward_flight, _synthetic_pair


def blob_noise(std_px, seed):
    """Spatially correlated flow errors (a patch-based flow on a noisy stream), ``std_px`` per axis."""
    import cv2

    n = np.random.default_rng(seed).normal(0.0, 1.0, (H, W, 2)).astype(np.float32)
    n = np.dstack([cv2.GaussianBlur(n[..., i], (0, 0), 3) for i in range(2)])
    return n * (std_px / n.std())


def looming_boxes(flow, f0, f1, **settings):
    det = ResidualDetector(**settings)
    dets = det.update(DetectorInput(f0, f1, CAM, FlowField(flow), ego=_essential()))
    return [dets.xyxy[i] for i, k in enumerate(dets.kinds) if k == "looming"], det


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_flow_noise_near_the_foe_is_not_looming(seed):
    clean = _forward_flight(np.full((H, W), 30.0, np.float32), tz=0.1)  # everything 10 s away
    f0, f1 = _synthetic_pair(clean, seed=2)
    noisy = clean + blob_noise(0.4, seed)
    assert looming_boxes(clean, f0, f1)[0] == []
    without_floor, _ = looming_boxes(noisy, f0, f1, looming_noise_k=0.0)
    assert len(without_floor) >= 2  # the old behaviour: noise near the FOE "times" as short
    boxes, det = looming_boxes(noisy, f0, f1)
    assert boxes == []
    # The floor is 3 robust sigmas of the flow across the FOE lines (0.4 px at work scale 0.75).
    assert det.debug["looming_min_radial_px"] == pytest.approx(3 * 0.4 * 0.75, rel=0.35)


def test_a_close_pole_still_looms_through_the_noise():
    depth = np.full((H, W), 30.0, np.float32)
    depth[40:220, 150:190] = 4.0  # 1.3 s away at 3 m/s
    clean = _forward_flight(depth, tz=0.1)
    f0, f1 = _synthetic_pair(clean, seed=2)
    for seed in range(3):
        boxes, _ = looming_boxes(clean + blob_noise(0.4, seed), f0, f1)
        centres = [(b[0] + b[2]) / 2 for b in boxes]
        assert any(140 <= c <= 200 for c in centres), (seed, centres)


def test_robust_sigma_ignores_a_large_outlying_region():
    x = np.random.default_rng(0).normal(0.0, 1.5, (240, 320))
    assert robust_sigma(x) == pytest.approx(1.5, rel=0.05)
    x[:60] = 50.0  # a quarter of the frame is an object
    assert robust_sigma(x) < 2.5
