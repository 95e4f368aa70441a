"""Tests of the visualisation layer: known colours, exact pixels, invariants and error paths."""

from __future__ import annotations

import math
import sys
import types
import warnings

import cv2
import numpy as np
import pytest

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.testing import random_blob_mask, textured_image, translate_flow
from flowavoid.types import Command, CommandLabel, Detections, EgoMotion, FlowField, Frame, SparseFlow, Threat, Track
from flowavoid.viz import (
    KIND_COLORS,
    LAYERS,
    MOVING_COLOR,
    STATIC_COLOR,
    Annotator,
    color_for_id,
    color_wheel_legend,
    draw_command,
    draw_detections,
    draw_flow_arrows,
    draw_foe,
    draw_mask_overlay,
    draw_residual,
    draw_roi_steering,
    draw_sparse,
    draw_threats,
    draw_tracks,
    flow_hsv_channels,
    flow_to_color,
    flow_to_hsv,
    format_ttc,
    middlebury_wheel,
    pareto_front,
    plot_pareto,
    plot_run_summary,
    plot_series,
    put_text,
    tile_grid,
    with_legend,
)

H, W = 60, 80


def _black(h: int = H, w: int = W) -> np.ndarray:
    return np.zeros((h, w, 3), np.uint8)


def _grey(h: int = H, w: int = W, level: int = 100) -> np.ndarray:
    return np.full((h, w, 3), level, np.uint8)


def _ego(foe, valid=True) -> EgoMotion:
    return EgoMotion(model="homography", matrix=np.eye(3), foe=foe, valid=valid)


def _detections(kinds=("moving",), with_masks=True) -> Detections:
    mask = np.zeros((H, W), bool)
    mask[20:40, 20:40] = True
    xyxy = np.array([[18, 18, 42, 42]], np.float32)
    return Detections(xyxy, np.array([0.75], np.float32), mask[None] if with_masks else None, kinds=kinds)


def _track(track_id=3, ttc=1.83, trail=((5.0, 50.0), (15.0, 45.0), (25.0, 40.0)), confirmed=True) -> Track:
    return Track(track_id, np.array([30, 10, 60, 40], np.float32), np.zeros(2, np.float32), ttc_s=ttc,
                 confirmed=confirmed, trail=trail)


# --------------------------------------------------------------------------------------------
# flow_to_hsv
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("dx", "dy", "hue"), [(1, 0, 0), (0, 1, 45), (-1, 0, 90), (0, -1, 135), (1, 1, 22)])
def test_hsv_hue_is_direction_in_degrees_over_two(dx, dy, hue):
    hsv = flow_hsv_channels(translate_flow(4, 5, dx, dy), max_magnitude=math.hypot(dx, dy))
    assert np.all(hsv[..., 0] == hue)
    assert np.all(hsv[..., 1] == 255)
    assert np.all(hsv[..., 2] == 255)


def test_hsv_rightward_flow_renders_red_and_downward_chartreuse():
    right = flow_to_hsv(translate_flow(3, 3, 2.0, 0.0), max_magnitude=2.0)
    assert tuple(right[1, 1]) == (0, 0, 255)
    down = flow_to_hsv(translate_flow(3, 3, 0.0, 2.0), max_magnitude=2.0)
    back = cv2.cvtColor(down, cv2.COLOR_BGR2HSV)
    assert abs(int(back[1, 1, 0]) - 45) <= 1  # hue 45 = 90 degrees / 2


def test_hsv_minmax_normalisation_maps_the_largest_vector_to_255_and_the_smallest_to_0():
    flow = np.zeros((10, 20, 2), np.float32)
    flow[..., 0] = np.linspace(1.0, 4.0, 20, dtype=np.float32)[None, :]
    hsv = flow_hsv_channels(flow)
    assert hsv[:, -1, 2].min() == 255
    assert hsv[:, 0, 2].max() == 0
    assert np.all(np.diff(hsv[0, :, 2].astype(int)) >= 0)  # monotonic in magnitude


def test_hsv_fixed_max_magnitude_scales_and_clips():
    flow = np.zeros((1, 3, 2), np.float32)
    flow[0, :, 0] = [0.5, 1.0, 3.0]
    hsv = flow_hsv_channels(flow, max_magnitude=1.0)
    assert list(hsv[0, :, 2]) == [128, 255, 255]  # 127.5 rounds to even


def test_hsv_uniform_flow_is_black_under_minmax_like_the_study():
    # cv2.NORM_MINMAX of a constant image is all zeros: the study saw no motion in that case
    assert np.all(flow_to_hsv(translate_flow(4, 4, 3.0, 1.0)) == 0)


