"""What `flowavoid run` leaves a user: a default folder, video at the source's size and time base."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from flowavoid.cli.app import app, default_run_folder
from flowavoid.demo import sim_clock
from flowavoid.errors import ConfigError
from flowavoid.frames.video import VideoSource
from flowavoid.io.video import VideoWriter
from flowavoid.testing import shift_image, textured_image
from flowavoid.viz.output import output_image, output_size


def _clip(path, n=12, fps=15.0, size=(426, 240)):
    base = textured_image(size[1], size[0], seed=3)
    with VideoWriter(path, fps=30) as writer:  # told 30 fps; the timestamps say 15
        for i in range(n):
            writer.write(shift_image(base, 1.0 * i, 0.3 * i), timestamp_s=i / fps)
    return path


def test_run_without_out_writes_the_default_folder_at_source_size_and_time(tmp_path, monkeypatch):
    _clip(tmp_path / "clip.mp4")
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["run", "clip.mp4", "--quiet", "--max-width", "160"])
    assert res.exit_code == 0, res.output
    folder = tmp_path / "flowavoid-out" / "clip"
    assert "flowavoid-out/clip" in res.output
    assert {p.name for p in folder.iterdir()} >= {"annotated.mp4", "events.jsonl", "summary.json"}
    src = VideoSource(path=str(folder / "annotated.mp4"))
    frames = list(src)
    # drawn on the source frame (426x240), not the 160-px processing frame; the clip's 15 fps kept
    assert frames[0].size == (426, 240)
    assert src.fps == pytest.approx(15.0, rel=0.05)
    assert frames[1].timestamp_s - frames[0].timestamp_s == pytest.approx(1 / 15, abs=2e-3)


def test_out_width_sets_the_annotated_size(tmp_path, monkeypatch):
    _clip(tmp_path / "clip.mp4", n=4)
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["run", "clip.mp4", "--quiet", "--out", "big.mp4", "--out-width", "640"])
    assert res.exit_code == 0, res.output
    assert next(iter(VideoSource(path=str(tmp_path / "big.mp4")))).size == (640, 360)


def test_video_length_comes_from_the_container(tmp_path):
    path = _clip(tmp_path / "clip.mp4", n=9)
    assert VideoSource(path=str(path)).length() == 9
    assert VideoSource(path=str(path), max_frames=4).length() == 4


@pytest.mark.parametrize(("source", "name"), [("videos/flight 1.mp4", "flight-1"), ("0", "camera0"),
                                              ("data/seq/", "seq"), ("sim:park", "sim-park")])
def test_default_folder_names(source, name):
    assert default_run_folder(source).as_posix() == f"flowavoid-out/{name}"


def test_output_size_and_image():
    assert output_size(854, 480, None) == (854, 480)
    assert output_size(854, 480, 427) == (428, 240)
    with pytest.raises(ConfigError, match="out_width"):
        output_size(854, 480, 10)
    from flowavoid.types import Frame

    source = Frame(np.zeros((240, 426, 3), np.uint8), 0.0, index=7)
    small = Frame(np.zeros((90, 160, 3), np.uint8), 0.0, index=7)
    assert output_image(source, SimpleNamespace(frame=small)).shape == (240, 426, 3)
    other = Frame(np.zeros((240, 426, 3), np.uint8), 0.0, index=8)  # not the result's frame: fall back
    assert output_image(other, SimpleNamespace(frame=small)).shape == (90, 160, 3)


def test_sim_clock_reads_simulated_time():
    env = SimpleNamespace(state=None)
    clock = sim_clock(env)
    assert clock() == 0.0
    env.state = SimpleNamespace(time_s=2.5)
    assert clock() == 2.5


def test_backends_output_is_clean():
    import re

    res = CliRunner().invoke(app, ["backends", "all"], terminal_width=200)
    assert res.exit_code == 0, res.output
    text = res.output
    assert "PydanticUndefined" not in text and "path (required)" in text
    assert not re.search(r":(func|class|meth|mod|attr):`", text) and "``" not in text
    assert not re.search(r"\d\.\d{6,}", text), re.search(r".{30}\d\.\d{6,}.{10}", text)
    assert re.search(r"use_post_proc: (on|off)", text)


def test_flags_read_as_flags_in_help():
    res = CliRunner().invoke(app, ["run", "--help"], terminal_width=120)
    assert res.exit_code == 0
    assert "--quiet" in res.output and "<bool>" not in res.output


def test_setting_text_formats():
    from pydantic_core import PydanticUndefined

    from flowavoid.cli.app import plain_text, setting_text

    assert setting_text("dt_s", 1 / 30) == "dt_s = 0.03333"
    assert setting_text("speed", 3.0) == "speed = 3.0"
    assert setting_text("arm", False) == "arm: off"
    assert setting_text("path", PydanticUndefined) == "path (required)"
    assert setting_text("signs", (1.0, -1.0)) == "signs = (1.0, -1.0)"
    assert plain_text("uses :func:`time.monotonic` and ``run demo``") == "uses monotonic and run demo"


def test_flight_recording_keeps_the_frames_time_base(tmp_path):
    """raw.mp4 carries each frame's own timestamp (a 15 fps source replays at 15 fps, not record_fps)."""
    from flight_helpers import make_pipeline

    from flowavoid.avoidance.supervisor import SafetySupervisor
    from flowavoid.fly import fly
    from flowavoid.frames.base import SOURCES
    from flowavoid.vehicles.dryrun import DryRunVehicle

    vehicle = DryRunVehicle(source=SOURCES.create("demo", frames=12, width=160, height=120, fps=15.0),
                            takeoff_height_m=0.5, land_speed_mps=3.0)
    stamps = []

    def on_step(step):
        if step.new_frame and step.frame is not None:
            stamps.append(step.frame.timestamp_s)

    fly(vehicle, make_pipeline(), SafetySupervisor(), record_dir=tmp_path, control_rate_hz=None,
        handle_signals=False, on_step=on_step, record_fps=30.0)
    src = VideoSource(path=str(tmp_path / "raw.mp4"))
    got = [f.timestamp_s for f in src]
    assert len(got) == len(stamps) >= 5
    assert got == pytest.approx([t - stamps[0] for t in stamps], abs=2e-3)
    assert src.fps == pytest.approx(1.0 / np.median(np.diff(stamps)), rel=0.05)


def test_ground_station_picture_is_drawn_on_the_source_frame(tmp_path):
    """The page's picture is the source frame annotated (capped at 640 px), not the 160-px processing copy."""
    from flight_helpers import make_pipeline

    from flowavoid.avoidance.supervisor import SafetySupervisor
    from flowavoid.fly import fly
    from flowavoid.frames.base import SOURCES
    from flowavoid.vehicles.dryrun import DryRunVehicle

    class Station:
        def __init__(self):
            self.sizes = []

        def bind_estop(self, estop):
            pass

        def publish(self, image=None, state=None):
            if image is not None:
                self.sizes.append((image.shape[1], image.shape[0]))

    station = Station()
    vehicle = DryRunVehicle(source=SOURCES.create("demo", frames=8, width=320, height=240),
                            takeoff_height_m=0.5, land_speed_mps=3.0)
    fly(vehicle, make_pipeline(), SafetySupervisor(), groundstation=station, control_rate_hz=None,
        handle_signals=False)
    assert station.sizes and set(station.sizes[1:]) == {(320, 240)}
