"""The study's detector and steering on scenes whose answer is known."""

import numpy as np
import pytest

from flowavoid.avoidance.base import PlannerInput
from flowavoid.avoidance.baseline import BalancePlanner
from flowavoid.detection.base import DetectorInput
from flowavoid.detection.baseline import BaselineDetector, BaselineSparseDetector, flow_hsv_gray
from flowavoid.errors import ConfigError, ShapeError
from flowavoid.types import CameraModel, CommandLabel, FlowField, Frame, SparseFlow

H, W = 240, 320
CAM = CameraModel(W, H)


def _frame():
    return Frame(np.zeros((H, W, 3), np.uint8))


def _blob_flow(cx, cy, r, v=(4.0, 0.0), background=(0.0, 0.0)):
    flow = np.zeros((H, W, 2), np.float32)
    flow[...] = background
    yy, xx = np.mgrid[:H, :W]
    inside = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    flow[inside] = v
    return FlowField(flow), inside


def test_study_parameters_are_the_defaults():
    s = BaselineDetector().settings
    assert (s.blur_kernel_px, s.threshold, s.dilate_kernel_px, s.dilate_iterations, s.connectivity) == (7, 0, 10, 4, 4)
    assert s.min_area_frac * 1920 * 1080 == pytest.approx(100_000)
    assert s.max_area_frac * 1920 * 1080 == pytest.approx(300_000)


def test_one_moving_object_on_a_static_scene_gives_one_box_around_it():
    flow, inside = _blob_flow(100, 120, 22)
    dets = BaselineDetector().update(DetectorInput(_frame(), _frame(), CAM, flow=flow))
    assert len(dets) == 1
    x0, y0, x1, y1 = dets.xyxy[0]
    assert x0 <= 100 - 22 and x1 >= 100 + 22 and y0 <= 120 - 22 and y1 >= 120 + 22
    assert x1 - x0 < 2 * 22 + 2 * 25  # grown by the four dilations, not the whole frame
    assert dets.masks[0][inside].all()
    np.testing.assert_allclose(dets.flow[0], [4.0, 0.0], atol=1.0)


def test_area_band_rejects_small_and_whole_frame_components():
    small, _ = _blob_flow(100, 120, 2)
    assert len(BaselineDetector().update(DetectorInput(_frame(), _frame(), CAM, flow=small))) == 0
    # A moving camera: everything flows, plus a little noise -> Otsu marks most of the frame,
    # dilation merges it into one component above the band: the study's documented failure.
    rng = np.random.default_rng(0)
    f = np.full((H, W, 2), 3.0, np.float32) + rng.normal(0, 0.3, (H, W, 2)).astype(np.float32)
    det = BaselineDetector()
    assert len(det.update(DetectorInput(_frame(), _frame(), CAM, flow=FlowField(f)))) == 0
    assert det.debug["foreground_frac"] > 0.3


def test_hsv_gray_uses_direction_and_magnitude():
    flow = np.zeros((2, 2, 2), np.float32)
    flow[0, 0] = (1, 0)
    flow[0, 1] = (2, 0)
    g = flow_hsv_gray(flow)
    assert g[0, 1] > g[0, 0] > 0 and g[1, 1] == 0


def test_detector_settings_validated():
    with pytest.raises(ConfigError, match="blur_kernel_px"):
        BaselineDetector(blur_kernel_px=0)
    with pytest.raises(ShapeError, match="odd"):
        BaselineDetector(blur_kernel_px=6)
    with pytest.raises(ShapeError, match="expected dense flow"):
        BaselineDetector().update(DetectorInput(_frame(), _frame(), CAM))


def test_sparse_baseline_groups_moving_corners():
    pts = np.array([[50, 50], [55, 52], [52, 58], [250, 200], [260, 120]], np.float32)
    disp = np.array([[6, 0], [7, 1], [6, -1], [1, 0], [0.5, 0.5]], np.float32)
    sp = SparseFlow(pts, pts + disp, np.ones(5, bool), np.zeros(5, np.float32))
    det = BaselineSparseDetector()
    dets = det.update(DetectorInput(_frame(), _frame(), CAM, sparse=sp))
    assert len(dets) == 1 and det.debug["n_moving"] == 3
    np.testing.assert_allclose(dets.xyxy[0], [50, 50, 55, 58])


def _planner_input(flow):
    return PlannerInput(threats=(), frame_shape=(H, W), camera=CAM, timestamp_s=0.0, flow=FlowField(flow))


def test_balance_turns_away_from_the_larger_half():
    p = BalancePlanner()
    left = np.zeros((H, W, 2), np.float32)
    left[:, : W // 2] = (3, 0)
    cmd = p.update(_planner_input(left))
    assert cmd.label is CommandLabel.RIGHT and cmd.lateral_mps > 0 and cmd.yaw_rate_dps > 0
    l, r = p.debug["balance"]
    assert l > 0 and r == 0
    right = np.zeros((H, W, 2), np.float32)
    right[:, W // 2:] = (3, 0)
    assert p.update(_planner_input(right)).label is CommandLabel.LEFT
    assert p.update(_planner_input(np.zeros((H, W, 2), np.float32))).label is CommandLabel.FORWARD


def test_balance_only_counts_the_roi_and_sparse_points():
    p = BalancePlanner()
    outside = np.zeros((H, W, 2), np.float32)
    outside[:, :20] = (9, 0)  # left edge, outside the default ROI
    assert p.update(_planner_input(outside)).label is CommandLabel.FORWARD
    pts = np.array([[200, 120], [210, 110]], np.float32)
    sp = SparseFlow(pts, pts + 6, np.ones(2, bool), np.zeros(2, np.float32))
    cmd = p.update(PlannerInput(threats=(), frame_shape=(H, W), camera=CAM, timestamp_s=0.0, sparse=sp))
    assert cmd.label is CommandLabel.LEFT


def test_balance_roi_validated():
    with pytest.raises(ConfigError, match="roi"):
        BalancePlanner(roi=(0.8, 0.2, 0.2, 0.8))
