"""Robotics-standard logs: written, then read back with the format's own reader."""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from flowavoid.errors import ConfigError, MissingDependencyError
from flowavoid.logs import LogGroup, logged_frame, open_log
from flowavoid.types import Command, CommandLabel, Detections, EgoMotion, Frame, Track

W, H = 96, 64


def _result(i: int) -> SimpleNamespace:
    """Frame ``i`` at 15 fps: track 4 (with its detection) approaching, a lone detection, a FOE."""
    image = np.zeros((H, W, 3), np.uint8)
    image[:, : 10 + 5 * i] = (0, 0, 200)  # a red band that grows: the image changes per frame
    boxes = np.array([[10, 10, 30, 30], [60, 40, 80, 60]], np.float32)
    masks = np.zeros((2, H, W), bool)
    masks[0, 10:30, 10:30] = True
    detections = Detections(boxes, np.array([0.9, 0.6], np.float32), masks, kinds=("moving", "looming"))
    track = Track(4, boxes[0], np.zeros(2, np.float32), ttc_s=3.0 - 0.5 * i, confirmed=True, detection_index=0)
    return SimpleNamespace(frame=Frame(image, timestamp_s=10.0 + i / 15, index=i), detections=detections,
                           tracks=(track,), ego=EgoMotion(model="homography", matrix=np.eye(3), foe=(48.0, 30.0),
                                                          valid=True),
                           command=Command(forward_mps=0.5, lateral_mps=-0.2, label=CommandLabel.LEFT,
                                           reason="obstacle right"))


def test_logged_frame_merges_a_track_with_its_detection():
    item = logged_frame(_result(0))
    assert item.labels == ("#4 TTC 3.0 s", "looming") and item.track_ids == (4, -1)
    assert item.boxes.tolist() == [[10, 10, 30, 30], [60, 40, 80, 60]]
    assert item.foe == (48.0, 30.0) and item.ttc_s == {4: 3.0}
    assert item.mask is not None and item.mask.sum() == 400
    assert item.command["label"] == "LEFT"
    sent = Command.hover("supervisor")  # the command actually sent replaces the planner's
    assert logged_frame(_result(0), sent).command["label"] == sent.label.value


