"""Regenerate BENCHMARKS.md (and its Pareto plots) from the JSON files that ``run_all.py`` wrote.

::

    python benchmarks/make_report.py [--results benchmarks/results] [--out BENCHMARKS.md] [--img docs/img]

The report is a pure function of the JSON files: the date and the machine shown are those
recorded when each benchmark ran, files are read in name order and tables sorted by fixed
keys, so re-running this on the same results gives the same bytes.  Sections:

* optical flow accuracy (EPE) and speed per data set, with an EPE-vs-ms Pareto plot;
* flow backend speed at several sizes;
* moving-object detection (DAVIS J, CDnet F, box precision / recall, fps), with J/F-vs-fps plots;
* end-to-end pipeline speed (default vs baseline, same run);
* the speed / accuracy trade-off (flow backend x processing width on DAVIS), with a J-vs-fps plot;
* time to contact against the simulator's exact truth;
* false threats per frame under each sensor effect (``false_threats.json``);
* closed-loop goals under each sensor effect (``sensor_ablation.json``);
* nearness from motion parallax against the simulator's depth (``nearness.json``);
* simulator speed (render + ground truth);
* closed-loop success rates (``closed_loop.json``, and any older ``sim_*.json`` without a ``kind``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT / "src") not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(REPO_ROOT / "src"))

STAGE_ORDER = ("decode", "preprocess", "flow", "egomotion", "detection", "tracking", "threat", "planning")


# --------------------------------------------------------------------------------------------
# Formatting
# --------------------------------------------------------------------------------------------


def _num(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        v = float(value)
        if not math.isfinite(v):
            return "-"
        return f"{v:.{digits}f}"
    return _cell(value)


def _ms(value: Any) -> str:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(float(value)):
        return "-"
    v = float(value)
    return f"{v:.2f}" if v < 10 else f"{v:.1f}" if v < 1000 else f"{v:.0f}"


def _cell(value: Any) -> str:
    if isinstance(value, (dict, list)):
        value = json.dumps(value, sort_keys=True)
    return str(value).replace("|", "\\|").replace("\n", " ")


def _table(header: Sequence[str], rows: Iterable[Sequence[str]], align: Sequence[str] | None = None) -> list[str]:
    align = align or ["l"] + ["r"] * (len(header) - 1)
    out = ["| " + " | ".join(_cell(h) for h in header) + " |",
           "|" + "|".join(":---" if a == "l" else "---:" for a in align) + "|"]
    out += ["| " + " | ".join(row) + " |" for row in rows]
    return out


def _machine_line(m: dict[str, Any] | None) -> str:
    if not m:
        return "unknown machine"
    cores = f"{m.get('cores', '?')} cores"
    if m.get("usable_cores") and m.get("usable_cores") != m.get("cores"):
        cores += f" ({m['usable_cores']} usable)"
    return f"{m.get('cpu', '?')}, {cores}, OpenCV {m.get('opencv', '?')}, Python {m.get('python', '?')}"


def _split_line(doc: dict[str, Any]) -> str:
    split = doc.get("split") or "not recorded"
    detail = doc.get("split_detail")
    return f"**Split: {split}**" + (f" ({_cell(detail)})" if detail else "") + "."


def _commit_text(doc: dict[str, Any]) -> str:
    sha = doc.get("git_commit")
    if not sha:
        return ""
    return f", commit `{str(sha)[:10]}`" + (" with uncommitted changes" if doc.get("git_dirty") else "")


def _provenance(doc: dict[str, Any]) -> list[str]:
    lines = [_split_line(doc), "", "Produced by (from the repository root):", "", "```"]
    lines += list(doc.get("commands") or []) or ["(command not recorded)"]
    lines += ["```", ""]
    suite = doc.get("suite_command")
    quick = " (quick run: fewer pairs / frames / repeats)" if doc.get("quick") else ""
    lines.append(f"Run {doc.get('date', '?')} on {_machine_line(doc.get('machine'))}{_commit_text(doc)}"
                 + (f", as part of `{suite}`" if suite else "") + f"{quick}.")
    lines.append("")
    return lines


def _failures(doc: dict[str, Any]) -> list[str]:
    fails = doc.get("failures") or []
    if not fails:
        return []
    lines = ["Failed (left out of the table):", ""]
    for f in fails:
        who = f.get("backend") or f.get("pipeline") or "?"
        where = f" at {f['size']}" if f.get("size") else ""
        lines.append(f"- `{who}`{where}: {_cell(f.get('error', ''))}")
    return lines + [""]


def _img_link(path: Path, out: Path, alt: str) -> str:
    rel = os.path.relpath(path, out.parent).replace(os.sep, "/")
    return f"![{alt}]({rel})"


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


def _flow_section(doc: dict[str, Any], img_dir: Path, out: Path, plots: bool) -> list[str]:
    res = doc.get("result") or {}
    summary: dict[str, dict[str, Any]] = res.get("summary") or {}
    rows = res.get("rows") or []
    kinds = (doc.get("settings") or {}).get("kinds") or {}
    reference = set((doc.get("settings") or {}).get("reference_only") or [])
    pairs = list(dict.fromkeys(r["sequence"] for r in rows))
    by = {(r["backend"], r["sequence"]): r for r in rows}

    def key(name: str) -> tuple[int, float, str]:
        epe = summary[name].get("epe")
        sparse = kinds.get(name) == "sparse"
        return (1 if sparse else 0, float(epe) if isinstance(epe, (int, float)) else math.inf, name)

    lines = [f"### {doc.get('title', doc.get('benchmark', 'flow'))}", ""]
    lines += _provenance(doc)
    header = ["backend", "EPE px (mean over pairs)", *[f"EPE {p}" for p in pairs], "ms (median, 1 thread)"]
    table_rows = []
    for name in sorted(summary, key=key):
        label = name + (" (sparse\\*)" if kinds.get(name) == "sparse" else "") + (" (reference)" if name in reference else "")
        table_rows.append([label, _num(summary[name].get("epe")),
                           *[_num(by.get((name, p), {}).get("epe")) for p in pairs], _ms(summary[name].get("ms"))])
    lines += _table(header, table_rows) + [""]
    if any(kinds.get(n) == "sparse" for n in summary):
        lines += ["\\* sparse backends are scored at the points they tracked (corners: the easy pixels); "
                  "their EPE is not comparable with the dense ones and they are left out of the plot.", ""]
    lines += _failures(doc)
    if plots:
        points = [{"label": n, "x": float(s["ms"]), "y": float(s["epe"])} for n, s in summary.items()
                  if kinds.get(n, "dense") == "dense" and _finite(s.get("ms")) and _finite(s.get("epe"))
                  and float(s["ms"]) > 0]
        if points:
            from flowavoid.viz.plots import plot_pareto

            path = img_dir / f"pareto_{doc.get('benchmark', 'flow')}.png"
            plot_pareto(points, path, "ms per pair (median, one thread, log scale)", "EPE (px, mean over pairs)",
                        log_x=True, title=doc.get("title", ""), lower_x_is_better=True, higher_y_is_better=False)
            lines += [_img_link(path, out, f"EPE vs time, {doc.get('title', '')}"), ""]
    return lines


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def _generic_rows_section(doc: dict[str, Any]) -> list[str]:
    res = doc.get("result")
    rows = res.get("rows") if isinstance(res, dict) else res
    lines = [f"### {doc.get('title', doc.get('benchmark', ''))}", ""] + _provenance(doc)
    if not isinstance(rows, list) or not rows or not all(isinstance(r, dict) for r in rows):
        return lines + ["(no rows)", ""]
    columns = list(dict.fromkeys(k for r in rows for k in r))
    body = [[(_ms(r.get(c)) if c.startswith("ms") else _num(r.get(c)) if isinstance(r.get(c), float)
              else _cell(r.get(c, "-"))) for c in columns] for r in rows]
    return lines + _table(columns, body, ["l" if not isinstance(rows[0].get(c), (int, float)) else "r"
                                          for c in columns]) + [""] + _failures(doc)


def _spread_text(s: dict[str, Any]) -> str:
    sp = s.get("J_spread") or {}
    if not _finite(sp.get("std")):
        return "-"
    return f"{_num(sp.get('std'))} ({_num(sp.get('min'))}-{_num(sp.get('max'))}, {sp.get('count')} seq.)"


def _detect_tables(runs: list[dict[str, Any]], metric: str) -> list[str]:
    header = ["pipeline", "flow", "detector", f"{metric} (frames with an object)" if metric == "J" else metric]
    header += ["J spread: std (min-max)", "J all frames (old protocol)"] if metric == "J" else []
    header += ["box precision", "box recall", "detections on empty frames", "fps"]
    body = []
    for r in runs:
        s = r["result"].get("summary", {})
        flow = "(none: image only)" if r.get("flow") is None else r["flow"]
        cells = [r["label"], flow, r.get("detector", "?"), _num(s.get(metric))]
        cells += [_spread_text(s), _num(s.get("J_all_frames"))] if metric == "J" else []
        empty = _num(s.get("empty_frame_false_alarm"))
        if isinstance(s.get("frames_without_object"), int):
            empty += f" of {s['frames_without_object']}"
        cells += [_num(s.get("precision")), _num(s.get("recall")), empty, _num(s.get("fps"), 1)]
        body.append(cells)
    lines = _table(header, body, ["l", "l", "l"] + ["r"] * (len(header) - 3)) + [""]
    obj_header = ["pipeline", "fragmentation median", "fragmentation p90", "ID switches per object per 100 frames",
                  "IDF1", "objects tracked", "median frames to first track"]
    obj_body = []
    for r in runs:
        s = r["result"].get("summary", {})
        tracked = (f"{s['objects_tracked']} / {s['objects']}" if isinstance(s.get("objects"), int) else "-")
        obj_body.append([r["label"], _num(s.get("fragmentation_median"), 1), _num(s.get("fragmentation_p90"), 1),
                         _num(s.get("id_switches_per_100"), 1), _num(s.get("idf1")), tracked,
                         _num(s.get("first_track_frames_median"), 1)])
    if any("fragmentation_median" in r["result"].get("summary", {}) for r in runs):
        lines += ["Object level (see below for the definitions):", ""]
        lines += _table(obj_header, obj_body) + [""]
    return lines


def _per_sequence_table(runs: list[dict[str, Any]], metric: str) -> list[str]:
    sequences = list(dict.fromkeys(row["sequence"] for r in runs for row in r["result"].get("rows", [])))
    if len(sequences) < 2:
        return []
    per = {(r["label"], row["sequence"]): row for r in runs for row in r["result"].get("rows", [])}
    body = []
    for q in sequences:
        flagged = any(per.get((r["label"], q), {}).get("no_object") for r in runs)
        body.append([q + (" (no object above the minimum area: left out)" if flagged else ""),
                     *[_num(per.get((r["label"], q), {}).get(metric)) for r in runs]])
    return _table([f"{metric} per sequence", *[r["label"] for r in runs]], body) + [""]


DETECT_NOTES = ("J: region similarity (mask IoU) over the frames whose ground truth holds an object (a component "
                "above the minimum area), mean over frames then over sequences; its spread is over sequences. "
                "\"J all frames\" also averages the empty frames, where an empty prediction scores 1 (how J was "
                "reported before). Box precision / recall: IoU >= 0.5, one to one, over all frames. Detections on "
                "empty frames: the fraction of frames without an object that got one anyway. Fragmentation: "
                "detections lying mostly (half their box) on one object, over the objects found at all. ID "
                "switches: an object matched (IoU >= 0.5) to another track than the last time, per object per 100 "
                "frames it is visible; IDF1: identities matched to objects once per sequence (Ristani et al. "
                "2016); first track: frames from an object's first frame to its first confirmed track. Without a "
                "tracker every detection is a new identity.")


LEARNED_DATASETS = (("davis", "DAVIS sample (moving camera)", "J"), ("cdnet_highway", "CDnet highway (static camera)", "F"),
                    ("sim_validation", "Simulator validation seeds", "J"))


def _learned_section(doc: dict[str, Any]) -> list[str]:
    """The learned segmenter against the residual detector (``benchmarks/bench_learned.py``)."""
    res = doc.get("result") or {}
    lines = [f"## {doc.get('title', 'Learned motion segmenter')}", ""] + _provenance(doc)
    lines += ["The network saw no real footage, so every real sequence is validation data for `learned`; for "
              "`residual` (the default) four of the DAVIS sequences and CDnet highway are tuning data "
              "(`flowavoid.splits`), so its numbers here are optimistic.", ""]
    for key, title, metric in LEARNED_DATASETS:
        runs = (res.get(key) or {}).get("runs") or []
        if runs:
            lines += [f"### {title}", ""] + _detect_tables(runs, metric) + _per_sequence_table(runs, metric)
    rt = res.get("runtimes_ms") or {}
    if rt:
        lines += ["Network inference (128 x 96 input), one thread each, interleaved in one process:", ""]
        lines += _table(["runtime", "median ms (wall)", "median ms (CPU)"],
                        [[k, _ms(v.get("median_ms")), _ms(v.get("median_cpu_ms"))] if "median_ms" in v else
                         [k, _cell(v.get("error", "-")), "-"] for k, v in rt.items()]) + [""]
    return lines + _failures(doc)


def _detect_section(doc: dict[str, Any], img_dir: Path, out: Path, plots: bool) -> list[str]:
    runs = (doc.get("result") or {}).get("runs") or []
    lines = [f"### {doc.get('title', doc.get('benchmark', 'detection'))}", ""] + _provenance(doc)
    if not runs:
        return lines + ["(no runs)", ""] + _failures(doc)
    is_cdnet = any(r["result"].get("format") == "cdnet" for r in runs)
    metric = "F" if is_cdnet else "J"
    lines += _detect_tables(runs, metric) + _per_sequence_table(runs, metric)
    if is_cdnet:
        lines += ["F: CDnet's F-measure from the pixel counts summed over the temporal ROI (ROI mask applied; "
                  "85 and 170 ignored, shadow 50 counted as background). Box precision / recall at IoU >= 0.5. "
                  "knn and mog2 are static-camera background subtractors (OpenCV), kept as references. CDnet "
                  "labels no identities (every car is one class), so there are no identity numbers. The `hover` preset's "
                  "`subsense` chose none of its settings on this clip (they were checked on simulator hover flights, "
                  "tuning seeds 0-2), so its row is validation data for it; `default` is tuning data here.", ""]
    elif any(r["result"].get("format") == "folder" for r in runs) and (doc.get("settings") or {}).get("scenarios"):
        st = doc["settings"]
        lines += [f"Simulator export: {', '.join(st['scenarios'])}, seeds {_cell(st.get('seeds'))}, "
                  f"{st.get('frames')} frames per sequence at {_cell(st.get('size'))} px, {st.get('fps')} fps, "
                  f"pilot `{st.get('pilot')}`. The pipeline gets the drone's velocity and the gyro's rotation "
                  "from the recorded truth; the masks and identities are the simulator's exact ones. "
                  + DETECT_NOTES, ""]
    else:
        lines += [DETECT_NOTES, ""]
    lines += _failures(doc)
    if plots:
        points = [{"label": r["label"], "x": float(r["result"]["summary"]["fps"]),
                   "y": float(r["result"]["summary"][metric])} for r in runs
                  if _finite(r["result"].get("summary", {}).get("fps")) and _finite(r["result"]["summary"].get(metric))]
        if points:
            from flowavoid.viz.plots import plot_pareto

            path = img_dir / f"pareto_{doc.get('benchmark', 'detect')}.png"
            plot_pareto(points, path, "frames per second (this machine)", f"{metric} (higher is better)",
                        title=doc.get("title", ""), lower_x_is_better=False, higher_y_is_better=True)
            lines += [_img_link(path, out, f"{metric} vs fps, {doc.get('title', '')}"), ""]
    return lines


def _bench_section(doc: dict[str, Any]) -> list[str]:
    res = doc.get("result") or {}
    rows = res.get("rows") or []
    lines = [f"### {doc.get('title', doc.get('benchmark', 'bench'))}", ""] + _provenance(doc)
    stages = [s for s in STAGE_ORDER if any(s in r.get("stages", {}) for r in rows)]
    header = ["pipeline", "fps", "total ms p50", "total ms p99", *[f"{s} p50" for s in stages]]
    body = [[r["pipeline"], _num(r.get("fps"), 1), _ms(r.get("ms_p50")), _ms(r.get("ms_p99")),
             *[_ms(r.get("stages", {}).get(s, {}).get("ms_p50")) for s in stages]] for r in rows]
    lines += _table(header, body) + [""]
    lines += _ratio_lines(res)
    lines += ["Per frame: decode (H.264 decoding of the clip, plus any resize) + every pipeline stage; "
              "fps = 1000 / median total. Stage times in ms.", ""]
    return lines + _failures(doc)


def _ratio_lines(res: dict[str, Any]) -> list[str]:
    ratio = res.get("ratio_default_vs_baseline")
    if not _finite(ratio):
        return []
    widths = res.get("processing_width_px") or {}
    where = (f" (default processes at {widths['default']} px wide, baseline at {widths['baseline']} px, the "
             "frame's full width)" if widths.get("default") and widths.get("baseline") else "")
    text = (f"**default / baseline frame rate: {float(ratio):.2f}x**{where}, measured in the same run, rounds "
            "alternating, so machine noise hits both alike.")
    same = res.get("same_width_baseline")
    if _finite(res.get("ratio_same_width")) and same:
        text += (f" **At the same processing width ({widths.get(same, '?')} px): {float(res['ratio_same_width']):.2f}x** "
                 f"(`{same}`: the baseline with `preprocess.max_width = {widths.get(same, '?')}`).")
    return [text, ""]


def _ttc_section(doc: dict[str, Any]) -> list[str]:
    res = doc.get("result") or {}
    rows = res.get("rows") or []
    summary = res.get("summary") or {}
    st = doc.get("settings") or {}
    lines = [f"### {doc.get('title', doc.get('benchmark', 'ttc'))}", ""] + _provenance(doc)
    if not rows:
        return lines + ["(no rows)", ""] + _failures(doc)

    def cells(r: dict[str, Any]) -> list[str]:
        return [_cell(r.get("n_truth", "-")), _cell(r.get("n_estimated", "-")), _num(r.get("coverage")),
                _num(r.get("median_rel_error")), _num(r.get("median_ratio")), _cell(r.get("n_from_looming", "-"))]

    header = ["sequence", "frames", "cases", "estimated", "coverage", "median relative error",
              "median estimate / truth", "from looming"]
    body = [[_cell(r["sequence"]), _cell(r.get("frames", "-")), *cells(r)] for r in rows]
    if summary:
        body.append(["**all**", _cell(sum(int(r.get("frames") or 0) for r in rows)), *cells(summary)])
        for part in ("moving", "static"):
            if isinstance(summary.get(part), dict):
                body.append([f"{part} objects", "", *cells(summary[part])])
    lines += _table(header, body) + [""]
    horizon = res.get("horizon_s", st.get("horizon_s"))
    iou = res.get("iou_threshold")
    lines += [f"A case: a visible object, in a frame that has a successor, whose exact time to contact is "
              f"below {_num(horizon, 1)} s. Its estimate: the track with a finite time to contact (or, for a "
              f"static object, the looming detection) whose box overlaps it best, IoU >= {_num(iou, 2)}. "
              "Coverage: cases with an estimate; relative error |estimate - truth| / truth and estimate / truth "
              "(above 1: contact predicted too late), medians over the estimated cases; from looming: estimates "
              "that came from looming detections."
              + (f" Flown with pilot `{st['pilot']}`, {st.get('frames')} frames per sequence at most."
                 if st.get("pilot") else ""), ""]
    return lines + _failures(doc)


def _sim_speed_section(doc: dict[str, Any]) -> list[str]:
    res = doc.get("result") or {}
    rows = res.get("rows") or []
    lines = [f"### {doc.get('title', doc.get('benchmark', 'sim_speed'))}", ""] + _provenance(doc)
    if not rows:
        return lines + ["(no rows)", ""] + _failures(doc)
    header = ["scenario", "frames", "render ms", "flow truth ms", "truth + physics ms", "step ms", "step p90 ms",
              "render fps", "step fps", "step wall ms"]
    body = [[_cell(r.get("scenario")), _cell(r.get("frames", "-")), _ms(r.get("render_ms")), _ms(r.get("flow_truth_ms")),
             _ms(r.get("truth_and_step_ms")), _ms(r.get("step_ms")), _ms(r.get("step_p90_ms")),
             _num(r.get("render_fps"), 1), _num(r.get("step_fps"), 1), _ms(r.get("step_wall_ms"))] for r in rows]
    lines += _table(header, body) + [""]
    st = res.get("settings") or {}
    if _finite(res.get("median_step_ms")):
        lines += [f"**Median over scenarios: {_ms(res['median_step_ms'])} ms per simulated frame = "
                  f"{_num(res.get('median_step_fps'), 1)} fps** ({st.get('width', '?')}x{st.get('height', '?')}, "
                  f"exact flow {'on' if st.get('flow_truth', True) else 'off'}, one thread"
                  + (f"; load average {_num(res['load_average'], 1)} while it ran" if _finite(res.get("load_average")) else "")
                  + ").", ""]
    lines += ["A step: kinematics, contact sweep, the render (TinyRenderer) and the exact ground truth (flow with "
              "occlusions, masks, boxes, distances, times to contact). Times are the thread's CPU time, medians "
              "after 5 warm-up steps; wall-clock beside them.", ""]
    return lines + _failures(doc)


def _looming_section(doc: dict[str, Any]) -> list[str]:
    """Near-field safety (``bench_looming.py``): zooms, simulator approaches, static scenes."""
    res = doc.get("result") or {}
    lines = [f"### {doc.get('title', 'looming')}", ""] + _provenance(doc)

    def rate(r: dict[str, Any] | None) -> str:
        if not r:
            return "-"
        return (f"{100 * r['rate']:.1f} % ({r['successes']}/{r['trials']}; 95 % CI "
                f"{100 * r['wilson_low']:.1f}-{100 * r['wilson_high']:.1f} %)")

    zoom = res.get("zoom") or {}
    if zoom.get("rows"):
        lines += [f"**Zoom sequences** (exact TTC 0.5-5 s; target median relative error <= 20 %): median relative "
                  f"error **{_num(zoom.get('median_rel_error'))}**, coverage {_num(zoom.get('coverage'))} over "
                  f"{zoom.get('frames', '?')} frames.", ""]
        lines += _table(["texture", "fps", "condition", "frames", "median rel. error", "coverage"],
                        [[_cell(r["texture"]), _num(r["fps"], 0), _cell(r["condition"]), _cell(r["frames"]),
                          _num(r["median_rel_error"]), _num(r["coverage"])] for r in zoom["rows"]]) + [""]
    sim = res.get("sim") or {}
    if sim.get("rows"):
        lines += [f"**Simulator approaches** ({sim.get('flown', '')}; target >= 95 %): looming detection over the "
                  f"object ahead in {rate(sim.get('looming'))} of the frames with TTC < 2 s.", ""]
        lines += _table(["scenario", "seeds", "frames TTC < 2 s", "looming", "frame-wide TTC median rel. error"],
                        [[_cell(r["scenario"]), _cell(f"{min(r['seeds'])}-{max(r['seeds'])}"),
                          _cell(r["frames_ttc_below_2s"]), rate(r["looming"]), _num(r["frame_ttc_median_rel_error"])]
                         for r in sim["rows"]]) + [""]
    static = res.get("static") or {}
    if static.get("rows"):
        lines += [f"**Static scenes** (nothing approaching; target < 1 %): false looming in "
                  f"{rate(static.get('static_false_looming'))} of the frames; on every DAVIS frame (moving camera) "
                  f"{rate(static.get('davis_all_frames_false_looming'))}.", ""]
        lines += _table(["sequence", "camera", "false looming"],
                        [[_cell(r["sequence"]), _cell(r["camera"]), rate(r["false_looming"])] for r in static["rows"]])
        lines += [""]
    lines += _looming_generated(res.get("generated") or {}, rate)
    return lines + _failures(doc)


def _looming_generated(gen: dict[str, Any], rate: Any) -> list[str]:
    """The looming benchmark's generated scenes (``flowavoid.evaluation.looming_scenes``), apart from the samples."""
    if not gen.get("rows"):
        return []
    lines = [f"**Generated scenes** (nothing on a collision course; target < 1 %): false looming in "
             f"{rate(gen.get('false_looming'))} of the frames.", ""]
    lines += _table(["scene", "seeds", "false looming"],
                    [[_cell(r["kind"]), _cell(f"{r['seeds'][0]}-{r['seeds'][1]}"), rate(r["false_looming"])]
                     for r in gen["rows"]]) + [""]
    ctl = gen.get("head_on") or {}
    if ctl:
        lines += [f"Positive control, an object on a collision course (frames with TTC < 2 s): a looming detection "
                  f"over it in {rate(ctl.get('looming'))}; any detection over it with a TTC under 3 s in "
                  f"{rate(ctl.get('detected_with_ttc_below_3s'))}.", ""]
    return lines


