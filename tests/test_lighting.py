"""Lighting changes through the whole default pipeline with a real flow backend.

Auto-exposure steps and gamma changes on every other frame must not become detections on a
static scene, and must not hide the one object that moves.
"""

import numpy as np
import pytest

from flowavoid.evaluation.metrics import box_iou
from flowavoid.frames.synthetic import SyntheticScene
from flowavoid.pipeline import Pipeline
from flowavoid.types import Frame


def relight(image, t):
    """Frames alternate: as rendered, 35 % brighter, gamma 0.7 (a flickering auto-exposure)."""
    f = image.astype(np.float32) / 255.0
    if t % 3 == 1:
        f = f * 1.35
    elif t % 3 == 2:
        f = f ** 0.7
    return np.clip(f * 255.0 + 0.5, 0, 255).astype(np.uint8)


def run(scene, frames=24):
    pipe = Pipeline.from_preset("default")
    out = []
    for t in range(frames):
        image, _ = scene.render(t)
        result = pipe.process(Frame(relight(image, t), t / 30, t))
        if result is not None and t >= 4:
            out.append((result, scene.truth(result.frame.index)))
    return out


def test_flicker_on_a_static_scene_is_not_motion():
    scene = SyntheticScene(320, 240, n_objects=0, pan_pxpf=(1.0, 0.2), zoom_per_frame=0.001, seed=21)
    false = sum(len(r.obstacles("moving")) for r, _ in run(scene))
    assert false == 0


@pytest.mark.parametrize("seed", [5, 8])
def test_flicker_does_not_hide_a_moving_object(seed):
    scene = SyntheticScene(320, 240, n_objects=1, pan_pxpf=(1.0, 0.2), object_speed_pxpf=4.0, seed=seed)
    results = run(scene)
    hits = sum(1 for r, truth in results
               if len(d := r.obstacles("moving")) >= 1 and box_iou(d.xyxy, truth.boxes[:1]).max() > 0.5)
    extra = sum(max(0, len(r.obstacles("moving")) - 1) for r, _ in results)
    assert hits >= 0.8 * len(results) and extra <= 0.1 * len(results)
