"""The command line as a user meets it: outputs, one-line errors, exit codes."""

import json

import cv2
import pytest

from flowavoid.cli import main
from flowavoid.testing import shift_image, textured_image


def run(capsys, *args):
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def write_folder(path, n=8, size=(96, 128), corrupt=None, resize_at=None):
    path.mkdir(parents=True, exist_ok=True)
    base = textured_image(size[0] + 40, size[1] + 40, seed=1)
    for i in range(n):
        img = shift_image(base, 1.5 * i, 0.5 * i)[:size[0], :size[1]]
        if resize_at is not None and i >= resize_at:
            img = cv2.resize(img, (size[1] // 2, size[0] // 2))
        p = path / f"{i:05d}.png"
        if corrupt is not None and i == corrupt:
            p.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
        else:
            cv2.imwrite(str(p), img)
    return path


def test_backends_lists_every_flow_backend_with_settings(capsys):
    code, out, _ = run(capsys, "backends")
    assert code == 0
    for name in ("pyrlk", "farneback", "dense_lk", "rlof", "dis_fast", "tvl1", "deepflow", "pcaflow"):
        assert name in out
    assert "max_corners" in out  # settings and defaults are shown
    code, out, _ = run(capsys, "backends", "all")
    assert code == 0 and "residual" in out and "kalman" in out


def test_demo_flies_the_simulated_park_and_writes_its_outputs(tmp_path, capsys):
    code, out, err = run(capsys, "demo", "--out", str(tmp_path / "o"), "--seconds", "2", "--quiet")
    assert code == 0, err
    for name in ("annotated.mp4", "events.jsonl", "summary.json", "plot.png", "snapshot.png", "raw.mp4"):
        assert (tmp_path / "o" / name).stat().st_size > 0
    events = [json.loads(line) for line in (tmp_path / "o" / "events.jsonl").read_text().splitlines()]
    assert len(events) >= 25 and {"detections", "command", "supervisor", "sent"} <= set(events[-1])
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["frames"] >= 25 and summary["vehicle_info"]["collided"] is False
    assert summary["motion_commands_on_stale_video"] == 0
    from flowavoid.frames.video import VideoSource

    assert len(list(VideoSource(path=str(tmp_path / "o" / "annotated.mp4")))) == summary["frames"]
    assert "annotated.mp4" in out


def test_run_on_a_folder_with_a_corrupt_frame_skips_it(tmp_path, capsys):
    folder = write_folder(tmp_path / "clip", corrupt=4)
    ev = tmp_path / "ev.jsonl"
    code, _, err = run(capsys, "run", str(folder), "--out", str(tmp_path / "a.mp4"), "--events", str(ev),
                       "--summary", str(tmp_path / "s.json"), "--quiet")
    assert code == 0
    assert "skipped frame 4" in err
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["skipped_indices"] == [4] and summary["frames_read"] == 7
    from flowavoid.frames.video import VideoSource

    assert len(list(VideoSource(path=str(tmp_path / "a.mp4")))) == 6


def test_frames_that_change_size_stop_cleanly_with_valid_outputs(tmp_path, capsys):
    folder = write_folder(tmp_path / "clip", resize_at=5)
    ev = tmp_path / "ev.jsonl"
    video = tmp_path / "a.mp4"
    code, _, err = run(capsys, "run", str(folder), "--out", str(video), "--events", str(ev), "--quiet")
    assert code == 2
    lines = err.strip().splitlines()
    assert lines[-1].startswith("error:") and "frame 5" in lines[-1] and "Traceback" not in err
    from flowavoid.io.events import read_events
    from flowavoid.frames.video import VideoSource

    assert len(read_events(ev)) == 4  # whole lines only
    assert len(list(VideoSource(path=str(video)))) == 4  # the video was finalised


@pytest.mark.parametrize("args, message", [
    (["run", "no/such/clip.mp4"], "no such file"),
    (["run", "demo", "--flow", "nope"], "unknown flow backend 'nope'"),
    (["run", "demo", "--set", "preprocess.max_width=3"], "preprocess.max_width"),
    (["compare", "demo", "--flows", "pyrlk"], "sparse backend"),
    (["backends", "nope"], "unknown role"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    code, _, err = run(capsys, *args)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and message in err and "Traceback" not in err


def test_bad_config_file_names_the_key(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[detection]\nname = \"residual\"\n[detection.params]\nk_mad = -1\n")
    code, _, err = run(capsys, "run", "demo", "--config", str(cfg), "--max-frames", "3", "--quiet")
    assert code == 2 and "detection.params.k_mad" in err


def test_empty_folder_and_non_video(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    code, _, err = run(capsys, "run", str(tmp_path / "empty"))
    assert code == 2 and "no image" in err.lower()
    fake = tmp_path / "fake.mp4"
    fake.write_text("not a video")
    code, _, err = run(capsys, "run", str(fake))
    assert code == 2 and "fake.mp4" in err


def test_debug_shows_the_traceback(capsys):
    with pytest.raises(Exception, match="no such file"):
        main(["run", "no/such/clip.mp4", "--debug"])


def test_compare_renders_side_by_side(tmp_path, capsys):
    out = tmp_path / "cmp.mp4"
    code, stdout, err = run(capsys, "compare", "demo", "--flows", "farneback,dis_fast", "--out", str(out),
                            "--max-frames", "4", "--quiet")
    assert code == 0, err
    from flowavoid.frames.video import VideoSource

    frames = list(VideoSource(path=str(out)))
    assert len(frames) == 3 and frames[0].width > 320  # input + two backends tiled


def test_demo_keeps_an_earlier_demo_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "summary.json").write_text("earlier")
    code, _, err = run(capsys, "demo", "--out", str(out), "--seconds", "2", "--quiet")
    assert code == 2 and "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert (out / "summary.json").read_text() == "earlier"
    (tmp_path / "file").write_text("x")
    code, _, err = run(capsys, "demo", "--out", str(tmp_path / "file"), "--quiet")
    assert code == 2 and "expected a folder" in err
