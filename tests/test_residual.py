"""The residual-flow detector on scenes whose answer is known exactly.

Flow is the scenes' true flow, so these tests check the detector and ego-motion, not a flow
backend (the pipeline tests run real backends).
"""

import numpy as np
import pytest

from flowavoid.detection.base import DetectorInput
from flowavoid.detection.residual import ResidualDetector, residual_score, robust_threshold
from flowavoid.egomotion.base import dense_correspondences
from flowavoid.egomotion.models import HomographyEgoMotion
from flowavoid.evaluation.metrics import box_iou
from flowavoid.frames.synthetic import SyntheticScene
from flowavoid.testing import textured_image, warp_backward
from flowavoid.types import CameraModel, EgoMotion, FlowField, Frame

W, H = 320, 240
CAM = CameraModel(W, H)


def run_scene(scene, frames, detector=None):
    det = detector or ResidualDetector()
    ego_est = HomographyEgoMotion()
    out = []
    for t in frames:
        a, _ = scene.render(t)
        b, _ = scene.render(t + 1)
        truth = scene.truth(t)
        flow = FlowField(truth.flow)
        ego = ego_est.estimate(dense_correspondences(flow, 8), CAM)
        assert ego.valid
        out.append((det.update(DetectorInput(Frame(a, t / 30, t), Frame(b, (t + 1) / 30, t + 1), CAM, flow, ego=ego)), truth))
    return out


def test_a_camera_moving_over_a_static_scene_gives_no_detections():
    scene = SyntheticScene(W, H, n_objects=0, pan_pxpf=(3.0, 1.0), zoom_per_frame=0.004, seed=3)
    for dets, _ in run_scene(scene, range(0, 12)):
        assert len(dets) == 0


def test_one_object_moving_against_the_ego_motion_gives_exactly_one():
    scene = SyntheticScene(W, H, n_objects=1, pan_pxpf=(2.0, 0.5), zoom_per_frame=0.002, object_speed_pxpf=4.0, seed=5)
    results = run_scene(scene, range(2, 14))
    for dets, truth in results:
        moving = [k for k in dets.kinds if k == "moving"]
        assert len(moving) == 1
        assert box_iou(dets.xyxy[:1], truth.boxes[:1])[0, 0] > 0.6
        # The detection's residual flow is the object's own motion relative to the background.
        assert np.linalg.norm(dets.flow[0]) > 2.0


def _synthetic_pair(flow, seed=0):
    img0 = textured_image(H, W, seed=seed)
    # Frame t+1 such that img1(x + f(x)) ~ img0(x): sample img0 at y - f(y) (smooth flow).
    img1 = warp_backward(img0, -flow)
    return Frame(img0, 0.0, 0), Frame(img1, 1 / 30, 1)


def test_two_adjacent_objects_moving_differently_are_two_detections():
    flow = np.zeros((H, W, 2), np.float32)
    flow[80:160, 60:140] = (5.0, 0.0)
    flow[80:160, 140:220] = (-5.0, 0.0)
    f0, f1 = _synthetic_pair(flow, seed=1)
    dets = ResidualDetector(color=False).update(DetectorInput(f0, f1, CAM, FlowField(flow), ego=EgoMotion.identity()))
    assert len(dets) == 2
    xs = sorted(float(b[0] + b[2]) / 2 for b in dets.xyxy)
    assert xs[0] == pytest.approx(100, abs=15) and xs[1] == pytest.approx(180, abs=15)
    np.testing.assert_allclose(sorted(dets.flow[:, 0]), [-5.0, 5.0], atol=1.0)


def _forward_flight(depth, tz=0.5):
    """Pure forward translation by tz metres: a static point at depth Z flows radially, (x - FOE) * tz / (Z - tz)."""
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    k = tz / (depth - tz)
    flow = np.stack([(xs - CAM.cx) * k, (ys - CAM.cy) * k], axis=2).astype(np.float32)
    return flow


def _essential(foe=(CAM.cx, CAM.cy)):
    return EgoMotion(model="essential", matrix=np.eye(3), foe=foe, inliers=500, n_points=500, residual_px=0.1,
                     valid=True, translation=np.array([0.0, 0.0, 1.0]))


