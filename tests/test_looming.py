"""Frame-wide looming (issue 10): zooms with exact time to contact, static scenes, near-field rules.

The zoom sequences are a camera approaching a frontal textured plane at constant speed: every
frame pair is a pure zoom (a homography by construction), and each frame's time to contact is
known exactly.
"""

import math

import numpy as np
import pytest

from flowavoid.egomotion.looming import LoomingEstimator, corridor_box, fit_affine_flow, looming_detection
from flowavoid.egomotion.models import HomographyEgoMotion, rotation_homography
from flowavoid.egomotion.base import dense_correspondences
from flowavoid.flow.base import FLOW_BACKENDS
from flowavoid.presets import DEFAULT
from flowavoid.sim.textures import make_texture
from flowavoid.testing import textured_image, zoom_sequence
from flowavoid.types import CameraModel, EgoMotion, FlowField, Frame, Looming, Telemetry

W, H = 320, 240
CAM = CameraModel(W, H)
GRID_Y, GRID_X = np.mgrid[0:H, 0:W].astype(np.float32)


def zoom_flow(tau_frames, centre=(CAM.cx, CAM.cy)):
    """The flow of a frontal plane ``tau_frames`` frames away (from the later frame) about ``centre``."""
    return np.dstack([(GRID_X - centre[0]) / tau_frames, (GRID_Y - centre[1]) / tau_frames]).astype(np.float32)


def test_affine_fit_is_exact_on_a_zoom_and_ignores_a_fifth_of_outliers():
    rng = np.random.default_rng(0)
    pts = rng.uniform((0, 0), (W, H), (400, 2))
    flow = (pts - (100.0, 80.0)) / 30.0
    flow[:80] = rng.normal(0, 3, (80, 2))
    fit = fit_affine_flow(pts, flow)
    assert fit.ttc_frames == pytest.approx(30.0, rel=0.03)
    assert fit.fixed_point == pytest.approx((100.0, 80.0), abs=3.0)
    assert fit.inliers[80:].mean() > 0.95 and fit.inliers[:80].mean() < 0.5
    assert fit_affine_flow(pts[:5], flow[:5]) is None  # too few points
    assert fit_affine_flow(np.column_stack([pts[:, 0], np.ones(400)]), flow) is None  # a line, not a plane


@pytest.mark.parametrize("fps", [15.0, 30.0])
@pytest.mark.parametrize("ttc_s", [0.5, 1.0, 2.0, 4.0])
def test_exact_zoom_flow_gives_its_time_to_contact(ttc_s, fps):
    looming = LoomingEstimator(confirm_frames=1).estimate(FlowField(zoom_flow(ttc_s * fps)), CAM, dt_s=1 / fps)
    assert looming.valid
    assert looming.ttc_s == pytest.approx(ttc_s, rel=0.01)
    assert looming.confidence > 0.9
    assert looming.foe == pytest.approx((CAM.cx, CAM.cy), abs=0.5)
    short = ttc_s < LoomingEstimator(confirm_frames=1).settings.looming_ttc_s
    assert looming.source == ("frame" if short else "")
    if short:  # a wall filling the view: the region is the whole frame
        assert looming.region_frac > 0.95


def test_the_homography_explaining_the_zoom_perfectly_does_not_hide_it():
    flow = FlowField(zoom_flow(20.0))
    ego = HomographyEgoMotion().estimate(dense_correspondences(flow, 8), CAM)
    assert ego.valid and ego.residual_px < 0.01  # the residual detector sees nothing here
    looming = LoomingEstimator(confirm_frames=1).estimate(flow, CAM, dt_s=1 / 30, ego=ego)
    assert looming.ttc_s == pytest.approx(20 / 30, rel=0.01) and looming.source == "frame"


def test_an_off_centre_wall_gives_its_foe_and_the_velocity_its_distance():
    looming = LoomingEstimator(confirm_frames=1).estimate(FlowField(zoom_flow(15.0, centre=(120.0, 100.0))), CAM, dt_s=1 / 15,
                                          telemetry=Telemetry(forward_mps=2.0))
    assert looming.ttc_s == pytest.approx(1.0, rel=0.01)
    assert looming.foe == pytest.approx((120.0, 100.0), abs=0.5)
    assert looming.distance_m == pytest.approx(2.0, rel=0.01)
    assert math.isnan(LoomingEstimator(confirm_frames=1).estimate(FlowField(zoom_flow(15.0)), CAM, dt_s=1 / 15).distance_m)


