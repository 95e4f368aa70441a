"""The learned motion segmenter: features, a tiny network trained here, export parity, the detector."""

from __future__ import annotations

import numpy as np
import pytest

from flowavoid.detection.base import DETECTORS, DetectorInput
from flowavoid.errors import ShapeError
from flowavoid.learn.features import FEATURE_CHANNELS, FEATURE_SIZE, resize_flow, scaled_ego, segmenter_features
from flowavoid.testing import shift_image, textured_image
from flowavoid.types import CameraModel, EgoMotion, FlowField, Frame

W, H = 160, 120


def layered_pair(seed: int, *, square_px: int | None = None) -> tuple[DetectorInput, np.ndarray]:
    """A textured square moving over a translating textured background; exact layered flow.

    Returns the detector input (with the background's homography as the ego-motion) and the
    square's mask in the earlier frame.
    """
    rng = np.random.default_rng(seed)
    bg = textured_image(H, W, seed=seed)
    fg = textured_image(H, W, seed=seed + 1000, scales=(1.5, 4.0))
    side = int(square_px or rng.integers(20, 40))
    x0, y0 = int(rng.integers(5, W - side - 10)), int(rng.integers(5, H - side - 10))
    bx, by = (float(v) for v in rng.uniform(-3, 3, 2))
    while True:
        sx, sy = (float(v) for v in rng.uniform(-4, 4, 2))
        if np.hypot(sx - bx, sy - by) >= 2.0:
            break
    mask = np.zeros((H, W), bool)
    mask[y0:y0 + side, x0:x0 + side] = True
    f0 = bg.copy()
    f0[mask] = fg[mask]
    f1 = shift_image(bg, bx, by)
    moved = np.zeros((H, W), np.uint8)
    moved[mask] = 1
    moved = shift_image(moved * 255, sx, sy) > 127
    f1[moved] = shift_image(fg, sx, sy)[moved]
    flow = np.empty((H, W, 2), np.float32)
    flow[...] = (bx, by)
    flow[mask] = (sx, sy)
    ego = EgoMotion(model="homography", matrix=np.array([[1, 0, bx], [0, 1, by], [0, 0, 1]], float), valid=True)
    inp = DetectorInput(Frame(f0, 0.0, 0), Frame(f1, 1 / 30, 1), CameraModel(W, H), FlowField(flow), ego=ego)
    return inp, mask


def _dataset(seeds: range) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    feats, masks = [], []
    for s in seeds:
        inp, m = layered_pair(s)
        feats.append(segmenter_features(inp))
        masks.append(cv2.resize(m.astype(np.uint8), FEATURE_SIZE, interpolation=cv2.INTER_NEAREST))
    return np.stack(feats), np.stack(masks)


