"""Tracker and threat assessment on synthetic tracks with known answers."""

import math

import numpy as np
import pytest

from flowavoid.config import ThreatConfig
from flowavoid.tracking.base import TRACKERS, NoTracker
from flowavoid.tracking.kalman import KalmanTracker, box_to_state, iou_matrix, state_to_box
from flowavoid.tracking.threat import ThreatAssessor
from flowavoid.types import CameraModel, Detections, Track

DT = 1 / 30


def dets(*boxes, kinds=None):
    if not boxes:
        return Detections.empty()
    b = np.array(boxes, np.float32)
    return Detections(b, np.ones(len(b), np.float32), kinds=tuple(kinds) if kinds else ())


def box(cx, cy, w, h):
    return [cx - (w - 1) / 2, cy - (h - 1) / 2, cx + (w - 1) / 2, cy + (h - 1) / 2]


def test_state_round_trip_and_iou():
    b = np.array(box(100, 50, 40, 20), np.float32)
    np.testing.assert_allclose(state_to_box(box_to_state(b)), b, atol=1e-4)
    m = iou_matrix(np.array([[0, 0, 9, 9]], np.float32), np.array([[0, 0, 9, 9], [5, 0, 14, 9], [20, 20, 30, 30]], np.float32))
    np.testing.assert_allclose(m, [[1.0, 50 / 150, 0.0]])


def test_constant_velocity_keeps_one_id_and_learns_velocity():
    tr = KalmanTracker()
    for k in range(20):
        tracks = tr.update(dets(box(50 + 4 * k, 100, 30, 30)), k * DT)
    assert len(tracks) == 1 and tracks[0].track_id == 1 and tracks[0].confirmed
    np.testing.assert_allclose(tracks[0].velocity_pxpf, [4.0, 0.0], atol=0.3)
    assert math.isinf(tracks[0].ttc_s)  # constant size: not approaching


def test_two_objects_crossing_keep_their_ids():
    tr = KalmanTracker()
    ids = {}
    for k in range(25):
        a = box(40 + 8 * k, 100, 24, 24)     # moving right
        b = box(240 - 8 * k, 100 + 30, 24, 24)  # moving left, passes below a
        tracks = tr.update(dets(a, b), k * DT)
        assert len(tracks) == 2
        for t in tracks if k >= 3 else ():  # velocity known after a few frames
            side = "a" if t.velocity_pxpf[0] > 0 else "b"
            ids.setdefault(side, set()).add(t.track_id)
    assert ids["a"] == {1} and ids["b"] == {2}


def test_tracks_survive_two_misses_and_then_die():
    tr = KalmanTracker(max_misses=2, hold_s=0.0)
    for k in range(5):
        tr.update(dets(box(60 + 3 * k, 60, 20, 20)), k * DT)
    t5 = tr.update(dets(), 5 * DT)
    t6 = tr.update(dets(), 6 * DT)
    assert [t.track_id for t in t5] == [1] and t6[0].misses == 2
    # Coasting follows the motion: predicted centre kept moving right.
    assert t6[0].center[0] > 60 + 3 * 4
    back = tr.update(dets(box(60 + 3 * 7, 60, 20, 20)), 7 * DT)
    assert [t.track_id for t in back] == [1] and back[0].misses == 0
    for k in range(8, 11):
        out = tr.update(dets(), k * DT)
    assert out == ()
    new = tr.update(dets(box(200, 60, 20, 20)), 11 * DT)
    assert new[0].track_id == 2  # identities are never reused


def test_ttc_from_scale_rate_of_an_approaching_object():
    # Object at distance d(t) = 10 - 2 t metres (TTC = d / 2 m/s): image size ~ 1 / d.
    tr = KalmanTracker()
    for k in range(45):
        t = k * DT
        size = 600.0 / (10.0 - 2.0 * t)
        tracks = tr.update(dets(box(160, 120, size, size)), t)
    true_ttc = (10.0 - 2.0 * 44 * DT) / 2.0
    assert tracks[0].ttc_s == pytest.approx(true_ttc, rel=0.15)
    assert tracks[0].scale_rate > 0