def test_hsv_study_hue_bug_reproduces_the_study_code_exactly():
    probe = np.array([300.0], np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        wraps = int(probe.astype(np.uint8)[0]) == 44
    if not wraps:
        pytest.skip("this platform's float->uint8 cast saturates instead of wrapping like the study's x86 machine")
    rng = np.random.default_rng(7)
    flow = rng.normal(0.0, 3.0, (32, 40, 2)).astype(np.float32)
    # the study's code, verbatim
    hsv = np.zeros((32, 40, 3), np.uint8)
    hsv[..., 1] = 255
    magnitude, angle = cv2.cartToPolar(flow[..., 0], flow[..., 1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        hsv[..., 0] = (angle * 180 / (np.pi / 2))
        hsv[..., 2] = cv2.normalize(magnitude, None, 0, 255, cv2.NORM_MINMAX)
    study = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    ours = flow_to_hsv(flow, study_hue_bug=True)
    assert np.array_equal(ours, study)
    assert not np.array_equal(ours, flow_to_hsv(flow))  # and the correct mapping differs


@pytest.mark.parametrize(("dx", "dy", "hue"), [(0, 1, 180), (-1, 0, 104), (0, -1, 28)])
def test_hsv_study_hue_bug_known_values(dx, dy, hue):
    # 90 deg -> 180 (cv2 reads it as red); 180 deg -> 360 % 256 = 104; 270 deg -> 540 % 256 = 28
    hsv = flow_hsv_channels(translate_flow(2, 2, dx, dy), max_magnitude=1.0, study_hue_bug=True)
    assert np.all(hsv[..., 0] == hue)


def test_hsv_invalid_and_nonfinite_pixels_are_black_and_left_out_of_the_normalisation():
    flow = translate_flow(4, 4, 1.0, 0.0)
    flow[0, 0] = (50.0, 0.0)  # an outlier marked invalid
    flow[0, 1] = (np.nan, 0.0)
    flow[1, 1] = (2.0, 0.0)
    valid = np.ones((4, 4), bool)
    valid[0, 0] = False
    hsv = flow_hsv_channels(flow, valid=valid)
    assert hsv[0, 0, 2] == 0 and hsv[0, 1, 2] == 0
    assert hsv[1, 1, 2] == 255  # the largest *valid* vector


def test_hsv_accepts_flowfield_and_rejects_bad_input():
    ff = FlowField(translate_flow(3, 3, 1.0, 0.0))
    assert flow_to_hsv(ff, max_magnitude=1.0).shape == (3, 3, 3)
    with pytest.raises(ShapeError, match=r"expected shape \(H, W, 2\)"):
        flow_to_hsv(np.zeros((3, 3, 3), np.float32))
    with pytest.raises(ShapeError, match="floating-point"):
        flow_to_hsv(np.zeros((3, 3, 2), np.int32))
    with pytest.raises(ValueError, match="max_magnitude"):
        flow_to_hsv(ff, max_magnitude=0.0)
    with pytest.raises(ShapeError, match="valid"):
        flow_to_hsv(ff, valid=np.ones((2, 2), bool))


# --------------------------------------------------------------------------------------------
# flow_to_color (Middlebury)
# --------------------------------------------------------------------------------------------


def test_middlebury_wheel_layout():
    wheel = middlebury_wheel()
    assert wheel.shape == (55, 3)
    assert tuple(wheel[0]) == (255, 0, 0)        # red
    assert tuple(wheel[15]) == (255, 255, 0)     # yellow after RY = 15
    assert tuple(wheel[21]) == (0, 255, 0)       # green after YG = 6
    assert tuple(wheel[25]) == (0, 255, 255)     # cyan after GC = 4
    assert tuple(wheel[36]) == (0, 0, 255)       # blue after CB = 11
    assert tuple(wheel[49]) == (255, 0, 255)     # magenta after BM = 13
    assert wheel.min() >= 0 and wheel.max() <= 255


def test_color_wheel_is_white_at_zero_flow():
    assert np.all(flow_to_color(np.zeros((5, 6, 2), np.float32)) == 255)
    assert np.all(flow_to_color(np.zeros((5, 6, 2), np.float32), max_magnitude=2.0) == 255)


@pytest.mark.parametrize(("dx", "dy", "bgr"), [
    (1, 0, (0, 0, 255)),       # 0 deg: red
    (0, 1, (0, 229, 255)),     # 90 deg (down): between wheel entries 13 and 14, yellow-orange
    (-1, 0, (255, 209, 0)),    # 180 deg: wheel entry 27, cyan-blue
    (0, -1, (255, 0, 88)),     # 270 deg (up): between entries 40 and 41, blue-violet
])
def test_color_wheel_known_colours_at_the_four_directions(dx, dy, bgr):
    out = flow_to_color(translate_flow(3, 3, 2 * dx, 2 * dy), max_magnitude=2.0)
    assert np.abs(out[1, 1].astype(int) - np.array(bgr)).max() <= 1
    # the frame's own maximum gives the same colours for a uniform field
    out_auto = flow_to_color(translate_flow(3, 3, 2 * dx, 2 * dy))
    assert np.abs(out_auto[1, 1].astype(int) - np.array(bgr)).max() <= 1


def test_color_wheel_saturation_and_overflow():
    half = flow_to_color(translate_flow(2, 2, 1.0, 0.0), max_magnitude=2.0)[0, 0].astype(int)
    assert np.abs(half - np.array([127, 127, 255])).max() <= 1      # halfway to white
    over = flow_to_color(translate_flow(2, 2, 4.0, 0.0), max_magnitude=2.0)[0, 0].astype(int)
    assert np.abs(over - np.array([0, 0, 191])).max() <= 1          # dimmed to 75 %


def test_color_wheel_unknown_flow_is_black():
    flow = translate_flow(3, 3, 1.0, 0.0)
    flow[0, 0] = (np.inf, 0.0)
    valid = np.ones((3, 3), bool)
    valid[2, 2] = False
    out = flow_to_color(flow, valid=valid)
    assert tuple(out[0, 0]) == (0, 0, 0) and tuple(out[2, 2]) == (0, 0, 0)
    assert tuple(out[1, 1]) == (0, 0, 255)


def test_color_wheel_legend_shape_centre_rim_and_background():
    size = 65
    legend = color_wheel_legend(size, background=(10, 20, 30))
    assert legend.shape == (size, size, 3) and legend.dtype == np.uint8
    c = size // 2
    assert tuple(legend[0, 0]) == (10, 20, 30)
    # just inside the rim, to the right of centre (no axis line there): nearly pure red
    right = legend[c + 3, c + 26].astype(int)
    assert right[2] > 200 and right[0] < 120
    # below centre: yellow-orange (high red and green, low blue)
    below = legend[c + 26, c + 3].astype(int)
    assert below[2] > 200 and below[1] > 150 and below[0] < 120
    with pytest.raises(ValueError, match="size_px"):
        color_wheel_legend(4)


def test_with_legend_pastes_into_the_corner_and_keeps_the_input():
    image = _grey(100, 120)
    before = image.copy()
    legend = np.full((20, 20, 3), 7, np.uint8)
    out = with_legend(image, legend, "br", margin_px=5)
    assert out.shape == image.shape
    assert np.all(out[75:95, 95:115] == 7) and np.all(out[:75] == 100)
    out_tl = with_legend(image, legend, "tl", margin_px=0)
    assert np.all(out_tl[:20, :20] == 7)
    assert np.array_equal(image, before)
    big = with_legend(image, np.full((300, 300, 3), 7, np.uint8), "tr")  # shrunk to fit
    assert big.shape == image.shape
    with pytest.raises(ValueError, match="corner"):
        with_legend(image, legend, "middle")


# --------------------------------------------------------------------------------------------
# draw_flow_arrows / draw_sparse
# --------------------------------------------------------------------------------------------


def test_flow_arrows_point_along_the_flow():
    image = _black()
    out = draw_flow_arrows(image, translate_flow(H, W, 6.0, 0.0), step_px=20, color=(0, 255, 0))
    # the first grid point is (10, 10); its shaft runs to (16, 10)
    assert out[10, 13, 1] > 100
    assert out[10, 7, 1] == 0  # nothing behind the start
    assert np.array_equal(image, _black())


def test_flow_arrows_skip_short_vectors_and_scale_low_resolution_flow():
    image = _black()
    assert np.array_equal(draw_flow_arrows(image, translate_flow(H, W, 0.1, 0.0), min_magnitude=0.5), image)
    # flow at half resolution: vectors are doubled in image pixels
    out = draw_flow_arrows(image, translate_flow(H // 2, W // 2, 0.0, 5.0), step_px=20, min_magnitude=0.0)
    assert out[10 + 8, 10, 1] > 100  # 5 px/frame at half size = 10 image pixels down
    with pytest.raises(ValueError, match="step_px"):
        draw_flow_arrows(image, translate_flow(H, W, 1, 0), step_px=1)


def test_sparse_colours_moving_red_and_static_yellow_at_the_exact_pixel():
    points = np.array([[10, 10], [50, 30], [70, 50]], np.float32)
    next_points = points + np.array([[8.0, 0.0], [1.0, 1.0], [0.0, 9.0]], np.float32)
    status = np.array([True, True, False])
    sparse = SparseFlow(points, next_points, status)
    image = _grey()
    before = image.copy()
    out = draw_sparse(image, sparse, moving_threshold_px=5.0)
    assert tuple(out[10, 18]) == MOVING_COLOR == (0, 0, 255)
    assert tuple(out[31, 51]) == STATIC_COLOR == (0, 255, 255)
    assert tuple(out[59, 70]) == (100, 100, 100) and tuple(out[50, 70]) == (100, 100, 100)  # lost point not drawn
    assert out[10, 13, 2] > 150  # the displacement line back to the old position
    assert np.array_equal(image, before)
    everything = draw_sparse(image, sparse, only_valid=False)
    assert tuple(everything[59, 70]) == MOVING_COLOR


def test_sparse_threshold_is_strict_and_input_is_checked():
    sparse = SparseFlow(np.array([[20, 20]], np.float32), np.array([[25, 20]], np.float32), np.array([True]))
    out = draw_sparse(_grey(), sparse, moving_threshold_px=5.0)
    assert tuple(out[20, 25]) == STATIC_COLOR  # exactly 5 px is not "greater than" 5
    with pytest.raises(ShapeError, match="SparseFlow"):
        draw_sparse(_grey(), np.zeros((3, 2)))


# --------------------------------------------------------------------------------------------
# detections, tracks, threats
# --------------------------------------------------------------------------------------------


def test_detections_box_colour_by_kind_and_mask_tint():
    image = _grey()
    before = image.copy()
    out = draw_detections(image, _detections(("moving",)), mask_alpha=0.5, show_scores=False)
    moving = np.array(KIND_COLORS["moving"])
    assert np.abs(out[30, 18].astype(int) - moving).max() <= 2  # left edge of the box
    inside = out[30, 30].astype(int)
    expected = np.rint(0.5 * 100 + 0.5 * moving)
    assert np.abs(inside - expected).max() <= 1
    assert tuple(out[55, 75]) == (100, 100, 100)  # far from the box: untouched
    looming = draw_detections(image, _detections(("looming",)), show_scores=False)
    assert np.abs(looming[30, 18].astype(int) - np.array(KIND_COLORS["looming"])).max() <= 2
    assert np.array_equal(image, before)


def test_detections_labels_and_errors():
    image = _grey()
    with_scores = draw_detections(image, _detections(with_masks=False), mask_alpha=0.0)
    without = draw_detections(image, _detections(with_masks=False), mask_alpha=0.0, show_scores=False)
    assert not np.array_equal(with_scores, without)  # one label block beside each box
    assert np.array_equal(draw_detections(image, Detections.empty()), image)
    wrong = Detections(np.array([[1, 1, 5, 5]], np.float32), np.array([1.0], np.float32), np.zeros((1, 10, 10), bool))
    with pytest.raises(ShapeError, match="masks"):
        draw_detections(image, wrong)
    with pytest.raises(ValueError, match="mask_alpha"):
        draw_detections(image, _detections(), mask_alpha=1.5)


def test_track_colours_are_stable_per_id_and_distinct_between_ids():
    assert color_for_id(3) == color_for_id(3)
    colours = {color_for_id(i) for i in range(12)}
    assert len(colours) == 12
    out_a = draw_tracks(_black(), [_track(3)], show_trails=False, show_ttc=False)
    out_b = draw_tracks(_black(), [_track(3)], show_trails=False, show_ttc=False)
    assert np.array_equal(out_a, out_b)
    assert np.abs(out_a[25, 30].astype(int) - np.array(color_for_id(3))).max() <= 2  # left edge


def test_tracks_draw_trail_and_ttc_label():
    image = _black()
    plain = draw_tracks(image, [_track(trail=())], show_ttc=False)
    with_trail = draw_tracks(image, [_track()], show_ttc=False)
    assert with_trail[45, 15].max() > 0 and plain[45, 15].max() == 0  # on the trail's first segment
    labelled = draw_tracks(image, [_track()])
    assert not np.array_equal(labelled, with_trail)
    assert np.array_equal(image, _black())
    assert format_ttc(1.83) == "TTC 1.8 s"
    assert format_ttc(float("inf")) == "TTC -" and format_ttc(float("nan")) == "TTC -"
    with pytest.raises(ShapeError, match="Track"):
        draw_tracks(image, [object()])


def test_threats_in_corridor_are_red():
    threat = Threat(bearing_deg=5.0, elevation_deg=0.0, ttc_s=2.0, in_corridor=True, confidence=0.9,
                    box=(10.0, 10.0, 40.0, 30.0))
    out = draw_threats(_black(), [threat])
    assert tuple(out[20, 10]) == (0, 0, 255)
    boxless = Threat(0.0, 0.0, float("inf"), False, 0.5, source="flow")
    assert np.array_equal(draw_threats(_black(), [boxless]), _black())


# --------------------------------------------------------------------------------------------
# FOE, residual, masks
# --------------------------------------------------------------------------------------------


def test_foe_inside_marks_a_cross_in_a_circle():
    out = draw_foe(_black(), _ego((40.0, 30.0)), color=(255, 255, 0), radius_px=10)
    assert tuple(out[30, 40]) == (255, 255, 0)          # the cross's centre
    assert out[30, 50].max() > 0 and out[20, 40].max() > 0  # circle / cross arm ends
    assert out[30, 60].max() == 0 and out[5, 5].max() == 0  # nothing far from the marker
    grey = draw_foe(_black(), _ego((40.0, 30.0), valid=False), radius_px=10)
    assert grey[30, 40, 0] == grey[30, 40, 1] == grey[30, 40, 2] > 0  # invalid estimate: grey


def test_foe_outside_draws_an_arrow_at_the_matching_border():
    far_right = draw_foe(_black(), (500.0, 30.0))
    drawn = np.argwhere(far_right.max(axis=2) > 0)
    assert drawn[:, 1].mean() > W / 2 and drawn[:, 1].max() >= W - 20  # at the right border
    assert abs(drawn[:, 0].mean() - H / 2) < 10
    far_up = draw_foe(_black(), (40.0, -400.0))
    drawn = np.argwhere(far_up.max(axis=2) > 0)
    assert drawn[:, 0].mean() < H / 2 and drawn[:, 0].min() <= 20  # at the top border


def test_foe_absent_returns_an_equal_copy():
    image = _grey()
    for ego in (None, _ego(None), (float("nan"), 3.0)):
        out = draw_foe(image, ego)
        assert np.array_equal(out, image) and out is not image


def test_residual_is_the_colour_coding_and_can_blend():
    residual = translate_flow(H, W, 0.0, 0.0)
    residual[10:20, 10:20] = (3.0, 0.0)
    colors = draw_residual(residual)
    assert np.array_equal(colors, flow_to_color(residual))
    assert tuple(colors[0, 0]) == (255, 255, 255) and tuple(colors[15, 15]) == (0, 0, 255)
    blended = draw_residual(residual, image=_black(), alpha=0.5)
    assert np.abs(blended[0, 0].astype(int) - 128).max() <= 1
    with pytest.raises(ShapeError, match="image"):
        draw_residual(residual, image=_black(10, 10))


def test_mask_overlay_alpha_extremes():
    image = _grey()
    mask = np.zeros((H, W), bool)
    mask[5:10, 5:10] = True
    full = draw_mask_overlay(image, mask, (0, 0, 255), 1.0)
    assert np.all(full[5:10, 5:10] == (0, 0, 255)) and np.all(full[~mask] == 100)
    assert np.array_equal(draw_mask_overlay(image, mask, (0, 0, 255), 0.0), image)
    outlined = draw_mask_overlay(image, mask.astype(np.uint8), (0, 0, 255), 0.0, contour_thickness=1)
    assert tuple(outlined[5, 7]) == (0, 0, 255)
    with pytest.raises(ShapeError, match="shape"):
        draw_mask_overlay(image, np.zeros((3, 3), bool))
    with pytest.raises(ValueError, match="alpha"):
        draw_mask_overlay(image, mask, alpha=2.0)


# --------------------------------------------------------------------------------------------
# HUD
# --------------------------------------------------------------------------------------------


def test_roi_steering_rectangle_midline_bars_and_decision():
    image = _grey(120, 160, 200)
    before = image.copy()
    out = draw_roi_steering(image, (20, 30, 140, 110), 300.0, 100.0, "RIGHT")
    assert tuple(out[70, 20]) == (0, 0, 0)    # left side of the black rectangle
    assert tuple(out[70, 80]) == (0, 0, 0)    # the vertical midline
    assert tuple(out[105, 50]) == (0, 0, 255)  # left half has more flow: red bar at its bottom
    assert tuple(out[105, 110]) == (0, 200, 0)  # right half: green bar
    no_label = draw_roi_steering(image, (20, 30, 140, 110), 300.0, 100.0, "")
    assert not np.array_equal(out, no_label)  # the decision arrow and text
    assert np.array_equal(image, before)
    rect_only = draw_roi_steering(image, (20, 30, 140, 110))
    assert tuple(rect_only[105, 50]) == (200, 200, 200)
    with pytest.raises(ShapeError, match="roi_xyxy"):
        draw_roi_steering(image, (50, 50, 10, 10), 1.0, 1.0, "LEFT")
    with pytest.raises(ShapeError, match="left_value"):
        draw_roi_steering(image, (0, 0, 10, 10), "a lot", 1.0, "LEFT")


def test_command_hud_stays_in_its_corner():
    image = _grey(240, 320, 200)
    command = Command(forward_mps=0.5, lateral_mps=-0.3, yaw_rate_dps=-12.0, label=CommandLabel.LEFT,
                      reason="obstacle on the right " * 10)
    out = draw_command(image, command, corner="tl")
    assert not np.array_equal(out[:60, :160], image[:60, :160])
    assert np.array_equal(out[180:, 200:], image[180:, 200:])
    out_br = draw_command(image, command, corner="br")
    assert np.array_equal(out_br[:100, :100], image[:100, :100])
    assert np.array_equal(draw_command(image, None), image)
    assert np.array_equal(image, _grey(240, 320, 200))
    with pytest.raises(ValueError, match="corner"):
        draw_command(image, command, corner="middle")
    with pytest.raises(ShapeError, match="Command"):
        draw_command(image, "LEFT")


def test_put_text_draws_and_keeps_the_input():
    image = _black()
    out = put_text(image, "Hi", (5, 30), color=(255, 255, 255))
    assert out.max() == 255 and image.max() == 0


# --------------------------------------------------------------------------------------------
# tile_grid
# --------------------------------------------------------------------------------------------


def test_tile_grid_size_with_titles_and_grey_missing_cells():
    images = [_grey(60, 80, 10 * (i + 1)) for i in range(4)] + [None]
    grid = tile_grid(images, ["a", "b", "c", "d", "missing"], columns=3, cell_size=(100, 50), title_height_px=20)
    assert grid.shape == (2 * (50 + 20), 3 * 100, 3)
    assert tuple(grid[20 + 25, 10]) == (10, 10, 10)            # first cell's image, resized
    assert tuple(grid[70 + 20 + 5, 100 + 5]) == (128, 128, 128)  # the None cell is grey
    assert tuple(grid[70 + 20 + 5, 200 + 5]) == (0, 0, 0)      # unused slot: background


def test_tile_grid_defaults_and_errors():
    images = [_grey(30, 40), _grey(60, 80)]
    grid = tile_grid(images)
    assert grid.shape == (30, 2 * 40, 3)  # first image's size, ceil(sqrt(2)) = 2 columns, no titles
    letterboxed = tile_grid([_grey(10, 40, 50)], cell_size=(40, 40), keep_aspect=True)
    assert tuple(letterboxed[0, 0]) == (0, 0, 0) and tuple(letterboxed[20, 20]) == (50, 50, 50)
    gray_input = tile_grid([np.full((10, 10), 9, np.uint8)])
    assert gray_input.shape == (10, 10, 3) and np.all(gray_input == 9)
    with pytest.raises(ShapeError, match="titles"):
        tile_grid(images, ["only one"])
    with pytest.raises(ShapeError, match="at least one"):
        tile_grid([])
    with pytest.raises(ShapeError, match="cell_size"):
        tile_grid([None, None])
    with pytest.raises(ValueError, match="columns"):
        tile_grid(images, columns=0)


# --------------------------------------------------------------------------------------------
# plots
# --------------------------------------------------------------------------------------------


def _assert_png(path) -> np.ndarray:
    assert path.exists() and path.stat().st_size > 0
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] > 50 and image.shape[1] > 50
    return image


def test_plot_series_writes_a_png(tmp_path):
    pyplot_before = "matplotlib.pyplot" in sys.modules
    out = plot_series({"left": [1, 2, 3, None, 5], "right": np.arange(8.0)}, tmp_path / "sub" / "series.png",
                      title="balance", ylabel="px")
    _assert_png(out)
    if not pyplot_before:
        assert "matplotlib.pyplot" not in sys.modules  # Agg canvas directly, global backend untouched
    with pytest.raises(ShapeError, match="non-empty"):
        plot_series({}, tmp_path / "x.png")
    with pytest.raises(ShapeError, match="numbers"):
        plot_series({"a": ["x", "y"]}, tmp_path / "x.png")
    with pytest.raises(ValueError, match="png"):
        plot_series({"a": [1, 2]}, tmp_path / "x.jpg")


def test_plot_run_summary_skips_missing_keys(tmp_path):
    events = [{"frame": i, "mean_displacement_px": 0.5 * i, "n_detections": i % 3} for i in range(20)]
    events[5].pop("n_detections")
    two_panels = _assert_png(plot_run_summary(events, tmp_path / "run.png", title="demo"))
    full = [dict(e, left_magnitude=1.0 * i, right_magnitude=2.0) for i, e in enumerate(events)]
    three_panels = _assert_png(plot_run_summary(full, tmp_path / "run3.png"))
    assert three_panels.shape[0] > two_panels.shape[0]  # one more stacked panel
    _assert_png(plot_run_summary([], tmp_path / "empty.png"))
    with pytest.raises(ShapeError, match="expected a number"):
        plot_run_summary([{"n_detections": "many"}], tmp_path / "bad.png")
    with pytest.raises(ShapeError, match="list of dicts"):
        plot_run_summary({"n_detections": 1}, tmp_path / "bad.png")


def test_pareto_front_known_answer():
    # x = ms per frame (lower better), y = accuracy (higher better)
    xs = [1.0, 2.0, 3.0, 2.5, 5.0, float("nan")]
    ys = [0.5, 0.7, 0.9, 0.6, 0.9, 1.0]
    assert pareto_front(xs, ys) == [0, 1, 2]
    assert pareto_front(xs, ys, higher_y_is_better=False) == [0]
    with pytest.raises(ShapeError, match="equal length"):
        pareto_front([1.0], [1.0, 2.0])


def test_plot_pareto_writes_a_png(tmp_path):
    points = [{"label": "farneback", "x": 40.0, "y": 0.7}, {"label": "dis", "x": 4.0, "y": 0.8},
              {"label": "rlof", "x": 90.0, "y": 0.75}]
    _assert_png(plot_pareto(points, tmp_path / "pareto.png", "ms per frame", "F1", log_x=True))
    with pytest.raises(ShapeError, match="x > 0"):
        plot_pareto([{"label": "a", "x": 0.0, "y": 1.0}], tmp_path / "p.png", log_x=True)
    with pytest.raises(ShapeError, match="'label', 'x', 'y'"):
        plot_pareto([{"x": 1.0}], tmp_path / "p.png")


# --------------------------------------------------------------------------------------------
# Annotator
# --------------------------------------------------------------------------------------------


def test_annotator_with_partial_results():
    image = textured_image(H, W, seed=3)
    before = image.copy()
    annotator = Annotator()
    assert np.array_equal(annotator.annotate(image, None), image)
    assert np.array_equal(annotator.annotate(image, types.SimpleNamespace()), image)
    only_dets = annotator.annotate(image, types.SimpleNamespace(detections=_detections()))
    assert np.array_equal(only_dets, draw_detections(image, _detections()))
    only_cmd = annotator(Frame(image), types.SimpleNamespace(command=Command.hover("no video"), flow=None))
    assert np.array_equal(only_cmd, draw_command(image, Command.hover("no video")))
    assert np.array_equal(image, before)


def test_annotator_hsv_and_color_replace_the_view():
    image = _grey()
    flow = FlowField(translate_flow(H, W, 2.0, 0.0))
    result = types.SimpleNamespace(flow=flow)
    hsv = Annotator(layers=["hsv"], max_magnitude=2.0).annotate(image, result)
    assert np.array_equal(hsv, flow_to_hsv(flow, max_magnitude=2.0))
    color = Annotator(layers="color").annotate(image, result)
    assert np.array_equal(color, flow_to_color(flow))
    small = types.SimpleNamespace(flow=translate_flow(H // 2, W // 2, 2.0, 0.0))
    assert Annotator(layers=["color"], legend_px=20).annotate(image, small).shape == image.shape
    # no flow this frame: the camera image stays
    assert np.array_equal(Annotator(layers=["hsv"]).annotate(image, types.SimpleNamespace(flow=None)), image)


def test_annotator_draws_everything_from_a_full_result():
    image = textured_image(240, 320, seed=4)
    mask = random_blob_mask(240, 320, (50, 60), 15, seed=1)
    dets = Detections(np.array([[35, 45, 65, 75]], np.float32), np.array([0.9], np.float32), mask[None])
    sparse = SparseFlow(np.array([[10, 200]], np.float32), np.array([[20, 200]], np.float32), np.array([True]))
    result = types.SimpleNamespace(
        flow=translate_flow(240, 320, 1.0, 0.0), sparse=sparse, ego=_ego((250.0, 150.0)), detections=dets,
        tracks=[_track()], threats=[], command=Command(forward_mps=0.3, label="LEFT", reason="obstacle right"),
        roi=(30, 20, 230, 180), balance=(10.0, 50.0),
    )
    every_overlay = [name for name in LAYERS if name not in ("hsv", "color")]
    out = Annotator(layers=every_overlay).annotate(image, result)
    assert out.shape == image.shape
    assert tuple(out[200, 20]) == MOVING_COLOR
    assert not np.array_equal(out[:30, :60], image[:30, :60])  # the command HUD
    assert tuple(out[150, 30]) == (0, 0, 0)  # ROI rectangle
    assert np.abs(out[150, 250].astype(int) - np.array((255, 255, 0))).max() <= 2  # FOE centre


def test_annotator_settings_are_validated():
    with pytest.raises(ConfigError, match="unknown layer 'heatmap'"):
        Annotator(layers=["heatmap"])
    with pytest.raises(ConfigError, match="at most one"):
        Annotator(layers=["hsv", "color"])
    with pytest.raises(ConfigError):
        Annotator(max_magnitude=-1.0)
    with pytest.raises(ConfigError, match="unknown key"):
        Annotator(colour="red")
    assert Annotator(layers="command, hsv").layers == ("hsv", "command")  # drawing order
    with pytest.raises(ShapeError, match="result.detections"):
        Annotator().annotate(_grey(), types.SimpleNamespace(detections=[1, 2]))


# --------------------------------------------------------------------------------------------
# the shared invariant: inputs are never modified
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("draw", [
    lambda im: draw_flow_arrows(im, translate_flow(H, W, 3.0, 1.0)),
    lambda im: draw_sparse(im, SparseFlow(np.array([[5, 5]], np.float32), np.array([[15, 5]], np.float32),
                                          np.array([True]))),
    lambda im: draw_detections(im, _detections()),
    lambda im: draw_tracks(im, [_track()]),
    lambda im: draw_foe(im, _ego((20.0, 20.0))),
    lambda im: draw_foe(im, _ego((-200.0, 20.0))),
    lambda im: draw_mask_overlay(im, np.ones((H, W), bool)),
    lambda im: draw_roi_steering(im, (5, 5, 70, 50), 2.0, 3.0, "LEFT"),
    lambda im: draw_command(im, Command.land("battery 9 %")),
    lambda im: with_legend(im, color_wheel_legend(16)),
    lambda im: put_text(im, "x", (3, 20)),
    lambda im: tile_grid([im, None], ["a", "b"]),
])
def test_drawing_never_modifies_the_input(draw):
    image = textured_image(H, W, seed=5)
    before = image.copy()
    out = draw(image)
    assert np.array_equal(image, before)
    assert out is not image and not np.shares_memory(out, image)
    assert out.dtype == np.uint8 and out.ndim == 3


def test_bad_images_are_rejected():
    with pytest.raises(ShapeError, match="uint8"):
        draw_foe(np.zeros((4, 4, 3), np.float32), (1.0, 1.0))
    with pytest.raises(ShapeError, match=r"\(H, W, 3\)"):
        draw_foe(np.zeros((4, 4, 4), np.uint8), (1.0, 1.0))
    with pytest.raises(ShapeError, match="numpy array"):
        draw_foe([[0]], (1.0, 1.0))


def test_residual_view_and_inconsistent_overlay_read_the_detector_debug():
    from types import SimpleNamespace

    from flowavoid.viz import Annotator

    img = np.full((40, 60, 3), 100, np.uint8)
    score = np.zeros((40, 60), np.float32)
    score[10:20, 10:20] = 5.0
    result = SimpleNamespace(debug={"score": score, "threshold": 1.0})
    view = Annotator(layers="residual").annotate(img, result)
    assert tuple(view[15, 15]) != tuple(view[30, 50])  # hot vs cold colours
    over = Annotator(layers="inconsistent").annotate(img, result)
    assert tuple(over[15, 15]) != (100, 100, 100) and tuple(over[30, 50]) == (100, 100, 100)
    assert Annotator(layers="residual").annotate(img, SimpleNamespace()).shape == img.shape
