"""The whole pipeline end to end on the built-in scene, with real flow backends."""

import pytest

from flowavoid.config import load_config
from flowavoid.errors import ConfigError
from flowavoid.frames.synthetic import DemoSource, SyntheticScene
from flowavoid.pipeline import STAGES, Pipeline
from flowavoid.types import Frame


def frames(n=8, **kw):
    return list(DemoSource(frames=n, **kw))


@pytest.mark.parametrize("preset", ["baseline", "default"])
def test_presets_run_end_to_end(preset):
    p = Pipeline.from_preset(preset)
    results = [p.process(f) for f in frames(6)]
    assert results[0] is None and all(r is not None for r in results[1:])
    r = results[-1]
    assert r.frame.index == 4 and r.next_frame.index == 5  # results are for the earlier frame
    assert set(r.timings_ms) == set(STAGES)
    assert r.command.label is not None
    event = r.to_event()
    assert event["frame"] == 4 and isinstance(event["detections"], list) and "command" in event


def test_reset_starts_over():
    p = Pipeline.from_preset("default")
    fs = frames(4)
    for f in fs:
        p.process(f)
    p.reset()
    assert p.process(fs[0]) is None


def test_default_finds_the_demo_objects_and_baseline_does_not():
    """Two objects move over a panning, zooming background: the default pipeline finds them."""
    scene = SyntheticScene(320, 240, n_objects=1, seed=5, object_speed_pxpf=4.0)
    default, baseline = Pipeline.from_preset("default"), Pipeline.from_preset("baseline")
    hits_default = hits_baseline = n = 0
    for t in range(20):
        image, _ = scene.render(t)
        frame = Frame(image, t / 30, t)
        rd, rb = default.process(frame), baseline.process(frame)
        if rd is None or t < 5:
            continue
        truth = scene.truth(rd.frame.index)
        n += 1
        from flowavoid.evaluation.metrics import box_iou

        dd = rd.obstacles("moving")
        if len(dd) == 1 and box_iou(dd.xyxy, truth.boxes[:1])[0, 0] > 0.5:
            hits_default += 1
        db = rb.obstacles("moving")
        if len(db) == 1 and box_iou(db.xyxy, truth.boxes[:1])[0, 0] > 0.5:
            hits_baseline += 1
    assert hits_default >= 0.8 * n
    assert hits_baseline < hits_default


def test_resizing_to_the_processing_width_reports_the_scale():
    cfg = load_config(overrides={"preprocess": {"max_width": 160}})
    p = Pipeline(cfg)
    fs = frames(3)
    p.process(fs[0])
    r = p.process(fs[1])
    assert r.frame.width == 160 and r.scale == pytest.approx(2.0)
    assert r.mask((240, 320)).shape == (240, 320)


def test_incompatible_detector_and_flow_is_a_config_error():
    with pytest.raises(ConfigError, match="needs sparse flow"):
        Pipeline(load_config(overrides={"detection": {"name": "baseline_sparse"}, "flow": {"name": "dis_fast"}}))


def test_sparse_pipeline_runs():
    p = Pipeline(load_config(overrides={"flow": {"name": "pyrlk"}, "detection": {"name": "baseline_sparse"},
                                        "egomotion": {"name": "homography"}}))
    rs = [p.process(f) for f in frames(5)]
    assert rs[-1].sparse is not None and rs[-1].flow is None and rs[-1].ego.model == "homography"
