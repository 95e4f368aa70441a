"""Object-level metrics (fragmentation, ID switches, IDF1, time to first track) and the
detection evaluation's split of J (frames with an object) from box precision / recall (all frames)."""

import json

import numpy as np
import pytest

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.evaluation.detect import evaluate_detection, identified_obstacles
from flowavoid.evaluation.objects import (
    FragmentationScore,
    IdentityScore,
    fragmentation_counts,
    object_boxes,
)
from flowavoid.io.folder import write_folder_frame
from flowavoid.types import Detections, Frame, Track

GT = [[0, 0, 59, 59]]


def test_an_object_covered_by_three_boxes_has_fragmentation_3():
    thirds = [[0, 0, 19, 59], [20, 0, 39, 59], [40, 0, 59, 59]]
    assert fragmentation_counts(thirds, GT).tolist() == [3]
    assert fragmentation_counts([[0, 0, 59, 59]], GT).tolist() == [1]
    # a box mostly outside the object does not lie on it; no box: 0
    assert fragmentation_counts([[50, 0, 100, 59]], GT).tolist() == [0]
    assert fragmentation_counts(np.zeros((0, 4)), GT).tolist() == [0]
    with pytest.raises(ShapeError):
        fragmentation_counts(thirds, GT, min_cover=0.0)


def test_fragmentation_score_median_and_p90_over_found_objects():
    score = FragmentationScore()
    for n in (1, 1, 1, 1, 1, 1, 1, 1, 1, 5):
        score.add([[12 * k, 0, 12 * k + 11, 59] for k in range(n)], GT)
    score.add(np.zeros((0, 4)), GT)  # a missed object: recall's business, not fragmentation's
    assert score.counts == [1] * 9 + [5]
    assert score.median == 1.0
    assert score.p90 == pytest.approx(1.4)  # numpy's linear interpolation between 1 and 5
    assert score.as_dict()["fragmentation_max"] == 5


def test_a_track_that_changes_id_twice_gives_two_switches():
    ids = IdentityScore()
    for t, track in enumerate([4, 4, 4, 9, 9, 9, 9, 2, 2, 2]):
        ids.add(t, [1], GT, [track], GT)
    assert ids.id_switches == 2
    assert ids.switches_per_100 == pytest.approx(20.0)
    # IDF1: the best single identity (9) covers 4 of 10 frames: 2 * 4 / (10 + 10)
    assert ids.idf1 == pytest.approx(0.4)