def _false_threats_section(doc: dict[str, Any]) -> list[str]:
    """False threats per frame under each sensor effect (``bench_false_threats.py``)."""
    configs = (doc.get("result") or {}).get("configs") or {}
    lines = [f"### {doc.get('title', 'false threats')}", ""] + _provenance(doc)
    lines += ["A straight course at a fixed speed (the planner's command ignored, so every variant flies the same "
              "course) through the benchmark scenarios at level 1; the pipeline's perception runs on the frames as "
              "delivered. A threat is false when under 10 % of its box covers a moving object or a scene object "
              "nearer than 6 m. *Blocked*: frames whose false threats alone keep the threat planner from calling "
              "the way clear; *capped*: frames where a false threat in the corridor has a time to contact under "
              "2 s (forward speed capped at 0.2 m/s). Variants: `tello-X` is the tello profile without X, `+X` the "
              "ideal camera with X alone (drift: exposure drift; latency: latency, jitter and frame drops, whose "
              "removal gives the pipeline every frame, closer together, and so less expansion per frame pair above "
              "the flow's noise).", ""]
    for label, rows in configs.items():
        lines += [f"**{label}**", ""]
        lines += _table(["variant", "frames", "threats / frame", "false / frame", "false looming / frame",
                         "false in corridor / frame", "blocked by false", "capped by false"],
                        [[_cell(name), _cell(r.get("frames")), _num(r.get("threats_per_frame"), 2),
                          _num(r.get("false_per_frame"), 2), _num(r.get("false_looming_per_frame"), 2),
                          _num(r.get("false_corridor_per_frame"), 2), _num(r.get("frames_blocked_by_false"), 2),
                          _num(r.get("frames_capped_by_false"), 2)] for name, r in rows.items()]) + [""]
    return lines + _failures(doc)