def test_static_panning_and_rotating_cameras_do_not_loom():
    est = LoomingEstimator(confirm_frames=1)
    still = est.estimate(FlowField(np.zeros((H, W, 2), np.float32)), CAM, dt_s=1 / 30)
    assert still.valid and math.isinf(still.ttc_s) and still.confidence == 0.0 and still.source == ""
    pan = est.estimate(FlowField(np.full((H, W, 2), (4.0, -1.0), np.float32)), CAM, dt_s=1 / 30)
    assert math.isinf(pan.ttc_s) or pan.ttc_s > 10.0
    # A yaw of 2 degrees per frame: the gyro's rotation is taken out, and even without it the
    # rotation flow does not expand.
    a = math.radians(2.0)
    R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    from flowavoid.egomotion.models import homography_flow

    yaw = FlowField(homography_flow(rotation_homography(R, CAM), (H, W)))
    for rotation in (R, None):
        looming = est.estimate(yaw, CAM, dt_s=1 / 30, rotation=rotation)
        assert looming.source == "" and (math.isinf(looming.ttc_s) or looming.ttc_s > 5.0)
    rng = np.random.default_rng(1)
    noisy = FlowField(rng.normal(0, 0.3, (H, W, 2)).astype(np.float32))
    assert est.estimate(noisy, CAM, dt_s=1 / 30).source == ""


def test_forward_flight_is_derotated_with_the_essential_models_rotation():
    a = math.radians(1.5)
    R = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    from flowavoid.egomotion.models import homography_flow

    H_rot = rotation_homography(R, CAM)
    flow = zoom_flow(30.0) + homography_flow(H_rot, (H, W))
    ego = EgoMotion(model="essential", matrix=H_rot, foe=(CAM.cx, CAM.cy), valid=True)
    looming = LoomingEstimator(confirm_frames=1).estimate(FlowField(flow), CAM, dt_s=1 / 30, ego=ego)
    assert looming.ttc_s == pytest.approx(1.0, rel=0.02)


