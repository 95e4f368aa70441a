"""MOG2 / KNN background subtraction on static-camera scenes whose answer is known."""

import numpy as np
import pytest

from flowavoid.detection.background import KNNDetector, MOG2Detector, foreground_to_detections
from flowavoid.detection.base import DETECTORS, DetectorInput
from flowavoid.errors import ConfigError, ShapeError
from flowavoid.testing import textured_image
from flowavoid.types import CameraModel, Frame

H, W = 120, 160
CAM = CameraModel(W, H)
EMPTY_FRAMES = 30  # background only, so the model has settled before the object enters
OBJECT_PX = 30
SPEED_PXPF = 4
ROW = 45


class StaticScene:
    """A fixed textured background with sensor noise; a textured square crosses it after
    ``EMPTY_FRAMES`` frames, optionally casting a shadow (the background darkened) below it."""

    def __init__(self, *, shadow: bool = False, seed: int = 0) -> None:
        self.background = textured_image(H, W, seed=seed + 1)
        self.patch = 255 - textured_image(OBJECT_PX, OBJECT_PX, seed=seed + 2)
        self.shadow = shadow
        self.rng = np.random.default_rng(seed)

    def render(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        noise = self.rng.integers(-2, 3, self.background.shape)
        img = np.clip(self.background.astype(np.int16) + noise, 0, 255).astype(np.uint8)
        truth = np.zeros((H, W), bool)
        if t >= EMPTY_FRAMES:
            x = 5 + SPEED_PXPF * (t - EMPTY_FRAMES)
            if x + OBJECT_PX <= W:
                if self.shadow:
                    y0, y1 = ROW + OBJECT_PX, ROW + OBJECT_PX + 12
                    img[y0:y1, x:x + OBJECT_PX] = (img[y0:y1, x:x + OBJECT_PX] * 0.7).astype(np.uint8)
                img[ROW:ROW + OBJECT_PX, x:x + OBJECT_PX] = self.patch
                truth[ROW:ROW + OBJECT_PX, x:x + OBJECT_PX] = True
        return img, truth


def _run(detector, scene, n_frames):
    frames = [scene.render(t) for t in range(n_frames)]
    out = []
    for t in range(n_frames - 1):
        dets = detector.update(DetectorInput(Frame(frames[t][0]), Frame(frames[t + 1][0]), CAM))
        out.append((dets, frames[t][1]))
    return out


@pytest.mark.parametrize("cls", [MOG2Detector, KNNDetector])
def test_one_detection_exactly_covering_the_moving_object(cls):
    results = _run(cls(), StaticScene(), EMPTY_FRAMES + 32)
    for t, (dets, truth) in enumerate(results):
        if not truth.any():
            assert len(dets) == 0, f"frame {t}: detections on an empty static scene"
            continue
        assert len(dets) == 1, f"frame {t}: expected one detection, got {len(dets)}"
        ys, xs = np.nonzero(truth)
        np.testing.assert_array_equal(dets.xyxy[0], [xs.min(), ys.min(), xs.max(), ys.max()])
        assert dets.masks is not None and dets.masks.shape == (1, H, W)
        iou = (dets.masks[0] & truth).sum() / (dets.masks[0] | truth).sum()
        assert iou > 0.9  # a few object pixels may match the background
        assert 0.85 < dets.scores[0] <= 1.0
        assert dets.kinds == ("moving",)


@pytest.mark.parametrize("cls", [MOG2Detector, KNNDetector])
def test_shadows_are_background_unless_shadow_detection_is_off(cls):
    t_check = EMPTY_FRAMES + 10
    with_shadow_model = _run(cls(), StaticScene(shadow=True), t_check + 2)[t_check][0]
    assert len(with_shadow_model) == 1
    assert with_shadow_model.xyxy[0, 3] == ROW + OBJECT_PX - 1  # the box stops at the object's bottom row
    no_shadow_model = _run(cls(detect_shadows=False), StaticScene(shadow=True), t_check + 2)[t_check][0]
    assert len(no_shadow_model) >= 1
    assert no_shadow_model.xyxy[:, 3].max() > ROW + OBJECT_PX + 5  # now the shadow counts as foreground


@pytest.mark.parametrize("cls", [MOG2Detector, KNNDetector])
def test_nothing_is_reported_while_warming_up_and_reset_starts_over(cls):
    det = cls(warmup_frames=3)
    scene = StaticScene()
    frames = [scene.render(t) for t in range(6)]
    counts = []
    for t in range(5):
        det.update(DetectorInput(Frame(frames[t][0]), Frame(frames[t + 1][0]), CAM))
        counts.append(det.debug["warming_up"])
    assert counts == [True, True, True, False, False]
    assert det.frames_seen == 5
    det.reset()
    assert det.frames_seen == 0
    # A new size is accepted only after reset; a size change mid-stream is an error.
    small = np.zeros((60, 80, 3), np.uint8)
    det.update(DetectorInput(Frame(small), Frame(small), CameraModel(80, 60)))
    with pytest.raises(ShapeError, match="reset"):
        det.update(DetectorInput(Frame(frames[0][0]), Frame(frames[1][0]), CAM))


@pytest.mark.parametrize("cls", [MOG2Detector, KNNDetector])
def test_opening_removes_isolated_speckle(cls):
    scene = StaticScene()
    frames = [scene.render(t)[0] for t in range(EMPTY_FRAMES)]  # no object yet
    speckled = frames[-1].copy()
    rng = np.random.default_rng(3)
    ys, xs = rng.integers(5, H - 5, 12), rng.integers(5, W - 5, 12)
    speckled[ys, xs] = 255 - speckled[ys, xs]  # isolated single-pixel outliers
    frames[-1] = speckled
    counts = {}
    for k in (0, 3):
        det = cls(open_kernel_px=k, min_area_frac=0.0)
        for t in range(len(frames) - 1):
            det.update(DetectorInput(Frame(frames[t]), Frame(frames[t + 1]), CAM))
        counts[k] = len(det.update(DetectorInput(Frame(frames[-1]), Frame(frames[-1]), CAM)))
    assert counts[0] >= 10  # every outlier pixel is a component without the opening
    assert counts[3] == 0


def test_min_area_drops_small_components_and_scores_are_fill_ratios():
    fg = np.zeros((50, 50), bool)
    fg[2:4, 2:4] = True  # 4 px
    yy, xx = np.mgrid[:50, :50]
    disc = (xx - 30) ** 2 + (yy - 30) ** 2 <= 100
    fg |= disc
    dets = foreground_to_detections(fg, min_area_px=5)
    assert len(dets) == 1
    np.testing.assert_array_equal(dets.xyxy[0], [20, 20, 40, 40])
    assert dets.scores[0] == pytest.approx(disc.sum() / 21 ** 2, rel=1e-6)
    flow = np.zeros((50, 50, 2), np.float32)
    flow[disc] = (2.0, -1.0)
    np.testing.assert_allclose(foreground_to_detections(fg, min_area_px=5, flow=flow).flow[0], [2.0, -1.0])


def test_registered_for_images_only_with_typed_settings():
    assert DETECTORS.get("mog2") is MOG2Detector
    assert DETECTORS.get("knn") is KNNDetector
    assert MOG2Detector.needs == "image" and KNNDetector.needs == "image"
    assert MOG2Detector().settings.var_threshold == 16.0
    assert KNNDetector().settings.dist2_threshold == 400.0
    with pytest.raises(ConfigError, match="var_threshold"):
        MOG2Detector(var_threshold=-1.0)
    with pytest.raises(ConfigError, match="dist2_threshold"):
        KNNDetector(var_threshold=16.0, dist2_threshold=0)
    with pytest.raises(ShapeError):
        foreground_to_detections(np.zeros((4, 4, 3), bool), min_area_px=0)


def test_the_pipeline_skips_flow_for_a_background_subtractor(monkeypatch):
    from flowavoid.flow.base import FLOW_BACKENDS, DenseFlowBackend
    from flowavoid.pipeline import Pipeline
    from flowavoid.config import load_config

    class NeverCalledFlow(DenseFlowBackend):
        def compute(self, prev, nxt):
            raise AssertionError("flow must not be computed for an image-only detector")

    FLOW_BACKENDS.names()  # load the built-ins into the real table before swapping it
    monkeypatch.setattr(FLOW_BACKENDS, "_members", dict(FLOW_BACKENDS._members))
    FLOW_BACKENDS.register("_test_never_called")(NeverCalledFlow)
    config = load_config(preset="baseline", overrides={
        "flow": {"name": "_test_never_called"}, "detection": {"name": "knn"}})
    pipe = Pipeline(config)
    scene = StaticScene()
    results = [pipe.process(Frame(scene.render(t)[0], t / 30.0, t)) for t in range(EMPTY_FRAMES + 6)]
    assert results[0] is None
    last = results[-1]
    assert last is not None and last.flow is None
    assert len(last.detections) == 1
    truth = scene.render(last.source_index)[1]
    ys, xs = np.nonzero(truth)
    np.testing.assert_array_equal(last.detections.xyxy[0], [xs.min(), ys.min(), xs.max(), ys.max()])


# ------------------------------------------------------------------------------ SuBSENSE-style model
def test_subsense_one_detection_covering_the_moving_object():
    from flowavoid.detection.background import AdaptiveConsensusDetector

    results = _run(AdaptiveConsensusDetector(), StaticScene(), EMPTY_FRAMES + 32)
    ious = []
    for t, (dets, truth) in enumerate(results):
        if t <= 20:
            continue  # warm-up
        if not truth.any():
            assert len(dets) == 0, f"frame {t}: detections on an empty static scene"
            continue
        assert len(dets) == 1, f"frame {t}: expected one detection, got {len(dets)}"
        ious.append((dets.masks[0] & truth).sum() / (dets.masks[0] | truth).sum())
        assert dets.kinds == ("moving",)
    assert min(ious) > 0.8 and np.mean(ious) > 0.88


def test_lbsp_and_hamming_know_the_answer():
    from flowavoid.detection.background import LBSP_OFFSETS, hamming16, lbsp

    flat = np.full((9, 9), 100, np.uint8)
    assert np.all(lbsp(flat, flat, 0.3) == 0xFFFF)  # a uniform patch: every neighbour is similar
    bump = flat.copy()
    bump[4, 6] = 200  # neighbour (+2, 0) of the centre (4, 4)
    d = lbsp(bump, bump, 0.3)
    k = LBSP_OFFSETS.index((2, 0))
    assert d[4, 4] == 0xFFFF & ~(1 << k)
    assert hamming16(d[4:5, 4:5], flat[4:5, 4:5].astype(np.uint16) * 0 + 0xFFFF)[0, 0] == 1
    assert hamming16(np.array([0xFFFF], np.uint16), np.array([0], np.uint16))[0] == 16


@pytest.mark.slow
def test_subsense_feedback_raises_thresholds_where_the_background_is_dynamic():
    """Left half still, right half flickering (water-like): the right half's thresholds rise and its
    false foreground falls as the model adapts; the still half stays at the base threshold."""
    from flowavoid.detection.background import AdaptiveConsensusDetector

    rng = np.random.default_rng(5)
    base = textured_image(H, W, seed=9)
    det = AdaptiveConsensusDetector(median_px=0, open_kernel_px=0, close_kernel_px=0)
    early, late = [], []
    for t in range(100):
        img = base.astype(np.int16)
        img[:, W // 2:] += rng.integers(-28, 29, (H, W - W // 2, 1))  # brightness flicker per pixel
        fg = det.segment(np.clip(img, 0, 255).astype(np.uint8))
        frac = fg[:, W // 2 + 4:].mean()
        (early if 5 <= t < 25 else late if t >= 80 else []).append(frac)
    r = det._r
    assert r[:, W // 2 + 4:].mean() > 1.15 * r[:, : W // 2 - 4].mean()
    assert np.mean(late) < 0.8 * np.mean(early)
    assert fg[:, : W // 2 - 4].mean() < 0.01


def test_subsense_registered_and_resets():
    from flowavoid.detection.background import AdaptiveConsensusDetector

    assert DETECTORS.get("subsense") is AdaptiveConsensusDetector
    assert AdaptiveConsensusDetector.needs == "image"
    det = AdaptiveConsensusDetector(warmup_frames=2)
    scene = StaticScene()
    frames = [scene.render(t)[0] for t in range(4)]
    for t in range(3):
        det.update(DetectorInput(Frame(frames[t]), Frame(frames[t + 1]), CAM))
    assert det.frames_seen == 3 and not det.debug["warming_up"]
    with pytest.raises(ShapeError, match="reset"):
        det.update(DetectorInput(Frame(frames[0][:60, :80].copy()), Frame(frames[1]), CAM))
    det.reset()
    assert det.frames_seen == 0
    det.update(DetectorInput(Frame(frames[0][:60, :80].copy()), Frame(frames[0][:60, :80].copy()), CameraModel(80, 60)))


def test_subsense_integer_distances_are_the_paper_definitions():
    """Colour L1 over BGR, LBSP Hamming bits and the smallest normalised distance
    0.5 (L1 / (3 * 255 / 4) + bits / 16), computed the slow way on random samples."""
    from flowavoid.detection.background import AdaptiveConsensusDetector, hamming16, lbsp

    rng = np.random.default_rng(3)
    det = AdaptiveConsensusDetector(samples=6)
    image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    det.segment(image)  # builds the model
    det._colors[:] = rng.integers(0, 256, det._colors.shape, dtype=np.uint8)
    det._lbsp[:] = rng.integers(0, 1 << 16, det._lbsp.shape, dtype=np.uint16)
    planes = np.ascontiguousarray(np.moveaxis(image, 2, 0))
    gray = image.mean(axis=2).astype(np.uint8)
    desc = lbsp(gray, gray, 0.3)
    color, texture = det._distances(planes, desc, 6)
    slow_color = np.abs(det._colors.astype(np.int32) - planes[None].astype(np.int32)).sum(axis=1)
    slow_bits = np.array([[[bin(int(a) ^ int(b)).count("1") for a, b in zip(ra, rb)]
                           for ra, rb in zip(det._lbsp[n], desc)] for n in range(6)])
    np.testing.assert_array_equal(color, slow_color)
    np.testing.assert_array_equal(texture, slow_bits)
    np.testing.assert_array_equal(hamming16(det._lbsp, desc[None]), slow_bits)
    det._r[:] = rng.uniform(1.0, 3.0, det._r.shape).astype(np.float32)
    matches, closest = det._consensus(planes, desc)
    thr_c = det._r * 30.0
    thr_t = np.exp2(np.rint(det._r)) + 3
    np.testing.assert_array_equal(matches, ((slow_color <= thr_c) & (slow_bits <= thr_t)).sum(axis=0))
    slow_d = np.minimum(1.0, 0.5 * (slow_color / (3 * 255 * 0.25) + slow_bits / 16.0)).min(axis=0)
    np.testing.assert_allclose(closest, slow_d, atol=1e-6)


def test_subsense_sample_update_copies_only_where_chosen():
    from flowavoid.detection.background import _masked_copy

    rng = np.random.default_rng(1)
    colors, descriptors = np.zeros((4, 3, 5, 6), np.uint8), np.zeros((4, 5, 6), np.uint16)
    planes = rng.integers(1, 255, (3, 5, 6), dtype=np.uint8)
    desc = rng.integers(1, 65535, (5, 6), dtype=np.uint16)
    where = rng.random((5, 6)) < 0.5
    _masked_copy(planes, desc, where, colors[2], descriptors[2])  # writes into the views, in place
    assert (colors[2][:, where] == planes[:, where]).all() and not colors[2][:, ~where].any()
    assert (descriptors[2][where] == desc[where]).all() and not descriptors[2][~where].any()
    assert not colors[[0, 1, 3]].any() and not descriptors[[0, 1, 3]].any()


def test_subsense_at_half_resolution_still_finds_the_object_at_full_size():
    from flowavoid.detection.background import AdaptiveConsensusDetector

    det = AdaptiveConsensusDetector(work_scale=0.5)
    results = _run(det, StaticScene(), EMPTY_FRAMES + 20)
    assert det._colors.shape[2:] == (H // 2, W // 2)  # the model lives at half size
    ious = []
    for t, (dets, truth) in enumerate(results):
        if t > 20 and truth.any():
            assert len(dets) == 1 and dets.masks[0].shape == (H, W)
            ious.append((dets.masks[0] & truth).sum() / (dets.masks[0] | truth).sum())
        elif t > 20:
            assert len(dets) == 0
    assert np.mean(ious) > 0.8


def test_hover_preset_runs_subsense_without_flow_and_finds_the_mover():
    from flowavoid.pipeline import Pipeline
    from flowavoid.presets import PRESETS

    assert PRESETS["hover"]["detection"]["name"] == "subsense"
    pipe = Pipeline.from_preset("hover")
    scene = StaticScene()
    found = []
    for t in range(EMPTY_FRAMES + 20):
        result = pipe.process(Frame(scene.render(t)[0], t / 30.0, t))
        if result is None:
            continue
        assert result.flow is None  # the background model looks at the images alone
        truth = scene.render(result.source_index)[1]
        if truth.any() and result.source_index > EMPTY_FRAMES + 4:
            moving = result.obstacles("moving")
            found.append(len(moving) == 1 and (moving.masks[0] & truth).sum() > 0.7 * truth.sum())
        elif result.source_index > 22 and not truth.any():
            assert len(result.obstacles()) == 0
    assert found and all(found)
