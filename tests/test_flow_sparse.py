"""The sparse backend ``pyrlk``: study defaults, forward-backward check, points across frames."""

from __future__ import annotations

import numpy as np
import pytest

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.flow.base import FLOW_BACKENDS
from flowavoid.flow.sparse import PyrLKFlow
from flowavoid.testing import shift_image, textured_image

HEIGHT_PX, WIDTH_PX = 96, 128
TRUE_SHIFT_PX = (3.0, 2.0)
OCCLUDER_SIDE_PX = 16
OCCLUDER_TOP_LEFT = (40, 56)  # y, x: centred on (64, 48)


def _occluded_pair() -> tuple[np.ndarray, np.ndarray]:
    """Texture moving by (3, 2) px, with a new 16x16 texture patch covering the centre of
    the next frame: points under the patch have no true match there."""
    a = textured_image(HEIGHT_PX, WIDTH_PX, seed=1)
    b = shift_image(a, *TRUE_SHIFT_PX)
    y0, x0 = OCCLUDER_TOP_LEFT
    b[y0:y0 + OCCLUDER_SIDE_PX, x0:x0 + OCCLUDER_SIDE_PX] = textured_image(OCCLUDER_SIDE_PX, OCCLUDER_SIDE_PX, seed=9)
    return a, b


def _grid_points(step_px: int = 2, margin_px: int = 16) -> np.ndarray:
    ys, xs = np.mgrid[margin_px:HEIGHT_PX - margin_px + 4:step_px, margin_px:WIDTH_PX - margin_px + 4:step_px]
    return np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float32)


def _endpoint_error(flow, shift=TRUE_SHIFT_PX) -> np.ndarray:
    d = flow.displacement
    return np.hypot(d[:, 0] - shift[0], d[:, 1] - shift[1])


# --------------------------------------------------------------------------------------------
# Defaults
# --------------------------------------------------------------------------------------------


def test_defaults_are_the_studys() -> None:
    s = PyrLKFlow().settings
    assert (s.max_corners, s.quality_level, s.min_distance_px, s.block_size) == (100, 0.3, 7.0, 7)
    assert (s.win_size_px, s.max_level, s.max_iterations, s.epsilon) == (15, 2, 10, 0.03)
    assert s.fb_check is True and s.fb_threshold_px == 1.0
    assert PyrLKFlow().min_points == 50


def test_defaults_reach_opencv(monkeypatch: pytest.MonkeyPatch) -> None:
    """The study's parameters are what OpenCV is actually called with."""
    import cv2

    seen: dict[str, list[dict]] = {"gftt": [], "lk": []}
    real_gftt, real_lk = cv2.goodFeaturesToTrack, cv2.calcOpticalFlowPyrLK

    def gftt(image, **kwargs):
        seen["gftt"].append(kwargs)
        return real_gftt(image, **kwargs)

    def lk(prev, nxt, pts, out, **kwargs):
        seen["lk"].append(kwargs)
        return real_lk(prev, nxt, pts, out, **kwargs)

    monkeypatch.setattr(cv2, "goodFeaturesToTrack", gftt)
    monkeypatch.setattr(cv2, "calcOpticalFlowPyrLK", lk)
    a = textured_image(HEIGHT_PX, WIDTH_PX, seed=1)
    PyrLKFlow().compute(a, shift_image(a, 1.0, 1.0))
    (g,) = seen["gftt"]
    assert (g["maxCorners"], g["qualityLevel"], g["minDistance"], g["blockSize"]) == (100, 0.3, 7.0, 7)
    assert len(seen["lk"]) == 2  # forward, then backward for the consistency check
    for call in seen["lk"]:
        assert call["winSize"] == (15, 15) and call["maxLevel"] == 2
        assert call["criteria"] == (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 10, 0.03)


def test_fb_check_off_tracks_once(monkeypatch: pytest.MonkeyPatch) -> None:
    import cv2

    calls = []
    real = cv2.calcOpticalFlowPyrLK
    monkeypatch.setattr(cv2, "calcOpticalFlowPyrLK", lambda *a, **k: calls.append(1) or real(*a, **k))
    a = textured_image(HEIGHT_PX, WIDTH_PX, seed=1)
    PyrLKFlow(fb_check=False).compute(a, a)
    assert len(calls) == 1


@pytest.mark.parametrize("bad", [{"max_corners": 0}, {"quality_level": 1.0}, {"quality_level": 0.0},
                                 {"win_size_px": 2}, {"max_level": -1}, {"epsilon": 0.0},
                                 {"fb_threshold_px": 0.0}, {"min_points": -1}])