def _sensor_ablation_section(doc: dict[str, Any]) -> list[str]:
    """Closed-loop goals under each sensor effect (``bench_sensor_ablation.py``)."""
    res = doc.get("result") or {}
    lines = [f"### {doc.get('title', 'sensor ablation')}", ""] + _provenance(doc)
    lines += ["The default pipeline in closed loop on every benchmark scenario at levels 1-3, the same worlds for "
              "every variant: `tello` is the Tello profile, `tello-X` the same without X (latency: latency, jitter "
              "and frame drops; image: exposure drift, pixel noise and motion blur; position: the position reported, "
              "so the goal bearing is exact; imu: exact velocity, yaw and gyro).", ""]
    lines += _table(["variant", "episodes", "success [95 % CI]", "collisions", "timeouts", "mean progress"],
                    [[_cell(name), _cell(v.get("episodes")), _rate_text(v.get("success"), percent=True),
                      _cell(v.get("collisions")), _cell(v.get("timeouts")), _num(v.get("mean_progress"), 2)]
                     for name, v in (res.get("variants") or {}).items()]) + [""]
    if _finite(res.get("wall_s")):
        lines += [f"{sum(int(v.get('episodes') or 0) for v in (res.get('variants') or {}).values())} episodes in "
                  f"{res['wall_s']:.0f} s wall.", ""]
    return lines + _failures(doc)


