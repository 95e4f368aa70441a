"""Outputs never destroy data: flowavoid.io.paths and the commands that use it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flowavoid.cli import main
from flowavoid.errors import OutputPathError
from flowavoid.io.paths import atomic_write_text, check_output_dir, check_outputs, same_file, writable_target


def _video(path: Path, frames: int = 4) -> Path:
    from flowavoid.io.video import VideoWriter

    rng = np.random.default_rng(0)
    with VideoWriter(path, fps=10) as w:
        for _ in range(frames):
            w.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    return path


def test_output_that_is_an_input_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "in.mp4"
    src.write_bytes(b"x")
    with pytest.raises(OutputPathError, match="also an input"):
        check_outputs({"--out": src}, inputs=[str(src)], overwrite=True)
    link = tmp_path / "alias.mp4"
    os.link(src, link)  # a hard link is the same file under another name
    with pytest.raises(OutputPathError, match="also an input"):
        check_outputs({"--out": link}, inputs=[src], overwrite=True)
    with pytest.raises(OutputPathError, match="also an input"):
        check_outputs({"--out": tmp_path / "sub" / ".." / "in.mp4"}, inputs=[src], overwrite=True)


def test_output_inside_an_input_folder_is_refused(tmp_path: Path) -> None:
    (tmp_path / "frames").mkdir()
    with pytest.raises(OutputPathError, match="inside the input folder"):
        check_outputs({"--plot": tmp_path / "frames" / "plot.png"}, inputs=[tmp_path / "frames"])


def test_two_outputs_on_one_file_are_refused(tmp_path: Path) -> None:
    with pytest.raises(OutputPathError, match="--out"):
        check_outputs({"--out": tmp_path / "a", "--events": tmp_path / "." / "a"})


def test_existing_file_needs_overwrite(tmp_path: Path) -> None:
    target = tmp_path / "s.json"
    target.write_text("keep")
    with pytest.raises(OutputPathError, match="--overwrite"):
        check_outputs({"--summary": target})
    assert check_outputs({"--summary": target}, overwrite=True) == {"--summary": target}
    assert target.read_text() == "keep"  # checking writes nothing


def test_symlinks_and_special_files_are_refused_even_with_overwrite(tmp_path: Path) -> None:
    real = tmp_path / "real.json"
    real.write_text("keep")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    with pytest.raises(OutputPathError, match="symlink"):
        writable_target(link, overwrite=True)
    with pytest.raises(OutputPathError, match="special file"):
        writable_target("/dev/null", overwrite=True)
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(OutputPathError, match="special file"):
        check_outputs({"--events": fifo}, overwrite=True)
    with pytest.raises(OutputPathError, match="folder"):
        writable_target(tmp_path, overwrite=True)
    with pytest.raises(OutputPathError, match="symlink"):
        atomic_write_text(link, "new")
    assert real.read_text() == "keep" and link.is_symlink()


def test_atomic_write_replaces_whole_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "deep" / "summary.json"
    atomic_write_text(target, "one")
    atomic_write_text(target, "two")
    assert target.read_text() == "two"
    assert sorted(p.name for p in target.parent.iterdir()) == ["summary.json"]
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


def test_output_dir_checks(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert check_output_dir(out, names=["a.json"]) == out
    out.mkdir()
    (out / "a.json").write_text("x")
    with pytest.raises(OutputPathError, match="--overwrite"):
        check_output_dir(out, names=["a.json"])
    check_output_dir(out, names=["a.json"], overwrite=True)
    with pytest.raises(OutputPathError, match="input"):
        check_output_dir(out, inputs=[out])
    assert same_file(out / "a.json", out / ".." / "out" / "a.json")


def test_run_refuses_to_overwrite_its_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = _video(tmp_path / "in.mp4")
    before = src.read_bytes()
    assert main(["run", str(src), "--out", str(src), "--quiet"]) == 2
    assert src.read_bytes() == before
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "also an input" in err[0]
    assert main(["run", str(src), "--out", str(tmp_path / "o.mp4"), "--events", str(tmp_path / "o.mp4"),
                 "--quiet"]) == 2
    assert not (tmp_path / "o.mp4").exists()


def test_run_overwrite_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = _video(tmp_path / "in.mp4")
    summary = tmp_path / "s.json"
    summary.write_text("old")
    assert main(["run", str(src), "--summary", str(summary), "--quiet"]) == 2
    assert summary.read_text() == "old"
    assert main(["run", str(src), "--summary", str(summary), "--quiet", "--overwrite"]) == 0
    assert json.loads(summary.read_text())["frames_read"] == 4


def _run_and_signal(summary: Path, events: Path, sig: int) -> int:
    """Start ``flowavoid run demo``, send ``sig`` once frames flow; its exit status."""
    # A shell that starts jobs in the background (CI runners, nohup) hands them SIGINT ignored, and
    # Python then installs no Ctrl-C handler: restore it, as a terminal's foreground job has it.
    code = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from flowavoid.cli import main; "
            f"sys.exit(main(['run', 'demo', '--summary', {str(summary)!r}, '--events', {str(events)!r}, '--quiet', "
            "'--overwrite']))")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:  # until frames flow
            if events.exists() and events.read_text().count("\n") >= 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before it could be stopped"
        proc.send_signal(sig)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "status", "why"), [(signal.SIGTERM, 143, "stopped"), (signal.SIGINT, 130, "interrupted")])
def test_run_writes_the_summary_when_interrupted(tmp_path: Path, sig: int, status: int, why: str) -> None:
    """SIGTERM and Ctrl-C during a run still leave a summary saying so.  On a loaded machine the
    short demo clip can end between the check and the signal (exit 0, a normal summary): then the
    run is tried again, at most three times in all."""
    summary, events = tmp_path / "s.json", tmp_path / "e.jsonl"
    for _attempt in range(3):
        events.unlink(missing_ok=True)
        returncode = _run_and_signal(summary, events, sig)
        if not (returncode == 0 and json.loads(summary.read_text()).get("error") is None):
            break
    assert returncode == status
    data = json.loads(summary.read_text())
    assert data["error"].startswith(why) and data["frames_read"] >= 2
