"""The segmenter's training data: image-space distractors, the generator's variants, augmentation."""

from __future__ import annotations

import numpy as np
import pytest

from flowavoid.errors import ConfigError
from flowavoid.learn.distractors import Shadow, Sway, Water, apply_distractors, random_distractors
from flowavoid.testing import textured_image

H, W = 120, 160


def _image(seed: int = 0) -> np.ndarray:
    return textured_image(H, W, seed=seed)


def _layers(kind: type, seed: int = 0) -> list:
    """Layers of one kind from a probability-1 draw (all three kinds come, in a fixed order)."""
    layers = random_distractors(np.random.default_rng(seed), (H, W), 1.0, seed)
    assert [type(layer) for layer in layers] == [Water, Sway, Shadow]
    return [layer for layer in layers if isinstance(layer, kind)]


def test_no_distractors_at_probability_zero_and_the_image_comes_back_unchanged() -> None:
    assert random_distractors(np.random.default_rng(0), (H, W), 0.0, 0) == []
    img = _image()
    assert apply_distractors(img, [], 3, None) is img


@pytest.mark.parametrize("kind", [Water, Sway])
def test_water_and_sway_leave_moving_objects_in_front_and_change_over_time(kind: type) -> None:
    img = _image()
    moving = np.zeros((H, W), bool)
    moving[30:90, 40:120] = True
    layers = _layers(kind, seed=3)
    a = apply_distractors(img.copy(), layers, 0, moving)
    b = apply_distractors(img.copy(), layers, 4, moving)
    assert np.array_equal(a[moving], img[moving]) and np.array_equal(b[moving], img[moving])
    changed = np.abs(a.astype(int) - img).max(axis=2) > 0
    assert changed[~moving].mean() > 0.01  # the layer covers part of the background
    assert np.abs(a.astype(int) - b.astype(int))[~moving].max() > 10  # and it moves


def test_shadow_only_darkens_and_slides() -> None:
    img = np.full((H, W, 3), 200, np.uint8)
    shadow = Shadow(start=(40.0, 60.0), velocity=(5.0, 0.0), axes=(20.0, 15.0), darkness=0.5)
    a = apply_distractors(img.copy(), [shadow], 0, np.ones((H, W), bool))  # falls on objects too
    b = apply_distractors(img.copy(), [shadow], 8, None)
    assert a.max() <= 200 and int(a[60, 40, 0]) == 100  # the centre darkened by half
    assert int(a[60, 80, 0]) == 200 and int(b[60, 80, 0]) == 100  # 8 frames at 5 px/frame later


def test_distractors_are_reproducible_from_the_seed() -> None:
    img = _image(1)
    one = apply_distractors(img.copy(), random_distractors(np.random.default_rng(7), (H, W), 1.0, 7), 2, None)
    two = apply_distractors(img.copy(), random_distractors(np.random.default_rng(7), (H, W), 1.0, 7), 2, None)
    assert np.array_equal(one, two)


def test_unknown_camera_motion_is_refused() -> None:
    from flowavoid.learn.datagen import DatagenSettings, generate_clip

    with pytest.raises(ConfigError, match="camera_motions"):
        generate_clip(100, DatagenSettings(camera_motions=("teleport",)))


@pytest.mark.slow
def test_distractors_change_the_inputs_but_not_the_targets() -> None:
    """Distractors are background: same seed, same world and masks, different features."""
    from flowavoid.learn.datagen import DatagenSettings, generate_clip

    base = DatagenSettings(frames_per_clip=6, render_width=160, render_height=120, feature_size=(64, 48))
    rich = DatagenSettings(frames_per_clip=6, render_width=160, render_height=120, feature_size=(64, 48),
                           distractor_prob=1.0)
    a, b = generate_clip(101, base), generate_clip(101, rich)
    assert a.info["distractors"] == [] and b.info["distractors"] == ["water", "sway", "shadow"]
    assert len(a.masks) > 0 and np.array_equal(a.masks, b.masks)
    assert np.abs(a.features.astype(np.float32) - b.features.astype(np.float32)).max() > 0.5


def test_augmentation_keeps_features_and_mask_aligned() -> None:
    from flowavoid.learn.train import augment_batch

    rng = np.random.default_rng(0)
    n, h, w = 16, 48, 64
    y = np.zeros((n, 1, h, w), np.float32)
    for i in range(n):
        x0, y0 = rng.integers(0, w - 20), rng.integers(0, h - 16)
        y[i, 0, y0:y0 + 16, x0:x0 + 20] = 1
    x = np.zeros((n, 7, h, w), np.float32)
    x[:, 2] = 4.0 * y[:, 0]
    x[:, 5] = 1.0
    augment_batch(x, y, np.random.default_rng(1))
    agree = (x[:, 2] > 1.5) == (y[:, 0] > 0.5)
    assert agree.mean() > 0.97  # only the resampled edges may disagree
    assert x[:, 5].min() >= 0.0 and 0.6 < float(x[:, 5].mean()) < 1.5  # gains kept in range, clipped at 0
    assert y.sum() > 0 and set(np.unique(y)) <= {0.0, 1.0}
