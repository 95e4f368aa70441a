"""Readers of the benchmark layouts: synthetic layouts with known contents, every malformed case,
and the real samples in ../shared/data (skipped when absent)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from flowavoid.errors import FormatError, ShapeError, SourceError, UnknownNameError
from flowavoid.evaluation import cdnet_confusion, mask_confusion
from flowavoid.evaluation.data import DATA_ENV_VAR, data_root, require_data
from flowavoid.io.cdnet import CDnetSequence, read_temporal_roi
from flowavoid.io.datasets import (
    FlowPair,
    detect_format,
    natural_key,
    open_flow_dataset,
    open_mask_dataset,
    read_image,
    read_label_image,
)
from flowavoid.io.flo import FLO_TAG, read_flo, write_flo
from flowavoid.io.folder import write_folder_frame
from flowavoid.io.kitti import read_kitti_flow, write_kitti_flow
from flowavoid.testing import random_blob_mask, shift_image, textured_image, translate_flow, warp_backward

H, W = 24, 32


def _png(path: Path, image: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)
    return path


def _random_flow(seed: int, h: int = H, w: int = W, scale: float = 5.0) -> np.ndarray:
    return (np.random.default_rng(seed).standard_normal((h, w, 2)) * scale).astype(np.float32)


# --------------------------------------------------------------------------------------------
# .flo
# --------------------------------------------------------------------------------------------


def test_flo_round_trip_keeps_values_and_unknown_marks(tmp_path):
    flow = _random_flow(0)
    valid = np.ones((H, W), bool)
    valid[3, 4] = valid[10, 20] = False
    write_flo(tmp_path / "a.flo", flow, valid)
    back, back_valid = read_flo(tmp_path / "a.flo")
    assert back.dtype == np.float32 and back.shape == (H, W, 2)
    np.testing.assert_array_equal(back_valid, valid)
    np.testing.assert_array_equal(back[valid], flow[valid])
    assert np.all(back[~valid] == 0)


def test_flo_layout_is_x_then_y_row_major(tmp_path):
    flow = np.zeros((2, 3, 2), np.float32)
    flow[0, 2] = (7.0, -3.0)  # row 0, column 2
    write_flo(tmp_path / "b.flo", flow)
    raw = np.fromfile(tmp_path / "b.flo", "<f4")
    assert raw[0] == np.float32(FLO_TAG)
    assert np.frombuffer(raw[1:3].tobytes(), "<i4").tolist() == [3, 2]
    values = raw[3:].reshape(2, 3, 2)
    assert values[0, 2].tolist() == [7.0, -3.0]


@pytest.mark.parametrize("case", ["magic", "truncated", "trailing", "short", "size"])
def test_flo_malformed_files_raise_format_error_naming_the_file(tmp_path, case):
    path = tmp_path / f"{case}.flo"
    write_flo(path, _random_flow(1, 4, 5))
    data = bytearray(path.read_bytes())
    if case == "magic":
        data[0:4] = np.array([1.0], "<f4").tobytes()
    elif case == "truncated":
        data = data[:-8]
    elif case == "trailing":
        data += b"\x00" * 4
    elif case == "short":
        data = data[:7]
    elif case == "size":
        data[4:8] = np.array([-5], "<i4").tobytes()
    path.write_bytes(bytes(data))
    with pytest.raises(FormatError, match=case + r"\.flo") as info:
        read_flo(path)
    expected = {"magic": "magic", "truncated": "truncated", "trailing": "trailing", "short": "too short",
                "size": "implausible"}[case]
    assert expected in str(info.value)


def test_flo_missing_file_raises_format_error(tmp_path):
    with pytest.raises(FormatError, match="cannot read"):
        read_flo(tmp_path / "nope.flo")


# --------------------------------------------------------------------------------------------
# KITTI flow PNG
# --------------------------------------------------------------------------------------------


def test_kitti_round_trip_exact_on_the_1_64_grid(tmp_path):
    flow = (np.rint(_random_flow(2, scale=40.0) * 64.0) / 64.0).astype(np.float32)
    valid = random_blob_mask(H, W, (16, 12), 9, seed=2)
    write_kitti_flow(tmp_path / "f.png", flow, valid)
    back, back_valid = read_kitti_flow(tmp_path / "f.png")
    np.testing.assert_array_equal(back_valid, valid)
    np.testing.assert_array_equal(back[valid], flow[valid])
    assert np.all(back[~valid] == 0)


def test_kitti_rounds_to_nearest_sixty_fourth(tmp_path):
    flow = np.full((2, 2, 2), 0.3, np.float32)
    write_kitti_flow(tmp_path / "r.png", flow)
    back, valid = read_kitti_flow(tmp_path / "r.png")
    assert valid.all()
    np.testing.assert_allclose(back, np.rint(0.3 * 64) / 64)
    assert np.abs(back - flow).max() <= 1 / 128 + 1e-7


def test_kitti_channel_order_in_the_file(tmp_path):
    # In cv2's BGR array: B = valid, G = v, R = u, each (value * 64 + 2**15).
    flow = np.zeros((1, 2, 2), np.float32)
    flow[0, 0] = (1.0, -2.0)
    valid = np.array([[True, False]])
    write_kitti_flow(tmp_path / "c.png", flow, valid)
    raw = cv2.imread(str(tmp_path / "c.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (1, 2, 3)
    assert raw[0, 0].tolist() == [1, 2**15 - 128, 2**15 + 64]
    assert raw[0, 1, 0] == 0


def test_kitti_writer_rejects_out_of_range_and_nan(tmp_path):
    flow = np.zeros((2, 2, 2), np.float32)
    flow[0, 0, 0] = 600.0
    with pytest.raises(ShapeError, match="must lie in"):
        write_kitti_flow(tmp_path / "x.png", flow)
    flow[0, 0, 0] = np.nan
    with pytest.raises(ShapeError, match="finite"):
        write_kitti_flow(tmp_path / "x.png", flow, np.ones((2, 2), bool))
    # NaN without an explicit mask is simply stored as invalid.
    write_kitti_flow(tmp_path / "y.png", flow)
    assert read_kitti_flow(tmp_path / "y.png")[1].tolist() == [[False, True], [True, True]]


def test_kitti_reader_rejects_8_bit_and_gray(tmp_path):
    _png(tmp_path / "eight.png", np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(FormatError, match="16-bit 3-channel"):
        read_kitti_flow(tmp_path / "eight.png")
    _png(tmp_path / "gray16.png", np.zeros((4, 4), np.uint16))
    with pytest.raises(FormatError, match="1 channel"):
        read_kitti_flow(tmp_path / "gray16.png")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    with pytest.raises(FormatError, match="cannot decode"):
        read_kitti_flow(tmp_path / "junk.png")


# --------------------------------------------------------------------------------------------
# Middlebury
# --------------------------------------------------------------------------------------------


def _middlebury_seq(folder: Path, seed: int, dx: float = 2.0, dy: float = -1.0, *, frame2: bool = True,
                    flow: bool = True) -> np.ndarray:
    img = textured_image(H, W, seed=seed)
    _png(folder / "frame10.png", img)
    if frame2:
        _png(folder / "frame11.png", shift_image(img, dx, dy))
    if flow:
        write_flo(folder / "flow10.flo", translate_flow(H, W, dx, dy))
    return img


def test_middlebury_layout_reads_pairs_by_sequence(tmp_path):
    img_a = _middlebury_seq(tmp_path / "Alpha", 1)
    _middlebury_seq(tmp_path / "Beta", 2, dx=-3.0, dy=0.5)
    assert detect_format(tmp_path) == "middlebury"
    ds = open_flow_dataset(tmp_path)
    assert ds.names == ["Alpha", "Beta"] and len(ds) == 2
    pair = ds["Alpha"]
    assert isinstance(pair, FlowPair)
    np.testing.assert_array_equal(pair.image1, img_a)
    assert pair.image1.dtype == np.uint8 and pair.image1.shape == (H, W, 3)
    np.testing.assert_array_equal(pair.flow, translate_flow(H, W, 2.0, -1.0))
    assert pair.valid.all() and pair.occluded is None and pair.sequence == "Alpha"
    assert [p.name for p in ds] == ["Alpha", "Beta"]
    assert ds[1].flow[0, 0].tolist() == [-3.0, 0.5]


def test_middlebury_single_sequence_folder_and_sequence_filter(tmp_path):
    _middlebury_seq(tmp_path / "Alpha", 1)
    _middlebury_seq(tmp_path / "Beta", 2)
    assert open_flow_dataset(tmp_path / "Beta", "middlebury").names == ["Beta"]
    assert open_flow_dataset(tmp_path, "middlebury", sequences=["Beta"]).names == ["Beta"]
    with pytest.raises(FormatError, match="Gamma"):
        open_flow_dataset(tmp_path, "middlebury", sequences=["Gamma"])
    with pytest.raises(UnknownNameError, match="Alpha, Beta"):
        open_flow_dataset(tmp_path, "middlebury")["Gamma"]


def test_middlebury_official_split_layout(tmp_path):
    img = textured_image(H, W, seed=3)
    _png(tmp_path / "other-data" / "Venus" / "frame10.png", img)
    _png(tmp_path / "other-data" / "Venus" / "frame11.png", img)
    _png(tmp_path / "other-data" / "Army" / "frame10.png", img)  # no ground truth: left out
    _png(tmp_path / "other-data" / "Army" / "frame11.png", img)
    write_flo(tmp_path / "other-gt-flow" / "Venus" / "flow10.flo", translate_flow(H, W, 1, 1))
    assert detect_format(tmp_path) == "middlebury"
    ds = open_flow_dataset(tmp_path)
    assert ds.names == ["Venus"]


def test_middlebury_missing_second_frame_or_flow(tmp_path):
    _middlebury_seq(tmp_path / "a" / "NoFrame2", 1, frame2=False)
    with pytest.raises(FormatError, match=r"NoFrame2/frame11\.png: missing \(second frame"):
        open_flow_dataset(tmp_path / "a", "middlebury")
    _middlebury_seq(tmp_path / "b" / "NoFlow", 1, flow=False)
    with pytest.raises(FormatError, match=r"NoFlow/flow10\.flo: missing \(ground-truth flow"):
        open_flow_dataset(tmp_path / "b", "middlebury")


def test_middlebury_size_mismatch_between_image_and_flow(tmp_path):
    _middlebury_seq(tmp_path / "Odd", 1)
    write_flo(tmp_path / "Odd" / "flow10.flo", translate_flow(H, W + 1, 0, 0))
    ds = open_flow_dataset(tmp_path, "middlebury")  # opening only lists files
    with pytest.raises(FormatError, match=r"flow10\.flo: flow is 33x24 \(WxH\) but the frame is 32x24"):
        ds[0]


def test_corrupt_image_raises_format_error(tmp_path):
    _middlebury_seq(tmp_path / "Bad", 1)
    (tmp_path / "Bad" / "frame11.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(FormatError, match=r"frame11\.png: cannot decode"):
        open_flow_dataset(tmp_path)[0]


# --------------------------------------------------------------------------------------------
# Sintel
# --------------------------------------------------------------------------------------------


def _sintel(root: Path, n_frames: int = 3) -> list[np.ndarray]:
    imgs = [textured_image(H, W, seed=10 + i) for i in range(n_frames)]
    for p in ("clean", "final"):
        for i, img in enumerate(imgs):
            _png(root / p / "cave_2" / f"frame_{i + 1:04d}.png", img if p == "clean" else 255 - img)
    for i in range(n_frames - 1):
        write_flo(root / "flow" / "cave_2" / f"frame_{i + 1:04d}.flo", translate_flow(H, W, i + 1.0, 0.0))
    invalid = np.zeros((H, W), np.uint8)
    invalid[0, :5] = 255
    occl = np.zeros((H, W), np.uint8)
    occl[5:7, 8:10] = 255
    _png(root / "invalid" / "cave_2" / "frame_0002.png", invalid)
    _png(root / "occlusions" / "cave_2" / "frame_0002.png", occl)
    return imgs


def test_sintel_pairs_masks_and_passes(tmp_path):
    imgs = _sintel(tmp_path / "training")
    assert detect_format(tmp_path) == "sintel"
    ds = open_flow_dataset(tmp_path)  # the parent of training/ works too
    assert ds.names == ["cave_2/frame_0001", "cave_2/frame_0002"] and ds.sequences == ["cave_2"]
    first, second = ds
    np.testing.assert_array_equal(first.image1, imgs[0])
    np.testing.assert_array_equal(first.image2, imgs[1])
    assert first.index == 0 and second.index == 1 and first.sequence == "cave_2"
    assert first.occluded is None and first.valid.all()
    assert second.flow[3, 3].tolist() == [2.0, 0.0]
    assert (~second.valid).sum() == 5 and not second.valid[0, :5].any()
    assert np.all(second.flow[0, :5] == 0)
    assert second.occluded.sum() == 4 and second.occluded[5:7, 8:10].all()
    assert second.visible.sum() == H * W - 9
    final = open_flow_dataset(tmp_path / "training", "sintel", pass_name="final")[0]
    np.testing.assert_array_equal(final.image1, 255 - imgs[0])


def test_sintel_errors(tmp_path):
    _sintel(tmp_path)
    with pytest.raises(FormatError, match="pass 'albedo'.*found: clean, final"):
        open_flow_dataset(tmp_path, "sintel", pass_name="albedo")
    with pytest.raises(FormatError, match="market_5"):
        open_flow_dataset(tmp_path, "sintel", sequences=["market_5"])
    write_flo(tmp_path / "flow" / "cave_2" / "frame_0003.flo", translate_flow(H, W, 0, 0))
    with pytest.raises(FormatError, match=r"frame_0004\.png: missing \(second frame"):
        open_flow_dataset(tmp_path, "sintel")
    (tmp_path / "flow" / "cave_2" / "frame_0003.flo").unlink()
    _png(tmp_path / "occlusions" / "cave_2" / "frame_0001.png", np.zeros((H + 2, W), np.uint8))
    with pytest.raises(FormatError, match=r"frame_0001\.png: mask is 32x26"):
        open_flow_dataset(tmp_path, "sintel")[0]


def test_sintel_without_flow_folder(tmp_path):
    _png(tmp_path / "clean" / "a" / "frame_0001.png", np.zeros((4, 4, 3), np.uint8))
    (tmp_path / "flow").mkdir()
    with pytest.raises(FormatError, match="no flow pairs"):
        open_flow_dataset(tmp_path, "sintel")
    (tmp_path / "flow").rmdir()
    with pytest.raises(FormatError, match="no flow/ folder"):
        open_flow_dataset(tmp_path, "sintel")


# --------------------------------------------------------------------------------------------
# KITTI layout
# --------------------------------------------------------------------------------------------


def test_kitti_layout_with_occlusion_from_noc(tmp_path):
    root = tmp_path / "training"
    img = textured_image(H, W, seed=4)
    _png(root / "image_2" / "000000_10.png", img)
    _png(root / "image_2" / "000000_11.png", shift_image(img, 1.0, 0.0))
    flow = translate_flow(H, W, 1.0, 0.0)
    occ_valid = np.ones((H, W), bool)
    occ_valid[:, -1] = False
    noc_valid = occ_valid.copy()
    noc_valid[:3] = False
    write_kitti_flow(root / "flow_occ" / "000000_10.png", flow, occ_valid)
    write_kitti_flow(root / "flow_noc" / "000000_10.png", flow, noc_valid)
    assert detect_format(tmp_path) == "kitti"
    pair = open_flow_dataset(tmp_path)[0]
    assert pair.name == "000000"
    np.testing.assert_array_equal(pair.valid, occ_valid)
    np.testing.assert_array_equal(pair.visible, noc_valid)
    np.testing.assert_array_equal(pair.flow[occ_valid], flow[occ_valid])
    noc = open_flow_dataset(root, "kitti", flow_dir="flow_noc")[0]
    np.testing.assert_array_equal(noc.valid, noc_valid)
    assert noc.occluded is None
    (root / "image_2" / "000000_11.png").unlink()
    with pytest.raises(FormatError, match=r"000000_11\.png: missing \(second frame"):
        open_flow_dataset(root, "kitti")
    with pytest.raises(ShapeError, match="flow_dir"):
        open_flow_dataset(root, "kitti", flow_dir="flow")


# --------------------------------------------------------------------------------------------
# CDnet
# --------------------------------------------------------------------------------------------


def _cdnet(folder: Path, n: int = 6, roi: tuple[int, int] = (3, 5), *, gt_frames: range | None = None) -> None:
    for k in range(1, n + 1):
        img = textured_image(H, W, seed=k)
        ok, buf = cv2.imencode(".jpg", img)
        (folder / "input").mkdir(parents=True, exist_ok=True)
        buf.tofile(folder / "input" / f"in{k:06d}.jpg")
    for k in gt_frames if gt_frames is not None else range(1, n + 1):
        labels = np.zeros((H, W), np.uint8)
        labels[2:6, 2:6] = 255    # 16 moving
        labels[10:12, 0:4] = 50   # 8 shadow
        labels[20:, :] = 85       # 4 rows outside ROI
        labels[0, 20:24] = 170    # 4 unknown
        _png(folder / "groundtruth" / f"gt{k:06d}.png", np.dstack([labels] * 3))  # CDnet ships RGB
    roi_img = np.zeros((H, W), np.uint8)
    roi_img[:20, :] = 255
    _png(folder / "ROI.bmp", roi_img)
    (folder / "temporalROI.txt").write_text(f"{roi[0]} {roi[1]}")


def test_cdnet_sequence_protocol(tmp_path):
    _cdnet(tmp_path / "street")
    assert detect_format(tmp_path / "street") == "cdnet" and detect_format(tmp_path) == "cdnet"
    ds = open_mask_dataset(tmp_path)
    seq = ds["street"]
    assert isinstance(seq, CDnetSequence) and len(seq) == 6
    assert seq.temporal_roi == (3, 5) and seq.frame_numbers == (1, 2, 3, 4, 5, 6)
    assert seq.evaluated_indices == (2, 3, 4)
    assert seq.frame_number(2) == 3 and seq.index_of(3) == 2
    assert seq.mask_for(1) is None and seq.mask_for(5) is None
    mask = seq.mask_for(2)
    assert mask.dtype == bool and mask.sum() == 16 and mask[2:6, 2:6].all()
    labels = seq.labels_for(0)  # raw labels exist outside the temporal ROI too
    assert labels.dtype == np.uint8 and labels.shape == (H, W) and set(np.unique(labels)) == {0, 50, 85, 170, 255}
    assert seq.roi.sum() == 20 * W
    valid = seq.valid_for(2)
    assert valid.sum() == 20 * W - 4 and not valid[0, 20:24].any() and not valid[20:].any()
    items = list(seq)
    assert [it.evaluated for it in items] == [False, False, True, True, True, False]
    assert items[3].frame.index == 3 and items[3].image.shape == (H, W, 3)
    np.testing.assert_array_equal(items[3].valid, valid)
    assert items[3].instances.max() == 1
    np.testing.assert_array_equal(items[3].labels, seq.labels_for(3))
    assert items[0].labels is None
    pred = np.zeros((H, W), bool)
    pred[4:12, 0:8] = True
    assert mask_confusion(pred, items[3].mask, items[3].valid) == cdnet_confusion(pred, items[3].labels, seq.roi)
    with pytest.raises(IndexError, match="out of range"):
        seq.mask_for(6)


def test_cdnet_full_release_nesting(tmp_path):
    _cdnet(tmp_path / "baseline" / "office")
    _cdnet(tmp_path / "baseline" / "pets", n=4, roi=(1, 4))
    assert detect_format(tmp_path) == "cdnet"
    ds = open_mask_dataset(tmp_path)
    assert ds.names == ["baseline/office", "baseline/pets"]
    assert open_mask_dataset(tmp_path, "cdnet", sequences=["baseline/pets"]).names == ["baseline/pets"]


@pytest.mark.parametrize("case, message", [
    ("gt_missing", r"gt000004\.png: missing; frame 4 is inside the temporal ROI"),
    ("roi_text", r"temporalROI\.txt: expected two frame numbers"),
    ("roi_order", r"expected first <= last, got 5 > 3"),
    ("roi_range", r"evaluates frames 3\.\.9 but input/ holds frames 1\.\.6"),
    ("no_roi_bmp", r"ROI\.bmp: missing"),
    ("label", r"unexpected label values \[7\]"),
    ("no_gt_dir", r"groundtruth: missing"),
])
def test_cdnet_malformed(tmp_path, case, message):
    seq = tmp_path / "s"
    _cdnet(seq, gt_frames=range(1, 4) if case == "gt_missing" else None)
    if case == "roi_text":
        (seq / "temporalROI.txt").write_text("first last")
    elif case == "roi_order":
        (seq / "temporalROI.txt").write_text("5 3")
    elif case == "roi_range":
        (seq / "temporalROI.txt").write_text("3 9")
    elif case == "no_roi_bmp":
        (seq / "ROI.bmp").unlink()
    elif case == "label":
        bad = np.zeros((H, W), np.uint8)
        bad[0, 0] = 7
        _png(seq / "groundtruth" / "gt000003.png", bad)
    elif case == "no_gt_dir":
        for f in (seq / "groundtruth").iterdir():
            f.unlink()
        (seq / "groundtruth").rmdir()
    with pytest.raises(FormatError, match=message):
        s = CDnetSequence(seq)
        s.mask_for(2)


def test_read_temporal_roi_tolerates_whitespace(tmp_path):
    (tmp_path / "t.txt").write_text("470 1700\n")
    assert read_temporal_roi(tmp_path / "t.txt") == (470, 1700)


# --------------------------------------------------------------------------------------------
# DAVIS
# --------------------------------------------------------------------------------------------


def _davis(root: Path, seq: str, n: int, *, palette: bool = False, skip: tuple[int, ...] = ()) -> list[np.ndarray]:
    from PIL import Image

    masks = []
    for k in range(n):
        _png(root / "JPEGImages" / "480p" / seq / f"{k:05d}.jpg", textured_image(H, W, seed=k))
        labels = np.zeros((H, W), np.uint8)
        labels[2 + k:8 + k, 3:9] = 1
        if palette:
            labels[12:16, 20:26] = 2
            labels[2, :] = 255  # void, across the top row of object 1
        masks.append(labels)
        if k in skip:
            continue
        path = root / "Annotations" / "480p" / seq / f"{k:05d}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        if palette:
            im = Image.fromarray(labels, mode="P")
            im.putpalette([0, 0, 0, 128, 0, 0, 0, 128, 0] + [0] * (252 * 3) + [255, 255, 255])
            im.save(path)
        else:
            _png(path, labels * 255)
    return masks


def test_davis_2016_gray_masks(tmp_path):
    masks = _davis(tmp_path, "cows", 4, skip=(2,))
    assert detect_format(tmp_path) == "davis"
    ds = open_mask_dataset(tmp_path)
    seq = ds["cows"]
    assert len(seq) == 4 and seq.evaluated_indices == (0, 1, 3) and not seq.palette
    np.testing.assert_array_equal(seq.mask_for(1), masks[1] > 0)
    assert seq.mask_for(2) is None and seq.instances_for(2) is None
    assert seq.instances_for(3).max() == 1 and seq.instances_for(3).dtype == np.int32
    assert seq.valid_for(0) is None
    assert seq.frame(3).timestamp_s == pytest.approx(3 / 24.0)
    assert read_label_image(seq.annotation_path(0)).max() == 255


def test_davis_2017_palette_ids_and_void(tmp_path):
    masks = _davis(tmp_path, "dogs", 2, palette=True)
    seq = open_mask_dataset(tmp_path, "davis")[0]
    assert seq.palette
    labels = seq.labels_for(0)
    np.testing.assert_array_equal(labels, masks[0])  # palette indices, not colours
    inst = seq.instances_for(0)
    assert set(np.unique(inst)) == {0, 1, 2} and inst[2].max() == 0
    mask = seq.mask_for(0)
    assert not mask[2].any() and mask.sum() == 36 - 6 + 24
    valid = seq.valid_for(0)
    assert valid.sum() == H * W - W and not valid[2].any()
    item = seq[0]
    np.testing.assert_array_equal(item.valid, valid)


def test_davis_errors(tmp_path):
    _davis(tmp_path, "cows", 2)
    with pytest.raises(FormatError, match="resolution folder 'Full-Resolution', found: 480p"):
        open_mask_dataset(tmp_path, "davis", resolution="Full-Resolution")
    with pytest.raises(FormatError, match="no DAVIS sequence 'bear'"):
        open_mask_dataset(tmp_path, "davis", sequences=["bear"])
    _png(tmp_path / "JPEGImages" / "480p" / "lonely" / "00000.jpg", textured_image(H, W))
    with pytest.raises(FormatError, match="annotations of DAVIS sequence 'lonely'"):
        open_mask_dataset(tmp_path, "davis")
    with pytest.raises(UnknownNameError, match="blackswan"):
        open_mask_dataset(tmp_path, "davis", sequences=["cows"])["blackswan"]
    _png(tmp_path / "Annotations" / "480p" / "cows" / "00001.png", np.zeros((H, W + 4), np.uint8))
    with pytest.raises(FormatError, match=r"00001\.png: annotation is 36x24"):
        open_mask_dataset(tmp_path, "davis", sequences=["cows"])[0].mask_for(1)


# --------------------------------------------------------------------------------------------
# Folder layout (what the simulator exports)
# --------------------------------------------------------------------------------------------


def _folder_seq(seq: Path, n: int = 4) -> tuple[list[np.ndarray], list[np.ndarray]]:
    imgs, flows = [], []
    base = textured_image(H, W, seed=7)
    for k in range(n):
        img = shift_image(base, 1.0 * k, 0.0)
        imgs.append(img)
        ids = np.zeros((H, W), np.uint8)
        ids[4:8, 4 + k:10 + k] = 1
        ids[15:18, 20:23] = 255
        flow = translate_flow(H, W, 1.0, 0.0)
        occluded = np.zeros((H, W), bool)
        occluded[:, -1] = True
        flows.append(flow)
        last = k == n - 1
        write_folder_frame(seq, f"{k:04d}", img, mask=ids if k != 1 else None,
                           flow=None if last else flow, occluded=None if last else occluded)
    return imgs, flows


def test_folder_layout_masks_and_flow(tmp_path):
    imgs, flows = _folder_seq(tmp_path / "walk")
    assert detect_format(tmp_path) == "folder" and detect_format(tmp_path / "walk") == "folder"
    masks = open_mask_dataset(tmp_path)
    seq = masks["walk"]
    assert seq.frame_names == ["0000", "0001", "0002", "0003"] and seq.evaluated_indices == (0, 2, 3)
    np.testing.assert_array_equal(seq.image(2), imgs[2])
    assert seq.mask_for(1) is None
    inst = seq.instances_for(2)
    assert set(np.unique(inst)) == {0, 1, 255} and inst[4, 6] == 1
    assert seq.mask_for(2).sum() == 24 + 9
    flow_ds = open_flow_dataset(tmp_path)
    assert flow_ds.names == ["walk/0000", "walk/0001", "walk/0002"]
    pair = flow_ds[1]
    np.testing.assert_array_equal(pair.image1, imgs[1])
    np.testing.assert_array_equal(pair.image2, imgs[2])
    np.testing.assert_array_equal(pair.flow, flows[1])
    assert pair.occluded[:, -1].all() and pair.occluded.sum() == H
    f1, f2 = pair.frames(fps_hz=10.0)
    assert (f1.index, f2.index) == (1, 2) and f2.timestamp_s - f1.timestamp_s == pytest.approx(0.1)
    single = open_mask_dataset(tmp_path / "walk", "folder")
    assert single.names == ["walk"]


def test_folder_bool_mask_writes_255(tmp_path):
    img = textured_image(H, W)
    mask = random_blob_mask(H, W, (10, 10), 5)
    write_folder_frame(tmp_path, "a", img, mask=mask)
    labels = read_label_image(tmp_path / "masks" / "a.png")
    assert set(np.unique(labels)) == {0, 255}
    np.testing.assert_array_equal(open_mask_dataset(tmp_path)[0].mask_for(0), mask)


def test_folder_natural_frame_order(tmp_path):
    for stem in ("f10", "f2", "f1"):
        write_folder_frame(tmp_path, stem, textured_image(H, W), mask=np.zeros((H, W), bool))
    assert open_mask_dataset(tmp_path)[0].frame_names == ["f1", "f2", "f10"]
    assert sorted(["a10", "a9", "b1"], key=natural_key) == ["a9", "a10", "b1"]


def test_folder_errors(tmp_path):
    _folder_seq(tmp_path / "walk", n=2)
    write_flo(tmp_path / "walk" / "flow" / "0001.flo", translate_flow(H, W, 0, 0))
    with pytest.raises(FormatError, match=r"0001\.flo: flow from the last frame 0001\.png; the second frame is missing"):
        open_flow_dataset(tmp_path)
    (tmp_path / "walk" / "flow" / "0001.flo").unlink()
    write_flo(tmp_path / "walk" / "flow" / "zzz.flo", translate_flow(H, W, 0, 0))
    with pytest.raises(FormatError, match=r"zzz\.flo: no frame frames/zzz"):
        open_flow_dataset(tmp_path)
    _png(tmp_path / "walk" / "masks" / "9999.png", np.zeros((H, W), np.uint8))
    with pytest.raises(FormatError, match=r"9999\.png: mask has no frame"):
        open_mask_dataset(tmp_path)
    write_folder_frame(tmp_path / "bare", "0", textured_image(H, W))
    with pytest.raises(FormatError, match="no sequence has masks"):
        open_mask_dataset(tmp_path / "bare")
    with pytest.raises(FormatError, match="no flow pairs"):
        open_flow_dataset(tmp_path / "bare")
    (tmp_path / "empty" / "frames").mkdir(parents=True)
    with pytest.raises(FormatError, match="no images"):
        open_mask_dataset(tmp_path / "empty", "folder")
    with pytest.raises(ShapeError, match="mask of shape"):
        write_folder_frame(tmp_path / "x", "0", textured_image(H, W), mask=np.zeros((H, W + 1), bool))


# --------------------------------------------------------------------------------------------
# Opening and detecting
# --------------------------------------------------------------------------------------------


def test_missing_or_unrecognised_folders(tmp_path):
    with pytest.raises(SourceError, match="does not exist"):
        open_flow_dataset(tmp_path / "absent", "middlebury")
    with pytest.raises(SourceError, match="does not exist"):
        detect_format(tmp_path / "absent")
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(SourceError, match="expected a folder"):
        open_mask_dataset(tmp_path / "file.txt", "davis")
    with pytest.raises(FormatError, match="cannot tell the data set format; expected one of: davis"):
        detect_format(tmp_path)
    with pytest.raises(FormatError, match="no flow pairs with ground truth found; expected <seq>/frame10.png"):
        open_flow_dataset(tmp_path, "middlebury")
    with pytest.raises(UnknownNameError, match="expected one of: folder, kitti, middlebury, sintel"):
        open_flow_dataset(tmp_path, "davis")
    with pytest.raises(UnknownNameError, match="expected one of: cdnet, davis, folder"):
        open_mask_dataset(tmp_path, "sintel")


def test_detect_format_refuses_a_folder_of_several_data_sets(tmp_path):
    _davis(tmp_path / "davis", "cows", 1)
    _sintel(tmp_path / "sintel")
    _cdnet(tmp_path / "cdnet" / "street")
    with pytest.raises(FormatError, match=r"several data sets rather than one: davis/ \(davis\), sintel/ \(sintel\)"):
        detect_format(tmp_path)
    assert detect_format(tmp_path / "cdnet") == "cdnet"


def test_read_image_errors(tmp_path):
    with pytest.raises(FormatError, match="cannot read"):
        read_image(tmp_path / "none.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(FormatError, match="0 bytes"):
        read_image(tmp_path / "empty.png")
    colour = np.zeros((4, 4, 3), np.uint8)
    colour[..., 2] = 9
    _png(tmp_path / "colour.png", colour)
    with pytest.raises(FormatError, match="channels differ"):
        read_label_image(tmp_path / "colour.png")
    _png(tmp_path / "gray.png", np.zeros((4, 4), np.uint8))
    assert read_image(tmp_path / "gray.png").shape == (4, 4, 3)


def test_flow_pair_validates_shapes():
    img = np.zeros((4, 5, 3), np.uint8)
    flow = np.zeros((4, 5, 2), np.float32)
    ok = np.ones((4, 5), bool)
    FlowPair("x", img, img, flow, ok)
    with pytest.raises(ShapeError, match=r"FlowPair.flow: expected \(4, 5, 2\) float32"):
        FlowPair("x", img, img, flow.astype(np.float64), ok)
    with pytest.raises(ShapeError, match="FlowPair.valid"):
        FlowPair("x", img, img, flow, ok.astype(np.uint8))
    with pytest.raises(ShapeError, match="FlowPair.image2"):
        FlowPair("x", img, img[:3], flow, ok)


# --------------------------------------------------------------------------------------------
# Locating the data
# --------------------------------------------------------------------------------------------


def test_data_root_honours_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(DATA_ENV_VAR, str(tmp_path))
    assert data_root() == tmp_path
    (tmp_path / "middlebury").mkdir()
    assert require_data("middlebury") == tmp_path / "middlebury"
    with pytest.raises(pytest.skip.Exception, match="sintel not available"):
        require_data("sintel")
    monkeypatch.setenv(DATA_ENV_VAR, str(tmp_path / "nowhere"))
    assert data_root() is None
    with pytest.raises(pytest.skip.Exception, match="is not a folder"):
        require_data("middlebury")


def test_data_root_default_is_a_shared_data_folder(monkeypatch):
    monkeypatch.delenv(DATA_ENV_VAR, raising=False)
    root = data_root()
    if root is None:
        pytest.skip("no shared/data folder above the source tree")
    assert root.name == "data" and root.parent.name == "shared" and root.is_dir()


# --------------------------------------------------------------------------------------------
# The real samples
# --------------------------------------------------------------------------------------------


def _photometric_gain(pair: FlowPair, mask: np.ndarray) -> tuple[float, float]:
    """Mean abs difference to image1: of image2 warped back by the true flow, and of image2 as is."""
    g1 = pair.image1.astype(np.float32)
    warped = warp_backward(pair.image2, pair.flow).astype(np.float32)
    m = mask.copy()
    m[:2], m[-2:], m[:, :2], m[:, -2:] = False, False, False, False
    return float(np.abs(warped - g1)[m].mean()), float(np.abs(pair.image2.astype(np.float32) - g1)[m].mean())


@pytest.mark.data
def test_real_middlebury_rubberwhale():
    ds = open_flow_dataset(require_data("middlebury"))
    assert ds.names == ["Dimetrodon", "Grove2", "Hydrangea", "RubberWhale"]
    pair = ds["RubberWhale"]
    assert pair.image1.shape == (388, 584, 3) and pair.flow.shape == (388, 584, 2)
    assert 0.95 < pair.valid.mean() < 1.0  # RubberWhale has unknown-flow pixels
    # The flow really maps frame10 to frame11 (x then y): warping frame11 back reproduces frame10.
    warped_err, raw_err = _photometric_gain(pair, pair.valid)
    assert warped_err < 0.5 * raw_err


@pytest.mark.data
def test_real_sintel_alley_1():
    ds = open_flow_dataset(require_data("sintel"), "sintel")
    assert ds.names == ["alley_1/frame_0001", "alley_1/frame_0002", "alley_1/frame_0003"]
    assert [r.occlusion_path is not None for r in ds.refs] == [False, True, False]
    pair = ds[1]
    assert pair.image1.shape == (436, 1024, 3) and pair.occluded.shape == (436, 1024)
    assert 0.0 < pair.occluded.mean() < 0.1
    warped_err, raw_err = _photometric_gain(pair, pair.visible)
    assert warped_err < 0.5 * raw_err
    assert len(open_flow_dataset(require_data("sintel"), "sintel", pass_name="final")) == 3


@pytest.mark.data
def test_real_cdnet_highway():
    ds = open_mask_dataset(require_data("cdnet/highway"))
    seq = ds["highway"]
    assert len(seq) == 1700 and seq.temporal_roi == (470, 1700)
    assert seq.evaluated_indices[0] == 469 and seq.evaluated_indices[-1] == 1699 and len(seq.evaluated_indices) == 1231
    assert seq.mask_for(468) is None
    assert np.all(seq.labels_for(0) == 85)  # before the temporal ROI everything is "outside ROI"
    assert seq.roi.shape == (240, 320) and seq.roi.all()
    item = seq[499]
    assert item.image.shape == (240, 320, 3) and item.mask.shape == (240, 320) and item.mask.any()


@pytest.mark.data
def test_real_davis_every_frame_annotated():
    ds = open_mask_dataset(require_data("davis"))
    expected = {"blackswan": 50, "bmx-trees": 80, "breakdance": 84, "car-roundabout": 75, "car-shadow": 40,
                "dog": 60, "paragliding-launch": 80, "parkour": 100}
    assert ds.names == sorted(expected)
    for seq, n in zip(ds, (expected[name] for name in ds.names)):
        assert len(seq) == n and seq.evaluated_indices == tuple(range(n))
    mask = ds["dog"].mask_for(10)
    assert mask.shape == (480, 854) and 0.01 < mask.mean() < 0.5