# ------------------------------------------------------------------------------------------ features
def test_features_shape_and_channels_know_the_square() -> None:
    inp, mask = layered_pair(3)
    f = segmenter_features(inp)
    assert f.shape == (len(FEATURE_CHANNELS), FEATURE_SIZE[1], FEATURE_SIZE[0]) and f.dtype == np.float32
    import cv2

    small = cv2.resize(mask.astype(np.uint8), FEATURE_SIZE, interpolation=cv2.INTER_NEAREST) > 0
    inner = cv2.erode(small.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    outer = cv2.dilate(small.astype(np.uint8), np.ones((9, 9), np.uint8)) == 0
    score = f[FEATURE_CHANNELS.index("score")]
    # The residual is zero on the background (the homography explains it) and large on the square.
    assert np.median(score[outer]) < 0.2
    assert np.median(score[inner]) > 1.0
    # The background hypothesis fails photometrically on the square; the pixel's own flow does not.
    own, bgp = f[FEATURE_CHANNELS.index("photo_own")], f[FEATURE_CHANNELS.index("photo_bg")]
    assert np.median(bgp[inner]) > 3 * np.median(own[inner])


def test_features_need_dense_flow() -> None:
    inp, _ = layered_pair(0)
    with pytest.raises(ShapeError, match="dense flow"):
        segmenter_features(DetectorInput(inp.frame, inp.next_frame, inp.camera))


def test_resize_flow_scales_vectors_and_scaled_ego_moves_the_homography() -> None:
    flow = np.zeros((40, 80, 2), np.float32)
    flow[...] = (4.0, -2.0)
    out = resize_flow(flow, (20, 20))
    assert out.shape == (20, 20, 2)
    np.testing.assert_allclose(out[..., 0], 1.0)
    np.testing.assert_allclose(out[..., 1], -1.0)
    ego = EgoMotion(model="homography", matrix=np.array([[1, 0, 4.0], [0, 1, -2.0], [0, 0, 1]]), valid=True, foe=(39.5, 19.5))
    small = scaled_ego(ego, 0.25, 0.5)
    np.testing.assert_allclose(small.matrix[:2, 2], [1.0, -1.0])
    assert small.foe == pytest.approx((9.5, 9.5))
    assert scaled_ego(None, 0.5, 0.5) is None


# ------------------------------------------------------------------------------------------ grouping
def test_group_components_merges_near_coherent_parts_only() -> None:
    from flowavoid.detection.learned import group_components

    mask = np.zeros((60, 100), np.uint8)
    mask[10:30, 10:20] = 1   # two halves of one object, 2 px apart, same flow
    mask[10:30, 22:32] = 1
    mask[10:30, 60:75] = 1   # another object far away
    flow = np.zeros((60, 100, 2), np.float32)
    flow[:, :40] = (3.0, 0.0)
    flow[:, 40:] = (3.0, 0.0)
    objs = group_components(mask, flow, min_area_px=20, keep_frac=0.0, gap_px=4, max_flow_diff_px=1.0)
    assert len(objs) == 2
    assert objs[0].sum() == 400 and objs[1].sum() == 300
    # The same two halves moving differently stay apart.
    flow[:, 21:40] = (-3.0, 0.0)
    objs = group_components(mask, flow, min_area_px=20, keep_frac=0.0, gap_px=4, max_flow_diff_px=1.0)
    assert len(objs) == 3
    assert group_components(np.zeros((10, 10), np.uint8), flow[:10, :10], min_area_px=1, keep_frac=0,
                            gap_px=1, max_flow_diff_px=1) == []


# ------------------------------------------------------------------------------------------ torch
@pytest.mark.slow
def test_tiny_network_learns_a_moving_square_and_the_export_agrees(tmp_path) -> None:
    pytest.importorskip("torch", reason="training needs torch (pip install 'flowavoid[train]')")
    pytest.importorskip("onnx", reason="ONNX export needs the onnx package (pip install 'flowavoid[train]')")
    import cv2

    from flowavoid.learn.infer import SegmenterModel
    from flowavoid.learn.model import export_onnx
    from flowavoid.learn.train import TrainSettings, mask_iou, predict_logits, train_segmenter

    feats, masks = _dataset(range(0, 48))
    result = train_segmenter(feats, masks, TrainSettings(seed=0, steps=90, batch=8, lr=6e-3, width=4, threads=1,
                                                         log_every=20, time_budget_s=60.0))
    assert result.history[-1]["loss"] < 0.75 * result.history[0]["loss"]
    test_f, test_m = _dataset(range(500, 508))
    logits = predict_logits(result.model, test_f)
    ious = [mask_iou(cv2.resize(lg[0], FEATURE_SIZE) > 0, m > 0) for lg, m in zip(logits, test_m)]
    assert np.mean(ious) > 0.6, ious
    # The exported graph, run by OpenCV's DNN module without torch, gives the same masks.
    path = export_onnx(result.model, tmp_path / "tiny.onnx", len(FEATURE_CHANNELS), FEATURE_SIZE)
    net = SegmenterModel(path)
    onnx_logits = net.logits(test_f)
    assert onnx_logits.shape == logits.shape
    assert float(np.abs(onnx_logits - logits).max()) < 1e-3
    decided = np.abs(logits) > 1e-2
    assert np.array_equal((onnx_logits > 0)[decided], (logits > 0)[decided])
    try:
        ort_net = SegmenterModel(path, runtime="onnxruntime")
    except ImportError:
        return
    assert float(np.abs(ort_net.logits(test_f) - logits).max()) < 1e-3


# ------------------------------------------------------------------------------------------ detector
def test_learned_detector_is_registered() -> None:
    assert "learned" in DETECTORS.names()
    det = DETECTORS.create("learned")
    assert det.needs == "dense"


def test_missing_weights_fail_with_the_fix(tmp_path) -> None:
    det = DETECTORS.create("learned", {"model_path": str(tmp_path / "nope.onnx")})
    inp, _ = layered_pair(1)
    with pytest.raises(FileNotFoundError, match="train_segmenter"):
        det.update(inp)


def test_packaged_network_finds_one_moving_square() -> None:
    from flowavoid.learn.infer import packaged_model_path

    if not packaged_model_path().is_file():
        pytest.skip("no packaged segmenter weights (run benchmarks/train_segmenter.py)")
    det = DETECTORS.create("learned")
    hits = 0
    for seed in range(6):
        inp, mask = layered_pair(100 + seed, square_px=36)
        dets = det.update(inp)
        if len(dets) != 1:
            continue
        pred = dets.masks[0]
        iou = np.count_nonzero(pred & mask) / np.count_nonzero(pred | mask)
        hits += iou > 0.5
        assert dets.kinds == ("moving",) and dets.ttc_s is not None
    assert hits >= 5


def test_onnxruntime_runtime_without_the_package_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from flowavoid.errors import MissingDependencyError
    from flowavoid.learn.infer import SegmenterModel

    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # makes `import onnxruntime` raise ImportError
    with pytest.raises(MissingDependencyError, match=r"flowavoid\[onnxruntime\]"):
        SegmenterModel(runtime="onnxruntime")


def test_carry_probability_moves_the_mask_along_the_flow() -> None:
    from flowavoid.detection.learned import carry_probability

    prob = np.zeros((48, 64), np.float32)
    prob[10:20, 10:20] = 1.0
    flow = np.zeros((96, 128, 2), np.float32)
    flow[..., 0] = 8.0  # 8 px at 128 wide = 4 cells of the 64-wide grid
    flow[..., 1] = -4.0  # -2 cells
    out = carry_probability(prob, flow)
    assert np.array_equal(out > 0.5, np.roll(np.roll(prob > 0.5, 4, axis=1), -2, axis=0))


def test_network_every_other_frame_runs_it_half_the_time_and_reset_restarts() -> None:
    from flowavoid.learn.infer import packaged_model_path

    if not packaged_model_path().is_file():
        pytest.skip("no packaged segmenter weights (run benchmarks/train_segmenter.py)")
    det = DETECTORS.create("learned", {"network_every": 2})
    calls = []
    real = det.probability
    det.probability = lambda inp: calls.append(1) or real(inp)  # count the network's runs
    inp, _ = layered_pair(3, square_px=36)
    for _ in range(5):
        det.update(inp)
    assert len(calls) == 3  # frames 0, 2, 4
    det.reset()
    det.update(inp)
    assert len(calls) == 4