def test_out_of_range_settings_are_config_errors(bad: dict) -> None:
    (key,) = bad
    with pytest.raises(ConfigError) as info:
        PyrLKFlow(bad)
    assert info.value.key == f"pyrlk.{key}"


def test_min_points_cannot_exceed_max_corners() -> None:
    with pytest.raises(ConfigError, match=r"min_points \(60\) must not exceed max_corners \(40\)"):
        PyrLKFlow(max_corners=40, min_points=60)
    assert PyrLKFlow(max_corners=40, min_points=40).min_points == 40
    assert PyrLKFlow(max_corners=41).min_points == 20


# --------------------------------------------------------------------------------------------
# Forward-backward consistency
# --------------------------------------------------------------------------------------------


def test_fb_check_rejects_tracks_into_an_occluder() -> None:
    a, b = _occluded_pair()
    centre = np.float32([[64, 48], [60, 44], [68, 52]])  # under the occluder
    unchecked = PyrLKFlow(fb_check=False).compute(a, b, centre)
    # The case is meaningful: without the check, Lucas-Kanade reports these as tracked, wrongly.
    assert unchecked.status.all()
    assert np.all(_endpoint_error(unchecked) > 1.0)
    checked = PyrLKFlow().compute(a, b, centre)
    assert not checked.status.any()
    np.testing.assert_array_equal(checked.next_points, unchecked.next_points)  # status only, same tracks


def test_fb_check_removes_most_wrong_tracks_and_keeps_good_ones() -> None:
    a, b = _occluded_pair()
    pts = _grid_points()
    unchecked = PyrLKFlow(fb_check=False).compute(a, b, pts)
    checked = PyrLKFlow().compute(a, b, pts)
    wrong = unchecked.status & (_endpoint_error(unchecked) > 1.0)
    assert wrong.sum() >= 50
    assert (~checked.status[wrong]).mean() >= 0.9  # measured 0.98
    y0, x0 = OCCLUDER_TOP_LEFT
    dx = np.maximum(np.maximum(x0 - pts[:, 0], pts[:, 0] - (x0 + OCCLUDER_SIDE_PX)), 0)
    dy = np.maximum(np.maximum(y0 - pts[:, 1], pts[:, 1] - (y0 + OCCLUDER_SIDE_PX)), 0)
    far = np.hypot(dx, dy) > 30
    assert checked.status[far].mean() >= 0.95  # measured 1.0
    assert np.all(_endpoint_error(checked)[far & checked.status] < 0.1)


def test_fb_threshold_sets_what_passes() -> None:
    a, b = _occluded_pair()
    pts = _grid_points()
    unchecked = PyrLKFlow(fb_check=False).compute(a, b, pts)
    loose = PyrLKFlow(fb_threshold_px=100.0).compute(a, b, pts)
    strict = PyrLKFlow(fb_threshold_px=0.05).compute(a, b, pts)
    default = PyrLKFlow().compute(a, b, pts)
    assert loose.status.sum() > default.status.sum() > strict.status.sum()
    assert not np.any(strict.status & ~default.status)  # a stricter check only removes points
    assert not np.any(default.status & ~loose.status)
    assert not np.any(loose.status & ~unchecked.status)


# --------------------------------------------------------------------------------------------
# compute() with given points
# --------------------------------------------------------------------------------------------


def test_compute_tracks_the_given_points_in_order() -> None:
    a = textured_image(HEIGHT_PX, WIDTH_PX, seed=2)
    b = shift_image(a, -2.0, 1.5)
    pts = np.array([[30, 30], [90, 60], [64.5, 40.25]], np.float64)
    before = pts.copy()
    flow = PyrLKFlow().compute(a, b, pts)
    np.testing.assert_array_equal(pts, before)
    np.testing.assert_array_equal(flow.points, pts.astype(np.float32))
    assert flow.status.all()
    np.testing.assert_allclose(flow.displacement, [[-2.0, 1.5]] * 3, atol=0.1)
    assert flow.error.dtype == np.float32 and np.all(np.isfinite(flow.error))


def test_points_leaving_the_image_are_not_valid() -> None:
    a = textured_image(HEIGHT_PX, WIDTH_PX, seed=2)
    b = shift_image(a, -6.0, 0.0)
    flow = PyrLKFlow().compute(a, b, np.float32([[3.0, 48.0], [64.0, 48.0]]))
    assert flow.status.tolist() == [False, True]