def test_sixty_ids_in_a_hundred_frames_is_a_bad_number():
    ids = IdentityScore()
    for t in range(100):
        ids.add(t, [1], GT, [1 + t * 60 // 100], GT)
    assert ids.id_switches == 59
    assert ids.switches_per_100 == pytest.approx(59.0)
    assert ids.idf1 < 0.05


def test_a_perfect_tracker_scores_idf1_1_and_no_switches_and_gaps_do_not_switch():
    ids = IdentityScore()
    for t in range(10):
        present = t % 3 != 0  # missed every third frame: no switch when it is found again
        ids.add(t, [1, 2], [[0, 0, 9, 9], [50, 50, 59, 59]], [7, 8] if present else [8],
                [[0, 0, 9, 9], [50, 50, 59, 59]] if present else [[50, 50, 59, 59]])
    assert ids.id_switches == 0
    assert ids.idf1 == pytest.approx(2 * 16 / (20 + 16))
    # false identities lower IDF1: a box on nothing adds to the predictions only
    ids.add(10, [], np.zeros((0, 4)), [99], [[200, 200, 210, 210]])
    assert ids.idf1 == pytest.approx(2 * 16 / (20 + 17))


def test_time_from_first_appearance_to_first_track():
    ids = IdentityScore()
    for t in range(8):
        gt_ids, gt_boxes = ([1], GT) if t >= 2 else ([], np.zeros((0, 4)))
        found = t >= 5
        ids.add(t, gt_ids, gt_boxes, [3] if found else [], GT if found else np.zeros((0, 4)))
    ids.add(8, [5], [[100, 100, 110, 110]], [], np.zeros((0, 4)))  # never tracked
    assert ids.first_track_frames() == {1: 3, 5: None}
    out = ids.as_dict(fps_hz=10.0)
    assert (out["objects"], out["objects_tracked"], out["first_track_frames_median"], out["first_track_s_median"]) \
        == (2, 1, 3.0, 0.3)


def test_identity_input_checks():
    with pytest.raises(ShapeError):
        IdentityScore(0.0)
    with pytest.raises(ShapeError):
        IdentityScore().add(0, [1, 2], GT, [], np.zeros((0, 4)))


def test_object_boxes_one_box_per_id_over_its_components():
    inst = np.zeros((20, 30), np.int32)
    inst[2:5, 3:6] = 4
    inst[10:12, 20:25] = 4  # a second component of the same object
    inst[15:16, 0:1] = 9  # one pixel: below the area
    ids, boxes = object_boxes(inst, min_area_px=2)
    assert ids.tolist() == [4]
    assert boxes.tolist() == [[3, 2, 24, 11]]


# --------------------------------------------------------------------------------------------
# evaluate_detection with a scripted pipeline on a folder data set with exact masks
# --------------------------------------------------------------------------------------------

H, W = 40, 60
SQUARE = (10, 10, 29, 29)  # inclusive xyxy of the object in frames 5..9


def _dataset(root, empty_only=False):
    img = np.full((H, W, 3), 90, np.uint8)
    for t in range(10):
        mask = np.zeros((H, W), np.uint8)
        if t >= 5 and not empty_only:
            x0, y0, x1, y1 = SQUARE
            mask[y0:y1 + 1, x0:x1 + 1] = 1
        write_folder_frame(root / ("quiet" if empty_only else "square"), f"{t:05d}", img, mask=mask)
    return root


class _Result:
    def __init__(self, frame, detections, tracks):
        self.frame, self.detections, self.tracks, self.scale = frame, detections, tracks, 1.0

    @property
    def source_index(self):
        return self.frame.index

    def obstacles(self, kind=None):
        keep = [any(t.confirmed and t.detection_index == i for t in self.tracks) for i in range(len(self.detections))]
        return self.detections.filter(np.array(keep, bool))


class _Scripted:
    """Boxes from ``boxes_for(frame index)``, each a confirmed track whose id changes every 2 frames."""

    def __init__(self, boxes_for):
        self.boxes_for = boxes_for
        self.prev = None

    def reset(self):
        self.prev = None

    def process(self, frame, telemetry=None, rotation=None):
        prev, self.prev = self.prev, frame
        if prev is None:
            return None
        boxes = self.boxes_for(prev.index)
        xyxy = np.array(boxes, np.float32).reshape(-1, 4)
        dets = Detections(xyxy, np.ones(len(xyxy), np.float32))
        tracks = tuple(Track(100 + prev.index // 2 + k, xyxy[k], np.zeros(2, np.float32), confirmed=True,
                             detection_index=k) for k in range(len(xyxy)))
        return _Result(Frame(prev.image, prev.timestamp_s, prev.index), dets, tracks)


def _boxes(t):
    if t < 5:
        return [[40, 0, 49, 9]] if t == 1 else []  # one false alarm on an empty frame
    x0, y0, x1, y1 = SQUARE
    return [SQUARE] if t % 2 == 0 else [[x0, y0, 16, y1], [17, y0, 23, y1], [24, y0, x1, y1]]


def test_j_counts_only_frames_with_an_object_and_box_scores_count_every_frame(tmp_path):
    data = _dataset(tmp_path / "d")
    out = evaluate_detection(data, "folder", pipeline=_Scripted(_boxes))
    row = out["rows"][0]
    # frames 0..8 are scored (9 has no successor); the object is in 5..8, all with IoU 1
    assert (row["frames_scored"], row["frames_with_object"], row["no_object"]) == (9, 4, False)
    assert row["J"] == 1.0
    # the old average over every frame: 4 empty frames without detections (1.0) and frame 1 (0.0)
    assert row["J_all_frames"] == pytest.approx(8 / 9, abs=1e-4)
    assert row["empty_frame_false_alarm"] == pytest.approx(0.2)
    # boxes: frames 5, 7 split in three (IoU 0.35 each: 3 fp + 1 fn), 6, 8 exact, frame 1 a false positive
    assert row["precision"] == pytest.approx(2 / 9, abs=1e-4) and row["recall"] == pytest.approx(0.5)
    assert (row["fragmentation_median"], row["fragmentation_p90"], row["fragmentation_max"]) == (2.0, 3.0, 3)
    # ids 102 (frames 5), 103 (6, 7), 104 (8): matched in 6 and 8 only -> 103 then 104: one switch
    assert row["id_switches"] == 1 and row["gt_object_frames"] == 4
    assert row["first_track_frames_median"] == 1.0  # appears in 5, first matched in 6
    assert out["summary"]["J"] == 1.0 and out["summary"]["J_spread"]["count"] == 1
    json.dumps(out)


def test_a_sequence_without_objects_is_flagged_and_left_out_of_j(tmp_path):
    data = _dataset(_dataset(tmp_path / "d"), empty_only=True)
    out = evaluate_detection(data, "folder", pipeline=_Scripted(lambda t: []))
    rows = {r["sequence"]: r for r in out["rows"]}
    assert rows["quiet"]["no_object"] is True and rows["quiet"]["J"] is None
    assert rows["quiet"]["J_all_frames"] == 1.0  # what the old protocol would have reported
    assert rows["square"]["J"] == 0.0
    assert out["summary"]["J"] == 0.0 and out["summary"]["sequences_without_object"] == ["quiet"]
    assert out["summary"]["recall"] == 0.0


def test_identified_obstacles_are_confirmed_moving_tracks_in_source_pixels():
    frame = Frame(np.zeros((H, W, 3), np.uint8), 0.0, 3)
    dets = Detections(np.array([[1, 2, 3, 4], [5, 6, 7, 8]], np.float32), np.ones(2, np.float32),
                      kinds=("moving", "looming"))
    tracks = (Track(7, dets.xyxy[0], np.zeros(2, np.float32), confirmed=True, detection_index=0),
              Track(8, dets.xyxy[1], np.zeros(2, np.float32), confirmed=True, detection_index=1),
              Track(9, dets.xyxy[0], np.zeros(2, np.float32), confirmed=False, detection_index=0))
    result = _Result(frame, dets, tracks)
    result.scale = 2.0
    ids, boxes = identified_obstacles(result)
    assert ids.tolist() == [7] and boxes.tolist() == [[2, 4, 6, 8]]


def test_evaluate_detection_needs_exactly_one_of_config_and_pipeline(tmp_path):
    data = _dataset(tmp_path / "d")
    with pytest.raises(ConfigError):
        evaluate_detection(data, "folder")