def _nearness_section(doc: dict[str, Any]) -> list[str]:
    """Parallax nearness against the renderer's depth (``bench_nearness.py``)."""
    profiles = (doc.get("result") or {}).get("profiles") or {}
    lines = [f"### {doc.get('title', 'nearness')}", ""] + _provenance(doc)
    lines += ["The default pipeline flies each benchmark scenario at level 2 with the nearness measured, its near runs "
              "kept out of the near-field memory (the memory's parallax check still reads it); per frame, each column bin's estimate (its time x the reported speed) against "
              "the median depth along its rays within 15 deg of the horizon. *False near*: bins read under 0.8 m "
              "where the truth is over 1.5 m, and frames with such a run at least 5 deg wide (two frames in a row: "
              "what the planner's memory takes). *Seen*: bins with the truth under 1 m read under 1.5 m. *False "
              "clear*: bins with the truth under 1 m within a third of their reach (where the memory's parallax "
              "check takes a bin's word) read farther than twice the truth. *Error*: median |estimate / truth - 1| "
              "with the truth under 2 m.", ""]
    lines += _table(["sensors", "frames", "false near bins", "frames with a false near run (twice in a row)",
                     "seen", "false clear", "median rel. error"],
                    [[_cell(name), _cell(r.get("frames")), _rate_text(r.get("false_near_bins"), percent=True),
                      f"{_rate_text(r.get('frames_false_near_run'), percent=True)} "
                      f"({_rate_text(r.get('frames_false_near_run_twice'), percent=True)})",
                      _rate_text(r.get("seen_bins"), percent=True), _rate_text(r.get("false_clear_bins"), percent=True),
                      _num(r.get("median_rel_error"), 2)] for name, r in profiles.items()]) + [""]
    return lines + _failures(doc)