def test_parallax_of_static_structure_is_not_motion_but_a_close_pole_looms():
    depth = np.full((H, W), 30.0, np.float32)
    depth[40:220, 150:190] = 4.0  # a pole straight ahead, 4 m away
    flow = _forward_flight(depth, tz=0.1)  # 3 m/s at 30 frames per second
    f0, f1 = _synthetic_pair(flow, seed=2)
    det = ResidualDetector()
    dets = det.update(DetectorInput(f0, f1, CAM, FlowField(flow), ego=_essential()))
    assert [k for k in dets.kinds if k == "moving"] == []
    looming = [i for i, k in enumerate(dets.kinds) if k == "looming"]
    assert len(looming) == 1  # the pole (1.3 s away), not the background (10 s away)
    x0, y0, x1, y1 = dets.xyxy[looming[0]]
    assert 140 <= (x0 + x1) / 2 <= 200
    # Time to contact: (Z - tz) / tz = 39 frames = 1.3 s for the pole.
    assert det.debug["looming_ttc_frames"][0] == pytest.approx(39.0, rel=0.2)
    assert det.debug["looming_ttc_s"][0] == pytest.approx(1.3, rel=0.2)
    # With a homography instead (no translation model) the same parallax would look like motion.
    score, _, _ = residual_score(flow, EgoMotion.identity())
    assert score[40, 170] > 1.0


def test_an_object_crossing_in_forward_flight_is_exactly_one_moving_detection():
    depth = np.full((H, W), 30.0, np.float32)
    flow = _forward_flight(depth)
    flow[100:150, 40:90] += (0.0, 4.0)  # moving down across the radial direction
    f0, f1 = _synthetic_pair(flow, seed=3)
    dets = ResidualDetector().update(DetectorInput(f0, f1, CAM, FlowField(flow), ego=_essential()))
    moving = dets.filter([k == "moving" for k in dets.kinds])
    assert len(moving) == 1
    assert box_iou(moving.xyxy, np.array([[40, 100, 89, 149]], np.float32))[0, 0] > 0.5


def test_frame_wide_residual_is_reported_not_detected():
    flow = np.full((H, W, 2), 3.0, np.float32) + np.random.default_rng(0).normal(0, 1.0, (H, W, 2)).astype(np.float32)
    f0, f1 = _synthetic_pair(np.zeros((H, W, 2), np.float32))
    # A threshold just above the median marks about a third of this noisy frame.
    det = ResidualDetector(photometric=False, otsu=False, k_mad=0.5, floor_px=0.5, max_foreground_frac=0.25)
    dets = det.update(DetectorInput(f0, f1, CAM, FlowField(flow), ego=EgoMotion.identity()))
    assert len(dets) == 0 and "frame-wide" in det.debug["state"] and det.debug["foreground_frac"] > 0.25


def test_flow_bleeding_into_textureless_surroundings_is_rejected_photometrically():
    img0 = np.full((H, W, 3), 128, np.uint8)
    tex = textured_image(40, 40, seed=4)
    img0[100:140, 100:140] = tex
    flow = np.zeros((H, W, 2), np.float32)
    flow[80:160, 80:160] = (4.0, 0.0)  # the flow blob is twice the object, as a patch method gives
    img1 = np.full((H, W, 3), 128, np.uint8)
    img1[100:140, 104:144] = tex
    det = ResidualDetector(color=False)
    dets = det.update(DetectorInput(Frame(img0), Frame(img1, 1 / 30, 1), CAM, FlowField(flow), ego=EgoMotion.identity()))
    assert len(dets) == 1
    x0, y0, x1, y1 = dets.xyxy[0]
    assert x1 - x0 < 60 and y1 - y0 < 60  # close to the 40 px object, not the 80 px blob


def test_robust_threshold_parts():
    rng = np.random.default_rng(0)
    score = np.abs(rng.normal(0, 0.2, (100, 100))).astype(np.float32)
    thr, parts = robust_threshold(score, k_mad=4, floor_px=1.0, use_otsu=False)
    assert thr == 1.0 and parts["mad_threshold"] < 1.0
    thr, parts = robust_threshold(score, k_mad=20, floor_px=0.1, use_otsu=False)
    assert thr == pytest.approx(parts["median"] + 20 * parts["mad"])