def test_kinds_are_not_mixed():
    tr = KalmanTracker()
    tr.update(dets(box(50, 50, 20, 20), kinds=["moving"]), 0.0)
    out = tr.update(dets(box(50, 50, 20, 20), kinds=["looming"]), DT)
    assert sorted(t.kind for t in out) == ["looming", "moving"]


def test_registry_and_no_tracker():
    assert isinstance(TRACKERS.create("kalman"), KalmanTracker)
    nt = NoTracker()
    a = nt.update(dets(box(10, 10, 5, 5)), 0.0)
    b = nt.update(dets(box(10, 10, 5, 5)), DT)
    assert a[0].track_id != b[0].track_id


def test_threats_bearing_corridor_and_ttc():
    cam = CameraModel(320, 240)
    ahead = Track(1, np.array(box(160, 120, 40, 40), np.float32), np.zeros(2, np.float32), ttc_s=1.5, hits=3, score=1.0,
                  confirmed=True)
    right = Track(2, np.array(box(300, 120, 20, 20), np.float32), np.zeros(2, np.float32), ttc_s=math.inf, hits=3,
                  score=1.0, confirmed=True)
    far = Track(3, np.array(box(160, 120, 20, 20), np.float32), np.zeros(2, np.float32), ttc_s=30.0, hits=3, score=1.0,
                confirmed=True)
    new = Track(4, np.array(box(100, 120, 20, 20), np.float32), np.zeros(2, np.float32), ttc_s=1.0, hits=1, score=1.0)
    th = ThreatAssessor(ThreatConfig()).assess((ahead, right, far, new), cam)
    assert len(th) == 3  # the unconfirmed track is no threat yet
    assert len(ThreatAssessor(ThreatConfig(confirmed_only=False)).assess((new,), cam)) == 1
    assert th[0].in_corridor and th[0].ttc_s == 1.5 and abs(th[0].bearing_deg) < 0.5
    assert not th[1].in_corridor and th[1].bearing_deg == pytest.approx(float(cam.bearing_deg(300)), abs=0.01)
    assert math.isinf(th[2].ttc_s)  # beyond max_ttc_s


def test_measured_ttc_from_the_detections_leads_the_box_scale():
    """With a per-detection TTC (flow expansion), the track reports it at once, smoothed."""
    tr = KalmanTracker(measured_ttc_gain=1.0)
    for k, ttc in enumerate([2.0, 1.9, 1.8]):
        d = Detections(np.array([box(160, 120, 40, 40)], np.float32), np.ones(1, np.float32),
                       ttc_s=np.array([ttc], np.float32))
        out = tr.update(d, k * DT)
    assert out[0].ttc_s == pytest.approx(1.8)
    d = Detections(np.array([box(160, 120, 40, 40)], np.float32), np.ones(1, np.float32),
                   ttc_s=np.array([np.inf], np.float32))
    assert math.isinf(tr.update(d, 3 * DT)[0].ttc_s)  # receding / not expanding


def test_expansion_ttc_of_a_growing_region():
    from flowavoid.detection.residual import expansion_ttc_frames

    h, w = 60, 80
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    cx, cy, tau = 40.0, 30.0, 25.0  # a surface 25 frames away: flow = (x - c) / tau
    flow = np.stack([(xs - cx) / tau, (ys - cy) / tau], axis=2)
    mask = np.zeros((h, w), bool)
    mask[10:50, 20:60] = True
    assert expansion_ttc_frames(flow, mask) == pytest.approx(tau, rel=0.01)  # div = 2 / tau
    assert math.isinf(expansion_ttc_frames(-flow, mask))  # contracting: receding


