"""Dataset export: the folder layout the evaluation commands read, and the sim frame source."""

from __future__ import annotations

import json

import numpy as np
import pytest

# pybullet is a dependency, not an extra: a missing one is an error here, not a skip.
import pybullet  # noqa: E402, F401

import cv2  # noqa: E402

from flowavoid.errors import ConfigError, UnknownNameError  # noqa: E402
from flowavoid.frames.base import open_source  # noqa: E402
from flowavoid.io.flo import read_flo  # noqa: E402
from flowavoid.sim.export import export_dataset  # noqa: E402
from flowavoid.testing import warp_backward  # noqa: E402


def test_export_writes_readable_frames_flow_masks_depth_truth_and_manifest(tmp_path):
    manifest_path = export_dataset("crossing", [0, 1], tmp_path, frames=5, width=160, height=120)
    manifest = json.loads(manifest_path.read_text())
    assert manifest["format"] == "flowavoid-sim" and manifest["size"] == [160, 120]
    assert manifest["fps"] == 15.0 and manifest["hfov_deg"] == 82.6 and manifest["camera"]["cx"] == 79.5
    assert [s["name"] for s in manifest["sequences"]] == ["crossing_s0", "crossing_s1"]
    assert "flow" in manifest["layout"] and "masks" in manifest["layout"]
    seq = tmp_path / "crossing_s0"
    n = manifest["sequences"][0]["frames"]
    assert n == 5
    frames = sorted((seq / "frames").glob("*.png"))
    assert [f.name for f in frames] == [f"{i:05d}.png" for i in range(n)]
    assert len(list((seq / "flow").glob("*.flo"))) == n - 1 == len(list((seq / "occlusions").glob("*.png")))
    img0 = cv2.imread(str(frames[0]), cv2.IMREAD_UNCHANGED)
    img1 = cv2.imread(str(frames[1]), cv2.IMREAD_UNCHANGED)
    assert img0.shape == (120, 160, 3) and img0.dtype == np.uint8
    flow, valid = read_flo(seq / "flow" / "00000.flo")
    assert flow.shape == (120, 160, 2) and valid.all()
    occ = cv2.imread(str(seq / "occlusions" / "00000.png"), cv2.IMREAD_UNCHANGED)
    assert occ.dtype == np.uint8 and set(np.unique(occ)) <= {0, 255}
    # The exported flow is the truth: warping frame 1 reproduces frame 0 where visible.
    ok = occ == 0
    err = np.abs(warp_backward(img1.astype(np.float32), flow) - img0.astype(np.float32)).mean(axis=2)
    assert err[ok].mean() < 0.5 * np.abs(img1.astype(np.float32) - img0.astype(np.float32)).mean(axis=2)[ok].mean() + 0.5
    mask = cv2.imread(str(seq / "masks" / "00000.png"), cv2.IMREAD_UNCHANGED)
    assert mask.dtype == np.uint8 and mask.shape == (120, 160)
    depth = cv2.imread(str(seq / "depth" / "00000.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16
    assert depth[-1, 80] == pytest.approx(1000 * 1.5 / ((119 - 59.5) / (80 / np.tan(np.radians(41.3)))), abs=2)
    lines = (seq / "truth.jsonl").read_text().splitlines()
    assert len(lines) == n
    first = json.loads(lines[0])
    assert first["frame"] == 0 and first["timestamp_s"] == 0.0
    names = {o["name"]: o for o in first["objects"]}
    assert {"person_0", "dog_0"} <= set(names)
    assert names["person_0"]["moving"] and isinstance(names["person_0"]["distance_m"], float)
    labels = {o["label"] for o in first["objects"] if o["moving"] and o["box"] is not None}
    assert set(np.unique(mask)) - {0} <= labels


def test_export_extends_an_existing_manifest_and_validates(tmp_path):
    export_dataset("pole", [0], tmp_path, frames=2, width=64, height=48, pilot="hover")
    export_dataset("open", [3], tmp_path, frames=2, width=64, height=48, pilot="hover")
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert [s["name"] for s in manifest["sequences"]] == ["open_s3", "pole_s0"]
    assert manifest["scenario"] == "mixed"
    with pytest.raises(ConfigError, match="frames"):
        export_dataset("pole", [0], tmp_path, frames=1)
    with pytest.raises(UnknownNameError):
        export_dataset("moon", [0], tmp_path)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "manifest.json").write_text('{"format": "something else"}')
    with pytest.raises(ConfigError, match="manifest"):
        export_dataset("pole", [0], tmp_path / "other", frames=2, width=64, height=48)


def test_a_collision_ends_the_sequence(tmp_path):
    manifest = json.loads(export_dataset("pole", [0], tmp_path, frames=200, width=64, height=48,
                                         pilot="straight", speed_mps=2.0).read_text())
    seq = manifest["sequences"][0]
    assert seq["ended_by"] == "collision" and seq["frames"] < 200
    assert len(list((tmp_path / "pole_s0" / "flow").glob("*.flo"))) == seq["frames"] - 1


def test_sim_frame_source_plays_a_scripted_flight():
    with open_source("sim:park", frames=4, width=160, height=120) as src:
        frames = list(src)
        assert src.truth is not None and src.flow_truth is not None
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert frames[0].image.shape == (120, 160, 3)
    assert frames[1].timestamp_s == pytest.approx(1 / 15)
    assert not np.array_equal(frames[0].image, frames[3].image)
    assert src.fps == 15.0 and "park" in src.name
    with pytest.raises(UnknownNameError):
        open_source("sim:moon")
    with pytest.raises(ConfigError, match="pilot"):
        open_source("sim:park", pilot="autopilot")