def _rate_text(r: dict[str, Any] | None, fallback: Any = None, *, percent: bool = False) -> str:
    """``0.778 [0.548-0.910]`` from a rate with its Wilson interval (``flowavoid.evaluation.stats.rate``)."""
    if not isinstance(r, dict) or not _finite(r.get("rate")):
        return _num(fallback)
    if percent:
        return f"{100 * r['rate']:.0f} % [{100 * r['wilson_low']:.0f}-{100 * r['wilson_high']:.0f} %]"
    return f"{_num(r['rate'])} [{_num(r['wilson_low'])}-{_num(r['wilson_high'])}]"


def _closed_loop_section(doc: dict[str, Any]) -> list[str]:
    res = doc.get("result") or {}
    lines = [f"### {doc.get('title', doc.get('benchmark', 'closed_loop'))}", ""] + _provenance(doc)
    summary = res.get("summary") or {}
    if summary:
        lines += _table(["planner", "episodes", "success rate [95 % CI]", "collision rate [95 % CI]", "mean progress",
                         "mean min clearance (m)", "mean time (s)"],
                        [[p, _cell(s.get("episodes", "-")), _rate_text(s.get("success"), s.get("success_rate")),
                          _rate_text(s.get("collision"), s.get("collision_rate")),
                          _num(s.get("mean_progress")), _num(s.get("mean_min_clearance_m"), 2),
                          _num(s.get("mean_time_s"), 1)] for p, s in sorted(summary.items())]) + [""]
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in res.get("rows") or []:
        groups.setdefault((str(r.get("scenario")), str(r.get("planner"))), []).append(r)
    if groups:
        body = []
        for (scenario, planner), rs in sorted(groups.items()):
            clear = sorted(float(r["min_clearance_m"]) for r in rs if _finite(r.get("min_clearance_m")))
            prog = [float(r["progress"]) for r in rs if _finite(r.get("progress"))]
            body.append([scenario, planner, str(len(rs)), _num(sum(bool(r.get("success")) for r in rs) / len(rs)),
                         str(sum(bool(r.get("collided")) for r in rs)),
                         _num(sum(prog) / len(prog) if prog else None, 3),
                         _num(clear[0] if clear else None, 2), _num(clear[len(clear) // 2] if clear else None, 2)])
        lines += _table(["scenario", "planner", "episodes", "success rate", "collisions", "mean progress",
                         "lowest min clearance (m)", "median min clearance (m)"], body,
                        ["l", "l", "r", "r", "r", "r", "r", "r"]) + [""]
    st = res.get("settings") or doc.get("settings") or {}
    lines += ["Success: the goal reached without a collision. Progress: fraction of the start-goal distance "
              "covered; min clearance: the closest the drone's collision sphere came to any obstacle surface "
              f"over the episode. Seeds {st.get('seed', 0)} to {int(st.get('seed', 0)) + int(st.get('episodes', 1)) - 1} "
              f"per scenario, {_num(st.get('max_time_s'), 0)} s at most per episode; both planners fly the same "
              "worlds. Brackets: 95 % Wilson score intervals over the episodes.", ""]
    return lines + _failures(doc)


def _protocol_rows(rows: list[dict[str, Any]], keys: Sequence[str]) -> list[list[str]]:
    return [[_cell(r.get(k, "-")) for k in keys] + [
        str(r.get("episodes", "-")), _rate_text(r.get("success"), percent=True),
        _rate_text(r.get("collision"), percent=True), str(r.get("timeouts", "-")),
        _num(r.get("mean_progress"), 2), _num(r.get("mean_min_clearance_m"), 2), _num(r.get("mean_time_s"), 1),
        _num(r.get("mean_path_optimality"), 2)] for r in rows]


def _closed_loop_protocol_section(doc: dict[str, Any]) -> list[str]:
    """``flowavoid sim bench`` (``benchmarks/bench_closed_loop.py``): success against difficulty."""
    res = doc.get("result") or {}
    summary = res.get("summary") or {}
    st = doc.get("settings") or {}
    proto = st.get("protocol") or {}
    lines = [f"### {doc.get('title', 'Closed-loop benchmark protocol')}", ""] + _provenance(doc)
    lines += [f"{st.get('episodes', '-')} episodes ({proto.get('name', '?')} protocol, {proto.get('trials', '?')} "
              f"seed(s) per scenario and level{', stopped early' if proto.get('stopped_early') else ''}) in "
              f"{_num(st.get('wall_s'), 0)} s wall with {st.get('workers', '?')} worker process(es) on a shared "
              f"machine; ran on commit {str(st.get('ran_on_commit') or '?')[:10]}.", ""]
    tail = ["episodes", "success [95 % CI]", "collision [95 % CI]", "timeouts", "progress", "min clearance (m)",
            "time of successes (s)", "path optimality"]
    for title, key, keys in (("Overall", "overall", ("sensors", "planner")),
                             ("By difficulty level (1 easy, 2 default, 3 hard)", "by_difficulty",
                              ("sensors", "planner", "difficulty")),
                             ("By scenario and level", "by_scenario", ("sensors", "planner", "scenario", "difficulty"))):
        rows = summary.get(key) or []
        if rows:
            lines += [f"{title}:", ""] + _table(list(keys) + tail, _protocol_rows(rows, keys)) + [""]
    measures = summary.get("difficulty_measures") or []
    if measures:
        lines += ["Measured difficulty of the worlds flown (means over the seeds; `flowavoid.sim.difficulty`):", ""]
        lines += _table(["scenario", "level", "worlds", "free gap (m)", "line blocked", "obstacles / 100 m2",
                         "moving objects", "fastest mover (m/s)"],
                        [[m["scenario"], str(m["difficulty"]), str(m["worlds"]), _num(m.get("gap_m"), 2),
                          _num(m.get("line_blocked"), 2), _num(m.get("density_per_100m2"), 1),
                          _num(m.get("moving"), 1), _num(m.get("max_speed_mps"), 1)] for m in measures]) + [""]
    lines += ["Success: the goal reached without a collision. Path optimality: straight course length over the "
              "distance flown (successes only). Sensor profiles (`flowavoid.sim.sensors`): `ideal` is the "
              "renderer's frame and the exact state; `tello` adds 150 ms video latency with jitter, 5 % dropped "
              "frames, H.264 at 150 kbit/s, motion blur, exposure drift, gyro noise and bias, velocity in whole "
              "dm/s 100 ms old and no position (the goal bearing comes from dead reckoning). Brackets: 95 % "
              "Wilson score intervals.", ""]
    return lines + _failures(doc)


def _tradeoff_section(doc: dict[str, Any], img_dir: Path, out: Path, plots: bool) -> list[str]:
    res = doc.get("result") or {}
    rows = res.get("rows") or []
    st = doc.get("settings") or {}
    lines = [f"### {doc.get('title', doc.get('benchmark', 'tradeoff'))}", ""] + _provenance(doc)
    if not rows:
        return lines + ["(no rows)", ""] + _failures(doc)
    backends = list(st.get("backends") or dict.fromkeys(r["backend"] for r in rows))
    backends += [b for b in dict.fromkeys(r["backend"] for r in rows) if b not in backends]
    widths = sorted({int(r["max_width"]) for r in rows})
    by = {(r["backend"], int(r["max_width"])): r for r in rows}
    order = sorted(rows, key=lambda r: (backends.index(r["backend"]), int(r["max_width"])))
    body = [[r["backend"], str(r["max_width"]), _num(r.get("J")), _num(r.get("precision")), _num(r.get("recall")),
             _num(r.get("fps"), 1)] for r in order]
    lines += _table(["flow", "max width (px)", "J", "box precision", "box recall", "fps*"], body,
                    ["l", "r", "r", "r", "r", "r"]) + [""]
    for metric, digits, title in (("J", 3, "J"), ("fps", 1, "fps*")):
        lines += _table([f"{title} by flow \\ max width", *[str(w) for w in widths]],
                        [[b, *[_num(by.get((b, w), {}).get(metric), digits) for w in widths]] for b in backends]) + [""]
    params = {r["backend"]: r.get("flow_params") for r in rows if r.get("flow_params")}
    notes = ["\\* fps: frames through the whole pipeline per second while `flowavoid eval detect` ran it "
             "(decoding excluded), on this machine. `flowavoid bench` takes no `--set` overrides, so the "
             "frame rate comes from the evaluation itself."]
    if params:
        notes.append("Flow parameters kept from the default preset: "
                     + "; ".join(f"`{b}`: " + ", ".join(f"{k}={v}" for k, v in sorted(p.items()))
                                 for b, p in sorted(params.items())) + "; the other backends run with their defaults.")
    if st.get("max_frames"):
        notes.append(f"Quick run: the first {st['max_frames']} frames of each sequence.")
    lines += [" ".join(notes), ""] + _failures(doc)
    if plots:
        points = [{"label": f"{r['backend']}@{r['max_width']}", "x": float(r["fps"]), "y": float(r["J"])}
                  for r in order if _finite(r.get("fps")) and _finite(r.get("J"))]
        if points:
            from flowavoid.viz.plots import plot_pareto

            path = img_dir / f"pareto_{doc.get('benchmark', 'tradeoff')}.png"
            plot_pareto(points, path, "frames per second (this machine)", "J (higher is better)",
                        title=doc.get("title", ""), lower_x_is_better=False, higher_y_is_better=True)
            lines += [_img_link(path, out, f"J vs fps, {doc.get('title', '')}"), ""]
    return lines


def _sim_section(docs: list[tuple[str, dict[str, Any]]], closed_loop: list[dict[str, Any]] | None = None) -> list[str]:
    lines = ["## Simulator: closed-loop success rates", ""]
    if not docs and not closed_loop:
        return lines + ["No simulator results yet: this section reads `results/closed_loop.json` "
                        "(`python benchmarks/run_all.py --only closed_loop`) and `results/sim_*.json` "
                        "(`{\"rows\": [{\"scenario\", \"seed\", \"planner\", \"collided\", \"min_clearance_m\", "
                        "\"progress\"}], \"summary\": {\"<planner>\": {\"success_rate\", \"episodes\"}}}`).", ""]
    for doc in closed_loop or []:
        lines += _closed_loop_section(doc)
    for name, doc in docs:
        lines += [f"### {doc.get('title', name)}", ""]
        if doc.get("commands") or doc.get("command"):
            cmds = doc.get("commands") or [doc["command"]]
            lines += ["Produced by:", "", "```", *cmds, "```", ""]
        if doc.get("date") or doc.get("machine"):
            lines += [f"Run {doc.get('date', '?')} on {_machine_line(doc.get('machine'))}.", ""]
        summary = doc.get("summary") or {}
        lines += _table(["planner", "success rate", "episodes"],
                        [[p, _num(s.get("success_rate"), 3), _cell(s.get("episodes", "-"))]
                         for p, s in sorted(summary.items())]) + [""]
        rows = doc.get("rows") or []
        groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
        for r in rows:
            groups.setdefault((str(r.get("scenario")), str(r.get("planner"))), []).append(r)
        if groups:
            body = []
            for (scenario, planner), rs in sorted(groups.items()):
                clear = sorted(float(r["min_clearance_m"]) for r in rs if _finite(r.get("min_clearance_m")))
                prog = [float(r["progress"]) for r in rs if _finite(r.get("progress"))]
                body.append([scenario, planner, str(len(rs)), str(sum(bool(r.get("collided")) for r in rs)),
                             _num(clear[len(clear) // 2] if clear else None, 2),
                             _num(sum(prog) / len(prog) if prog else None, 3)])
            lines += _table(["scenario", "planner", "episodes", "collisions", "median min clearance (m)",
                             "mean progress"], body, ["l", "l", "r", "r", "r", "r"]) + [""]
    return lines


def _tune_check_section(doc: dict[str, Any]) -> list[str]:
    res = doc.get("result") or {}
    rows = res.get("rows") or []
    lines = [f"### {doc.get('title', doc.get('benchmark', 'tune'))}", ""] + _provenance(doc)
    if not rows:
        return lines + ["(no rows)", ""]
    columns = [c for c in dict.fromkeys(k for r in rows for k in r) if c != "candidate"]
    lines += _table(["candidate", *columns], [[_cell(r["candidate"]), *[_num(r.get(c)) if isinstance(r.get(c), float)
                                                                        else _cell(r.get(c, "-")) for c in columns]]
                                              for r in rows]) + [""]
    values, defaults = res.get("values") or {}, res.get("code_defaults") or {}
    lines += [f"The preset takes the **{_cell(res.get('chosen'))}** (the best candidate of the search only when it "
              f"scores no worse on each held-out check set above; its values are in the search table below). Score: {_cell((doc.get('settings') or {}).get('score', '?'))}.", ""]
    lines += _table(["setting", "code default", "chosen"],
                    [[f"`{k}`", _cell(defaults.get(k)), _cell(v)] for k, v in sorted(values.items())]) + [""]
    return lines


def _tune_section(doc: dict[str, Any]) -> list[str]:
    res = doc.get("result") or {}
    rows = res.get("rows") or []
    st = doc.get("settings") or {}
    lines = [f"### {doc.get('title', doc.get('benchmark', 'tune'))}", ""] + _provenance(doc)
    space = st.get("space") or {}
    lines += _table(["setting", "search range"],
                    [[f"`{k}`", (", ".join(str(c) for c in d.get("choices") or []) if d.get("kind") == "choice" else
                                 f"{d.get('low'):g} to {d.get('high'):g} ({d.get('kind')}"
                                 + (", log" if d.get("log") else "") + ")")] for k, d in sorted(space.items())]) + [""]
    best = sorted(rows, key=lambda r: (-float(r.get("score") or 0), r.get("trial", 0)))[:5]
    if best:
        keys = [k for k in best[0] if k not in ("trial", "phase", "score")]
        lines += [f"{len(rows)} candidates (seed {st.get('seed')}, scenarios {_cell(st.get('scenarios'))}); the best "
                  "five on the tuning seeds:", ""]
        lines += _table(["trial", "phase", "score", *keys],
                        [[str(r["trial"]), _cell(r["phase"]), _num(r.get("score"), 4), *[_cell(r.get(k)) for k in keys]]
                         for r in best]) + [""]
    return lines


# --------------------------------------------------------------------------------------------
# README headlines (validation numbers only)
# --------------------------------------------------------------------------------------------

README_START = "<!-- measured:start (generated by benchmarks/make_report.py from benchmarks/results; do not edit) -->"
README_END = "<!-- measured:end -->"


def _validation(docs: list[tuple[str, dict[str, Any]]], name: str) -> dict[str, Any] | None:
    """The results file ``name`` if it is on the validation split (README headlines use nothing else)."""
    doc = dict(docs).get(name)
    return doc if isinstance(doc, dict) and doc.get("split") == "validation" and not doc.get("quick") else None


def _runs(doc: dict[str, Any] | None) -> dict[str, dict[str, Any]]:
    return {r["label"]: r["result"].get("summary", {}) for r in ((doc or {}).get("result") or {}).get("runs", [])}


def _j_cell(s: dict[str, Any] | None) -> str:
    if not s or not _finite(s.get("J")):
        return "-"
    std = (s.get("J_spread") or {}).get("std")
    return (f"{_num(s['J'])}" + (f" ± {_num(std)}" if _finite(std) else "")
            + f" ({_num(s.get('precision'), 2)} / {_num(s.get('recall'), 2)})")


def _cdnet_row(doc: dict[str, Any]) -> list[str]:
    runs = _runs(doc)
    knn = runs.get("knn", {}).get("F")
    return ["CDnet highway, static camera: F" + (f" (OpenCV KNN: {_num(knn)})" if _finite(knn) else ""),
            _num(runs.get("baseline", {}).get("F")), _num(runs.get("default", {}).get("F"))]


def _static_camera_note(docs: list[tuple[str, dict[str, Any]]]) -> list[str]:
    """A sentence for the README when the only static-camera sample is tuning data (so not a headline)."""
    doc = dict(docs).get("detect_cdnet_highway")
    if not isinstance(doc, dict) or doc.get("split") != "tuning" or doc.get("quick"):
        return []
    _, baseline, default = _cdnet_row(doc)
    hover = next((r["result"].get("summary", {}).get("F") for r in doc["result"].get("runs", [])
                  if r.get("preset") == "hover"), None)
    hover_text = (f" For a hovering drone, `--pipeline hover` (a SuBSENSE-style model that chose nothing on this "
                  f"clip, so validation data for it) reaches F {_num(hover)}." if _finite(hover) else "")
    return [f"Static camera: the shared samples hold no validation sequence for `default`. On CDnet highway, which "
            f"the first release's sweeps used (tuning split, so not a headline), F is {default} for `default` and "
            f"{baseline} for `baseline`; BENCHMARKS.md has it with OpenCV's KNN and MOG2.{hover_text}", ""]


def _headline_rows(docs: list[tuple[str, dict[str, Any]]]) -> list[list[str]]:
    rows = []
    davis = _validation(docs, "detect_davis")
    if davis:
        runs = _runs(davis)
        n = len({row["sequence"] for r in davis["result"]["runs"] for row in r["result"].get("rows", [])})
        rows.append([f"DAVIS-2016, {n} validation sequences, moving camera: J over frames with an object "
                     "± std over sequences (box precision / recall)", _j_cell(runs.get("baseline")),
                     _j_cell(runs.get("default"))])
    cdnet = _validation(docs, "detect_cdnet_highway")
    if cdnet:
        rows.append(_cdnet_row(cdnet))
    sim = _validation(docs, "sim_detect")
    if sim:
        runs = _runs(sim)
        rows.append([f"simulator, validation seeds {_cell(sim['settings'].get('seeds'))}: J over frames with an "
                     "object (box precision / recall)", _j_cell(runs.get("baseline")), _j_cell(runs.get("default"))])
    rows += _speed_rows(_validation(docs, "bench_640x480"))
    loop = _validation(docs, "closed_loop")
    if loop:
        summary = (loop.get("result") or {}).get("summary") or {}
        st = loop.get("settings") or {}
        n_scen = len({r.get("scenario") for r in loop["result"].get("rows", [])})

        def cell(p: str) -> str:
            s = summary.get(p) or {}
            return (f"{_rate_text(s.get('success'), s.get('success_rate'), percent=True)} / "
                    f"{_rate_text(s.get('collision'), s.get('collision_rate'), percent=True)}")

        rows.append([f"simulator closed loop, {n_scen} scenarios x {st.get('episodes')} validation seeds "
                     f"({st.get('first_seed')}-{int(st.get('first_seed', 0)) + int(st.get('episodes', 1)) - 1}): "
                     "success / collisions [95 % CI]", cell("baseline"), cell("default")])
    ttc = _validation(docs, "sim_ttc")
    if ttc:
        s = (ttc.get("result") or {}).get("summary") or {}
        cov = s.get("coverage")
        rows.append([f"simulator time to contact under {_num((ttc.get('settings') or {}).get('horizon_s'), 0)} s, "
                     "validation seeds: median relative error (coverage)", "-",
                     f"{_num(s.get('median_rel_error'), 2)} ({_num(100 * cov, 0) if _finite(cov) else '-'} %)"])
    return rows


def _speed_rows(bench: dict[str, Any] | None) -> list[list[str]]:
    if not bench:
        return []
    res = bench.get("result") or {}
    fps = {r["pipeline"]: r.get("fps") for r in res.get("rows", [])}
    widths = res.get("processing_width_px") or {}
    size = "x".join(str(v) for v in (bench.get("settings") or {}).get("size", []))
    rows = [[f"end-to-end fps at {size}, same run (`flowavoid bench`; processing width)",
             f"{_num(fps.get('baseline'), 1)} ({widths.get('baseline', '?')} px)",
             f"{_num(fps.get('default'), 1)} ({widths.get('default', '?')} px; "
             f"{_num(res.get('ratio_default_vs_baseline'), 2)}x)"]]
    same = res.get("same_width_baseline")
    if same and _finite(fps.get(same)):
        rows.append([f"... with the baseline also at {widths.get(same, '?')} px (same run)",
                     f"{_num(fps.get(same), 1)} ({widths.get(same, '?')} px)",
                     f"{_num(fps.get('default'), 1)} ({_num(res.get('ratio_same_width'), 2)}x)"])
    return rows


def _flow_rows(docs: list[tuple[str, dict[str, Any]]]) -> list[list[str]]:
    speed = _validation(docs, "flow_speed")
    if not speed:
        return []
    mb = _validation(docs, "flow_middlebury") or {}
    epe = ((mb.get("result") or {}).get("summary")) or {}
    kinds = (mb.get("settings") or {}).get("kinds") or {}
    ms: dict[str, dict[str, float]] = {}
    reference: set[str] = set()
    for r in (speed.get("result") or {}).get("rows", []):
        ms.setdefault(r["backend"], {})[r["size"]] = r.get("ms_median", r.get("ms_p50"))
        if r.get("reference_only"):
            reference.add(r["backend"])
    sizes = sorted({k for v in ms.values() for k in v}, key=lambda x: int(x.split("x")[0]))
    order = sorted(ms, key=lambda b: (b in reference, ms[b].get(sizes[0], math.inf) if sizes else 0, b))
    rows = []
    for b in order:
        e = epe.get(b, {}).get("epe")
        label = f"`{b}`" + (" (reference)" if b in reference else "")
        rows.append([label, *[_ms(ms[b].get(z)) for z in sizes],
                     "(sparse)" if kinds.get(b) == "sparse" else _num(e, 2)])
    return [["flow backend", *sizes, "Middlebury EPE (px)"], *rows]


def readme_block(docs: list[tuple[str, dict[str, Any]]]) -> str:
    """The README's "Measured" tables, between :data:`README_START` and :data:`README_END`."""
    lines = [README_START, "",
             "Validation numbers only (`flowavoid.splits`: the DAVIS sequences no sweep has seen, and "
             "simulator seeds from 1000 up, which `benchmarks/tune.py` never searches on), `default` beside "
             "the study's `baseline`, on one thread of the machine in [BENCHMARKS.md](BENCHMARKS.md). The four "
             "DAVIS sequences and the CDnet sequence the first release swept on are tuning data, reported "
             "apart in BENCHMARKS.md.", ""]
    lines += _table(["what", "baseline", "default"], _headline_rows(docs), ["l", "l", "l"]) + [""]
    lines += _static_camera_note(docs)
    flow = _flow_rows(docs)
    if flow:
        lines += ["Flow backends, median ms per frame pair on one thread:", ""]
        lines += _table(flow[0], flow[1:], ["l"] + ["r"] * (len(flow[0]) - 1)) + [""]
    return "\n".join(lines + [README_END])


def update_readme(path: Path, block: str) -> bool:
    """Replace the text between the markers in ``path`` with ``block``; False if it has no markers."""
    text = path.read_text(encoding="utf-8")
    start, end = text.find(README_START.split(" (")[0]), text.find(README_END)
    if start < 0 or end < start:
        return False
    new = text[:start] + block + text[end + len(README_END):]
    if new != text:
        path.write_text(new, encoding="utf-8")
    return True


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


def load_results(results: Path) -> list[tuple[str, dict[str, Any]]]:
    """``(stem, document)`` of every ``*.json`` in ``results``, in name order."""
    if not results.is_dir():
        raise SystemExit(f"error: {results}: no results folder; run python benchmarks/run_all.py first")
    docs = []
    for path in sorted(results.glob("*.json")):
        try:
            docs.append((path.stem, json.loads(path.read_text(encoding="utf-8"))))
        except json.JSONDecodeError as exc:
            raise SystemExit(f"error: {path}: not valid JSON ({exc})") from None
    return docs


def render(docs: list[tuple[str, dict[str, Any]]], out: Path, img_dir: Path, *, plots: bool = True) -> str:
    """The whole report as Markdown (writing the plots into ``img_dir``)."""
    by_kind: dict[str, list[dict[str, Any]]] = {}
    sims = []
    for name, doc in docs:
        if isinstance(doc, dict) and "kind" in doc:
            by_kind.setdefault(doc["kind"], []).append(doc)
        elif name.startswith("sim_"):  # closed-loop results written before run_all.py recorded a kind
            sims.append((name, doc))
    lines = ["# Benchmarks", "",
             "Generated by `python benchmarks/make_report.py` from the JSON files in `benchmarks/results/`, "
             "which `python benchmarks/run_all.py` writes (data: `../shared/data`, or `--data DIR`). "
             "Do not edit by hand: re-run those two commands. Every table gives the `flowavoid` command "
             "that reproduces it, the machine and the date it ran.", ""]
    machines = []
    for _, doc in docs:
        m = doc.get("machine") if isinstance(doc, dict) else None
        if m and m not in machines:
            machines.append(m)
    if machines:
        lines += ["## Machines", ""]
        lines += _table(["CPU", "cores", "usable cores", "OpenCV", "numpy", "Python", "platform"],
                        [[_cell(m.get("cpu", "?")), _cell(m.get("cores", "?")), _cell(m.get("usable_cores", "?")),
                          _cell(m.get("opencv", "?")), _cell(m.get("numpy", "?")), _cell(m.get("python", "?")),
                          _cell(m.get("platform", "?"))] for m in machines],
                        ["l", "r", "r", "l", "l", "l", "l"]) + [""]
        dates = sorted({doc.get("date") for _, doc in docs if isinstance(doc, dict) and doc.get("date")})
        if dates:
            lines += [f"Runs dated {dates[0]}" + (f" to {dates[-1]}" if len(dates) > 1 else "") + " (UTC).", ""]
    if by_kind.get("flow"):
        lines += ["## Optical flow: accuracy and speed", "",
                  "EPE: mean endpoint error over the valid pixels of each pair, in pixels (lower is better); "
                  "ms: median time of one `compute(image1, image2)` call with OpenCV on one thread, after one "
                  "warm-up call. Reference backends are too slow for flight and are timed once per pair.", ""]
        for doc in by_kind["flow"]:
            lines += _flow_section(doc, img_dir, out, plots)
    if by_kind.get("flow_speed"):
        lines += ["## Flow backend speed", ""]
        for doc in by_kind["flow_speed"]:
            lines += _generic_rows_section(doc)
    if by_kind.get("detect"):
        lines += ["## Moving-object detection", "",
                  "The whole pipeline as configured, frame by frame; its result for frame t (available once "
                  "t + 1 arrives) is scored against frame t's ground truth. fps: frames through the pipeline "
                  "per second on this machine (decoding excluded).", ""]
        for doc in by_kind["detect"]:
            lines += _detect_section(doc, img_dir, out, plots)
    for doc in by_kind.get("learned", []):
        lines += _learned_section(doc)
    if by_kind.get("bench"):
        lines += ["## End-to-end pipeline speed", ""]
        for doc in by_kind["bench"]:
            lines += _bench_section(doc)
    if by_kind.get("tradeoff"):
        lines += ["## Speed / accuracy trade-off", "",
                  "The default pipeline with one flow backend and one processing width at a time, everything "
                  "else unchanged.", ""]
        for doc in by_kind["tradeoff"]:
            lines += _tradeoff_section(doc, img_dir, out, plots)
    if by_kind.get("ttc"):
        lines += ["## Time to contact", ""]
        for doc in by_kind["ttc"]:
            lines += _ttc_section(doc)
    if by_kind.get("looming"):
        lines += ["## Near-field safety: looming", ""]
        for doc in by_kind["looming"]:
            lines += _looming_section(doc)
    for doc in by_kind.get("false_threats", []):
        lines += _false_threats_section(doc)
    for doc in by_kind.get("sensor_ablation", []):
        lines += _sensor_ablation_section(doc)
    for doc in by_kind.get("nearness", []):
        lines += _nearness_section(doc)
    if by_kind.get("sim_speed"):
        lines += ["## Simulator speed", ""]
        for doc in by_kind["sim_speed"]:
            lines += _sim_speed_section(doc)
    lines += _sim_section(sims, by_kind.get("closed_loop"))
    for doc in by_kind.get("closed_loop_protocol", []):
        lines += _closed_loop_protocol_section(doc)
    if by_kind.get("tune") or by_kind.get("tune_check"):
        lines += ["## Tuning (benchmarks/tune.py)", "",
                  "How the default preset's tunable settings were chosen: a seeded search on simulator tuning "
                  "seeds, then a check on validation seeds (apart from those the tables above report). The "
                  "chosen values are in `src/flowavoid/presets/tuned.toml`.", ""]
        for doc in by_kind.get("tune_check", []):
            lines += _tune_check_section(doc)
        for doc in by_kind.get("tune", []):
            lines += _tune_section(doc)
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--results", type=Path, default=REPO_ROOT / "benchmarks" / "results", help="folder of JSON results")
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "BENCHMARKS.md", help="Markdown file to write")
    parser.add_argument("--img", type=Path, default=REPO_ROOT / "docs" / "img", help="folder for the PNG plots")
    parser.add_argument("--no-plots", action="store_true", help="tables only")
    parser.add_argument("--readme", type=Path, default=None,
                        help="README whose 'Measured' tables (between the measured markers) are rewritten "
                             "(default: the repository's README.md, when --results is the default folder)")
    parser.add_argument("--no-readme", action="store_true", help="leave the README alone")
    args = parser.parse_args(argv)
    default_results = args.results.resolve() == (REPO_ROOT / "benchmarks" / "results").resolve()
    if args.readme is None and default_results:
        args.readme = REPO_ROOT / "README.md"  # results from elsewhere never rewrite the repository's README
    docs = load_results(args.results)
    text = render(docs, args.out, args.img, plots=not args.no_plots)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(f"wrote {args.out} ({len(docs)} result files)")
    if not args.no_readme and args.readme is not None and args.readme.is_file():
        if update_readme(args.readme, readme_block(docs)):
            print(f"updated the measured tables in {args.readme}")
        else:
            print(f"{args.readme}: no '{README_END}' markers; README left alone")
    return 0


if __name__ == "__main__":
    sys.exit(main())