# ------------------------------------------------------------------------------ persistence
def _colour_frame(boxes_colours, shape=(240, 320)):
    img = np.full(shape + (3,), 90, np.uint8)
    img[::4, :] = 60  # some background texture
    for b, colour in boxes_colours:
        x0, y0, x1, y1 = (int(round(v)) for v in b)
        img[y0:y1 + 1, x0:x1 + 1] = colour
    return img


def test_an_object_that_stops_keeps_one_id_and_is_still_reported():
    """Walks in, stops (motion sees nothing for 1.5 s), walks on: one ID throughout."""
    tr = KalmanTracker(hold_s=2.0)
    ids, held_frames = set(), 0
    x = 40.0
    for k in range(120):
        moving = not (40 <= k < 85)
        if moving:
            x += 3.0
        b = box(x, 120, 30, 50)
        frame = _colour_frame([(b, (20, 40, 200))])
        out = tr.update(dets(b) if moving else dets(), k * DT, image=frame)
        assert len(out) == 1, (k, out)
        ids.add(out[0].track_id)
        if not moving and k > 45:
            t = out[0]
            assert t.held and t.confirmed and t.detection_index == -1
            # Held where it stopped (no drift on the coasting velocity).
            assert abs(t.center[0] - x) < 8.0
            held_frames += 1
    assert ids == {1}
    assert held_frames > 30


def test_held_tracks_die_after_hold_s_and_ids_are_not_reused():
    tr = KalmanTracker(hold_s=0.5)
    for k in range(5):
        tr.update(dets(box(60, 60, 20, 20)), k * DT)
    for k in range(5, 5 + 3 + 14):  # 2 coasting misses, then 0.5 s (15 frames) held
        out = tr.update(dets(), k * DT)
        assert len(out) == 1 and out[0].track_id == 1
    out = tr.update(dets(), 30 * DT)
    assert out == ()
    assert tr.update(dets(box(60, 60, 20, 20)), 31 * DT)[0].track_id == 2


def test_a_different_looking_object_does_not_take_a_held_id():
    tr = KalmanTracker(hold_s=2.0)
    b = box(100, 100, 30, 30)
    for k in range(6):
        tr.update(dets(b), k * DT, image=_colour_frame([(b, (200, 30, 30))]))
    for k in range(6, 12):
        tr.update(dets(), k * DT, image=_colour_frame([]))
    # Something else (another colour) appears where the held one stood: a new ID, the old one held.
    other = box(110, 100, 30, 30)
    out = tr.update(dets(other), 12 * DT, image=_colour_frame([(other, (20, 220, 240))]))
    assert sorted(t.track_id for t in out) == [1, 2]
    assert next(t for t in out if t.track_id == 1).held
    # The original comes back: it re-acquires ID 1.
    out = tr.update(dets(b, other), 13 * DT, image=_colour_frame([(b, (200, 30, 30)), (other, (20, 220, 240))]))
    by_id = {t.track_id: t for t in out}
    assert by_id[1].detection_index == 0 and not by_id[1].held and by_id[2].detection_index == 1


def test_held_boxes_move_with_the_camera():
    from flowavoid.types import EgoMotion

    tr = KalmanTracker(hold_s=2.0)
    b = box(100, 100, 20, 20)
    for k in range(4):
        tr.update(dets(b), k * DT)
    pan = EgoMotion(model="homography", matrix=np.array([[1, 0, -5.0], [0, 1, 0], [0, 0, 1]]), valid=True)
    for k in range(4, 14):
        out = tr.update(dets(), k * DT, ego=pan)
    # Held from the 7th frame on; each frame after that the camera panned the scene 5 px left.
    assert out[0].held
    assert out[0].center[0] < 100 - 5 * 5


def test_partial_occlusion_keeps_the_id():
    """The box shrinks to its visible half for a while (an occluder slides over it)."""
    tr = KalmanTracker()
    ids = set()
    for k in range(40):
        cx = 80 + 2 * k
        if 15 <= k < 25:
            b = [cx - 15, 100 - 20, cx, 100 + 20]  # only the left half visible
        else:
            b = box(cx, 100, 30, 40)
        out = tr.update(dets(b), k * DT)
        ids.update(t.track_id for t in out)
    assert ids == {1}


