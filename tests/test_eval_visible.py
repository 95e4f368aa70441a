"""Simulator exports: objects that do not visibly move are don't care; an object split by an
occluder is one object (folder data sets carry instance ids)."""

import json

import numpy as np
import pytest

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.evaluation.detect import evaluate_detection
from flowavoid.evaluation.visible import independent_motion_px, open_sim_motion, rigid_flow
from flowavoid.io.flo import write_flo
from flowavoid.io.folder import open_folder_masks, write_folder_frame
from flowavoid.types import Detections, Frame, Track

H, W = 40, 60
FX = 50.0
CX, CY = (W - 1) / 2.0, (H - 1) / 2.0
DEPTH_M = 10.0
STEP_M = 0.5  # the camera flies forward this far per frame
MOVER = (5, 5, 14, 14)  # inclusive xyxy; its own motion: 2 px right per frame
STILL = (35, 20, 44, 29)  # stands still


def _pose(t):
    return np.eye(3), np.array([0.0, 0.0, STEP_M * t])


def _export(root, frames=6, split_still=False):
    """A tiny simulator export: a wall 10 m ahead, the camera flying at it, two labelled objects."""
    seq = root / "walk_s1000"
    depth = np.full((H, W), DEPTH_M)
    lines = []
    for t in range(frames):
        labels = np.zeros((H, W), np.uint8)
        for label, (x0, y0, x1, y1) in ((1, MOVER), (2, STILL)):
            labels[y0:y1 + 1, x0:x1 + 1] = label
        if split_still:  # a pole in front of the still object cuts it in two
            labels[STILL[1]:STILL[3] + 1, 39:41] = 0
        write_folder_frame(seq, f"{t:05d}", np.full((H, W, 3), 80 + t, np.uint8), mask=labels)
        depth_now = depth - STEP_M * t
        flow = rigid_flow(depth_now, (FX, FX, CX, CY), _pose(t), _pose(t + 1))
        flow[labels == 1, 0] += 2.0
        (seq / "flow").mkdir(exist_ok=True)
        (seq / "depth").mkdir(exist_ok=True)
        write_flo(seq / "flow" / f"{t:05d}.flo", flow)
        import cv2

        cv2.imwrite(str(seq / "depth" / f"{t:05d}.png"), np.rint(depth_now * 1000).astype(np.uint16))
        R, c = _pose(t)
        lines.append(json.dumps({"frame": t, "timestamp_s": t / 15.0,
                                 "camera": {"position_m": c.tolist(), "rotation": R.tolist()},
                                 "drone": {"position_m": c.tolist(), "velocity_mps": [0.0, 0.0, STEP_M * 15.0]},
                                 "objects": []}))
    (seq / "truth.jsonl").write_text("\n".join(lines) + "\n")
    camera = {"width": W, "height": H, "fx": FX, "fy": FX, "cx": CX, "cy": CY}
    (root / "manifest.json").write_text(json.dumps({"format": "flowavoid-sim", "camera": camera,
                                                    "depth_scale_mm": 1000.0, "sequences": []}))
    return root


class _Result:
    def __init__(self, frame, boxes):
        self.frame, self.scale = frame, 1.0
        xyxy = np.array(boxes, np.float32).reshape(-1, 4)
        self.detections = Detections(xyxy, np.ones(len(xyxy), np.float32))
        self.tracks = tuple(Track(1 + k, xyxy[k], np.zeros(2, np.float32), confirmed=True, detection_index=k)
                            for k in range(len(xyxy)))

    @property
    def source_index(self):
        return self.frame.index

    def obstacles(self, kind=None):
        return self.detections


class _Boxes:
    """The same boxes in every frame, each a confirmed track of its own."""

    def __init__(self, boxes):
        self.boxes, self.prev = boxes, None

    def reset(self):
        self.prev = None

    def process(self, frame, telemetry=None, rotation=None):
        prev, self.prev = self.prev, frame
        return None if prev is None else _Result(Frame(prev.image, prev.timestamp_s, prev.index), self.boxes)


def test_rigid_flow_of_a_forward_translation_is_the_analytic_expansion():
    depth = np.full((H, W), DEPTH_M)
    flow = rigid_flow(depth, (FX, FX, CX, CY), _pose(0), _pose(1))
    u = np.arange(W) - CX
    # x' = f X / (Z - dz): the flow is (u - cx) * dz / (Z - dz)
    assert flow[0, :, 0] == pytest.approx(u * STEP_M / (DEPTH_M - STEP_M), abs=1e-4)
    assert flow[:, :, 1] == pytest.approx((np.arange(H) - CY)[:, None] * STEP_M / (DEPTH_M - STEP_M) + 0 * u, abs=1e-4)
    sky = np.zeros((H, W))
    assert not rigid_flow(sky, (FX, FX, CX, CY), _pose(0), _pose(1)).any()  # no depth: no rigid flow
    with pytest.raises(ShapeError):
        rigid_flow(np.zeros(5), (FX, FX, CX, CY), _pose(0), _pose(1))


def test_independent_motion_is_the_exact_flow_minus_the_rigid_flow(tmp_path):
    seq = next(iter(open_folder_masks(_export(tmp_path / "d"))))
    motion = open_sim_motion(seq)
    assert motion is not None and len(motion.poses) == 6
    _, instances, _ = seq.ground_truth(2)
    assert motion.visible_motion(2, instances) == pytest.approx({1: 2.0, 2: 0.0}, abs=2e-3)
    assert motion.visible_motion(5, instances) is None  # the last frame has no successor
    with pytest.raises(ShapeError):
        independent_motion_px(np.zeros((4, 4, 2)), np.zeros((4, 4, 2)), np.zeros((3, 3), np.int32))


def test_a_still_object_is_neither_a_miss_nor_a_false_alarm(tmp_path):
    data = _export(tmp_path / "d")
    found_mover = evaluate_detection(data, "folder", pipeline=_Boxes([MOVER]))["rows"][0]
    assert (found_mover["precision"], found_mover["recall"]) == (1.0, 1.0)
    assert found_mover["dont_care_object_frames"] == 5  # the still object, in each of the 5 scored frames
    assert found_mover["recall_all_objects"] == 0.5  # the old count: the still object was a miss
    both = evaluate_detection(data, "folder", pipeline=_Boxes([MOVER, STILL]))["rows"][0]
    assert (both["precision"], both["recall"]) == (1.0, 1.0)  # a detection on it is no false alarm either
    found_still = evaluate_detection(data, "folder", pipeline=_Boxes([STILL]))["rows"][0]
    assert found_still["recall"] == 0.0 and found_still["recall_all_objects"] == 0.5
    old = evaluate_detection(data, "folder", pipeline=_Boxes([MOVER]), min_visible_motion_px=0.0)
    assert old["rows"][0]["recall"] == 0.5 and "dont_care_object_frames" not in old["rows"][0]
    assert old["summary"]["recall"] == 0.5
    with pytest.raises(ConfigError):
        evaluate_detection(data, "folder", pipeline=_Boxes([MOVER]), min_visible_motion_px=-1.0)


def test_an_object_split_by_an_occluder_is_one_object(tmp_path):
    data = _export(tmp_path / "d", split_still=True)
    row = evaluate_detection(data, "folder", pipeline=_Boxes([MOVER, STILL]), min_visible_motion_px=0.0)["rows"][0]
    assert (row["precision"], row["recall"]) == (1.0, 1.0)  # one box on the whole object finds it
    assert row["id_switches"] == 0 and row["idf1"] == 1.0
