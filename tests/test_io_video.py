"""VideoWriter: H.264 MP4 and MJPG AVI round trips through the video source."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.frames.video import VideoSource
from flowavoid.io.video import VideoWriter
from flowavoid.testing import shift_image, textured_image
from flowavoid.types import Frame




def smooth_frames(n: int, h: int = 64, w: int = 96) -> list[np.ndarray]:
    base = textured_image(h, w, seed=7, scales=(8.0, 24.0))
    return [shift_image(base, 0.5 * i, 0.25 * i) for i in range(n)]


def psnr_db(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def top_level_boxes(data: bytes) -> list[str]:
    """Types of the top-level ISO-BMFF boxes of an MP4, in file order."""
    boxes, pos = [], 0
    while pos + 8 <= len(data):
        size, kind = struct.unpack(">I4s", data[pos:pos + 8])
        if size == 1:
            size = struct.unpack(">Q", data[pos + 8:pos + 16])[0]
        elif size == 0:
            size = len(data) - pos
        if size < 8:
            raise AssertionError(f"bad box size {size} at {pos}")
        boxes.append(kind.decode("ascii"))
        pos += size
    assert pos == len(data), "boxes do not tile the file"
    return boxes


def test_h264_round_trip(tmp_path):
    path = tmp_path / "out.mp4"
    truth = smooth_frames(10)
    with VideoWriter(path, fps=20) as writer:
        for img in truth:
            writer.write(img)
    assert writer.frames_written == 10 and writer.size == (96, 64)
    src = VideoSource(path=str(path))
    assert src.fps == pytest.approx(20.0)
    frames = list(src)
    assert len(frames) == 10 and src.skipped == 0
    assert frames[0].size == (96, 64)
    assert [f.timestamp_s for f in frames] == pytest.approx([i / 20 for i in range(10)], abs=1e-3)
    for frame, img in zip(frames, truth):
        assert psnr_db(frame.image, img) > 30.0


def test_default_mp4_is_fragmented_with_the_index_first(tmp_path):
    path = tmp_path / "web.mp4"
    with VideoWriter(path, fps=30, keyframe_interval_s=0.1) as writer:
        for img in smooth_frames(9):
            writer.write(img)
    boxes = top_level_boxes(path.read_bytes())
    assert boxes[0] == "ftyp" and boxes[1] == "moov", boxes
    assert boxes.count("moof") >= 3 and boxes.count("mdat") == boxes.count("moof"), boxes
    assert len(list(VideoSource(path=str(path)))) == 9


def test_unfragmented_mp4_puts_moov_before_mdat(tmp_path):
    path = tmp_path / "web.mp4"
    with VideoWriter(path, fps=30, fragmented=False) as writer:
        for img in smooth_frames(5):
            writer.write(img)
    boxes = top_level_boxes(path.read_bytes())
    assert "moov" in boxes and "mdat" in boxes and "moof" not in boxes
    assert boxes.index("moov") < boxes.index("mdat"), boxes
    assert boxes[0] == "ftyp"


@pytest.mark.parametrize("suffix", [".mp4", ".mkv"])
def test_real_timestamps_give_the_replay_the_source_time_base(tmp_path, suffix):
    """A 15 fps flight recorded by a writer told 30 fps replays at 15 fps, irregular gaps kept."""
    path = tmp_path / f"raw{suffix}"
    times = [100.0 + i / 15 for i in range(12)] + [100.0 + 12 / 15 + 0.5]  # then a half-second gap
    with VideoWriter(path, fps=30) as writer:
        for img, t in zip(smooth_frames(len(times)), times):
            writer.write(img, timestamp_s=t)
    frames = list(VideoSource(path=str(path)))
    got = [f.timestamp_s for f in frames]
    assert got == pytest.approx([t - times[0] for t in times], abs=2e-3)


def test_frames_carry_their_own_timestamps_and_repeats_fall_back_to_fps(tmp_path):
    path = tmp_path / "frames.mp4"
    with VideoWriter(path, fps=10) as writer:
        for i, img in enumerate(smooth_frames(4)):
            writer.write(Frame(img, timestamp_s=5.0 + 0.25 * i, index=i))
        writer.write(Frame(smooth_frames(1)[0], timestamp_s=5.75, index=4))  # repeated time
    got = [f.timestamp_s for f in VideoSource(path=str(path))]
    assert got == pytest.approx([0.0, 0.25, 0.5, 0.75, 0.85], abs=2e-3)


_KILLED_WRITER = """
import sys, time
import numpy as np
from flowavoid.io.video import VideoWriter
path, fragmented = sys.argv[1], sys.argv[2] == "1"
writer = VideoWriter(path, fps=30, fragmented=fragmented)
for i in range(95):
    writer.write(np.random.default_rng(i).integers(0, 255, (48, 64, 3)).astype(np.uint8), timestamp_s=i / 30)
