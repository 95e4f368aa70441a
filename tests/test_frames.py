"""Frame sources: array, folder, video, camera, and open_source end to end."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from flowavoid.errors import ConfigError, FrameSizeError, ShapeError, SourceError
from flowavoid.frames.array import ArraySource
from flowavoid.frames.base import SOURCES, open_source
from flowavoid.frames.camera import CameraSource
from flowavoid.frames.folder import FolderSource, list_images, natural_key
from flowavoid.frames.video import VideoSource
from flowavoid.io.video import VideoWriter
from flowavoid.testing import shift_image, textured_image




def gradient(h: int = 24, w: int = 32, offset: int = 0) -> np.ndarray:
    """(H, W, 3) uint8 with distinct, known values per channel."""
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([(x * 7 + offset) % 256, (y * 5 + offset) % 256, np.full_like(x, 100 + offset) % 256],
                    axis=2).astype(np.uint8)


# --------------------------------------------------------------------------- array


class TestArraySource:
    def test_bgr_passes_through_as_a_copy(self):
        img = gradient()
        before = img.copy()
        frames = list(ArraySource([img, img]))
        assert len(frames) == 2
        np.testing.assert_array_equal(frames[0].image, img)
        frames[0].image[:] = 0
        np.testing.assert_array_equal(img, before)
        assert not np.shares_memory(frames[1].image, img)

    def test_gray_becomes_three_equal_channels(self):
        gray = np.arange(6 * 8, dtype=np.uint8).reshape(6, 8) * 3
        (frame,) = ArraySource([gray])
        assert frame.image.shape == (6, 8, 3)
        for c in range(3):
            np.testing.assert_array_equal(frame.image[..., c], gray)

    def test_gray_with_singleton_channel(self):
        gray = np.full((4, 5, 1), 77, np.uint8)
        (frame,) = ArraySource([gray])
        assert frame.image.shape == (4, 5, 3) and np.all(frame.image == 77)

    def test_rgb_is_swapped_to_bgr(self):
        rgb = np.zeros((4, 4, 3), np.uint8)
        rgb[..., 0], rgb[..., 1], rgb[..., 2] = 10, 20, 30  # R, G, B
        (frame,) = ArraySource([rgb], channel_order="rgb")
        np.testing.assert_array_equal(frame.image[0, 0], [30, 20, 10])

    def test_bgra_drops_alpha(self):
        bgra = np.zeros((4, 4, 4), np.uint8)
        bgra[...] = (1, 2, 3, 255)
        bgra[0, 0, 3] = 0  # alpha must not change colour
        (frame,) = ArraySource([bgra])
        assert frame.image.shape == (4, 4, 3)
        assert np.all(frame.image == np.array([1, 2, 3], np.uint8))

    def test_rgba_with_rgb_order(self):
        rgba = np.zeros((3, 3, 4), np.uint8)
        rgba[...] = (200, 100, 50, 128)
        (frame,) = ArraySource([rgba], channel_order="rgb")
        assert np.all(frame.image == np.array([50, 100, 200], np.uint8))

    def test_uint16_and_float_scaled(self):
        img16 = np.full((3, 3), 257 * 40, np.uint16)
        imgf = np.full((3, 3, 3), 0.5, np.float32)
        a, b = ArraySource([img16, imgf])
        assert np.all(a.image == 40)
        assert np.all(b.image == 128)

    def test_stacked_array_input(self):
        stack = np.stack([gradient(offset=i) for i in range(4)])
        frames = list(ArraySource(stack, fps=4))
        assert [f.index for f in frames] == [0, 1, 2, 3]
        np.testing.assert_array_equal(frames[2].image, stack[2])

    def test_timestamps_from_fps_and_given(self):
        imgs = [gradient()] * 3
        assert [f.timestamp_s for f in ArraySource(imgs, fps=4)] == [0.0, 0.25, 0.5]
        src = ArraySource(imgs, timestamps_s=[10.0, 10.1, 10.3])
        assert [f.timestamp_s for f in src] == [10.0, 10.1, 10.3]

    @pytest.mark.parametrize("times", [[0.0, 0.0, 1.0], [0.0, 1.0], [0.0, float("nan"), 1.0], [[0.0], [1.0], [2.0]]])
    def test_bad_timestamps(self, times):
        with pytest.raises(ConfigError, match="timestamps_s"):
            ArraySource([gradient()] * 3, timestamps_s=times)

    def test_none_items_are_skipped_and_keep_their_index(self):
        img = gradient()
        src = ArraySource([img, None, img])
        frames = list(src)
        assert [f.index for f in frames] == [0, 2]
        assert src.skipped == 1 and src.skipped_indices == [1]

    def test_generator_can_be_read_once(self):
        src = ArraySource(gradient(offset=i) for i in range(3))
        assert len(list(src)) == 3
        with pytest.raises(SourceError, match="only once"):
            list(src)

    def test_list_can_be_read_twice(self):
        src = ArraySource([gradient(), gradient(offset=1)])
        assert len(list(src)) == 2 and len(list(src)) == 2

    def test_size_change_raises(self):
        with pytest.raises(FrameSizeError, match="32x24"):
            list(ArraySource([gradient(), gradient(h=20)]))

    def test_empty_raises(self):
        with pytest.raises(SourceError, match="no frame"):
            list(ArraySource([]))

    def test_bad_items_and_arguments(self):
        with pytest.raises(ShapeError, match="numpy array"):
            list(ArraySource([[1, 2], [3, 4]]))
        with pytest.raises(ShapeError):
            list(ArraySource([np.zeros((4, 4, 2), np.uint8)]))
        with pytest.raises(ShapeError):
            ArraySource(42)
        with pytest.raises(ShapeError, match="stack"):
            ArraySource(np.zeros((4, 4), np.uint8))
        with pytest.raises(ConfigError, match="channel_order"):
            ArraySource([gradient()], channel_order="yuv")
        with pytest.raises(ConfigError, match="fps"):
            ArraySource([gradient()], fps=0)

    def test_registered(self):
        assert SOURCES.get("array") is ArraySource


# --------------------------------------------------------------------------- folder


def test_natural_key_orders_numbers_by_value():
    names = ["f10.png", "f2.png", "f1.png", "F3.png", "f01.png"]
    assert sorted(names, key=natural_key) == ["f01.png", "f1.png", "f2.png", "F3.png", "f10.png"]


def write_png(path, image):
    assert cv2.imwrite(str(path), image), path


class TestFolderSource:
    def test_natural_order_timestamps_and_indices(self, tmp_path):
        for n in (10, 2, 1):
            write_png(tmp_path / f"{n}.png", gradient(offset=n))
        src = FolderSource(path=str(tmp_path), fps=10)
        frames = list(src)
        assert [f.index for f in frames] == [0, 1, 2]
        assert [f.timestamp_s for f in frames] == pytest.approx([0.0, 0.1, 0.2])
        for frame, n in zip(frames, (1, 2, 10)):
            np.testing.assert_array_equal(frame.image, gradient(offset=n))
        assert src.fps == 10 and src.size == (32, 24)

    def test_formats_are_normalised(self, tmp_path):
        gray = np.full((24, 32), 90, np.uint8)
        deep = np.full((24, 32, 3), 257 * 200, np.uint16)
        bgra = np.zeros((24, 32, 4), np.uint8)
        bgra[...] = (5, 6, 7, 0)
        write_png(tmp_path / "a1.png", gray)
        write_png(tmp_path / "a2.png", deep)
        write_png(tmp_path / "a3.png", bgra)
        write_png(tmp_path / "a4.tiff", deep)
        frames = list(FolderSource(path=str(tmp_path)))
        assert len(frames) == 4
        assert all(f.image.shape == (24, 32, 3) and f.image.dtype == np.uint8 for f in frames)
        assert np.all(frames[0].image == 90)
        assert np.all(frames[1].image == 200)
        assert np.all(frames[2].image == np.array([5, 6, 7], np.uint8))
        assert np.all(frames[3].image == 200)

    def test_unreadable_image_is_skipped(self, tmp_path):
        write_png(tmp_path / "0.png", gradient())
        (tmp_path / "1.png").write_bytes(b"not a png at all")
        (tmp_path / "2.png").write_bytes(b"")
        write_png(tmp_path / "3.png", gradient(offset=3))
        src = FolderSource(path=str(tmp_path))
        frames = list(src)
        assert [f.index for f in frames] == [0, 3]
        assert src.skipped == 2 and src.skipped_indices == [1, 2]

    def test_other_files_and_hidden_files_ignored(self, tmp_path):
        write_png(tmp_path / "0.png", gradient())
        write_png(tmp_path / ".1.png", gradient())
        (tmp_path / "notes.txt").write_text("hello")
        (tmp_path / "sub.png").mkdir()
        assert [p.name for p in list_images(tmp_path)] == ["0.png"]
        assert len(list(FolderSource(path=str(tmp_path)))) == 1

    def test_start_and_max_frames(self, tmp_path):
        for n in range(6):
            write_png(tmp_path / f"img_{n}.jpg", gradient(offset=n * 10))
        frames = list(FolderSource(path=str(tmp_path), start_frame=2, max_frames=3, fps=2))
        assert [f.index for f in frames] == [2, 3, 4]
        assert frames[0].timestamp_s == pytest.approx(1.0)

    def test_empty_folder_names_it(self, tmp_path):
        with pytest.raises(SourceError, match=str(tmp_path)):
            FolderSource(path=str(tmp_path))
        (tmp_path / "readme.txt").write_text("x")
        with pytest.raises(SourceError, match="no image files"):
            FolderSource(path=str(tmp_path))

    def test_missing_folder(self, tmp_path):
        with pytest.raises(SourceError, match="no such folder"):
            FolderSource(path=str(tmp_path / "nope"))

    def test_all_unreadable_raises(self, tmp_path):
        (tmp_path / "0.png").write_bytes(b"junk")
        src = FolderSource(path=str(tmp_path))
        with pytest.raises(SourceError, match="no frame could be decoded"):
            list(src)
        assert src.skipped == 1


# --------------------------------------------------------------------------- video


def smooth_frames(n: int, h: int = 48, w: int = 64) -> list[np.ndarray]:
    base = textured_image(h, w, seed=3, scales=(6.0, 18.0))
    return [shift_image(base, float(i), 0.0) for i in range(n)]


@pytest.fixture
def mjpg_avi(tmp_path):
    """A 12-frame MJPG AVI at 10 fps."""
    path = tmp_path / "clip.avi"
    with VideoWriter(path, 10, codec="mjpeg") as writer:
        for img in smooth_frames(12):
            writer.write(img)
    return path


def packet_spans(path) -> list[tuple[int, int]]:
    """(file offset, size) of each video packet of an AVI."""
    import av

    with av.open(str(path)) as container:
        return [(p.pos, p.size) for p in container.demux(video=0) if p.size]


def corrupt_packet(path, number: int) -> None:
    """Overwrite the middle half of packet ``number``'s JPEG data with seeded random bytes."""
    pos, size = packet_spans(path)[number]
    data = bytearray(path.read_bytes())
    start = pos + 8 + size // 4  # 8: the AVI chunk header ahead of the payload
    junk = np.random.default_rng(number).integers(0, 256, size // 2, dtype=np.uint8)
    data[start:start + size // 2] = junk.tobytes()
    path.write_bytes(bytes(data))


class TestVideoSource:
    def test_reads_all_frames_with_timestamps(self, mjpg_avi):
        src = VideoSource(path=str(mjpg_avi))
        assert src.fps == pytest.approx(10.0)
        frames = list(src)
        assert [f.index for f in frames] == list(range(12))
        assert [f.timestamp_s for f in frames] == pytest.approx([i / 10 for i in range(12)])
        assert src.size == (64, 48) and src.skipped == 0

    def test_start_and_max_frames(self, mjpg_avi):
        frames = list(VideoSource(path=str(mjpg_avi), start_frame=3, max_frames=4))
        assert [f.index for f in frames] == [3, 4, 5, 6]
        assert frames[0].timestamp_s == pytest.approx(0.3)

    def test_frame_content_matches(self, mjpg_avi):
        truth = smooth_frames(12)
        for frame in VideoSource(path=str(mjpg_avi), start_frame=5, max_frames=2):
            err = np.abs(frame.image.astype(int) - truth[frame.index].astype(int)).mean()
            assert err < 4.0

    def test_corrupt_packet_is_skipped_and_decoding_goes_on(self, mjpg_avi, caplog):
        corrupt_packet(mjpg_avi, 5)
        src = VideoSource(path=str(mjpg_avi))
        with caplog.at_level(logging.WARNING, logger="flowavoid"):
            frames = list(src)
        assert "skipped frame 5" in caplog.text
        indices = [f.index for f in frames]
        assert src.skipped >= 1
        assert 5 in src.skipped_indices and 5 not in indices
        assert indices[-1] == 11 and set(range(6, 12)) <= set(indices)
        assert len(frames) + src.skipped == 12

    def test_h264_corruption_is_skipped_and_decoding_goes_on(self, tmp_path):
        import av

        path = tmp_path / "clip.mp4"
        base = textured_image(96, 128, seed=2)
        with VideoWriter(path, 30, crf=18) as writer:
            for i in range(30):
                writer.write(shift_image(base, 1.3 * i, 0.7 * i))
        with av.open(str(path)) as container:
            spans = [(p.pos, p.size) for p in container.demux(video=0) if p.size]
        pos, size = spans[10]  # a predicted frame, well after the keyframe
        data = bytearray(path.read_bytes())
        data[pos + size // 4:pos + 3 * size // 4] = np.random.default_rng(10).integers(0, 256, size // 2, dtype=np.uint8).tobytes()
        path.write_bytes(bytes(data))
        src = VideoSource(path=str(path))
        indices = [f.index for f in src]
        assert src.skipped >= 1
        assert indices[-1] == 29 and indices[:5] == [0, 1, 2, 3, 4]
        assert len(indices) + src.skipped == 30
        kept = VideoSource(path=str(path), keep_corrupt=True)
        assert len(list(kept)) > len(indices)

    def test_raw_h264_without_timestamps_uses_index_over_fps(self, tmp_path):
        path = tmp_path / "raw.h264"  # Annex B elementary stream, like a drone's video link
        with VideoWriter(path, 25) as writer:
            for img in smooth_frames(6):
                writer.write(img)
        src = VideoSource(path=str(path))
        frames = list(src)
        assert src.fps == pytest.approx(25.0)
        assert [f.index for f in frames] == list(range(6))
        assert [f.timestamp_s for f in frames] == pytest.approx([i / 25 for i in range(6)])

    def test_every_packet_corrupt_raises(self, mjpg_avi):
        for k in range(12):
            corrupt_packet(mjpg_avi, k)
        src = VideoSource(path=str(mjpg_avi))
        with pytest.raises(SourceError, match="no frame could be decoded"):
            list(src)
        assert src.skipped == 12

    def test_consecutive_error_limit(self, mjpg_avi):
        for k in range(2, 6):
            corrupt_packet(mjpg_avi, k)
        src = VideoSource(path=str(mjpg_avi), max_consecutive_errors=3)
        got = []
        with pytest.raises(SourceError, match="3 packets in a row"):
            for frame in src:
                got.append(frame.index)
        assert got == [0, 1]

    def test_missing_file(self, tmp_path):
        with pytest.raises(SourceError, match=r"cannot open .*nope\.mp4: .*No such file"):
            VideoSource(path=str(tmp_path / "nope.mp4"))

    def test_text_file_renamed_mp4(self, tmp_path):
        fake = tmp_path / "fake.mp4"
        fake.write_text("this is not a video\n" * 50)
        with pytest.raises(SourceError, match="cannot open"):
            VideoSource(path=str(fake))

    def test_empty_file(self, tmp_path):
        empty = tmp_path / "empty.avi"
        empty.write_bytes(b"")
        with pytest.raises(SourceError, match="empty"):
            VideoSource(path=str(empty))

    def test_audio_only_file(self, tmp_path):
        import av

        path = tmp_path / "sound.mkv"
        with av.open(str(path), "w") as container:
            stream = container.add_stream("pcm_s16le", rate=8000)
            frame = av.AudioFrame.from_ndarray(np.zeros((1, 800), np.int16), format="s16", layout="mono")
            frame.sample_rate = 8000
            for packet in stream.encode(frame):
                container.mux(packet)
            for packet in stream.encode(None):
                container.mux(packet)
        with pytest.raises(SourceError, match="no video stream"):
            VideoSource(path=str(path))

    def test_truncated_file_keeps_the_frames_before_the_cut(self, mjpg_avi):
        spans = packet_spans(mjpg_avi)
        cut = spans[7][0] + 8 + spans[7][1] // 2
        mjpg_avi.write_bytes(mjpg_avi.read_bytes()[:cut])
        src = VideoSource(path=str(mjpg_avi))
        indices = [f.index for f in src]
        assert indices[:7] == list(range(7))
        assert len(indices) <= 8

    def test_container_released_when_iteration_ends_and_on_close(self, mjpg_avi):
        src = VideoSource(path=str(mjpg_avi))
        assert src._container is not None
        assert len(list(src)) == 12
        assert src._container is None
        assert len(list(src)) == 12  # iterating again reopens
        it = iter(src)
        next(it)
        it.close()  # the consumer stopped early
        assert src._container is None
        with VideoSource(path=str(mjpg_avi)) as other:
            next(iter(other))
        assert other._container is None
        with pytest.raises(SourceError, match="closed"):
            list(other)

    def test_threads_setting(self, mjpg_avi):
        assert len(list(VideoSource(path=str(mjpg_avi), threads=0))) == 12
        with pytest.raises(ConfigError, match="threads"):
            VideoSource(path=str(mjpg_avi), threads=-1)

    def test_demuxer_options_reach_ffmpeg(self, mjpg_avi):
        # probesize below FFmpeg's minimum of 32 bytes is refused: the option was passed on.
        assert len(list(VideoSource(path=str(mjpg_avi), options={"probesize": "5000000"}))) == 12
        with pytest.raises(SourceError, match="cannot open"):
            VideoSource(path=str(mjpg_avi), options={"probesize": "1"})

    def test_url_is_passed_as_written(self):
        with pytest.raises(SourceError, match=r"cannot open udp://127\.0\.0\.1:9/x"):
            VideoSource(path="udp://127.0.0.1:9/x", options={"timeout": "1000"}, timeout_s=0.5)

    def test_fps_override(self, mjpg_avi):
        src = VideoSource(path=str(mjpg_avi), fps=25, start_frame=2, max_frames=2)
        assert src.fps == 25.0
        assert [f.timestamp_s for f in src] == pytest.approx([2 / 25, 3 / 25])


# --------------------------------------------------------------------------- camera


class FakeCapture:
    """Stands in for cv2.VideoCapture: a script of read results."""

    def __init__(self, script):
        self.script = list(script)
        self.released = False

    def isOpened(self):
        return True

    def read(self):
        ok = self.script.pop(0) if self.script else False
        return (True, gradient()) if ok else (False, None)

    def set(self, prop, value):
        return True

    def get(self, prop):
        return 15.0

    def release(self):
        self.released = True


class TestCameraSource:
    def test_missing_camera(self):
        with pytest.raises(SourceError, match="camera 99 could not be opened"):
            CameraSource(index=99)

    def test_failed_reads_stop_the_stream(self, monkeypatch):
        fake = FakeCapture([True, False, True, True] + [False] * 10)
        monkeypatch.setattr(cv2, "VideoCapture", lambda index, api: fake)
        src = CameraSource(index=0, max_failures=3)
        assert src.fps == 15.0
        got = []
        with pytest.raises(SourceError, match="3 reads in a row failed"):
            for frame in src:
                got.append(frame)
        assert [f.index for f in got] == [0, 2, 3]
        ts = [f.timestamp_s for f in got]
        assert ts == sorted(ts)
        assert src.skipped == 3 and src.skipped_indices == [1, 4, 5]
        assert fake.released

    def test_max_frames(self, monkeypatch):
        fake = FakeCapture([True] * 10)
        monkeypatch.setattr(cv2, "VideoCapture", lambda index, api: fake)
        assert len(list(CameraSource(max_frames=4))) == 4
        assert fake.released

    def test_bad_settings(self):
        with pytest.raises(ConfigError, match="index"):
            CameraSource(index=-1)
        with pytest.raises(ConfigError, match="api"):
            CameraSource(api="quicktime")


# --------------------------------------------------------------------------- open_source


class TestOpenSource:
    def test_folder(self, tmp_path):
        for n in range(3):
            write_png(tmp_path / f"{n}.png", gradient(offset=n))
        with open_source(tmp_path, fps=5) as src:
            assert isinstance(src, FolderSource)
            frames = list(src)
        assert len(frames) == 3 and frames[1].timestamp_s == pytest.approx(0.2)

    def test_video(self, mjpg_avi):
        with open_source(str(mjpg_avi), max_frames=5) as src:
            assert isinstance(src, VideoSource)
            assert len(list(src)) == 5

    def test_camera_digits(self):
        with pytest.raises(SourceError, match="camera 99 could not be opened"):
            open_source("99")
        with pytest.raises(SourceError, match="camera 98 could not be opened"):
            open_source(98)

    def test_missing_path(self, tmp_path):
        with pytest.raises(SourceError, match="no such file"):
            open_source(str(tmp_path / "missing.mp4"))

    def test_single_image(self, tmp_path):
        write_png(tmp_path / "one.png", gradient())
        with pytest.raises(SourceError, match="single image"):
            open_source(str(tmp_path / "one.png"))

    def test_unknown_option(self, tmp_path):
        write_png(tmp_path / "0.png", gradient())
        with pytest.raises(ConfigError, match="bogus"):
            open_source(tmp_path, bogus=1)

    def test_registered_names(self):
        for name, cls in [("video", VideoSource), ("folder", FolderSource), ("camera", CameraSource)]:
            assert SOURCES.get(name) is cls


# --- hardening: sources that would block or blow up memory fail at once, with one line --------


def test_special_files_and_huge_camera_indices_are_refused(tmp_path):
    import os

    from flowavoid.frames.base import MAX_CAMERA_INDEX, open_source

    fifo = tmp_path / "clip.mp4"
    os.mkfifo(fifo)
    with pytest.raises(SourceError, match="special file"):
        open_source(str(fifo))  # FFmpeg would block on it where Ctrl-C cannot reach
    for spec in (str(MAX_CAMERA_INDEX + 1), "9" * 5000):
        with pytest.raises(SourceError, match=f"expected 0 to {MAX_CAMERA_INDEX}"):
            open_source(spec)


def test_a_stream_nobody_sends_to_times_out(tmp_path):
    import socket

    from flowavoid.frames.video import VideoSource

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # a free loopback port, nobody sending
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(SourceError, match="no data within 0.5 s"):
        VideoSource(path=f"udp://127.0.0.1:{port}", timeout_s=0.5)


def test_a_decompression_bomb_is_refused_from_its_header(tmp_path):
    import struct
    import zlib

    from flowavoid.errors import FormatError
    from flowavoid.frames.base import open_source
    from flowavoid.io.util import MAX_IMAGE_PIXELS, image_header_size, read_image

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    # 20000 x 20000 gray declared by a ~20 kB file: decoding it would take 400 MB (1.2 GB as BGR)
    bomb = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 20000, 20000, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0" * 20001 * 1000)) + chunk(b"IEND", b""))
    assert len(bomb) < 100_000 and image_header_size(bomb) == (20000, 20000) and 20000 ** 2 > MAX_IMAGE_PIXELS
    (tmp_path / "0.png").write_bytes(bomb)
    with pytest.raises(FormatError, match="declares 20000x20000 pixels"):
        read_image(tmp_path / "0.png")
    with pytest.raises(SourceError, match="no frame could be decoded"), open_source(str(tmp_path)) as src:
        list(src)
    import cv2

    ok, jpg = cv2.imencode(".jpg", np.zeros((30, 40, 3), np.uint8))
    ok2, bmp = cv2.imencode(".bmp", np.zeros((30, 40, 3), np.uint8))
    assert image_header_size(bytes(jpg)) == (40, 30) and image_header_size(bytes(bmp)) == (40, 30)


def test_ctrl_c_stops_the_wait_for_a_stream(tmp_path):
    """FFmpeg's wait swallows Ctrl-C; the source still stops within a round (0.5 s), not timeout_s."""
    import signal
    import subprocess
    import sys
    import time

    code = ("import sys, av; from flowavoid.frames.video import VideoSource\n"
            "print('ready', flush=True)\n"
            "try:\n    VideoSource(path='udp://127.0.0.1:9', timeout_s=60)\n"
            "except KeyboardInterrupt:\n    sys.exit(42)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"  # imports done
        time.sleep(1.0)  # now waiting in FFmpeg
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)  # far below timeout_s = 60
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 42


# ---------------------------------------------------------------------------- read-ahead
def test_read_ahead_gives_the_frames_in_order_and_raises_the_readers_error_in_place():
    from flowavoid.frames.base import ReadAhead

    def frames():
        yield from range(4)
        raise SourceError("the stream broke")

    got = []
    with pytest.raises(SourceError, match="broke"):
        with ReadAhead(frames(), depth=2) as ahead:
            for item in ahead:
                got.append(item)
    assert got == [0, 1, 2, 3]  # every frame before the failure, then the failure
    with pytest.raises(ValueError):
        ReadAhead(range(3), depth=0)


def test_read_ahead_reads_at_most_depth_frames_ahead_and_stops_when_closed():
    import threading
    import time

    from flowavoid.frames.base import ReadAhead

    read = []

    def frames():
        for i in range(1000):
            read.append(i)
            yield i

    ahead = ReadAhead(frames(), depth=3)
    first = next(iter(ahead))
    time.sleep(0.2)
    assert first == 0 and len(read) <= 1 + 3 + 1  # the one taken, the queue, one waiting to go in
    ahead.close()
    assert not any(t.name == "flowavoid-read-ahead" and t.is_alive() for t in threading.enumerate())
    assert len(read) < 10


def test_run_reads_a_recording_ahead_but_never_a_live_source(tmp_path):
    from flowavoid.frames.base import ReadAhead
    from flowavoid.pipeline import Pipeline
    from flowavoid.runner import run_pipeline

    used = []
    original = ReadAhead.__init__

    def spy(self, frames, depth=2):
        used.append(depth)
        original(self, frames, depth)

    images = [np.full((48, 64, 3), 10 * i, np.uint8) for i in range(4)]
    pipe = Pipeline.from_preset("default")
    import unittest.mock as mock

    with mock.patch.object(ReadAhead, "__init__", spy):
        summary = run_pipeline(ArraySource(images, fps=10.0), pipe, progress=False)
        assert used == [2] and summary["frames_read"] == 4
        live = ArraySource(images, fps=10.0)
        live.can_read_ahead = False
        run_pipeline(live, pipe, progress=False)
        assert used == [2]
    from flowavoid.sim.source import SimSource

    # a camera's frames would be stale, the simulator's truth would be a frame ahead
    assert not CameraSource.can_read_ahead and not SimSource.can_read_ahead and ArraySource.can_read_ahead


def test_read_ahead_iterated_again_after_its_end_gives_nothing_at_once():
    from flowavoid.frames.base import ReadAhead

    with ReadAhead(range(3), depth=1) as ahead:
        assert list(ahead) == [0, 1, 2]
        assert list(ahead) == []