def test_appearance_helpers():
    from flowavoid.tracking.kalman import appearance_histogram, appearance_similarity, transform_box

    img = _colour_frame([(box(50, 50, 20, 20), (0, 0, 255)), (box(150, 50, 20, 20), (255, 0, 0))])
    red = appearance_histogram(img, None, np.array(box(50, 50, 20, 20)))
    blue = appearance_histogram(img, None, np.array(box(150, 50, 20, 20)))
    assert red.sum() == pytest.approx(1.0)
    assert appearance_similarity(red, red) == pytest.approx(1.0)
    assert appearance_similarity(red, blue) < 0.2
    assert appearance_similarity(None, red) == 1.0
    assert appearance_histogram(img, None, np.array([400, 400, 410, 410])) is None
    H = np.array([[2.0, 0, 1], [0, 2.0, 0], [0, 0, 1]])
    np.testing.assert_allclose(transform_box(np.array([0, 0, 10, 5]), H), [1, 0, 21, 10])


def test_a_held_box_does_not_grow_under_a_jittering_camera_roll():
    """A noisy gyro rolls the image +-3 degrees frame after frame (the tello profile): the held
    box keeps its size instead of growing by the bounding box of its rotated corners (which
    grew it 400-fold in 60 frames and then overflowed)."""
    import math
    import warnings

    from flowavoid.tracking.kalman import transform_box

    th = math.radians(3.0)
    about_centre = np.array([[1, 0, -160], [0, 1, -120], [0, 0, 1.0]])
    roll = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1.0]])
    H = np.linalg.inv(about_centre) @ roll @ about_centre
    start = np.array([100, 100, 140, 180], np.float32)
    b = start.copy()
    for k in range(60):
        b = transform_box(b, H if k % 2 == 0 else np.linalg.inv(H))
    np.testing.assert_allclose(b, start, atol=1e-2)  # roll and roll back: the same box
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow or division warnings
        to_infinity = np.array([[1, 0, 0], [0, 1, 0], [-1 / 120.0, 0, 1.0]])  # the centre's w = 0
        np.testing.assert_array_equal(transform_box(start, to_infinity), start)
        np.testing.assert_array_equal(transform_box(start, np.full((3, 3), np.nan)), start)
        np.testing.assert_array_equal(transform_box(start, np.diag([1e40, 1e40, 1.0])), start)
        zoom = transform_box(start, np.diag([3.0, 3.0, 1.0]))  # more than one frame's zoom: at most 2x
        assert (zoom[2] - zoom[0]) == pytest.approx(2 * (start[2] - start[0]))


def test_transform_boxes_is_transform_box_per_row():
    """All the tracks' boxes move in one call: each row exactly as transform_box moves it alone,
    a box that the homography sends behind the camera kept where it was beside ones that move."""
    from flowavoid.tracking.kalman import transform_box, transform_boxes

    boxes = np.array([[10, 20, 40, 60], [50, 5, 90, 30], [130, 40, 170, 90], [0, 0, 1, 1]], np.float32)
    for H in (np.array([[1.02, 0.01, 3.0], [-0.01, 0.98, -2.0], [1e-4, 2e-4, 1.0]]),
              np.array([[1, 0, 0], [0, 1, 0], [-1 / 120.0, 0, 1.0]])):  # w <= 0 from x = 120 on
        moved = transform_boxes(boxes, H)
        assert moved.dtype == np.float32 and moved.shape == (4, 4)
        for row, box in zip(moved, boxes):
            np.testing.assert_array_equal(row, transform_box(box, H))
    np.testing.assert_array_equal(moved[2], boxes[2])  # behind the camera: unchanged
    assert not np.array_equal(moved[0], boxes[0])
    assert transform_boxes(np.zeros((0, 4)), H).shape == (0, 4)


