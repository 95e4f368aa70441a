"""evaluate_ttc / ``flowavoid eval ttc``: truth cases, matching tracks and looming detections, exact medians."""

import json
import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from flowavoid.errors import ConfigError, FormatError
from flowavoid.evaluation.ttc import estimates, evaluate_ttc, truth_cases
from flowavoid.types import Detections, Track

DT_S = 0.1  # the synthetic export's frame interval (the folder reader alone would assume 30 Hz)
SCALE = 2.0  # source pixels per processing pixel in the fake pipeline's results

# Truth boxes are pixel edges (origin at the top-left pixel's centre), as the simulator writes them.
BALL_EDGES = [9.5, 9.5, 29.5, 29.5]  # source pixels 10..29 = processing pixels 5..14 at scale 2
POLE_EDGES = [39.5, 4.5, 49.5, 44.5]  # source pixels 40..49 x 5..44
BALL_TTC = [2.0, 1.9, 1.8, 1.7, 1.6]
POLE_TTC = [2.5, 2.4, 5.0, 2.2, 2.1]  # frame 2: beyond the 3 s horizon


def _object(name, moving, box, ttc, pixels=100):
    return {"id": 1, "name": name, "kind": name, "moving": moving, "label": 1 if moving else 0, "box": box,
            "pixels": pixels, "distance_m": 1.0, "ttc_s": ttc, "position_m": [0, 0, 0], "velocity_mps": [0, 0, 0]}


def _write_sequence(root, name, objects_per_frame, *, size=(64, 48)):
    seq = root / name
    (seq / "frames").mkdir(parents=True)
    rng = np.random.default_rng(0)
    R = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]  # camera looking along world x
    with open(seq / "truth.jsonl", "w") as f:
        for i, objects in enumerate(objects_per_frame):
            cv2.imwrite(str(seq / "frames" / f"{i:05d}.png"), rng.integers(0, 255, (size[1], size[0], 3), np.uint8))
            f.write(json.dumps({"frame": i, "timestamp_s": round(i * DT_S, 6),
                                "camera": {"position_m": [0.1 * i, 0, 1.5], "rotation": R},
                                "drone": {"position_m": [0.1 * i, 0, 1.5], "velocity_mps": [1.0, 0.0, 0.0]},
                                "objects": objects}) + "\n")
    return seq


@pytest.fixture
def export(tmp_path):
    root = tmp_path / "export"
    frames = []
    for i in range(5):
        frames.append([
            _object("ball", True, BALL_EDGES, BALL_TTC[i]),
            _object("pole", False, POLE_EDGES, POLE_TTC[i]),
            _object("bench", False, [0.5, 0.5, 5.5, 5.5], None),  # never on a collision course
            _object("hidden", True, None, 1.0, pixels=0),  # not visible
            _object("touching", False, [50.5, 30.5, 60.5, 40.5], 0.0),  # in contact: nothing to predict
        ])
    _write_sequence(root, "a_seq", frames)
    _write_sequence(root, "b_quiet", [[_object("far", True, BALL_EDGES, 9.0)] for _ in range(3)])
    return root


def _track(box_proc, ttc, track_id=1, confirmed=True, kind="moving"):
    return Track(track_id=track_id, box=np.array(box_proc, np.float32), velocity_pxpf=np.zeros(2, np.float32),
                 ttc_s=ttc, confirmed=confirmed, kind=kind)


def _dets(boxes, kinds):
    if not boxes:
        return Detections(np.zeros((0, 4), np.float32), np.zeros(0, np.float32))
    return Detections(np.array(boxes, np.float32), np.ones(len(boxes), np.float32), kinds=tuple(kinds))


BALL_PROC = [5, 5, 14, 14]  # exactly BALL_EDGES in source pixels
POLE_PROC = [20, 2, 24, 22]  # source edges 39.5..49.5 x 3.5..45.5: IoU 40/42 with POLE_EDGES

# What the fake pipeline reports for each source frame: (tracks, detections, debug).
SCRIPT = {
    0: ([_track(BALL_PROC, 2.5),  # ball: error |2.5 - 2.0| / 2.0 = 0.25
         _track([7, 5, 16, 14], 100.0, track_id=2)],  # overlaps the ball less (IoU 0.67): loses
        _dets([POLE_PROC], ["looming"]), {"looming_ttc_frames": [20.0]}),  # pole: 20 frames x 0.1 s = 2.0 s: 0.2
    1: ([_track(BALL_PROC, math.inf),  # exact box but no estimate: ignored
         _track([12, 12, 20, 20], 1.9, track_id=2),  # finite but IoU < 0.3: ignored
         _track(POLE_PROC, 3.6, track_id=3, kind="looming")],  # a track serves a static object too: 0.5
        _dets([], []), {}),
    2: ([], _dets([BALL_PROC], ["looming"]), {"looming_ttc_frames": [5.0]}),  # looming is no estimate for a mover
    3: ([_track(BALL_PROC, 1.7, confirmed=False)],  # exact (error 0); the planner sees unconfirmed tracks too
        _dets([POLE_PROC, [0, 0, 3, 3]], ["looming", "looming"]),
        {"looming_ttc_frames": [20.0]}),  # one TTC for two looming detections: not attributable, unused
}


