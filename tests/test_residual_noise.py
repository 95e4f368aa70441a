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


@pytest.mark.parametrize("surface", ["flat", "gradient"])
def test_expansion_over_a_textureless_patch_is_not_timed(surface):
    """Sky or a blank wall: no texture to measure flow on.  A flow that expands there (a
    brightness change on a sky gradient passes for motion across it) is not looming; the same
    flow over texture is."""
    depth = np.full((H, W), 30.0, np.float32)
    depth[40:220, 150:190] = 4.0  # as in the pole test: 1.3 s away
    flow = _forward_flight(depth, tz=0.1)
    f0, f1 = _synthetic_pair(flow, seed=2)
    textured, _ = looming_boxes(flow, f0, f1, looming_min_texture=1.0)
    assert any(140 <= (b[0] + b[2]) / 2 <= 200 for b in textured)
    img0, img1 = f0.image.copy(), f1.image.copy()
    patch = np.full((H, 60), 128.0, np.float32)
    if surface == "gradient":
        patch = patch + np.arange(H, dtype=np.float32)[:, None] * 0.4  # a sky: brighter toward the horizon
    for img in (img0, img1):
        img[:, 140:200] = np.clip(patch, 0, 255).astype(np.uint8)[..., None]
    blank = (type(f0)(img0, f0.timestamp_s, f0.index), type(f1)(img1, f1.timestamp_s, f1.index))
    boxes, _ = looming_boxes(flow, *blank, looming_min_texture=1.0)
    assert not any(140 <= (b[0] + b[2]) / 2 <= 200 for b in boxes), boxes
    ungated, _ = looming_boxes(flow, *blank)  # the default: off
    assert any(140 <= (b[0] + b[2]) / 2 <= 200 for b in ungated)  # what the gate removes


def test_texture_strength_knows_corners_from_edges():
    from flowavoid.detection.residual import texture_strength

    img = np.zeros((60, 60), np.float32)
    img[20:, 20:] = 100.0  # one corner at (20, 20); straight edges beyond it
    t = texture_strength(img, 5)
    assert t[20, 20] > 10.0  # the corner: gradients in two directions
    assert t[45, 20] == pytest.approx(0.0, abs=1e-3)  # the vertical edge: one direction
    assert t[20, 45] == pytest.approx(0.0, abs=1e-3)  # the horizontal edge
    assert t[5, 5] == 0.0 and t[45, 45] == 0.0  # flat


def _pole_with_blank_middle(blank_cols):
    """The pole of the tests above (columns 150-189, 1.3 s away) on textured images, with the
    image made blank (flat gray) over ``blank_cols``: a smooth pole with a textured rim."""
    depth = np.full((H, W), 30.0, np.float32)
    depth[40:220, 150:190] = 4.0
    flow = _forward_flight(depth, tz=0.1)
    f0, f1 = _synthetic_pair(flow, seed=2)
    img0, img1 = f0.image.copy(), f1.image.copy()
    for img in (img0, img1):
        img[:, blank_cols] = 128
    return flow, type(f0)(img0, f0.timestamp_s, f0.index), type(f1)(img1, f1.timestamp_s, f1.index)


def test_the_region_gate_keeps_a_smooth_pole_whole_and_still_drops_a_blank_patch():
    flow, f0, f1 = _pole_with_blank_middle(slice(156, 184))  # a textured rim of 6 px each side
    widths = {gate: [b[2] - b[0] for b in looming_boxes(flow, f0, f1, looming_min_texture=1.0,
                                                          looming_texture_gate=gate)[0]
                     if 140 <= (b[0] + b[2]) / 2 <= 200] for gate in ("pixel", "region")}
    assert all(w < 30 for w in widths["pixel"])  # per pixel: at most a rim, never the pole
    assert len(widths["region"]) == 1 and widths["region"][0] >= 35  # per region: the whole pole
    flow, f0, f1 = _pole_with_blank_middle(slice(140, 200))  # all of it blank: nothing to time
    boxes, _ = looming_boxes(flow, f0, f1, looming_min_texture=1.0, looming_texture_gate="region")
    assert not any(140 <= (b[0] + b[2]) / 2 <= 200 for b in boxes), boxes