def test_held_tracks_keep_their_size_through_a_noisy_ego_motion():
    """A confirmed track held for 2 s while the ego-motion jitters (rotation and zoom noise):
    its box stays within a factor 2 of the last seen size, and it is never infinite."""
    import math

    from flowavoid.types import EgoMotion

    rng = np.random.default_rng(4)
    tracker = KalmanTracker(hold_s=2.0)
    seen = np.array([[100, 80, 130, 140]], np.float32)
    for t in range(4):
        tracker.update(Detections(seen, np.ones(1, np.float32)), t / 15.0)
    for t in range(4, 34):
        th, z = math.radians(rng.normal(0, 2.0)), math.exp(rng.normal(0, 0.03))
        about = np.array([[1, 0, -160], [0, 1, -120], [0, 0, 1.0]])
        H = np.linalg.inv(about) @ np.array([[z * math.cos(th), -z * math.sin(th), 0],
                                            [z * math.sin(th), z * math.cos(th), 0], [0, 0, 1.0]]) @ about
        tracks = tracker.update(Detections.empty((240, 320)), t / 15.0, ego=EgoMotion(model="homography", matrix=H, valid=True))
        held = [tr for tr in tracks if tr.held]
        assert len(held) == (1 if t >= 6 else 0)  # coasting for max_misses = 2 frames first
        if not held:
            continue
        w, h = held[0].box[2] - held[0].box[0], held[0].box[3] - held[0].box[1]
        assert np.isfinite(held[0].box).all() and 0.5 < math.sqrt(w * h / (30 * 60)) < 2.0


@pytest.mark.parametrize("weight, keeps", [(0.5, True), (0.0, False)])
def test_colour_keeps_identities_apart_where_geometry_would_swap_them(weight, keeps):
    """A red and a blue object side by side step past each other by more than half their width:
    by boxes alone each track is closer to the other's detection (geometry swaps them); their
    colours keep each identity on its own object."""
    red, blue = (30, 30, 220), (220, 60, 30)
    tr = KalmanTracker(appearance_weight=weight)
    a, b = [100, 100, 129, 139], [130, 100, 159, 139]
    for k in range(4):
        out = tr.update(dets(a, b), k * DT, image=_colour_frame([(a, red), (b, blue)]))
    ids = {t.detection_index: t.track_id for t in out}
    a2, b2 = [118, 100, 147, 139], [112, 100, 141, 139]  # red moved right past blue's left edge
    masks = np.zeros((2, 240, 320), bool)
    masks[0, 100:140, 118:148] = True  # red, in front
    masks[1, 100:140, 112:118] = True  # what is seen of blue
    moved = Detections(np.array([a2, b2], np.float32), np.ones(2, np.float32), masks)
    out = tr.update(moved, 4 * DT, image=_colour_frame([(b2, blue), (a2, red)]))
    now = {t.detection_index: t.track_id for t in out if t.detection_index >= 0}
    assert (now == ids) is keeps


def test_young_tracks_are_threats_only_once_matched_min_hits_times_or_on_a_short_collision_course():
    cam = CameraModel(320, 240)

    def track(hits, ttc):
        return Track(hits, np.array(box(160, 120, 60, 60), np.float32), np.zeros(2, np.float32), ttc_s=ttc, hits=hits,
                     score=1.0, confirmed=True)

    tracks = (track(2, math.inf), track(3, 5.0), track(4, math.inf), track(5, 1.2))
    assessor = ThreatAssessor(ThreatConfig(min_hits=4))
    assert [t.track_id for t in assessor.assess(tracks, cam)] == [4, 5]
    # a young track on a short collision course is not kept waiting
    assert [t.track_id for t in assessor.assess((track(2, 1.5), track(3, 2.5)), cam)] == [2]
    assert assessor.corridor_occupancy((track(2, math.inf),), cam) == 0.0
    assert assessor.corridor_occupancy((track(4, math.inf),), cam) > 0.0
    assert len(ThreatAssessor(ThreatConfig()).assess(tracks, cam)) == 4  # 0: the tracker's confirmation alone