def test_untracked_points_have_nan_error() -> None:
    flat = np.full((HEIGHT_PX, WIDTH_PX), 90, np.uint8)
    flow = PyrLKFlow().compute(flat, flat, np.float32([[40, 40], [80, 50]]))
    assert not flow.status.any()
    assert np.all(np.isnan(flow.error))
    assert np.all(np.isfinite(flow.next_points))


def test_no_points_give_an_empty_flow() -> None:
    a = textured_image(HEIGHT_PX, WIDTH_PX, seed=2)
    flow = PyrLKFlow().compute(a, a, np.zeros((0, 2), np.float32))
    assert len(flow) == 0 and flow.backend == "pyrlk"


@pytest.mark.parametrize("points", [np.zeros((3, 3), np.float32), np.zeros(6, np.float32),
                                    np.array([[1.0, np.nan]]), np.array([["a", "b"]]), [[1.0, 2.0]]])
def test_bad_points_are_shape_errors(points) -> None:
    a = textured_image(HEIGHT_PX, WIDTH_PX, seed=2)
    with pytest.raises(ShapeError, match="points"):
        PyrLKFlow().compute(a, a, points)


# --------------------------------------------------------------------------------------------
# Streaming: points kept across frames, re-detection
# --------------------------------------------------------------------------------------------

PAN_PX_PER_FRAME = 6


def _panning_frames(n: int, seed: int = 3) -> list[np.ndarray]:
    """Windows sliding right over a wide texture: the content moves left by 6 px per frame,
    so points leave through the left border."""
    wide = textured_image(HEIGHT_PX, WIDTH_PX + PAN_PX_PER_FRAME * n, seed=seed)
    return [wide[:, PAN_PX_PER_FRAME * k: PAN_PX_PER_FRAME * k + WIDTH_PX].copy() for k in range(n)]


def test_update_carries_the_surviving_points() -> None:
    frames = _panning_frames(4)
    backend = PyrLKFlow(min_points=0)  # never re-detect: only carried points
    assert backend.update(frames[0]) is None
    first = backend.update(frames[1])
    second = backend.update(frames[2])
    np.testing.assert_array_equal(second.points, first.next_points[first.status])
    np.testing.assert_array_equal(backend.tracked_points, second.next_points[second.status])
    assert backend.redetections == 1
    np.testing.assert_allclose(np.median(second.valid().displacement, axis=0), [-PAN_PX_PER_FRAME, 0], atol=0.1)


def test_redetection_when_points_leave_the_frame() -> None:
    frames = _panning_frames(24)  # 23 steps of 6 px: the first frame's content has left the view
    carried_only = PyrLKFlow(min_points=0)
    topped_up = PyrLKFlow()
    carried_only.update(frames[0])
    topped_up.update(frames[0])
    for frame in frames[1:]:
        kept = topped_up.tracked_points
        flow = topped_up.update(frame)
        carried_only.update(frame)
        # Points present before the update come first, new corners after; new corners keep
        # their distance from the carried points.
        np.testing.assert_array_equal(flow.points[: len(kept)], kept)
        new = flow.points[len(kept):]
        if len(new) and len(kept):
            gaps = np.linalg.norm(new[:, None, :] - kept[None, :, :], axis=2).min(axis=1)
            assert gaps.min() >= topped_up.settings.min_distance_px - 1.0
        valid = flow.valid()
        np.testing.assert_allclose(np.median(valid.displacement, axis=0), [-PAN_PX_PER_FRAME, 0], atol=0.1)
    # Without re-detection the set only shrinks until nothing is left...
    assert len(carried_only.tracked_points) == 0
    # ...with it, the backend detected again and still tracks a healthy set.
    assert topped_up.redetections >= 3
    assert len(topped_up.tracked_points) >= 0.5 * topped_up.min_points


def test_reset_forgets_points_and_counts() -> None:
    frames = _panning_frames(3)
    backend = PyrLKFlow()
    backend.update(frames[0])
    backend.update(frames[1])
    backend.reset()
    assert backend.redetections == 0 and len(backend.tracked_points) == 0
    assert backend.update(frames[2]) is None


def test_registered_as_the_sparse_backend() -> None:
    assert FLOW_BACKENDS.get("pyrlk") is PyrLKFlow
    assert PyrLKFlow.kind == "sparse" and not PyrLKFlow.reference_only
