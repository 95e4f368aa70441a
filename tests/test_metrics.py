"""Metrics against hand-computed values on tiny arrays, plus their conventions and invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flowavoid.errors import ShapeError
from flowavoid.evaluation import (
    BoxScore,
    CDnetScore,
    Confusion,
    FlowScore,
    MaskIoUScore,
    angular_error,
    angular_error_map,
    box_iou,
    boxes_from_labels,
    cdnet_confusion,
    davis_j,
    davis_j_recall,
    endpoint_error,
    endpoint_error_map,
    f_measure,
    kitti_fl_all,
    mask_confusion,
    mask_iou,
    match_boxes,
    median_ttc_relative_error,
    precision,
    recall,
    ttc_relative_error,
)
from flowavoid.types import Detections, FlowField


def _flow(rows: list[list[tuple[float, float]]]) -> np.ndarray:
    return np.array(rows, np.float32)


# --------------------------------------------------------------------------------------------
# Flow
# --------------------------------------------------------------------------------------------

GT_2X2 = _flow([[(3, 4), (0, 0)], [(1, 0), (0, -2)]])
ZERO_2X2 = np.zeros((2, 2, 2), np.float32)


def test_endpoint_error_hand_computed():
    np.testing.assert_allclose(endpoint_error_map(ZERO_2X2, GT_2X2), [[5, 0], [1, 2]])
    assert endpoint_error(ZERO_2X2, GT_2X2) == pytest.approx(2.0)
    valid = np.array([[False, True], [True, True]])
    assert endpoint_error(ZERO_2X2, GT_2X2, valid) == pytest.approx(1.0)
    assert endpoint_error(FlowField(ZERO_2X2), GT_2X2) == pytest.approx(2.0)
    assert endpoint_error(GT_2X2, GT_2X2) == 0.0


def test_endpoint_error_is_symmetric_and_translation_invariant():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 6, 2)).astype(np.float32)
    b = rng.normal(size=(5, 6, 2)).astype(np.float32)
    shift = np.float32([2.5, -1.0])
    assert endpoint_error(a, b) == pytest.approx(endpoint_error(b, a))
    assert endpoint_error(a + shift, b + shift) == pytest.approx(endpoint_error(a, b), rel=1e-5)


def test_flow_metric_input_checks():
    with pytest.raises(ShapeError, match=r"expected the ground truth's shape \(2, 2, 2\), got \(2, 3, 2\)"):
        endpoint_error(np.zeros((2, 3, 2), np.float32), GT_2X2)
    with pytest.raises(ShapeError, match="expected shape \\(H, W, 2\\)"):
        endpoint_error(np.zeros((2, 2), np.float32), GT_2X2)
    with pytest.raises(ShapeError, match="float flow"):
        endpoint_error(np.zeros((2, 2, 2), np.int32), GT_2X2)
    with pytest.raises(ShapeError, match="valid: expected shape \\(2, 2\\)"):
        endpoint_error(ZERO_2X2, GT_2X2, np.ones((3, 3), bool))
    assert math.isnan(endpoint_error(ZERO_2X2, GT_2X2, np.zeros((2, 2), bool)))


def test_angular_error_hand_computed():
    pred = _flow([[(1, 0), (1, 0)]])
    gt = _flow([[(0, 0), (0, 1)]])
    # (1,0,1) vs (0,0,1): cos = 1/sqrt(2) -> 45 deg; (1,0,1) vs (0,1,1): cos = 1/2 -> 60 deg.
    np.testing.assert_allclose(angular_error_map(pred, gt), [[45.0, 60.0]], atol=1e-9)
    assert angular_error(pred, gt) == pytest.approx(52.5)
    assert angular_error(pred, gt, np.array([[False, True]])) == pytest.approx(60.0)
    assert angular_error(GT_2X2, GT_2X2) == pytest.approx(0.0, abs=1e-5)


def test_kitti_fl_all_hand_computed():
    gt = _flow([[(100, 0), (100, 0), (0, 0), (10, 0)]])
    pred = _flow([[(104, 0), (106, 0), (3.5, 0), (12, 0)]])
    # EPE 4 (> 3 px but < 5 % of 100): inlier; EPE 6: outlier; EPE 3.5 on zero flow: outlier; EPE 2: inlier.
    assert kitti_fl_all(pred, gt) == pytest.approx(50.0)
    assert kitti_fl_all(pred, gt, np.array([[True, False, True, True]])) == pytest.approx(100.0 / 3.0)
    exactly_three = _flow([[(3, 0)]])
    assert kitti_fl_all(exactly_three, _flow([[(0, 0)]])) == 0.0  # strictly greater than 3 px
    assert math.isnan(kitti_fl_all(pred, gt, np.zeros((1, 4), bool)))


def test_flow_score_weights_pixels_not_pairs():
    score = FlowScore()
    first = score.add(ZERO_2X2, GT_2X2, name="a")
    second = score.add(np.zeros((1, 1, 2), np.float32), _flow([[(6, 8)]]))
    assert (first.epe, first.n_valid, second.epe) == (pytest.approx(2.0), 4, pytest.approx(10.0))
    assert score.epe == pytest.approx((8 + 10) / 5)
    assert score.mean_pair_epe == pytest.approx(6.0)
    assert score.n_pairs == 2 and score.n_pixels == 5 and score.pairs[0].name == "a"
    assert score.fl_all == pytest.approx(100.0 * 2 / 5)  # EPE 5 and EPE 10 are outliers
    empty = score.add(ZERO_2X2, GT_2X2, np.zeros((2, 2), bool))
    assert math.isnan(empty.epe) and score.n_pixels == 5 and score.mean_pair_epe == pytest.approx(6.0)
    assert math.isnan(FlowScore().epe)


# --------------------------------------------------------------------------------------------
# Masks
# --------------------------------------------------------------------------------------------


def test_mask_iou_hand_computed_and_conventions():
    pred = np.array([[1, 1, 1, 0]], bool)
    gt = np.array([[0, 1, 1, 1]], bool)
    assert mask_iou(pred, gt) == pytest.approx(0.5)
    assert mask_iou(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == 1.0
    assert mask_iou(np.zeros((1, 4), bool), gt) == 0.0
    assert mask_iou(pred.astype(np.uint8) * 255, gt) == pytest.approx(0.5)
    valid = np.array([[False, True, True, True]])
    assert mask_iou(pred, gt, valid) == pytest.approx(2 / 3)
    with pytest.raises(ShapeError, match="threshold a score map first"):
        mask_iou(pred.astype(np.float32), gt)
    with pytest.raises(ShapeError, match=r"expected shape \(1, 4\)"):
        mask_iou(np.zeros((1, 3), bool), gt)


def test_davis_j_averages_frames_then_sequences():
    per_seq = {"a": [1.0, 0.5], "b": [0.0]}
    assert davis_j(per_seq) == pytest.approx(0.375)  # not the frame-pooled 0.5
    assert davis_j([[1.0, 0.5], [0.0]]) == pytest.approx(0.375)
    assert davis_j_recall(per_seq) == pytest.approx(0.25)  # 0.5 is not > 0.5
    with pytest.raises(ShapeError, match="'b': expected a non-empty list"):
        davis_j({"a": [1.0], "b": []})
    with pytest.raises(ShapeError, match="at least one sequence"):
        davis_j({})
    with pytest.raises(ShapeError, match=r"IoUs in \[0, 1\]"):
        davis_j({"a": [1.5]})


def test_mask_iou_score_accumulates_by_sequence():
    score = MaskIoUScore()
    full = np.ones((2, 2), bool)
    half = np.array([[1, 1], [0, 0]], bool)
    assert score.add("a", full, full) == 1.0
    assert score.add("a", half, full) == 0.5
    assert score.add("b", ~full, full) == 0.0
    assert score.j == pytest.approx(0.375) and score.n_frames == 3
    assert score.per_sequence() == {"a": pytest.approx(0.75), "b": 0.0}
    assert score.recall() == pytest.approx(0.25)
    assert math.isnan(MaskIoUScore().j)


# --------------------------------------------------------------------------------------------
# Precision / recall / F and CDnet
# --------------------------------------------------------------------------------------------


def test_precision_recall_f_and_empty_conventions():
    assert precision(3, 1) == 0.75 and recall(3, 3) == 0.5
    assert f_measure(2, 1, 1) == pytest.approx(2 / 3)
    assert f_measure(3, 1, 3) == pytest.approx(2 * 0.75 * 0.5 / (0.75 + 0.5))
    assert precision(0, 0) == 1.0 and recall(0, 0) == 1.0 and f_measure(0, 0, 0) == 1.0
    assert precision(0, 4) == 0.0 and f_measure(0, 4, 0) == 0.0
    assert recall(0, 2) == 0.0 and f_measure(0, 0, 2) == 0.0
    with pytest.raises(ShapeError, match="fp: expected a count >= 0"):
        precision(1, -1)


LABELS = np.array([[255, 255, 0, 50], [85, 170, 255, 0]], np.uint8)
ROI = np.array([[1, 1, 1, 1], [1, 1, 1, 0]], bool)
PRED = np.array([[1, 0, 1, 1], [1, 1, 0, 0]], bool)


def test_cdnet_confusion_hand_computed():
    # Counted: (0,0) 255 hit = TP; (0,1) 255 missed = FN; (0,2) 0 fired = FP; (0,3) shadow fired
    # = FP (shadow is background); (1,2) 255 missed = FN.  Ignored: 85, 170 (fired on, no
    # matter) and the pixel outside the ROI.
    c = cdnet_confusion(PRED, LABELS, ROI)
    assert (c.tp, c.fp, c.fn, c.tn) == (1, 2, 2, 0)
    assert c.precision == pytest.approx(1 / 3) and c.recall == pytest.approx(1 / 3)
    assert c.f_measure == pytest.approx(1 / 3)
    c_all = cdnet_confusion(PRED, LABELS)  # no ROI: the last pixel (label 0, not fired) is a TN
    assert (c_all.tp, c_all.fp, c_all.fn, c_all.tn) == (1, 2, 2, 1)
    assert c_all.pwc == pytest.approx(100 * 4 / 6)
    assert c_all.specificity == pytest.approx(1 / 3) and c_all.fpr == pytest.approx(2 / 3)
    assert c_all.fnr == pytest.approx(2 / 3)


def test_mask_confusion_hand_computed_and_equal_to_cdnet_counts():
    pred = np.array([[1, 1, 0, 0]], bool)
    gt = np.array([[1, 0, 1, 0]], bool)
    assert mask_confusion(pred, gt) == Confusion(tp=1, fp=1, fn=1, tn=1)
    assert mask_confusion(pred, gt, np.array([[1, 1, 0, 1]], bool)) == Confusion(tp=1, fp=1, fn=0, tn=1)
    # CDnet's protocol is the mask comparison over the ROI minus the ignored labels.
    gt_mask = LABELS == 255
    valid = ROI & ~np.isin(LABELS, (85, 170))
    assert mask_confusion(PRED, gt_mask, valid) == cdnet_confusion(PRED, LABELS, ROI)


def test_cdnet_confusion_input_checks():
    with pytest.raises(ShapeError, match=r"only CDnet labels .* got \[7\]"):
        cdnet_confusion(PRED, np.where(LABELS == 50, 7, LABELS).astype(np.uint8))
    with pytest.raises(ShapeError, match="integer label image"):
        cdnet_confusion(PRED, LABELS.astype(np.float32))
    with pytest.raises(ShapeError, match=r"roi_mask: expected shape \(2, 4\)"):
        cdnet_confusion(PRED, LABELS, np.ones((2, 3), bool))


def test_cdnet_score_sums_counts_before_scoring():
    score = CDnetScore()
    gt_a = np.array([[255, 0]], np.uint8)
    score.add(np.array([[1, 0]], bool), gt_a)                          # TP 1: F = 1
    score.add(np.zeros((1, 3), bool), np.full((1, 3), 255, np.uint8))  # FN 3: F = 0
    assert (score.tp, score.fp, score.fn, score.tn, score.n_frames) == (1, 0, 3, 1, 2)
    assert score.f_measure == pytest.approx(2 / 5)  # not the mean of per-frame F (0.5)
    assert score.precision == 1.0 and score.recall == pytest.approx(0.25)
    assert CDnetScore().f_measure == 1.0
    assert Confusion(1, 2, 3, 4) + Confusion(1, 1, 1, 1) == Confusion(2, 3, 4, 5)


# --------------------------------------------------------------------------------------------
# Boxes
# --------------------------------------------------------------------------------------------


def test_boxes_from_binary_mask_components():
    mask = np.zeros((6, 8), bool)
    mask[1:3, 1:4] = True   # 2 x 3 block
    mask[4, 6] = True       # one pixel
    mask[3, 4] = True       # touches the block diagonally
    boxes = boxes_from_labels(mask)
    np.testing.assert_array_equal(boxes, [[1, 1, 4, 3], [6, 4, 6, 4]])
    assert boxes.dtype == np.float32
    four = boxes_from_labels(mask, connectivity=4)
    np.testing.assert_array_equal(four, [[1, 1, 3, 2], [4, 3, 4, 3], [6, 4, 6, 4]])
    np.testing.assert_array_equal(boxes_from_labels(mask, min_area_px=2), [[1, 1, 4, 3]])
    assert boxes_from_labels(np.zeros((3, 3), bool)).shape == (0, 4)


def test_boxes_from_instance_ids_split_each_id_into_components():
    labels = np.zeros((5, 10), np.int32)
    labels[0:2, 0:2] = 2
    labels[3:5, 7:10] = 1
    labels[0, 5] = 1        # instance 1 also has a separate fragment
    labels[2, 2] = 2        # diagonal neighbour of instance 2's block: same component
    boxes, ids = boxes_from_labels(labels, return_ids=True)
    np.testing.assert_array_equal(ids, [1, 1, 2])
    np.testing.assert_array_equal(boxes, [[5, 0, 5, 0], [7, 3, 9, 4], [0, 0, 2, 2]])
    with pytest.raises(ShapeError, match="ids >= 0"):
        boxes_from_labels(-labels)
    with pytest.raises(ShapeError, match="bool or integer"):
        boxes_from_labels(labels.astype(np.float32))


def test_box_iou_hand_computed():
    a = np.array([[0, 0, 1, 1]], np.float32)          # 2 x 2 pixels
    b = np.array([[1, 0, 2, 1], [5, 5, 6, 6]], np.float32)
    np.testing.assert_allclose(box_iou(a, b), [[2 / 6, 0.0]])
    np.testing.assert_allclose(box_iou([[0, 0, 2, 2]], [[1, 0, 3, 2]], inclusive=False), [[2 / 6]])
    assert box_iou([[3, 3, 3, 3]], [[3, 3, 3, 3]])[0, 0] == 1.0   # a one-pixel object
    assert box_iou([[3, 3, 3, 3]], [[3, 3, 3, 3]], inclusive=False)[0, 0] == 0.0
    assert box_iou(np.zeros((0, 4)), b).shape == (0, 2)
    with pytest.raises(ShapeError, match="x_max >= x_min"):
        box_iou([[2, 0, 1, 1]], b)


def test_box_iou_of_rectangles_equals_their_mask_iou():
    rng = np.random.default_rng(3)
    for _ in range(20):
        boxes = []
        masks = []
        for _ in range(2):
            x0, y0 = rng.integers(0, 10, 2)
            x1, y1 = x0 + rng.integers(0, 8), y0 + rng.integers(0, 8)
            m = np.zeros((20, 20), bool)
            m[y0:y1 + 1, x0:x1 + 1] = True
            boxes.append([x0, y0, x1, y1])
            masks.append(m)
        assert box_iou([boxes[0]], [boxes[1]])[0, 0] == pytest.approx(mask_iou(masks[0], masks[1]))
        np.testing.assert_array_equal(boxes_from_labels(masks[0]), [boxes[0]])


def test_match_boxes_one_to_one():
    gt = np.array([[0, 0, 9, 9]], np.float32)
    two_on_one = np.array([[0, 0, 9, 9], [1, 0, 9, 9]], np.float32)
    m = match_boxes(two_on_one, gt)
    assert (m.tp, m.fp, m.fn) == (1, 1, 0)
    assert m.pairs.tolist() == [[0, 0]] and m.ious.tolist() == [1.0]


def test_match_boxes_maximises_matches_where_greedy_would_not():
    gt = np.array([[0, 0, 9, 9], [4, 0, 13, 9]], np.float32)
    pred = np.array([[1, 0, 10, 9], [-3, 0, 6, 9]], np.float32)
    iou = box_iou(pred, gt)
    # Premise: pred 0 fits gt 0 best (0.82), yet pred 1 can only take gt 0 (0.54), pred 0 also gt 1 (0.54).
    np.testing.assert_allclose(iou, [[90 / 110, 70 / 130], [70 / 130, 30 / 170]])
    m = match_boxes(pred, gt)
    assert (m.tp, m.fp, m.fn) == (2, 0, 0)
    assert sorted(m.pairs.tolist()) == [[0, 1], [1, 0]]


def test_match_boxes_threshold():
    gt = np.array([[0, 0, 9, 9]], np.float32)
    low = np.array([[5, 0, 14, 9]], np.float32)   # IoU 50 / 150
    m = match_boxes(low, gt)
    assert (m.tp, m.fp, m.fn) == (0, 1, 1)
    assert match_boxes(low, gt, iou_threshold=0.3).tp == 1
    exactly_half = match_boxes([[0, 0, 1, 0]], [[0, 0, 0, 0]])  # 1 of 2 pixels: IoU 0.5 counts
    assert exactly_half.tp == 1
    assert (lambda r: (r.tp, r.fp, r.fn))(match_boxes(np.zeros((0, 4)), gt)) == (0, 0, 1)
    assert (lambda r: (r.tp, r.fp, r.fn))(match_boxes(gt, np.zeros((0, 4)))) == (0, 1, 0)
    with pytest.raises(ShapeError, match=r"iou_threshold: expected a value in \(0, 1\]"):
        match_boxes(gt, gt, iou_threshold=0.0)


def test_box_score_accumulates_and_follows_conventions():
    score = BoxScore()
    assert (score.precision, score.recall, score.f_measure) == (1.0, 1.0, 1.0)
    score.add(np.zeros((0, 4)), np.zeros((0, 4)))   # nothing there, nothing predicted
    assert (score.precision, score.recall) == (1.0, 1.0)
    gt = np.array([[0, 0, 9, 9]], np.float32)
    dets = Detections(np.array([[0, 0, 9, 9], [20, 20, 25, 25]], np.float32), np.ones(2, np.float32))
    score.add(dets, gt)                 # TP 1, FP 1
    score.add(np.zeros((0, 4)), gt)     # FN 1
    assert (score.tp, score.fp, score.fn, score.n_frames) == (1, 1, 1, 3)
    assert score.precision == 0.5 and score.recall == 0.5 and score.f_measure == 0.5
    assert score.mean_matched_iou == 1.0
    only_false = BoxScore()
    only_false.add(gt, np.zeros((0, 4)))
    assert only_false.precision == 0.0 and only_false.recall == 1.0 and only_false.f_measure == 0.0


# --------------------------------------------------------------------------------------------
# Time to contact
# --------------------------------------------------------------------------------------------


def test_ttc_relative_error():
    assert ttc_relative_error(12.0, 10.0) == pytest.approx(0.2)
    assert ttc_relative_error(8.0, 10.0) == pytest.approx(0.2)
    inf = math.inf
    err = ttc_relative_error([inf, 5.0, inf, math.nan, 3.0], [inf, inf, 5.0, 4.0, 2.0])
    assert err[0] == 0.0 and err[1] == inf and err[2] == inf and math.isnan(err[3])
    assert err[4] == pytest.approx(0.5)
    assert isinstance(ttc_relative_error(1.0, 2.0), float)
    with pytest.raises(ShapeError, match="> 0 s"):
        ttc_relative_error(1.0, 0.0)
    with pytest.raises(ShapeError, match="> 0 s"):
        ttc_relative_error(1.0, math.nan)


def test_median_ttc_relative_error_skips_missing_estimates():
    pred = [12.0, 9.0, math.inf, math.nan]
    true = [10.0, 10.0, 10.0, 10.0]
    assert median_ttc_relative_error(pred, true) == pytest.approx(0.2)  # of 0.2, 0.1, inf
    assert math.isnan(median_ttc_relative_error([math.nan], [1.0]))