def test_sparse_mode_finds_the_one_corner_cluster_moving_against_the_camera():
    from flowavoid.detection.sparse import SparseResidualDetector
    from flowavoid.types import SparseFlow

    rng = np.random.default_rng(7)
    pts = rng.uniform(10, 310, (300, 2)).astype(np.float32)
    pts[:, 1] = pts[:, 1] * 0.75
    nxt = pts + np.array([3.0, -1.0], np.float32)  # camera pan
    obj = rng.uniform(0, 1, (25, 2)).astype(np.float32) * 30 + np.array([200, 100], np.float32)
    pts = np.vstack([pts, obj])
    nxt = np.vstack([nxt, obj + np.array([-4.0, 2.0], np.float32)])
    sp = SparseFlow(pts, nxt, np.ones(len(pts), bool), np.zeros(len(pts), np.float32))
    ego = HomographyEgoMotion().estimate(sp, CAM)
    f = Frame(np.zeros((H, W, 3), np.uint8))
    dets = SparseResidualDetector().update(DetectorInput(f, f, CAM, sparse=sp, ego=ego))
    assert len(dets) == 1
    x0, y0, x1, y1 = dets.xyxy[0]
    assert 195 <= x0 and x1 <= 235 and 95 <= y0 and y1 <= 135
    np.testing.assert_allclose(dets.flow[0], [-7.0, 3.0], atol=0.5)
    # The same corners, all following the camera: nothing moves.
    still = SparseFlow(pts, pts + np.array([3.0, -1.0], np.float32), np.ones(len(pts), bool), np.zeros(len(pts), np.float32))
    ego = HomographyEgoMotion().estimate(still, CAM)
    assert len(SparseResidualDetector().update(DetectorInput(f, f, CAM, sparse=still, ego=ego))) == 0


def test_an_exposure_step_does_not_hide_or_invent_motion():
    """Frame t+1 is 40 % brighter (auto-exposure): the object is still found, nothing else is."""
    flow = np.zeros((H, W, 2), np.float32)
    flow[90:150, 120:180] = (4.0, 0.0)
    f0, f1 = _synthetic_pair(flow, seed=9)
    brighter = np.clip(f1.image.astype(np.float32) * 1.4 + 10, 0, 255).astype(np.uint8)
    det = ResidualDetector(work_scale=1.0)  # full size, so the debug maps index like the frame
    dets = det.update(DetectorInput(f0, Frame(brighter, 1 / 30, 1), CAM, FlowField(flow), ego=EgoMotion.identity()))
    assert len(dets) == 1
    assert box_iou(dets.xyxy, np.array([[120, 90, 179, 149]], np.float32))[0, 0] > 0.6
    # The object's own flow explains the brighter frame better almost everywhere on it (without
    # the gain correction only about a third of its pixels would pass).
    assert (det.debug["photometric"][95:145, 125:175] > det.settings.photometric_margin).mean() > 0.95


def test_working_at_half_size_gives_full_size_results():
    flow = np.zeros((H, W, 2), np.float32)
    flow[90:150, 120:180] = (4.0, 0.0)
    f0, f1 = _synthetic_pair(flow, seed=11)
    full = ResidualDetector(work_scale=1.0).update(DetectorInput(f0, f1, CAM, FlowField(flow), ego=EgoMotion.identity()))
    half = ResidualDetector(work_scale=0.5).update(DetectorInput(f0, f1, CAM, FlowField(flow), ego=EgoMotion.identity()))
    assert len(full) == len(half) == 1
    assert half.masks.shape == (1, H, W)
    assert box_iou(half.xyxy, full.xyxy)[0, 0] > 0.8
    np.testing.assert_allclose(half.flow[0], full.flow[0], atol=0.5)


def test_illumination_change_is_a_shadow_not_an_object():
    from flowavoid.detection.residual import _illumination_change

    bg = textured_image(60, 80, seed=12).astype(np.float32)
    shadow = bg * 0.6  # the same texture, darker in every channel
    other = textured_image(60, 80, seed=13).astype(np.float32)  # something else entirely
    g = lambda im: cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)  # noqa: E731
    import cv2

    assert _illumination_change(shadow, bg, g(shadow), g(bg), 0.4, 0.92, 0.12, 7)[10:50, 10:70].mean() > 0.9
    assert _illumination_change(other, bg, g(other), g(bg), 0.4, 0.92, 0.12, 7)[10:50, 10:70].mean() < 0.2


def test_a_hovering_camera_learns_the_background_and_catches_a_slow_mover():
    """Static camera: after warm-up, an object crawling at 0.25 px/frame (under the flow floor) is found."""
    base = textured_image(H, W, seed=14)
    obj = textured_image(40, 40, seed=15)
    det = ResidualDetector(work_scale=1.0, background_warmup_frames=5)
    found = []
    for t in range(12):
        img = base.copy()
        x = 100 + int(0.25 * t)
        if t >= 6:
            img[100:140, x:x + 40] = obj  # appears after the warm-up
        nxt = base.copy()
        if t + 1 >= 6:
            x1 = 100 + int(0.25 * (t + 1))
            nxt[100:140, x1:x1 + 40] = obj
        flow = np.zeros((H, W, 2), np.float32)
        if t >= 6:
            flow[100:140, x:x + 40] = (0.25, 0.0)  # far below floor_px
        dets = det.update(DetectorInput(Frame(img, t / 30, t), Frame(nxt, (t + 1) / 30, t + 1), CAM, FlowField(flow),
                                        ego=EgoMotion.identity()))
        assert det.debug["camera_static"]
        found.append(len(dets))
    assert found[:6] == [0] * 6 and all(n == 1 for n in found[7:])