def test_an_object_approaching_a_hovering_camera_is_an_expanding_region():
    flow = np.zeros((H, W, 2), np.float32)
    y0, y1, x0, x1 = 75, 145, 150, 220  # an object right of centre, 70 x 70 px, 20 frames away
    centre = ((x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2)
    flow[y0:y1, x0:x1] = zoom_flow(20.0, centre)[y0:y1, x0:x1]
    looming = LoomingEstimator(confirm_frames=1).estimate(FlowField(flow), CAM, dt_s=1 / 30)
    assert looming.source == "region"
    assert looming.ttc_s == pytest.approx(20 / 30, rel=0.2)
    rx0, ry0, rx1, ry1 = looming.region
    assert x0 - 16 <= rx0 and rx1 <= x1 + 16 and y0 - 16 <= ry0 and ry1 <= y1 + 16
    dets = looming_detection(looming, (H, W), ttc_s=2.5, min_confidence=0.5)
    assert dets.kinds == ("looming",) and dets.ttc_s[0] == pytest.approx(looming.ttc_s)
    assert looming_detection(looming, (H, W), ttc_s=2.5, min_confidence=0.5, existing=dets) is None  # no duplicate
    assert looming_detection(Looming.invalid("x"), (H, W), ttc_s=2.5, min_confidence=0.5) is None


def test_no_flow_is_a_reported_state_and_bad_settings_name_the_field():
    assert LoomingEstimator(confirm_frames=1).estimate(None, CAM, dt_s=1 / 30).why.startswith("no dense flow")
    tiny = LoomingEstimator(confirm_frames=1).estimate(FlowField(np.zeros((4, 6, 2), np.float32)), CameraModel(6, 4), dt_s=0.1)
    assert not tiny.valid and "too few" in tiny.why
    from flowavoid.errors import ConfigError

    with pytest.raises(ConfigError, match="looming_ttc_s"):
        LoomingEstimator(looming_ttc_s=-1)
    with pytest.raises(ValueError, match="confidence"):
        Looming(confidence=2.0)


def test_corridor_box_is_centred_and_clipped():
    x0, y0, x1, y1 = corridor_box(CAM, 18.0, 15.0)
    assert (x0 + x1) / 2 == pytest.approx(CAM.cx) and (y0 + y1) / 2 == pytest.approx(CAM.cy)
    assert corridor_box(CAM, 89.0, 89.0) == (0.0, 0.0, W - 1.0, H - 1.0)


def _texture(name):
    return textured_image(512, 512, seed=4) if name == "noise" else make_texture(name, size=512, seed=2)


@pytest.mark.parametrize("texture, noise_std, h264_kbps", [
    ("noise", 0.0, 0.0), ("brick", 4.0, 0.0), ("bark", 0.0, 400.0), ("brick", 2.0, 400.0)])
def test_zoom_sequences_through_real_flow_give_the_exact_ttc_within_20_percent(texture, noise_std, h264_kbps):
    fps, ttc0 = 15.0, 1.6
    frames, ttc = zoom_sequence(_texture(texture), ttc0_s=ttc0, fps=fps, n_frames=5, noise_std=noise_std,
                                h264_kbps=h264_kbps, seed=1)
    flow = FLOW_BACKENDS.create(DEFAULT["flow"]["name"], DEFAULT["flow"]["params"])
    est = LoomingEstimator(confirm_frames=1)
    errors = []
    for i, image in enumerate(frames):
        field = flow.update(Frame(image, i / fps, i))
        if field is None:
            continue
        looming = est.estimate(field, CAM, dt_s=1 / fps)
        errors.append(abs(looming.ttc_s / ttc[i] - 1.0))  # ttc counted from the later frame
        assert looming.source == "frame" and looming.confidence > 0.6
    assert float(np.median(errors)) <= 0.2


# --------------------------------------------------------------------------------------------
# Threat assessment: close threats and corridor occupancy


def _track(box, tid=1, confirmed=True, ttc=math.inf):
    from flowavoid.types import Track

    return Track(track_id=tid, box=np.array(box, np.float32), velocity_pxpf=np.zeros(2, np.float32), ttc_s=ttc,
                 hits=5, confirmed=confirmed)


def test_corridor_occupancy_is_the_union_of_the_confirmed_boxes():
    from flowavoid.tracking.threat import ThreatAssessor

    assessor = ThreatAssessor()
    x0, y0, x1, y1 = assessor.corridor_box(CAM)
    left = _track((x0, y0, (x0 + x1) / 2 - 1, y1), 1)
    right = _track(((x0 + x1) / 2, y0, x1, y1), 2)
    assert assessor.corridor_occupancy((left,), CAM) == pytest.approx(0.5, abs=0.02)
    assert assessor.corridor_occupancy((left, right), CAM) == pytest.approx(1.0)
    assert assessor.corridor_occupancy((left, left), CAM) == pytest.approx(0.5, abs=0.02)  # a union, not a sum
    assert assessor.corridor_occupancy((_track((0, 0, 20, 20), 3),), CAM) == 0.0  # outside the corridor
    assert assessor.corridor_occupancy((_track((x0, y0, x1, y1), 4, confirmed=False),), CAM) == 0.0


def test_a_large_obstacle_with_unknown_ttc_in_the_corridor_is_close():
    from flowavoid.tracking.threat import ThreatAssessor

    big, small = _track((60, 40, 260, 200), 1), _track((150, 110, 170, 130), 2)
    timed = _track((60, 40, 260, 200), 3, ttc=2.0)
    threats = {t.track_id: t for t in ThreatAssessor().assess((big, small, timed), CAM)}
    assert threats[1].close and threats[1].size_deg > 25.0
    assert not threats[2].close  # small: unknown TTC at a distance
    assert not threats[3].close  # its time to contact is known
    assert threats[1].to_json()["close"] is True


# --------------------------------------------------------------------------------------------
# The whole pipeline: a wall approached head-on, and an object that enters, grows and stops


def _run_default(frames, fps):
    from flowavoid.pipeline import Pipeline

    pipeline = Pipeline.from_preset("default")
    out = {}
    for i, image in enumerate(frames):
        result = pipeline.process(Frame(image, i / fps, i))
        if result is not None:
            out[i] = result  # keyed by the later frame: the command is issued at its time
    return out


def test_a_wall_approached_head_on_looms_and_the_pipeline_never_speeds_into_it():
    fps = 15.0
    frames, ttc = zoom_sequence(make_texture("brick", size=512, seed=2), ttc0_s=3.0, fps=fps, n_frames=30)
    results = _run_default(frames, fps)
    errors = [abs(r.looming.ttc_s / ttc[i] - 1.0) for i, r in results.items()]
    assert float(np.median(errors)) <= 0.2
    for i, r in results.items():
        if ttc[i] < 2.0:
            assert "looming" in r.detections.kinds, i
            assert not (r.command.label.value == "FORWARD" and r.command.forward_mps > 0.2), (i, r.command)
            assert r.command.forward_mps <= 0.2 + 1e-9
    assert results[max(results)].corridor_occupancy > 0.9
    event = results[max(results)].to_event()
    assert event["looming"]["source"] == "frame" and event["corridor_occupancy"] > 0.9


def approaching_object(fps, *, n_approach=45, n_stop=20, seed=0):
    """A hovering camera; an object 1 m wide enters from the left while approaching at 1 m/s from
    4 m to 1 m, drifting to the centre, then stops there.  Frames and each frame's exact TTC
    (``inf`` once it has stopped)."""
    import cv2

    background = textured_image(H, W, seed=seed + 10)
    obj = make_texture("cloth", size=256, seed=seed)
    frames, ttc = [], []
    for i in range(n_approach + n_stop):
        k = min(i, n_approach)
        z_m = 4.0 - k / fps
        scale = (1.0 * CAM.fx / z_m) / obj.shape[1]
        a = min(1.0, k / (0.6 * n_approach))
        cx, cy = (1 - a) * (-0.3 * W) + a * CAM.cx, CAM.cy
        m = np.float32([[scale, 0, cx - scale * (obj.shape[1] - 1) / 2], [0, scale, cy - scale * (obj.shape[0] - 1) / 2]])
        inside = cv2.warpAffine(np.full(obj.shape[:2], 255, np.uint8), m, (W, H)) > 127
        image = background.copy()
        image[inside] = cv2.warpAffine(obj, m, (W, H))[inside]
        frames.append(image)
        ttc.append(z_m if i < n_approach else math.inf)
    return frames, np.array(ttc)


@pytest.mark.slow
def test_an_object_that_enters_grows_and_stops_in_the_centre_is_never_flown_at():
    fps = 15.0
    frames, ttc = approaching_object(fps)
    results = _run_default(frames, fps)
    stopped = [i for i in results if math.isinf(ttc[i])]
    for i, r in results.items():
        if ttc[i] < 2.0:  # TTC < 2 s, and every frame after it stopped
            assert not (r.command.label.value == "FORWARD" and r.command.forward_mps > 0.2), (i, r.command)
            assert r.command.forward_mps <= 0.2 + 1e-9
    for i in stopped:  # it holds still, filling the corridor: close, never clear
        assert results[i].command.label.value != "FORWARD", (i, results[i].command)
        assert results[i].corridor_occupancy > 0.5


def test_traffic_coming_toward_a_static_camera_is_not_a_looming_wall():
    """Cars on a road expand about its vanishing point; the still road between them does not."""
    vp = (CAM.cx, 80.0)
    flow = np.zeros((H, W, 2), np.float32)
    radial = zoom_flow(25.0, vp)
    for x0, y0 in ((100, 100), (170, 95), (120, 150), (190, 140), (140, 60)):
        flow[y0:y0 + 36, x0:x0 + 44] = radial[y0:y0 + 36, x0:x0 + 44]  # five cars, 25 frames from the camera plane
    looming = LoomingEstimator(confirm_frames=1).estimate(FlowField(flow), CAM, dt_s=1 / 25)
    assert looming.source == "", looming.why
    # The same expansion everywhere (the camera flying at a wall) does loom.
    assert LoomingEstimator(confirm_frames=1).estimate(FlowField(radial), CAM, dt_s=1 / 25).source == "frame"


def test_a_wall_with_a_gap_looms_in_two_column_runs():
    flow = zoom_flow(20.0)
    flow[:, 200:260] = zoom_flow(400.0)[:, 200:260]  # through the gap: the far background, barely expanding
    looming = LoomingEstimator(confirm_frames=1).estimate(FlowField(flow), CAM, dt_s=1 / 30)
    assert looming.source == "frame" and looming.ttc_s == pytest.approx(20 / 30, rel=0.05)
    assert len(looming.columns) == 2
    (a0, a1), (b0, b1) = looming.columns
    assert a0 == 0.0 and 185.0 <= a1 <= 215.0 and 245.0 <= b0 <= 275.0 and b1 == W - 1.0
    assert LoomingEstimator(confirm_frames=1).estimate(FlowField(zoom_flow(20.0)), CAM, dt_s=1 / 30).columns == ((0.0, W - 1.0),)


# --------------------------------------------------------------------------------------------
# Long baseline: timing the expansion over more than one frame step


def _ttc_errors(frames, ttc, fps, baseline_s):
    """|TTC / truth - 1| per frame from the 10th on, per-frame flow or over ``baseline_s``."""
    from flowavoid.egomotion.looming import LongBaseline

    def backend():
        return FLOW_BACKENDS.create(DEFAULT["flow"]["name"], DEFAULT["flow"]["params"])

    flow, est = backend(), LoomingEstimator(confirm_frames=1)
    long = LongBaseline(backend(), baseline_s, width=160) if baseline_s > 0 else None
    errors = []
    for i, image in enumerate(frames):
        field = flow.update(Frame(image, i / fps, i))
        pair = None if long is None else long.update(image, i / fps, np.eye(3))
        if field is None:
            continue
        if pair is None:
            looming = est.estimate(field, CAM, dt_s=1 / fps)
        else:
            looming = est.estimate(pair.flow, CAM, dt_s=pair.dt_s, derotation=pair.derotation, step_s=1 / fps)
        if i >= 10:
            errors.append(abs(looming.ttc_s / ttc[i] - 1.0))
    return np.array(errors)


def test_a_slow_approach_through_h264_is_timed_far_better_over_half_a_second():
    # 8 s from a wall at 15 fps through a 150 kbit/s H.264 link: the expansion per frame is a
    # fraction of a pixel, of the order of the compression's flow noise.
    fps = 15.0
    frames, ttc = zoom_sequence(make_texture("bark", size=512, seed=2), ttc0_s=8.0, fps=fps, n_frames=30,
                                noise_std=2.0, h264_kbps=150.0, seed=1)
    step = _ttc_errors(frames, ttc, fps, 0.0)
    long = _ttc_errors(frames, ttc, fps, 0.5)
    assert np.isfinite(long).all()
    assert float(np.quantile(step, 0.9)) > 0.3  # the per-frame estimate is off by a third at times
    assert float(np.quantile(long, 0.9)) < 0.1
    assert float(np.median(long)) < 0.5 * float(np.median(step))


def _rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class _RecordingFlow:
    """A dense backend stand-in: a constant flow of (1, 2) px at the size it is given."""

    kind = "dense"

    def __init__(self):
        self.sizes = []

    def compute(self, prev, nxt):
        h, w = prev.shape[:2]
        self.sizes.append((w, h))
        return FlowField(np.dstack([np.ones((h, w)), 2 * np.ones((h, w))]).astype(np.float32))


def test_long_baseline_spans_the_time_asked_for_and_composes_the_rotations():
    from flowavoid.egomotion.looming import LongBaseline

    fps, backend = 30.0, _RecordingFlow()
    long = LongBaseline(backend, 0.2, width=160)
    image = np.zeros((240, 320), np.uint8)
    rots = [np.eye(3)] + [_rot_y(math.radians(0.5 * i)) for i in range(1, 12)]
    steps = [rotation_homography(R, CAM) for R in rots]
    pairs = [long.update(image, i / fps, steps[i]) for i in range(12)]
    assert pairs[0] is None
    assert [p.steps for p in pairs[1:]] == [1, 2, 3, 4, 5, 6, 6, 6, 6, 6, 6]  # 6 steps = 0.2 s
    last = pairs[-1]
    assert last.dt_s == pytest.approx(0.2)
    assert backend.sizes[-1] == (160, 120)  # computed small, returned at the frame's size and scale
    assert last.flow.shape == (240, 320) and np.allclose(last.flow.flow[120, 160], (2.0, 4.0))
    composed = rotation_homography(rots[11] @ rots[10] @ rots[9] @ rots[8] @ rots[7] @ rots[6], CAM)
    assert np.allclose(last.derotation, composed)
    assert long.update(image, 12 / fps, None).derotation is None  # a step without a gyro: no derotation
    long.reset()
    assert long.update(image, 0.0, None) is None


def test_the_pipeline_times_looming_over_its_baseline_when_asked():
    from flowavoid.config import load_config
    from flowavoid.pipeline import Pipeline

    fps = 15.0
    frames, ttc = zoom_sequence(make_texture("brick", size=512, seed=2), ttc0_s=4.0, fps=fps, n_frames=12, seed=1)
    pipe = Pipeline(load_config(preset="default", overrides={"looming": {"params": {"baseline_s": 0.3}}}))
    assert pipe.long_baseline is not None
    results = [pipe.process(Frame(im, i / fps, i)) for i, im in enumerate(frames)]
    last = results[-1].looming
    assert last.ttc_s == pytest.approx(ttc[-1], rel=0.15)
    assert Pipeline(load_config(preset="default")).long_baseline is None  # off by default


def test_an_expansion_over_a_span_is_timed_at_the_speed_now():
    # A wall 20 spans of 0.25 s away at the span's mean speed, 0.2 m/s (1 m): 5 s at that
    # speed, but the drone flies 0.4 m/s now, so 2.5 s; stopped now, never; hovering through
    # the span (the expansion is not its own doing), as measured.
    est = LoomingEstimator(confirm_frames=1)
    flow = FlowField(zoom_flow(20.0))
    def ttc(span, now):
        tel = None if now is None else Telemetry(forward_mps=now, lateral_mps=0.0, yaw_deg=0.0)
        return est.estimate(flow, CAM, dt_s=0.25, span_speed_mps=span, telemetry=tel).ttc_s
    assert ttc(None, None) == pytest.approx(5.0, rel=0.01)
    assert ttc(0.2, 0.4) == pytest.approx(2.5, rel=0.01)
    assert ttc(0.2, 0.2) == pytest.approx(5.0, rel=0.01)
    assert ttc(0.2, 0.0) == pytest.approx(100.0, rel=0.01)  # at most 20 spans' worth: far beyond any threat
    assert ttc(0.0, 0.4) == pytest.approx(5.0, rel=0.01)
    looming = est.estimate(flow, CAM, dt_s=0.25, span_speed_mps=0.2, telemetry=Telemetry(forward_mps=0.4, lateral_mps=0.0))
    assert looming.distance_m == pytest.approx(1.0, rel=0.01)  # ttc now x speed now: the wall's distance


def test_long_baseline_reports_the_mean_speed_over_its_span():
    from flowavoid.egomotion.looming import LongBaseline

    long = LongBaseline(_RecordingFlow(), 0.2, width=0)
    image = np.zeros((240, 320), np.uint8)
    # 10 fps, speeds 0.0, 0.1, ... 0.5 m/s: the span is the last 2 steps (0.2 s).
    pairs = [long.update(image, i / 10.0, np.eye(3), 0.1 * i) for i in range(6)]
    assert pairs[-1].steps == 2 and pairs[-1].dt_s == pytest.approx(0.2)
    assert pairs[-1].mean_speed_mps == pytest.approx(0.4)  # trapezoid over 0.3, 0.4, 0.5
    assert math.isnan(long.update(image, 0.6, np.eye(3)).mean_speed_mps)  # a speed unknown: NaN
