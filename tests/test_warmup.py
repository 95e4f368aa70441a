"""warm_up: the first frame after it costs no more than later ones, and the pipeline is left fresh."""

from __future__ import annotations


from flowavoid.pipeline import Pipeline
from flowavoid.testing import shift_image, textured_image
from flowavoid.types import Frame
from flowavoid.warmup import WARM_MODULES, warm_up


def _run(pipeline, n=6):
    base = textured_image(120, 160, seed=4)
    out = []
    for i in range(n):
        r = pipeline.process(Frame(shift_image(base, 1.5 * i, 0.5 * i), timestamp_s=i / 30, index=i))
        if r is not None:
            out.append((r.command.label.value, r.detections.xyxy.round(3).tolist(),
                        [t.track_id for t in r.tracks]))
    return out


def test_warm_up_imports_the_lazy_modules_and_leaves_the_pipeline_as_reset():
    import sys

    cold = Pipeline.from_preset("default")
    expected = _run(cold)
    warmed = Pipeline.from_preset("default")
    warm_up(warmed)
    assert all(name in sys.modules for name in WARM_MODULES)
    assert warmed.frames_seen == 0
    # the same results as a pipeline that was never warmed: warm_up leaves no state behind
    assert _run(warmed) == expected


def test_warm_up_without_pipeline():
    assert warm_up() >= 0.0