class FakePipeline:
    """Replays SCRIPT for sequence a_seq (nothing for others) and records what it was given."""

    name = "fake"

    def __init__(self):
        self.calls, self.resets, self._prev = [], 0, None

    def reset(self):
        self.resets += 1
        self._prev = None

    def process(self, frame, telemetry=None, *, rotation=None):
        self.calls.append((frame.index, frame.timestamp_s, telemetry, rotation))
        prev, self._prev = self._prev, frame
        if prev is None:
            return None
        tracks, dets, debug = SCRIPT.get(prev.index, ((), _dets([], []), {})) if self.resets == 1 else ((), _dets([], []), {})
        return SimpleNamespace(source_index=prev.index, scale=SCALE, tracks=tuple(tracks), detections=dets,
                               debug=debug, frame=prev, next_frame=frame)


def test_matching_coverage_and_medians_are_exact(export):
    fake = FakePipeline()
    result = evaluate_ttc(export, pipeline=fake)
    a, b = result["rows"]
    # Cases: ball in frames 0-3 (frame 4 has no successor), pole in 0, 1, 3 (frame 2: 5 s > horizon).
    # Estimates: ball 0.25 (f0), 0.0 (f3); pole 0.2 (f0, looming), 0.5 (f1, track).
    # Estimate / truth: 1.25, 1.0 (ball), 0.8, 1.5 (pole).
    assert a == {"sequence": "a_seq", "frames": 5, "n_truth": 7, "n_estimated": 4, "median_rel_error": 0.225,
                 "median_ratio": 1.125, "coverage": round(4 / 7, 4), "n_from_looming": 1}
    assert b == {"sequence": "b_quiet", "frames": 3, "n_truth": 0, "n_estimated": 0, "median_rel_error": None,
                 "median_ratio": None, "coverage": None, "n_from_looming": 0}
    s = result["summary"]
    assert (s["n_truth"], s["n_estimated"], s["median_rel_error"], s["coverage"]) == (7, 4, 0.225, round(4 / 7, 4))
    assert s["moving"] == {"n_truth": 4, "n_estimated": 2, "median_rel_error": 0.125, "median_ratio": 1.125,
                           "coverage": 0.5, "n_from_looming": 0}
    assert s["static"] == {"n_truth": 3, "n_estimated": 2, "median_rel_error": 0.35, "median_ratio": 1.15,
                           "coverage": round(2 / 3, 4), "n_from_looming": 1}
    assert result["pipeline"] == "fake" and result["horizon_s"] == 3.0 and result["iou_threshold"] == 0.3


def test_the_pipeline_gets_truth_timestamps_telemetry_and_gyro_rotation(export):
    fake = FakePipeline()
    evaluate_ttc(export, pipeline=fake, sequences=["a_seq"])
    assert fake.resets == 1
    assert [c[0] for c in fake.calls] == [0, 1, 2, 3, 4]
    assert [c[1] for c in fake.calls] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    telemetry = fake.calls[2][2]
    assert telemetry.timestamp_s == pytest.approx(0.2) and telemetry.forward_mps == pytest.approx(1.0)
    assert fake.calls[0][3] is None
    np.testing.assert_allclose(fake.calls[1][3], np.eye(3), atol=1e-12)  # the camera did not turn


def test_horizon_iou_and_max_frames_change_the_cases(export):
    wide = evaluate_ttc(export, pipeline=FakePipeline(), sequences=["a_seq"], horizon_s=6.0)["rows"][0]
    assert wide["n_truth"] == 8 and wide["n_estimated"] == 4  # the pole in frame 2 counts, unestimated
    strict = evaluate_ttc(export, pipeline=FakePipeline(), sequences=["a_seq"], iou_threshold=0.96)["rows"][0]
    assert strict["n_estimated"] == 2 and strict["median_rel_error"] == 0.125  # pole boxes (IoU 0.95) now miss
    assert strict["median_ratio"] == 1.125
    short = evaluate_ttc(export, pipeline=FakePipeline(), sequences=["a_seq"], max_frames=2)["rows"][0]
    assert short == {"sequence": "a_seq", "frames": 2, "n_truth": 2, "n_estimated": 2, "median_rel_error": 0.225,
                     "median_ratio": 1.025, "coverage": 1.0, "n_from_looming": 1}