def test_mcap_with_foxglove_schemas_reads_back(tmp_path):
    pytest.importorskip("mcap", reason="the mcap extra is not installed")
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    with open_log(path) as log:
        for i in range(3):
            log.log(_result(i))
    by_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            by_topic.setdefault(channel.topic, []).append((schema.name, message.log_time, json.loads(message.data)))
    assert set(by_topic) == {"/camera/image", "/camera/annotations", "/flowavoid/command", "/flowavoid/ttc"}
    images = by_topic["/camera/image"]
    assert [s for s, _, _ in images] == ["foxglove.CompressedImage"] * 3
    # one timeline: the frames' own timestamps, in nanoseconds
    assert [t for _, t, _ in images] == [int(round((10.0 + i / 15) * 1e9)) for i in range(3)]
    import cv2

    decoded = cv2.imdecode(np.frombuffer(base64.b64decode(images[2][2]["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (H, W, 3) and decoded[5, 15, 2] > 150 and decoded[5, 40, 2] < 60
    ann = by_topic["/camera/annotations"][0]
    assert ann[0] == "foxglove.ImageAnnotations"
    loop = ann[2]["points"][0]
    assert loop["type"] == 2 and [(p["x"], p["y"]) for p in loop["points"]] == [(10, 10), (30, 10), (30, 30), (10, 30)]
    assert [t["text"] for t in ann[2]["texts"]] == ["#4 TTC 3.0 s", "looming"]
    assert ann[2]["circles"][0]["position"] == {"x": 48.0, "y": 30.0}
    assert [m["ttc_s"] for _, _, m in by_topic["/flowavoid/ttc"]] == [{"4": 3.0}, {"4": 2.5}, {"4": 2.0}]
    assert by_topic["/flowavoid/command"][0][2]["label"] == "LEFT"


def _rerun_cli() -> str:
    pytest.importorskip("rerun", reason="the rerun extra (rerun-sdk, ~190 MB) is not installed")
    exe = shutil.which("rerun", path=os.path.dirname(sys.executable)) or shutil.which("rerun")
    if exe is None:
        pytest.skip("rerun-sdk is installed but its `rerun` command is not on PATH")
    return exe


@pytest.mark.slow
def test_rerun_recording_reads_back(tmp_path):
    exe = _rerun_cli()
    path = tmp_path / "run.rrd"
    with open_log(path) as log:
        for i in range(3):
            log.log(_result(i))
    assert log.frames_logged == 3
    out = subprocess.run([exe, "rrd", "print", "-v", str(path)], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "RERUN_ANALYTICS": "0"}, check=True).stdout
    for entity in ("/camera/image", "/camera/mask", "/camera/boxes", "/camera/foe", "/ttc/4", "/command/label",
                   "/command/forward_mps"):
        assert f" - {entity} " in out, entity
    assert "Boxes2D:class_ids" in out and "Boxes2D:labels" in out


def test_open_log_errors_and_missing_extras(tmp_path, monkeypatch):
    with pytest.raises(ConfigError, match=r"\.rrd or \.mcap"):
        open_log(tmp_path / "run.txt")
    monkeypatch.setitem(sys.modules, "mcap.writer", None)
    monkeypatch.setitem(sys.modules, "rerun", None)
    with pytest.raises(MissingDependencyError, match=r"flowavoid\[mcap\]"):
        open_log(tmp_path / "run.mcap")
    with pytest.raises(MissingDependencyError, match=r"flowavoid\[rerun\]"):
        open_log(tmp_path / "run.rrd")


def test_log_group_feeds_every_log_and_closes_them():
    seen, closed = [], []

    class Probe(LogGroup):
        def __init__(self, name):
            super().__init__([])
            self.name = name

        def write(self, item):
            seen.append((self.name, item.index))

        def close(self):
            closed.append(self.name)

    group = LogGroup([Probe("a"), Probe("b")])
    with group:
        group.log(_result(1))
        group.log(None)
    assert seen == [("a", 1), ("b", 1)] and sorted(closed) == ["a", "b"]


def test_run_writes_an_mcap_log(tmp_path):
    pytest.importorskip("mcap", reason="the mcap extra is not installed")
    from mcap.reader import make_reader
    from typer.testing import CliRunner

    from flowavoid.cli.app import app

    path = tmp_path / "run.mcap"
    res = CliRunner().invoke(app, ["run", "demo", "--max-frames", "4", "--quiet", "--summary",
                                   str(tmp_path / "s.json"), "--mcap", str(path)])
    assert res.exit_code == 0, res.output
    with open(path, "rb") as f:
        topics = [c.topic for _, c, _ in make_reader(f).iter_messages()]
    assert topics.count("/camera/image") == 3  # 4 frames: 3 pairs


@pytest.mark.slow
def test_fly_writes_an_mcap_log_with_the_commands_sent(tmp_path):
    pytest.importorskip("mcap", reason="the mcap extra is not installed")
    from mcap.reader import make_reader
    from typer.testing import CliRunner

    from flowavoid.cli.app import app

    path = tmp_path / "flight.mcap"
    res = CliRunner().invoke(app, ["fly", "dryrun", "--max-time", "0.5", "--rate", "60", "--no-groundstation",
                                   "--mcap", str(path)])
    assert res.exit_code == 0, res.output
    labels = []
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic == "/flowavoid/command":
                labels.append(json.loads(message.data)["label"])
    # the supervised commands, landing included (the planner never says LAND on its own)
    assert len(labels) >= 5 and "LAND" in labels


def test_eval_detect_logs_each_sequence_under_its_name(tmp_path):
    pytest.importorskip("mcap", reason="the mcap extra is not installed")
    from mcap.reader import make_reader
    from test_eval_cli import _static_mask_dataset
    from typer.testing import CliRunner

    from flowavoid.evaluation.cli import eval_app

    data = _static_mask_dataset(tmp_path / "masks")
    path = tmp_path / "eval.mcap"
    res = CliRunner().invoke(eval_app, ["detect", str(data), "--format", "folder", "--pipeline", "baseline",
                                        "--flow", "farneback", "--detector", "knn", "--max-frames", "12",
                                        "--mcap", str(path)])
    assert res.exit_code == 0, res.output
    with open(path, "rb") as f:
        topics = [c.topic for _, c, _ in make_reader(f).iter_messages()]
    assert set(topics) == {"/static/camera/image", "/static/camera/annotations", "/static/flowavoid/command",
                           "/static/flowavoid/ttc"}
    assert topics.count("/static/camera/image") == 11  # 12 frames: 11 results