print("ready", flush=True)
time.sleep(60)
"""


def _decodable_frames(path) -> int:
    import av

    try:
        with av.open(str(path)) as container:
            return sum(1 for _ in container.decode(video=0))
    except av.FFmpegError:
        return 0


@pytest.mark.parametrize(("name", "fragmented", "at_least"), [("raw.mp4", True, 60), ("raw.mkv", True, 60),
                                                              ("classic.mp4", False, 0)])
def test_a_writer_killed_mid_stream_leaves_a_playable_file(tmp_path, name, fragmented, at_least):
    """SIGKILL after 95 frames (3.2 s): fragmented MP4 and MKV keep every whole second."""
    import signal
    import subprocess
    import sys

    path = tmp_path / name
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path), "1" if fragmented else "0"],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    n = _decodable_frames(path)
    if fragmented:
        assert at_least <= n <= 95
        assert len(list(VideoSource(path=str(path)))) == n
    else:  # the classic MP4's index is written at close: nothing to play
        assert n == 0


def test_file_valid_after_exception_mid_write(tmp_path):
    path = tmp_path / "partial.mp4"
    truth = smooth_frames(10)
    with pytest.raises(RuntimeError, match="boom"):
        with VideoWriter(path, fps=10) as writer:
            for i, img in enumerate(truth):
                if i == 6:
                    raise RuntimeError("boom")
                writer.write(img)
    frames = list(VideoSource(path=str(path)))
    assert len(frames) == 6
    assert psnr_db(frames[5].image, truth[5]) > 30.0


def test_size_change_raises_and_keeps_earlier_frames(tmp_path):
    path = tmp_path / "sizes.mp4"
    with VideoWriter(path, fps=10) as writer:
        for img in smooth_frames(3):
            writer.write(img)
        with pytest.raises(ShapeError, match="expected 96x64 like the first frame, got 48x32"):
            writer.write(np.zeros((32, 48, 3), np.uint8))
    assert len(list(VideoSource(path=str(path)))) == 3


def test_odd_size_is_padded_to_even(tmp_path):
    path = tmp_path / "odd.mp4"
    truth = [img[:47, :63] for img in smooth_frames(4)]
    with VideoWriter(path, fps=10) as writer:
        for img in truth:
            writer.write(img)
    assert writer.size == (63, 47) and writer.encoded_size == (64, 48)
    frames = list(VideoSource(path=str(path)))
    assert len(frames) == 4 and frames[0].size == (64, 48)
    assert psnr_db(frames[2].image[:47, :63], truth[2]) > 30.0
    # The padding replicates the last column/row.
    assert np.abs(frames[2].image[:47, 63].astype(int) - truth[2][:, 62].astype(int)).mean() < 6


def test_mjpeg_avi_round_trip(tmp_path):
    path = tmp_path / "out.avi"
    truth = smooth_frames(10)
    with VideoWriter(path, fps=15, codec="mjpg") as writer:
        for img in truth:
            writer.write(img)
    src = VideoSource(path=str(path))
    frames = list(src)
    assert len(frames) == 10 and frames[0].size == (96, 64)
    assert src.fps == pytest.approx(15.0)
    assert all(psnr_db(f.image, img) > 30.0 for f, img in zip(frames, truth))
    assert path.read_bytes()[:4] == b"RIFF"


def test_mkv_and_fractional_fps(tmp_path):
    path = tmp_path / "out.mkv"
    with VideoWriter(path, fps=29.97) as writer:
        for img in smooth_frames(4):
            writer.write(img)
    src = VideoSource(path=str(path))
    assert src.fps == pytest.approx(29.97, abs=0.01)
    assert len(list(src)) == 4


def test_gray_and_frame_inputs(tmp_path):
    path = tmp_path / "gray.mp4"
    gray = textured_image(32, 32, seed=1, scales=(8.0,), color=False)
    with VideoWriter(path, fps=10) as writer:
        writer.write(gray)
        writer.write(Frame(np.dstack([gray] * 3), 0.1, 1))
    frames = list(VideoSource(path=str(path)))
    assert len(frames) == 2
    assert psnr_db(frames[0].image[..., 1], gray) > 30.0


def test_input_is_not_modified(tmp_path):
    img = smooth_frames(1, h=31, w=33)[0]
    before = img.copy()
    with VideoWriter(tmp_path / "x.mp4", fps=10) as writer:
        writer.write(img)
    np.testing.assert_array_equal(img, before)


def test_no_frame_writes_no_file(tmp_path):
    path = tmp_path / "none.mp4"
    with VideoWriter(path, fps=10):
        pass
    assert not path.exists()


@pytest.mark.parametrize("kwargs, match", [
    ({"fps": 0}, "fps"),
    ({"fps": "fast"}, "fps"),
    ({"fps": 10, "codec": "vp9"}, "codec"),
    ({"fps": 10, "crf": 60}, "crf"),
    ({"fps": 10, "crf": 2.5}, "crf"),
    ({"fps": 10, "qscale": 1}, "qscale"),
])
def test_bad_arguments(tmp_path, kwargs, match):
    with pytest.raises(ConfigError, match=match):
        VideoWriter(tmp_path / "x.mp4", **kwargs)


def test_bad_paths(tmp_path):
    with pytest.raises(ConfigError, match="existing folder"):
        VideoWriter(tmp_path / "no" / "x.mp4", fps=10)
    with pytest.raises(ConfigError, match="folder"):
        VideoWriter(tmp_path, fps=10)
    writer = VideoWriter(tmp_path / "x.unknownext", fps=10)
    with pytest.raises(ConfigError, match="cannot write"):
        writer.write(smooth_frames(1)[0])


@pytest.mark.parametrize("image", [
    np.zeros((8, 8, 3), np.float32),
    np.zeros((8, 8, 4), np.uint8),
    np.zeros((1, 8, 3), np.uint8),
    [[0, 0], [0, 0]],
])
def test_bad_images(tmp_path, image):
    with VideoWriter(tmp_path / "x.mp4", fps=10) as writer:
        with pytest.raises(ShapeError, match="expected"):
            writer.write(image)


def test_write_after_close(tmp_path):
    writer = VideoWriter(tmp_path / "x.mp4", fps=10)
    writer.write(smooth_frames(1)[0])
    writer.close()
    writer.close()  # idempotent
    with pytest.raises(ValueError, match="after close"):
        writer.write(smooth_frames(1)[0])


@pytest.mark.slow
def test_flight_recording_killed_mid_flight_stays_playable(tmp_path):
    """`flowavoid fly --record` killed with SIGKILL: raw.mp4 still decodes up to its last whole second."""
    import signal
    import subprocess
    import sys
    import time

    record = tmp_path / "flight"
    proc = subprocess.Popen([sys.executable, "-m", "flowavoid", "fly", "dryrun", "--record", str(record),
                             "--no-groundstation", "--max-time", "60"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    raw = record / "raw.mp4"
    try:
        deadline = time.monotonic() + 40.0
        # wait for two fragments (two 1 s key-frame intervals) to reach the disk
        while time.monotonic() < deadline and proc.poll() is None:
            if raw.exists() and raw.read_bytes().count(b"moof") >= 2:
                break
            time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert raw.exists() and raw.read_bytes().count(b"moof") >= 2, "the flight did not record two seconds in time"
    frames = list(VideoSource(path=str(raw)))
    assert len(frames) >= 30
    assert frames[1].timestamp_s > frames[0].timestamp_s