def test_the_background_image_is_dropped_when_the_camera_moves():
    det = ResidualDetector(work_scale=1.0, background_reset_frames=2)
    img = textured_image(H, W, seed=16)
    flow = np.zeros((H, W, 2), np.float32)
    pan = EgoMotion(model="homography", matrix=np.array([[1, 0, 3.0], [0, 1, 0], [0, 0, 1]]), valid=True, residual_px=0.1)
    for t, ego in enumerate([EgoMotion.identity()] * 3 + [pan] * 2):
        det.update(DetectorInput(Frame(img, t / 30, t), Frame(img, (t + 1) / 30, t + 1), CAM, FlowField(flow), ego=ego))
    assert det.debug["camera_static"] is False


def test_colour_completion_fills_an_object_whose_flow_covers_only_part_of_it():
    """Motion finds the moving part (the left two thirds); the object's colour completes the mask.

    Completion reaches ``roi_margin_frac`` (30 %) beyond the motion seed's box, so the object's
    still third lies within reach.
    """
    img0 = textured_image(H, W, seed=17, scales=(2.0, 6.0))
    img0 = (img0 * 0.5).astype(np.uint8)  # a dull background
    obj = np.zeros((60, 80, 3), np.uint8)
    obj[...] = (30, 200, 240)  # a uniformly coloured object (a yellow kite)
    img0[90:150, 100:180] = obj
    flow = np.zeros((H, W, 2), np.float32)
    flow[90:150, 100:155] = (4.0, 0.0)  # only its left part shows measurable flow
    f0, f1 = Frame(img0), Frame(img0.copy(), 1 / 30, 1)
    plain = ResidualDetector(photometric=False, work_scale=1.0)
    filled = ResidualDetector(photometric=False, work_scale=1.0, color=True)
    truth = np.zeros((H, W), bool)
    truth[90:150, 100:180] = True
    for det in (plain, filled):
        dets = det.update(DetectorInput(f0, f1, CAM, FlowField(flow), ego=EgoMotion.identity()))
        det.covered = (dets.union_mask((H, W)) & truth).sum() / truth.sum()
    assert plain.covered < 0.75 and filled.covered > 0.9


def test_temporal_carry_keeps_an_object_that_pauses_for_a_frame():
    flow_moving = np.zeros((H, W, 2), np.float32)
    flow_moving[90:150, 120:180] = (3.0, 0.0)
    img = textured_image(H, W, seed=18)
    f0, f1 = Frame(img), Frame(img, 1 / 30, 1)
    still = np.zeros((H, W, 2), np.float32)
    counts = {}
    for decay in (0.0, 0.9):
        det = ResidualDetector(photometric=False, background_model="off", work_scale=1.0, temporal_decay=decay)
        det.update(DetectorInput(f0, f1, CAM, FlowField(flow_moving), ego=EgoMotion.identity()))
        counts[decay] = len(det.update(DetectorInput(f0, f1, CAM, FlowField(still), ego=EgoMotion.identity())))
    assert counts == {0.0: 0, 0.9: 1}  # without the carry the paused object vanishes at once


def test_two_detectors_interleaved_share_no_state():
    """Issue 15: per-instance memos; two pipelines in one process never read each other's FOE."""
    import flowavoid.detection.residual as residual_module

    shared = [k for k, v in vars(residual_module).items()
              if not k.startswith("__") and isinstance(v, (list, dict, set))]
    assert shared == []  # no module-level mutable state
    depth = np.full((H, W), 30.0, np.float32)
    depth[40:220, 150:190] = 4.0
    flow = _forward_flight(depth, tz=0.1)
    f0, f1 = _synthetic_pair(flow, seed=2)
    inputs = [DetectorInput(f0, f1, CAM, FlowField(flow), ego=_essential(foe)) for foe in ((CAM.cx, CAM.cy), (60.0, 50.0))]
    alone = [ResidualDetector().update(inp) for inp in inputs]
    a, b = ResidualDetector(), ResidualDetector()
    for _ in range(2):
        for det, inp, ref in ((a, inputs[0], alone[0]), (b, inputs[1], alone[1])):
            got = det.update(inp)
            assert got.kinds == ref.kinds
            np.testing.assert_array_equal(got.xyxy, ref.xyxy)
