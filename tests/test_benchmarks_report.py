"""benchmarks/run_all.py's simulator, closed-loop and trade-off benchmarks, and their report sections."""

import importlib.util
import json
from pathlib import Path

import pytest

from flowavoid.evaluation.bench import write_json

REPO_ROOT = Path(__file__).resolve().parent.parent
MACHINE = {"cpu": "Test CPU @ 2.0GHz", "cores": 2, "usable_cores": 2, "opencv": "9.9.9", "numpy": "1.0",
           "python": "3.11.0", "platform": "Linux-test"}
DATE = "2030-01-02T03:04:05+00:00"


def _load_script(name):
    spec = importlib.util.spec_from_file_location(f"_bench2_{name}", REPO_ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _meta(name, kind, commands, result, settings=None, failures=None):
    return {"benchmark": name, "kind": kind, "title": f"Title of {name}", "commands": commands,
            "suite_command": "python benchmarks/run_all.py", "date": DATE, "machine": MACHINE, "quick": False,
            "settings": settings or {}, "result": result, "failures": failures or []}


def _score(n, est, med, looming=0, ratio=None):
    return {"n_truth": n, "n_estimated": est, "median_rel_error": med, "median_ratio": ratio,
            "coverage": round(est / n, 4) if n else None, "n_from_looming": looming}


TTC_CMD = "flowavoid eval ttc $SIM_DATA/ttc --pipeline default"
TRADEOFF_CMD = ("flowavoid eval detect ../shared/data/davis --format davis --pipeline default "
                "--set flow.name=farneback --set preprocess.max_width=160")


@pytest.fixture
def results(tmp_path):
    res = tmp_path / "results"
    write_json(res / "sim_ttc.json", _meta("sim_ttc", "ttc", ["SIM_DATA=$(mktemp -d)", TTC_CMD], {
        "rows": [{"sequence": "park_s1", "frames": 105, **_score(46, 28, 2.3738, 3, 3.1)},
                 {"sequence": "thrown_ball_s1", "frames": 150, **_score(0, 0, None)}],
        "summary": {**_score(46, 28, 2.3738, 3, 3.1), "fps": 140.0, "moving": _score(0, 0, None),
                    "static": _score(46, 28, 2.3738, 3)},
        "pipeline": "default", "horizon_s": 3.0, "iou_threshold": 0.3},
        settings={"pilot": "straight", "frames": 150, "horizon_s": 3.0}))
    write_json(res / "sim_speed.json", _meta("sim_speed", "sim_speed", ["python benchmarks/bench_sim_speed.py --frames 120"], {
        "rows": [{"scenario": "park", "frames": 120, "episodes": 1, "render_ms": 13.58, "flow_truth_ms": 2.48,
                  "step_ms": 19.19, "truth_and_step_ms": 5.61, "render_fps": 73.6, "step_fps": 52.1,
                  "step_p90_ms": 20.33, "step_wall_ms": 21.24}],
        "settings": {"width": 320, "height": 240, "fps": 15.0, "flow_truth": True, "frames": 120},
        "median_step_ms": 19.19, "median_step_fps": 52.1, "load_average": 2.3}))
    rows = [{"scenario": "park", "seed": s, "planner": p, "collided": c, "success": ok, "min_clearance_m": m,
             "progress": g}
            for s, p, c, ok, m, g in ((0, "default", False, True, 1.2, 1.0), (1, "default", True, False, 0.0, 0.5),
                                      (0, "baseline", False, False, 1.6, 0.4), (1, "baseline", False, False, 0.8, 0.6))]
    write_json(res / "closed_loop.json", _meta("closed_loop", "closed_loop",
                                               ["flowavoid sim run --scenario all --episodes 2 --json closed_loop.json"], {
        "rows": rows,
        "summary": {"default": {"success_rate": 0.5, "episodes": 2, "collision_rate": 0.5, "mean_progress": 0.75,
                                "mean_min_clearance_m": 0.6, "mean_time_s": 20.0},
                    "baseline": {"success_rate": 0.0, "episodes": 2, "collision_rate": 0.0, "mean_progress": 0.5,
                                 "mean_min_clearance_m": 1.2, "mean_time_s": 40.0}},
        "settings": {"scenarios": ["park"], "episodes": 2, "seed": 0, "max_time_s": 40.0}}))
    trade = [{"backend": b, "max_width": w, "flow_params": p, "J": j, "precision": 0.5, "recall": 0.4, "fps": f}
             for b, w, p, j, f in (("farneback", 320, {}, 0.30, 20.0), ("dis_fast", 160, {"finest_scale": 1}, 0.35, 90.0),
                                   ("farneback", 160, {}, 0.25, 60.0), ("dis_fast", 320, {"finest_scale": 1}, 0.45, 45.0))]
    write_json(res / "tradeoff_davis.json", _meta("tradeoff_davis", "tradeoff", [TRADEOFF_CMD], {"rows": trade},
                                                  settings={"backends": ["dis_fast", "farneback"], "widths": [160, 320],
                                                            "max_frames": None},
                                                  failures=[{"backend": "dis_medium", "size": "max width 427",
                                                             "error": "FlowError: boom"}]))
    return res


def test_report_has_the_new_sections_with_commands_and_exact_cells(results, tmp_path):
    report = _load_script("make_report")
    out, img = tmp_path / "BENCHMARKS.md", tmp_path / "docs" / "img"
    assert report.main(["--results", str(results), "--out", str(out), "--img", str(img)]) == 0
    text = out.read_text()
    for command in (TTC_CMD, TRADEOFF_CMD, "python benchmarks/bench_sim_speed.py --frames 120",
                    "flowavoid sim run --scenario all --episodes 2 --json closed_loop.json"):
        assert command in text
    # Time to contact: per sequence, all, moving / static.
    assert "| park_s1 | 105 | 46 | 28 | 0.609 | 2.374 | 3.100 | 3 |" in text
    assert "| thrown_ball_s1 | 150 | 0 | 0 | - | - | - | 0 |" in text
    assert "| **all** | 255 | 46 | 28 | 0.609 | 2.374 | 3.100 | 3 |" in text
    assert "| moving objects |  | 0 | 0 | - | - | - | 0 |" in text
    assert "below 3.0 s" in text and "pilot `straight`" in text
    # Simulator speed.
    assert "| park | 120 | 13.6 | 2.48 | 5.61 | 19.2 | 20.3 | 73.6 | 52.1 | 21.2 |" in text
    assert "19.2 ms per simulated frame = 52.1 fps" in text
    # Closed loop: per planner and per scenario x planner (success rate, collisions, progress, clearance).
    assert "| baseline | 2 | 0.000 | 0.000 | 0.500 | 1.20 | 40.0 |" in text
    assert "| park | default | 2 | 0.500 | 1 | 0.750 | 0.00 | 1.20 |" in text
    assert "| park | baseline | 2 | 0.000 | 0 | 0.500 | 0.80 | 1.60 |" in text
    assert "No simulator results yet" not in text
    # Trade-off: rows in the recorded backend order then by width, pivot tables, the failure, the plot.
    assert text.index("| dis_fast | 160 |") < text.index("| dis_fast | 320 |") < text.index("| farneback | 160 |")
    assert "| dis_fast | 320 | 0.450 | 0.500 | 0.400 | 45.0 |" in text
    assert "| dis_fast | 0.350 | 0.450 |" in text and "| farneback | 60.0 | 20.0 |" in text
    assert "`dis_fast`: finest_scale=1" in text and "no `--set`" in text
    assert "`dis_medium` at max width 427: FlowError: boom" in text
    assert (img / "pareto_tradeoff_davis.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert text.index("## Speed / accuracy trade-off") < text.index("## Time to contact") \
        < text.index("## Simulator speed") < text.index("## Simulator: closed-loop success rates")
    again = tmp_path / "again.md"
    report.main(["--results", str(results), "--out", str(again), "--img", str(img)])
    assert again.read_text() == text


def test_report_routes_kinded_sim_files_by_kind_and_old_ones_to_the_closed_loop_section(results, tmp_path):
    report = _load_script("make_report")
    write_json(results / "sim_park.json", {"rows": [], "summary": {"threat": {"success_rate": 0.25, "episodes": 4}}})
    text = report.render(report.load_results(results), tmp_path / "B.md", tmp_path / "img", plots=False)
    assert "| threat | 0.250 | 4 |" in text  # the old layout, no kind: still a closed-loop table
    assert text.count("### Title of sim_ttc") == 1 and text.count("### Title of sim_speed") == 1
    for name in ("closed_loop", "sim_park", "sim_speed", "sim_ttc", "tradeoff_davis"):
        (results / f"{name}.json").unlink()
    text = report.render(report.load_results(results), tmp_path / "B.md", tmp_path / "img", plots=False)
    assert "No simulator results yet" in text and "closed_loop.json" in text


def test_sim_folder_detect_section_names_the_export(tmp_path):
    report = _load_script("make_report")
    summary = {"J": 0.5, "F": None, "precision": 0.6, "recall": 0.7, "fps": 100.0}
    write_json(tmp_path / "r" / "sim_detect.json", _meta("sim_detect", "detect", ["flowavoid eval detect $SIM_DATA/detect"], {
        "runs": [{"label": "default", "preset": "default", "detector": "residual", "flow": "dis_fast",
                  "result": {"rows": [{"sequence": "park_s0", **summary}], "summary": summary, "format": "folder"}}]},
        settings={"scenarios": ["crossing", "park"], "seeds": [0, 1], "frames": 60, "size": [320, 240], "fps": 15.0,
                  "pilot": "oracle"}))
    text = report.render(report.load_results(tmp_path / "r"), tmp_path / "B.md", tmp_path / "img", plots=False)
    assert "| default | dis_fast | residual | 0.500 | - | - | 0.600 | 0.700 | - | 100.0 |" in text
    assert "Simulator export: crossing, park, seeds [0, 1], 60 frames" in text and "pilot `oracle`" in text
    assert "**Split: not recorded**" in text  # an entry without a split says so


def test_detect_section_names_its_split_and_shows_object_level_numbers(tmp_path):
    report = _load_script("make_report")

    def summary(j, frag, sw):
        return {"J": j, "J_spread": {"count": 2, "mean": j, "std": 0.1, "min": j - 0.1, "max": j + 0.1},
                "J_all_frames": j + 0.2, "F": None, "precision": 0.6, "recall": 0.7, "empty_frame_false_alarm": 0.25,
                "fragmentation_median": frag, "fragmentation_p90": frag + 1, "id_switches_per_100": sw, "idf1": 0.5,
                "objects": 2, "objects_tracked": 1, "first_track_frames_median": 4.0, "fps": 100.0}

    rows = [{"sequence": "dog", "J": 0.4, "no_object": False}, {"sequence": "quiet", "J": None, "no_object": True}]
    doc = _meta("detect_davis", "detect", ["flowavoid eval detect ../shared/data/davis --format davis"], {
        "runs": [{"label": lab, "preset": lab, "detector": "residual", "flow": "dis_fast",
                  "result": {"rows": rows, "summary": summary(j, f, w), "format": "davis"}}
                 for lab, j, f, w in (("baseline", 0.1, 3.0, 90.0), ("default", 0.5, 1.0, 2.5))]})
    doc.update(split="validation", split_detail="davis: 2 sequence(s)", git_commit="0123456789abcdef", git_dirty=True)
    write_json(tmp_path / "r" / "detect_davis.json", doc)
    text = report.render(report.load_results(tmp_path / "r"), tmp_path / "B.md", tmp_path / "img", plots=False)
    assert "**Split: validation** (davis: 2 sequence(s))." in text
    assert "commit `0123456789` with uncommitted changes" in text
    assert "| default | dis_fast | residual | 0.500 | 0.100 (0.400-0.600, 2 seq.) | 0.700 | 0.600 | 0.700 | 0.250 | 100.0 |" in text
    assert "| baseline | 3.0 | 4.0 | 90.0 | 0.500 | 1 / 2 | 4.0 |" in text
    assert "| quiet (no object above the minimum area: left out) | - | - |" in text


# --------------------------------------------------------------------------------------------
# run_all.py
# --------------------------------------------------------------------------------------------


def test_commands_keep_shell_variables_unquoted():
    run_all = _load_script("run_all")
    assert run_all._command("flowavoid", "eval", "ttc", run_all._Raw("$SIM_DATA/ttc"), "--x", "a b") == \
        "flowavoid eval ttc $SIM_DATA/ttc --x 'a b'"
    assert run_all._seed_text([0, 1, 2]) == "0-2" and run_all._seed_text([1]) == "1" and run_all._seed_text([0, 2]) == "0,2"


def test_sim_data_inside_the_repository_is_refused(capsys):
    run_all = _load_script("run_all")
    with pytest.raises(SystemExit) as exc:
        run_all.main(["--only", "sim_export", "--sim-data", str(REPO_ROOT / "benchmarks" / "results" / "sim_data")])
    assert exc.value.code == 2 and "inside the repository" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_all.main(["--only", "nope"])


def test_sim_export_writes_both_files_with_reproducing_commands_and_removes_its_temp_folder(tmp_path, monkeypatch):
    """The plumbing, with the simulator and the evaluations replaced by recorders."""
    import tempfile

    import flowavoid.evaluation.detect as detect_module
    import flowavoid.evaluation.ttc as ttc_module
    import flowavoid.sim.export as export_module

    run_all = _load_script("run_all")
    exported, evaluated = [], []

    def fake_export(scenario, seeds, out_dir, *, frames, pilot):
        exported.append((scenario, list(seeds), frames, pilot, Path(out_dir).name))
        out = Path(out_dir)
        manifest = out / "manifest.json"
        seqs = json.loads(manifest.read_text())["sequences"] if manifest.exists() else []
        seqs += [{"name": f"{scenario}_s{s}", "frames": frames, "ended_by": "frames"} for s in seeds]
        manifest.write_text(json.dumps({"format": "flowavoid-sim", "sequences": seqs}))
        return manifest

    def fake_detect(path, fmt, *, config):
        evaluated.append(("detect", Path(path).name, fmt, config.name))
        return {"rows": [], "summary": {"J": 0.5}, "format": fmt}

    def fake_ttc(path, *, config):
        evaluated.append(("ttc", Path(path).name, config.name))
        return {"rows": [], "summary": {"n_truth": 0}}

    monkeypatch.setattr(export_module, "export_dataset", fake_export)
    monkeypatch.setattr(detect_module, "evaluate_detection", fake_detect)
    monkeypatch.setattr(ttc_module, "evaluate_ttc", fake_ttc)
    temps = []
    real_mkdtemp = tempfile.mkdtemp
    monkeypatch.setattr(run_all.tempfile, "mkdtemp", lambda **kw: temps.append(real_mkdtemp(dir=tmp_path, **kw)) or temps[-1])
    suite = run_all.Suite(None, tmp_path / "results", True, ["--quick", "--only", "sim_export"])
    run_all.run_sim_export(suite)

    # validation seeds only: the numbers are reported
    assert exported == [(s, [1000], 60, "oracle", "detect") for s in ("crossing", "thrown_ball", "park")] + \
        [(s, [1001], 150, "straight", "ttc") for s in ("crossing", "thrown_ball", "park")]
    assert evaluated == [("detect", "detect", "folder", "default"), ("detect", "detect", "folder", "baseline"),
                         ("ttc", "ttc", "default")]
    det = json.loads((tmp_path / "results" / "sim_detect.json").read_text())
    assert det["kind"] == "detect" and [r["label"] for r in det["result"]["runs"]] == ["default", "baseline"]
    assert det["commands"][0].startswith("SIM_DATA=$(mktemp -d)")
    assert "flowavoid sim export thrown_ball --seeds 1000 --frames 60 --out $SIM_DATA/detect" in det["commands"]
    assert det["split"] == "validation" and "1000" in det["split_detail"] and "git_commit" in det
    assert det["commands"][-1] == "flowavoid eval detect $SIM_DATA/detect --format folder --pipeline baseline"
    assert [s["name"] for s in det["settings"]["sequences"]] == ["crossing_s1000", "thrown_ball_s1000", "park_s1000"]
    ttc = json.loads((tmp_path / "results" / "sim_ttc.json").read_text())
    assert ttc["kind"] == "ttc" and ttc["settings"]["pilot"] == "straight"
    assert "flowavoid sim export park --seeds 1001 --frames 150 --pilot straight --out $SIM_DATA/ttc" in ttc["commands"]
    assert ttc["split"] == "validation"
    assert ttc["commands"][-1] == "flowavoid eval ttc $SIM_DATA/ttc --pipeline default"
    assert len(temps) == 1 and not Path(temps[0]).exists()  # the temporary exports are gone

    # With --sim-data the folder is kept and named in the commands; a folder that is not an export is refused.
    keep = tmp_path / "keep"
    run_all.run_sim_export(run_all.Suite(None, tmp_path / "results", True, [], sim_data=keep))
    assert (keep / "detect" / "manifest.json").is_file() and (keep / "ttc" / "manifest.json").is_file()
    assert json.loads((tmp_path / "results" / "sim_ttc.json").read_text())["commands"][0] == f"SIM_DATA={keep}"
    run_all.run_sim_export(run_all.Suite(None, tmp_path / "results", True, [], sim_data=keep))  # re-export: replaced
    assert len(json.loads((keep / "ttc" / "manifest.json").read_text())["sequences"]) == 3
    (keep / "detect" / "manifest.json").unlink()
    (keep / "detect" / "mine.txt").write_text("not an export")
    with pytest.raises(SystemExit, match="not a simulator export"):
        run_all.run_sim_export(run_all.Suite(None, tmp_path / "results", True, [], sim_data=keep))
    assert (keep / "detect" / "mine.txt").is_file()


def test_bench_reports_processing_widths_and_the_same_width_ratio():
    run_all = _load_script("run_all")
    result = {"rows": [{"pipeline": "default", "fps": 100.0}, {"pipeline": "baseline", "fps": 16.0},
                       {"pipeline": "baseline_320", "fps": 40.0}], "ratio_default_vs_baseline": 6.25}
    extra = run_all.processing_widths(result, 640)
    assert extra == {"processing_width_px": {"default": 320, "baseline": 640, "baseline_320": 320},
                     "ratio_same_width": 2.5, "same_width_baseline": "baseline_320"}
    report = _load_script("make_report")
    text = " ".join(report._ratio_lines({**result, **extra}))
    assert "6.25x** (default processes at 320 px wide, baseline at 640 px" in text
    assert "At the same processing width (320 px): 2.50x" in text


def test_closed_loop_rates_carry_wilson_intervals_and_counts():
    run_all = _load_script("run_all")
    rows = [{"planner": "default", "success": s, "collided": c} for s, c in
            [(True, False)] * 18 + [(False, True)] * 2]
    out = run_all.with_intervals({"rows": rows, "summary": {"default": {"success_rate": 0.9, "episodes": 20}}})
    success = out["summary"]["default"]["success"]
    assert (success["successes"], success["trials"], success["rate"]) == (18, 20, 0.9)
    assert round(success["wilson_low"], 3) == 0.699 and round(success["wilson_high"], 3) == 0.972
    assert out["summary"]["default"]["collision"]["successes"] == 2
    report = _load_script("make_report")
    assert report._rate_text(success, percent=True) == "90 % [70-97 %]"


def test_a_mixed_split_is_refused():
    run_all = _load_script("run_all")
    assert run_all.seeds_split([1000, 1001])[0] == "validation"
    assert run_all.seeds_split([3])[0] == "tuning"
    with pytest.raises(SystemExit, match="both splits"):
        run_all.seeds_split([3, 1000])