def test_estimates_convert_boxes_to_source_pixel_edges():
    prev = SimpleNamespace(timestamp_s=1.0)
    nxt = SimpleNamespace(timestamp_s=1.0)  # no interval: the fallback frame rate is used
    result = SimpleNamespace(scale=2.0, tracks=(_track([5, 5, 14, 14], 2.0), _track([0, 0, 1, 1], math.inf)),
                             detections=_dets([[1, 2, 3, 4], [20, 2, 24, 22]], ["moving", "looming"]),
                             debug={"looming_ttc_frames": [30.0]}, frame=prev, next_frame=nxt)
    e = estimates(result, fallback_dt_s=1 / 15)
    np.testing.assert_allclose(e["track_boxes"], [[9.5, 9.5, 29.5, 29.5]])
    np.testing.assert_allclose(e["track_ttc_s"], [2.0])
    np.testing.assert_allclose(e["looming_boxes"], [[39.5, 3.5, 49.5, 45.5]])
    np.testing.assert_allclose(e["looming_ttc_s"], [2.0])


def test_truth_cases_keep_visible_objects_on_a_collision_course():
    record = {"objects": [_object("a", True, BALL_EDGES, 1.0), _object("b", True, BALL_EDGES, 3.0),
                          _object("c", False, None, 1.0), _object("d", False, BALL_EDGES, None),
                          _object("e", False, BALL_EDGES, 0.0), _object("f", False, BALL_EDGES, 2.9, pixels=0)]}
    assert [o["name"] for o in truth_cases(record, 3.0)] == ["a"]
    assert [o["name"] for o in truth_cases(record, 3.5)] == ["a", "b"]


def test_bad_input_raises_the_package_errors(export, tmp_path):
    from flowavoid.config import load_config

    with pytest.raises(ConfigError, match="exactly one of config= and pipeline="):
        evaluate_ttc(export)
    with pytest.raises(ConfigError, match="exactly one"):
        evaluate_ttc(export, config=load_config(preset="default"), pipeline=FakePipeline())
    with pytest.raises(ConfigError, match="--horizon: expected a positive"):
        evaluate_ttc(export, pipeline=FakePipeline(), horizon_s=0)
    with pytest.raises(ConfigError, match="--iou"):
        evaluate_ttc(export, pipeline=FakePipeline(), iou_threshold=1.5)
    with pytest.raises(ConfigError, match="--max-frames"):
        evaluate_ttc(export, pipeline=FakePipeline(), max_frames=1)
    with pytest.raises(FormatError, match="no sequence 'nope'"):
        evaluate_ttc(export, pipeline=FakePipeline(), sequences=["nope"])
    empty = tmp_path / "no_truth" / "seq" / "frames"
    empty.mkdir(parents=True)
    cv2.imwrite(str(empty / "00000.png"), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(FormatError, match="no sequence with frames/ and truth.jsonl"):
        evaluate_ttc(tmp_path / "no_truth", pipeline=FakePipeline())
    with open(export / "b_quiet" / "truth.jsonl", "a") as f:
        f.write("{not json\n")
    with pytest.raises(FormatError, match=r"truth.jsonl:4: expected a JSON object"):
        evaluate_ttc(export, pipeline=FakePipeline(), sequences=["b_quiet"])


# --------------------------------------------------------------------------------------------
# The real pipeline on a real (short) simulator export, and the command line
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def pole_export(tmp_path_factory):
    from flowavoid.sim.export import export_dataset

    root = tmp_path_factory.mktemp("pole")
    export_dataset("pole", [0], root, frames=50, pilot="straight")  # flies at the pole: TTC falls below 3 s
    return root


def _count_cases(seq_dir, horizon_s=3.0):
    lines = (seq_dir / "truth.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines[:-1]]  # the last frame has no successor
    return sum(1 for r in records for o in r["objects"]
               if o["box"] is not None and o["ttc_s"] is not None and 0 < o["ttc_s"] < horizon_s)


def test_default_pipeline_on_a_simulator_export(pole_export):
    from flowavoid.config import load_config

    result = evaluate_ttc(pole_export, config=load_config(preset="default"))
    (row,) = result["rows"]
    assert row["sequence"] == "pole_s0" and row["n_truth"] == _count_cases(pole_export / "pole_s0") > 0
    assert 0 <= row["n_estimated"] <= row["n_truth"] and 0.0 <= row["coverage"] <= 1.0
    assert result["summary"]["static"]["n_truth"] == row["n_truth"]  # the pole stands still
    assert result["summary"]["moving"]["n_truth"] == 0 and result["pipeline"] == "default"


def test_eval_ttc_command_prints_the_table_and_writes_json(pole_export, tmp_path, capsys):
    from flowavoid.cli import main

    out = tmp_path / "ttc.json"
    assert main(["eval", "ttc", str(pole_export), "--pipeline", "default", "--set", "tracking.params.min_hits=3",
                 "--horizon", "2.5", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "time to contact" in text and "pole_s0" in text and "  static " in text
    doc = json.loads(out.read_text())
    assert doc["horizon_s"] == 2.5 and doc["rows"][0]["n_truth"] == _count_cases(pole_export / "pole_s0", 2.5)
    assert main(["eval", "ttc", str(pole_export), "--set", "tracking.params.nope=1"]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["eval", "ttc", str(tmp_path / "missing")]) == 2
    assert "not a folder" in capsys.readouterr().err
