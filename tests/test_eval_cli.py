"""``flowavoid eval flow|detect`` and ``flowavoid bench`` through typer's test runner."""

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from flowavoid.errors import ConfigError, FormatError, SourceError
from flowavoid.evaluation.cli import bench_command, eval_app
from flowavoid.evaluation.testdata import write_shift_flow_dataset
from flowavoid.flow.base import FLOW_BACKENDS, DenseFlowBackend, as_gray
from flowavoid.testing import textured_image

ZERO, DIS = "_test_cli_zero", "_test_cli_dis"
runner = CliRunner()


class ZeroFlow(DenseFlowBackend):
    def compute(self, prev, nxt):
        a, _ = self.check_pair(prev, nxt)
        return self.wrap(np.zeros((*a.shape[:2], 2), np.float32), self.name)


class DisFlow(DenseFlowBackend):
    def compute(self, prev, nxt):
        import cv2

        self.check_pair(prev, nxt)
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        return self.wrap(dis.calc(as_gray(prev), as_gray(nxt), None), self.name)


@pytest.fixture(autouse=True)
def test_backends(monkeypatch):
    FLOW_BACKENDS.names()  # load the built-ins into the real table before swapping it
    monkeypatch.setattr(FLOW_BACKENDS, "_members", dict(FLOW_BACKENDS._members))
    FLOW_BACKENDS.register(ZERO)(ZeroFlow)
    FLOW_BACKENDS.register(DIS)(DisFlow)


@pytest.fixture
def shift_data(tmp_path):
    return write_shift_flow_dataset(tmp_path / "flowdata", shift_px=(3.0, 4.0), n_frames=3)


def _bench_app():
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command("bench")(bench_command)

    @app.callback()
    def _root():
        """(a group, as in the main CLI)"""

    return app


def test_eval_flow_prints_a_table_and_writes_the_json(shift_data, tmp_path):
    out = tmp_path / "flow.json"
    result = runner.invoke(eval_app, ["flow", str(shift_data), "--format", "folder", "--backends", f"{ZERO},{DIS}",
                                      "--per-pair", "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert ZERO in result.output and DIS in result.output and "5.000" in result.output
    assert "shift/00001" in result.output  # --per-pair rows
    data = json.loads(out.read_text())
    assert set(data) == {"rows", "summary"}
    assert data["summary"][ZERO]["epe"] == 5.0
    assert data["summary"][DIS]["epe"] < 0.2


@pytest.mark.parametrize("args, error, message", [
    (["--format", "middlebury"], FormatError, "frame10"),
    (["--format", "davis"], ConfigError, "format"),
    (["--format", "folder", "--pass", "final"], ConfigError, "Sintel"),
    (["--format", "folder", "--backends", "no_such"], LookupError, "expected one of"),
])
def test_eval_flow_bad_input_raises_the_package_errors(shift_data, args, error, message):
    result = runner.invoke(eval_app, ["flow", str(shift_data), *args])
    assert result.exit_code != 0
    assert isinstance(result.exception, error), result.exception
    assert message in str(result.exception)


def test_eval_flow_bad_flo_and_missing_folder(shift_data, tmp_path):
    flo = sorted((shift_data / "shift" / "flow").glob("*.flo"))[0]
    flo.write_bytes(flo.read_bytes()[:100])  # truncated
    result = runner.invoke(eval_app, ["flow", str(shift_data), "--format", "folder", "--backends", ZERO])
    assert isinstance(result.exception, FormatError) and "truncated" in str(result.exception)
    result = runner.invoke(eval_app, ["flow", str(tmp_path / "nowhere"), "--format", "folder"])
    assert isinstance(result.exception, SourceError)


def _static_mask_dataset(root):
    """Folder layout: a fixed background; a textured square enters after 25 frames; masks every frame."""
    from flowavoid.io.folder import write_folder_frame

    h, w = 96, 128
    background = textured_image(h, w, seed=11)
    patch = 255 - textured_image(24, 24, seed=12)
    rng = np.random.default_rng(0)
    for t in range(40):
        img = np.clip(background.astype(np.int16) + rng.integers(-2, 3, background.shape), 0, 255).astype(np.uint8)
        mask = np.zeros((h, w), bool)
        if t >= 25:
            x = 4 + 5 * (t - 25)
            img[30:54, x:x + 24] = patch
            mask[30:54, x:x + 24] = True
        write_folder_frame(root / "static", f"{t:05d}", img, mask=mask)
    return root


def test_eval_detect_with_a_background_subtractor(tmp_path):
    data = _static_mask_dataset(tmp_path / "masks")
    out = tmp_path / "detect.json"
    result = runner.invoke(eval_app, ["detect", str(data), "--format", "folder", "--pipeline", "baseline",
                                      "--flow", ZERO, "--detector", "knn", "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert "knn" in result.output and "static" in result.output
    data = json.loads(out.read_text())
    assert [row["sequence"] for row in data["rows"]] == ["static"]
    assert data["summary"]["J"] > 0.85  # empty frames agree exactly; the square is found once it enters
    assert data["summary"]["recall"] > 0.9 and data["summary"]["precision"] > 0.9


def test_eval_detect_config_errors_come_before_any_data_is_read(tmp_path):
    missing = tmp_path / "nowhere"
    result = runner.invoke(eval_app, ["detect", str(missing), "--pipeline", "baseline", "--flow", ZERO,
                                      "--detector", "no_such"])
    assert isinstance(result.exception, ConfigError) and "detection.name" in str(result.exception)
    result = runner.invoke(eval_app, ["detect", str(missing), "--pipeline", "baseline", "--flow", ZERO,
                                      "--format", "sintel"])
    assert isinstance(result.exception, ConfigError) and "format" in str(result.exception)
    result = runner.invoke(eval_app, ["detect", str(missing), "--pipeline", "baseline", "--flow", ZERO,
                                      "--format", "folder"])
    assert isinstance(result.exception, SourceError)


def test_bench_command_prints_and_writes_json(tmp_path):
    cfg = tmp_path / "default.toml"
    cfg.write_text(f'base = "default"\n[flow]\nname = "{ZERO}"\n')
    out = tmp_path / "bench.json"
    result = runner.invoke(_bench_app(), ["bench", "--size", "96x64", "--frames", "4", "--repeats", "1",
                                          "--pipelines", str(cfg), "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert "default" in result.output and "fps" in result.output and "detection" in result.output
    data = json.loads(out.read_text())
    assert set(data) == {"rows", "ratio_default_vs_baseline"} and data["ratio_default_vs_baseline"] is None


@pytest.mark.parametrize("size", ["640", "640x", "big", "10x10"])
def test_bench_command_rejects_a_bad_size(size):
    result = runner.invoke(_bench_app(), ["bench", "--size", size, "--frames", "3"])
    assert isinstance(result.exception, ConfigError) and "--size" in str(result.exception)


def test_bench_command_rejects_too_few_frames_before_running():
    result = runner.invoke(_bench_app(), ["bench", "--frames", "1"])
    assert result.exit_code == 2  # a usage error from the option's bounds, before anything runs
    assert "--frames" in result.output


def test_main_prints_one_line_and_exits_2(shift_data, capsys):
    from flowavoid.cli import main

    code = main(["eval", "flow", str(shift_data / "nowhere"), "--format", "folder"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:")
