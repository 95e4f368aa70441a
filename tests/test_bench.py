"""bench(): exact JSON shape, alternating rounds, real video decoding; and the report generator."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from flowavoid.errors import ConfigError, SourceError
from flowavoid.evaluation import bench as bench_module
from flowavoid.evaluation.bench import BENCH_STAGES, bench, json_ready, parse_size, resolve_pipeline, write_json
from flowavoid.flow.base import FLOW_BACKENDS, DenseFlowBackend, as_gray

REPO_ROOT = Path(__file__).resolve().parent.parent
FAST, DIS = "_test_bench_zero", "_test_bench_dis"


class ZeroFlow(DenseFlowBackend):
    sizes: list = []

    def compute(self, prev, nxt):
        a, _ = self.check_pair(prev, nxt)
        type(self).sizes.append(a.shape[:2])
        return self.wrap(np.zeros((*a.shape[:2], 2), np.float32), self.name)


class DisFlow(DenseFlowBackend):
    def compute(self, prev, nxt):
        import cv2

        self.check_pair(prev, nxt)
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
        return self.wrap(dis.calc(as_gray(prev), as_gray(nxt), None), self.name)


@pytest.fixture
def configs(tmp_path, monkeypatch):
    """TOML pipelines named default and baseline, on test flow backends (registered in a copy of the table)."""
    FLOW_BACKENDS.names()
    monkeypatch.setattr(FLOW_BACKENDS, "_members", dict(FLOW_BACKENDS._members))
    FLOW_BACKENDS.register(FAST)(ZeroFlow)
    FLOW_BACKENDS.register(DIS)(DisFlow)
    default = tmp_path / "default.toml"
    default.write_text(f'base = "default"\n[flow]\nname = "{FAST}"\n')
    baseline = tmp_path / "baseline.toml"
    baseline.write_text(f'base = "baseline"\n[flow]\nname = "{DIS}"\n')
    return [str(default), str(baseline)]


def test_tiny_demo_gives_the_exact_json_shape_and_a_positive_ratio(configs):
    out = bench(None, (160, 120), 6, configs, 1)
    assert set(out) == {"rows", "ratio_default_vs_baseline"}
    assert [r["pipeline"] for r in out["rows"]] == ["default", "baseline"]
    for row in out["rows"]:
        assert set(row) == {"pipeline", "fps", "ms_p50", "ms_p99", "stages"}
        assert list(row["stages"]) == list(BENCH_STAGES)
        assert set(BENCH_STAGES) == {"decode", "preprocess", "flow", "egomotion", "detection", "tracking", "threat",
                                     "planning", "total"}
        for stats in row["stages"].values():
            assert set(stats) == {"ms_p50", "ms_p99"} and 0 <= stats["ms_p50"] <= stats["ms_p99"]
        assert row["stages"]["total"] == {"ms_p50": row["ms_p50"], "ms_p99": row["ms_p99"]}
        assert row["fps"] == pytest.approx(1000.0 / row["ms_p50"], rel=1e-3)
        assert row["stages"]["decode"]["ms_p50"] > 0  # real decoding happened
    fps = {r["pipeline"]: r["fps"] for r in out["rows"]}
    assert out["ratio_default_vs_baseline"] > 0
    assert out["ratio_default_vs_baseline"] == pytest.approx(fps["default"] / fps["baseline"], rel=1e-2)
    json.dumps(out, allow_nan=False)


def test_rounds_alternate_and_every_pass_decodes_the_h264_clip(configs, monkeypatch):
    calls = []
    original = bench_module._one_pass

    def spy(pipeline, open_clip, size, n_frames, samples, read_ahead=0):
        with open_clip() as src:
            calls.append((pipeline.name, samples is not None, type(src).__name__, getattr(src, "path", None)))
        return original(pipeline, open_clip, size, n_frames, samples, read_ahead)

    monkeypatch.setattr(bench_module, "_one_pass", spy)
    bench(None, (96, 64), 4, configs, 3)
    order = [(name, timed) for name, timed, _, _ in calls]
    assert order == [("default", False), ("baseline", False),  # warm-up, untimed
                     ("default", True), ("baseline", True),
                     ("baseline", True), ("default", True),
                     ("default", True), ("baseline", True)]
    assert {kind for _, _, kind, _ in calls} == {"VideoSource"}
    assert len({str(p) for _, _, _, p in calls}) == 1 and str(calls[0][3]).endswith(".mp4")
    assert not Path(calls[0][3]).exists()  # the temporary clip is removed afterwards


def test_a_source_is_read_each_round_and_resized(configs, tmp_path):
    import cv2

    from flowavoid.testing import shift_image, textured_image

    folder = tmp_path / "clip"
    folder.mkdir()
    base = textured_image(80, 100, seed=3)
    for i in range(5):
        cv2.imwrite(str(folder / f"{i:03d}.png"), shift_image(base, i, 0))
    ZeroFlow.sizes = []
    out = bench(str(folder), "160x120", 10, configs[:1], 2)  # fewer frames than asked: all of them
    assert [r["pipeline"] for r in out["rows"]] == ["default"]
    assert out["ratio_default_vs_baseline"] is None  # no baseline measured
    assert set(ZeroFlow.sizes) == {(120, 160)}
    assert len(ZeroFlow.sizes) == (4 - 1) + 2 * (5 - 1)  # warm-up pass of 4 frames, then 2 rounds of 5


def test_threads_restored(configs):
    import cv2

    cv2.setNumThreads(2)
    bench(None, (64, 48), 3, configs[:1], 1)
    assert cv2.getNumThreads() == 2


@pytest.mark.parametrize("text, expected", [("640x480", (640, 480)), (" 320X240 ", (320, 240)), ((64, 48), (64, 48))])
def test_parse_size(text, expected):
    assert parse_size(text) == expected


@pytest.mark.parametrize("text", ["640", "640x", "axb", "0x480", "640x480x3", "20x20", "-640x480"])
def test_parse_size_rejects_malformed(text):
    with pytest.raises(ConfigError, match="size"):
        parse_size(text)


def test_errors_name_the_problem(configs, tmp_path):
    with pytest.raises(ConfigError, match="frames"):
        bench(None, (64, 48), 1, configs, 1)
    with pytest.raises(ConfigError, match="repeats"):
        bench(None, (64, 48), 3, configs, 0)
    with pytest.raises(ConfigError, match="same label|share the label"):
        bench(None, (64, 48), 3, [configs[0], configs[0]], 1)
    with pytest.raises(ConfigError, match="preset"):
        bench(None, (64, 48), 3, ["no_such_preset"], 1)
    with pytest.raises(ConfigError, match="not found"):
        bench(None, (64, 48), 3, [str(tmp_path / "missing.toml")], 1)
    with pytest.raises(ConfigError, match="pipelines"):
        bench(None, (64, 48), 3, " , ", 1)
    with pytest.raises(SourceError):
        bench(str(tmp_path / "no_such_clip.mp4"), (64, 48), 3, configs[:1], 1)


def test_resolve_pipeline_labels(configs):
    label, config = resolve_pipeline(configs[1])
    assert label == "baseline" and config.flow.name == DIS
    label, config = resolve_pipeline(config.model_copy(update={"name": "mine"}))
    assert label == "mine"


def test_real_presets_when_the_backends_are_registered():
    assert {"farneback", "dis_fast"} <= set(FLOW_BACKENDS.names()), "built-in flow backends missing (flow/dense.py)"
    out = bench(None, (160, 120), 6, ("default", "baseline"), 1)
    assert [r["pipeline"] for r in out["rows"]] == ["default", "baseline"]
    assert out["ratio_default_vs_baseline"] > 0


def test_json_helpers_turn_nan_into_null(tmp_path):
    data = {"a": float("nan"), "b": [np.float32(1.5), (1, np.int64(2))], "c": float("inf")}
    assert json_ready(data) == {"a": None, "b": [1.5, [1, 2]], "c": None}
    path = write_json(tmp_path / "sub" / "x.json", data)
    assert json.loads(path.read_text()) == {"a": None, "b": [1.5, [1, 2]], "c": None}


# --------------------------------------------------------------------------------------------
# The report generator
# --------------------------------------------------------------------------------------------


def _load_script(name):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", REPO_ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


MACHINE = {"cpu": "Test CPU @ 2.0GHz", "cores": 2, "usable_cores": 2, "opencv": "9.9.9", "numpy": "1.0",
           "python": "3.11.0", "platform": "Linux-test"}
DATE = "2030-01-02T03:04:05+00:00"


def _meta(name, kind, commands, result, **extra):
    return {"benchmark": name, "kind": kind, "title": f"Title of {name}", "commands": commands,
            "suite_command": "python benchmarks/run_all.py", "date": DATE, "machine": MACHINE, "quick": False,
            "settings": extra.pop("settings", {}), "result": result, "failures": extra.pop("failures", [])}


@pytest.fixture
def results(tmp_path):
    res = tmp_path / "results"
    flow_cmd = "flowavoid eval flow ../shared/data/middlebury --format middlebury --backends fastflow,slowflow,lk"
    write_json(res / "flow_middlebury.json", _meta("flow_middlebury", "flow", [flow_cmd], {
        "rows": [{"backend": "fastflow", "sequence": "Grove2", "epe": 0.8, "ms": 3.0},
                 {"backend": "slowflow", "sequence": "Grove2", "epe": 0.2, "ms": 300.0},
                 {"backend": "lk", "sequence": "Grove2", "epe": 0.05, "ms": 1.0}],
        "summary": {"fastflow": {"epe": 0.8, "ms": 3.0}, "slowflow": {"epe": 0.2, "ms": 300.0},
                    "lk": {"epe": 0.05, "ms": 1.0}}},
        settings={"kinds": {"fastflow": "dense", "slowflow": "dense", "lk": "sparse"}, "reference_only": ["slowflow"]},
        failures=[{"backend": "broken", "error": "ShapeError: bad | size"}]))
    det_cmd = "flowavoid eval detect ../shared/data/davis --format davis --pipeline baseline"
    summary = {"J": 0.31, "F": None, "precision": 0.5, "recall": 0.25, "fps": 12.5}
    write_json(res / "detect_davis.json", _meta("detect_davis", "detect", [det_cmd], {"runs": [
        {"label": "baseline", "preset": "baseline", "detector": "baseline", "flow": "farneback",
         "result": {"rows": [{"sequence": "dog", "J": 0.31, "F": None, "precision": 0.5, "recall": 0.25, "fps": 12.5}],
                    "summary": summary, "pipeline": "baseline", "format": "davis"}},
        {"label": "default", "preset": "default", "detector": "baseline", "flow": "dis_fast",
         "result": {"rows": [{"sequence": "dog", "J": 0.4, "F": None, "precision": 0.6, "recall": 0.3, "fps": 80.0}],
                    "summary": {**summary, "J": 0.4, "fps": 80.0}, "pipeline": "default", "format": "davis"}}]}))
    cdnet_summary = {"J": None, "F": 0.8, "precision": 0.7, "recall": 0.9, "fps": 200.0}
    write_json(res / "detect_cdnet_highway.json", _meta("detect_cdnet_highway", "detect", ["flowavoid eval detect x"], {
        "runs": [{"label": "knn", "preset": "baseline", "detector": "knn", "flow": None,
                  "result": {"rows": [{"sequence": "highway", **cdnet_summary}], "summary": cdnet_summary,
                             "pipeline": "baseline", "format": "cdnet"}}]}))
    stages = {s: {"ms_p50": 1.0, "ms_p99": 2.0} for s in BENCH_STAGES}
    bench_cmd = "flowavoid bench --size 640x480 --frames 120 --pipelines default,baseline --repeats 3"
    write_json(res / "bench_640x480.json", _meta("bench_640x480", "bench", [bench_cmd], {
        "rows": [{"pipeline": "default", "fps": 50.0, "ms_p50": 20.0, "ms_p99": 25.0, "stages": stages},
                 {"pipeline": "baseline", "fps": 10.0, "ms_p50": 100.0, "ms_p99": 120.0, "stages": stages}],
        "ratio_default_vs_baseline": 5.0}))
    write_json(res / "sim_park.json", {
        "rows": [{"scenario": "park", "seed": 0, "planner": "threat", "collided": False, "min_clearance_m": 1.5,
                  "progress": 1.0},
                 {"scenario": "park", "seed": 1, "planner": "threat", "collided": True, "min_clearance_m": 0.0,
                  "progress": 0.5}],
        "summary": {"threat": {"success_rate": 0.5, "episodes": 2}}})
    return res


def test_report_has_every_table_with_its_command_machine_and_date(results, tmp_path):
    report = _load_script("make_report")
    out = tmp_path / "BENCHMARKS.md"
    img = tmp_path / "docs" / "img"
    assert report.main(["--results", str(results), "--out", str(out), "--img", str(img)]) == 0
    text = out.read_text()
    for command in ("flowavoid eval flow ../shared/data/middlebury --format middlebury --backends fastflow,slowflow,lk",
                    "flowavoid eval detect ../shared/data/davis --format davis --pipeline baseline",
                    "flowavoid bench --size 640x480 --frames 120 --pipelines default,baseline --repeats 3"):
        assert command in text
    assert "Test CPU @ 2.0GHz" in text and "9.9.9" in text and DATE in text
    assert "| fastflow | 0.800 | 0.800 | 3.00 |" in text
    assert "slowflow (reference)" in text and "lk (sparse\\*)" in text
    assert text.index("| slowflow") < text.index("| fastflow") < text.index("| lk")  # dense by EPE, sparse last
    assert "bad \\| size" in text  # failures listed, table syntax kept
    assert "| default | dis_fast | baseline | 0.400 |" in text
    assert "| knn | (none: image only) | knn | 0.800 | 0.700 | 0.900 | - | 200.0 |" in text
    assert "5.00x" in text
    assert "| threat | 0.500 | 2 |" in text and "| park | threat | 2 | 1 |" in text
    for png in ("pareto_flow_middlebury.png", "pareto_detect_davis.png", "pareto_detect_cdnet_highway.png"):
        assert (img / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"(docs/img/{png})" in text
    # Deterministic: the same JSON gives the same report.
    again = tmp_path / "again.md"
    report.main(["--results", str(results), "--out", str(again), "--img", str(img)])
    assert again.read_text() == text


def test_report_without_simulator_results_says_where_they_would_come_from(results, tmp_path):
    (results / "sim_park.json").unlink()
    report = _load_script("make_report")
    text = report.render(report.load_results(results), tmp_path / "B.md", tmp_path / "img", plots=False)
    assert "sim_*.json" in text and "No simulator results yet" in text
    assert not (tmp_path / "img").exists()


def test_run_all_machine_info_reads_the_cpu_model():
    run_all = _load_script("run_all")
    info = run_all.machine_info()
    assert set(info) >= {"cpu", "cores", "opencv"} and info["cores"] >= 1 and info["cpu"]
