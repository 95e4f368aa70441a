"""Tune the default pipeline on the tuning split, check it on the validation split, write the preset's values.

::

    python benchmarks/tune.py                # the committed run (about 10-15 minutes on 2 cores)
    python benchmarks/tune.py --quick        # seconds: an end-to-end check, writes nothing by default
    python benchmarks/tune.py --stages detection,planner --planner-trials 4

What it does, deterministically (same seed, same code: same values):

1. **Data.** Simulator clips exported through :func:`flowavoid.sim.export.export_dataset` on
   *tuning* seeds only (:func:`flowavoid.splits.tuning_seeds`), and, for the check, on
   validation seeds the benchmarks do not report (1100 up; the benchmarks report 1000 up).
   No real sequence is ever used (:data:`flowavoid.splits.TUNING_SEQUENCES` is empty).
2. **Search space.** The fields the settings classes declare with
   :func:`flowavoid.settings.tunable` (``flowavoid backends detection`` shows the ranges): the
   residual detector's and the Kalman tracker's, and for ``--stages planner`` the threat
   planner's.
3. **Search.** Candidate 0 is the code's own defaults; then ``--trials`` random candidates drawn
   from the space with ``--seed``, then as many drawn around the best so far.  Each candidate is
   the whole default pipeline with those values, run by ``flowavoid eval detect`` on the tuning
   clips; its score is the mean of J (frames with an object), box F1 and IDF1.
4. **Check.** The best candidate and the code defaults are scored on held-out data no table
   reports: simulator clips on validation seeds from 1100 up (the benchmarks report 1000-1002), and
   the DAVIS *tuning* sequences (``flowavoid.splits``) when ``../shared/data`` is there; the preset
   takes the best candidate only if it is no worse on each, else the code defaults. The DAVIS
   validation sequences are never used, by the search or by the check.
5. **Output.** ``src/flowavoid/presets/tuned.toml`` (read by :mod:`flowavoid.presets`), and
   ``benchmarks/results/tune_<stage>.json`` (split ``tuning``: the search) and
   ``tune_<stage>_validation.json`` (split ``validation``: the check), which
   ``make_report.py`` turns into a section of BENCHMARKS.md.

The planner stage flies every candidate in closed loop on tuning seeds (``run_batch``) and
scores success rate minus collision rate plus a tenth of mean progress; the closed-loop table
of BENCHMARKS.md reports validation seeds only.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT / "src") not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(REPO_ROOT / "src"))

STAGES = ("detection", "planner")
#: Pipeline sections whose registered component's search space the detection stage tunes.
DETECTION_SECTIONS = ("detection", "tracking")
PLANNER_SECTIONS = ("planner",)
#: Scenarios with independently moving objects (detection) and seeds / frames per clip.
DETECTION_SCENARIOS = ("crossing", "kite", "park", "thrown_ball")
FULL = {"seeds": 2, "frames": 60, "trials": 16, "scenarios": DETECTION_SCENARIOS}
QUICK = {"seeds": 1, "frames": 16, "trials": 2, "scenarios": ("crossing",)}
#: Validation seeds of the check: apart from the ones the benchmarks report (1000 up).
CHECK_SEED_OFFSET = 100
TUNED_PATH = REPO_ROOT / "src" / "flowavoid" / "presets" / "tuned.toml"
SIGNIFICANT_DIGITS = 3


# --------------------------------------------------------------------------------------------
# Search space and candidates
# --------------------------------------------------------------------------------------------


def component(section: str, preset: str = "default") -> Any:
    """The class the preset uses for a pipeline section (``detection``, ``tracking``, ``planner``)."""
    from flowavoid.avoidance.base import PLANNERS
    from flowavoid.detection.base import DETECTORS
    from flowavoid.presets import PRESETS
    from flowavoid.tracking.base import TRACKERS

    registry = {"detection": DETECTORS, "tracking": TRACKERS, "planner": PLANNERS}[section]
    return registry.get(PRESETS[preset][section]["name"])


def space_of(sections: tuple[str, ...], preset: str = "default") -> dict[tuple[str, str], Any]:
    """``{(section, field): SearchDim}`` of the components the preset uses in ``sections``."""
    from flowavoid.settings import search_space

    return {(section, name): dim for section in sections
            for name, dim in search_space(component(section, preset).Settings).items()}


def code_defaults(space: Mapping[tuple[str, str], Any], preset: str = "default") -> dict[tuple[str, str], Any]:
    """The settings classes' own defaults for every field of ``space`` (no tuned file involved)."""
    return {(section, name): component(section, preset).Settings.model_fields[name].get_default(
        call_default_factory=True) for section, name in space}


def _rounded(value: Any) -> Any:
    if isinstance(value, float) and value != 0 and math.isfinite(value):
        return round(value, SIGNIFICANT_DIGITS - 1 - int(math.floor(math.log10(abs(value)))))
    return value


def random_candidate(space: Mapping[tuple[str, str], Any], rng: Any) -> dict[tuple[str, str], Any]:
    """One value per field, drawn from its range (floats to three significant digits)."""
    return {key: _rounded(dim.sample(rng)) for key, dim in sorted(space.items())}


def near_candidate(space: Mapping[tuple[str, str], Any], centre: Mapping[tuple[str, str], Any], rng: Any,
                   width: float = 0.15) -> dict[tuple[str, str], Any]:
    """A candidate around ``centre``: each number moved by a normal step of ``width`` of its range
    (in log space for log ranges) and clipped into it; a choice redrawn with probability ``width``."""
    out = {}
    for key, dim in sorted(space.items()):
        value = centre[key]
        if dim.kind == "choice":
            out[key] = dim.sample(rng) if rng.uniform() < width else value
            continue
        lo, hi = (math.log(dim.low), math.log(dim.high)) if dim.log else (dim.low, dim.high)
        x = math.log(value) if dim.log and value > 0 else float(value)
        x = min(hi, max(lo, x + rng.normal(0.0, width * (hi - lo))))
        x = math.exp(x) if dim.log else x
        out[key] = int(round(x)) if dim.kind == "int" else _rounded(float(x))
    return out


def overrides_of(values: Mapping[tuple[str, str], Any]) -> dict[str, Any]:
    """``{(section, field): v}`` -> the nested ``{section: {"params": {field: v}}}`` config overrides."""
    out: dict[str, Any] = {}
    for (section, name), value in sorted(values.items()):
        out.setdefault(section, {"params": {}})["params"][name] = value
    return out


def search(space: Mapping[tuple[str, str], Any], start: Mapping[tuple[str, str], Any],
           score: Callable[[dict[tuple[str, str], Any]], float], trials: int, seed: int,
           log: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Seeded search: ``start``, ``trials`` random candidates, then ``trials`` around the best so far.

    Returns every trial in order as ``{"trial", "phase", "values", "score"}``; the best is the
    highest score, ties going to the earliest (so the code defaults win a tie).
    """
    import numpy as np

    rng = np.random.default_rng(seed)
    history: list[dict[str, Any]] = []

    from flowavoid.errors import ConfigError

    def run(values: dict[tuple[str, str], Any], phase: str) -> None:
        try:
            value = float(score(values))
        except ConfigError as exc:  # a combination the settings reject (e.g. clear_cost >= blocked_cost)
            log(f"  trial {len(history)} ({phase}): rejected by the settings: {exc}")
            value = -math.inf
        history.append({"trial": len(history), "phase": phase, "values": values, "score": value})
        best = best_trial(history)
        log(f"  trial {len(history) - 1:>3} ({phase}): score {value:.4f}   best {best['score']:.4f} "
            f"(trial {best['trial']})")

    run(dict(start), "defaults")
    for _ in range(trials):
        run(random_candidate(space, rng), "random")
    for _ in range(trials):
        run(near_candidate(space, best_trial(history)["values"], rng), "local")
    return history


def best_trial(history: list[dict[str, Any]]) -> dict[str, Any]:
    return max(history, key=lambda t: (t["score"], -t["trial"]))


# --------------------------------------------------------------------------------------------
# Scoring on simulator clips
# --------------------------------------------------------------------------------------------


def export_clips(folder: Path, scenarios: tuple[str, ...], seeds: list[int], frames: int) -> Path:
    """Simulator exports (oracle pilot) of every scenario and seed into ``folder``."""
    from flowavoid.sim.export import export_dataset

    folder.mkdir(parents=True, exist_ok=True)
    for scenario in scenarios:
        export_dataset(scenario, seeds, folder, frames=frames, pilot="oracle")
    return folder


def detection_score(summary: Mapping[str, Any]) -> float:
    """Mean of J (frames with an object), box F1 and IDF1; a missing part counts 0."""
    p, r = summary.get("precision") or 0.0, summary.get("recall") or 0.0
    f1 = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return (float(summary.get("J") or 0.0) + f1 + float(summary.get("idf1") or 0.0)) / 3.0


def evaluate_values(values: Mapping[tuple[str, str], Any], folder: Path, fmt: str = "folder",
                    sequences: list[str] | None = None) -> dict[str, Any]:
    """``flowavoid eval detect`` of the default pipeline with ``values`` on the clips in ``folder``.

    Every candidate sets every field of its space, so the tuned file's values (in the preset) never
    reach a candidate: the search is the same whatever the file holds.
    """
    import cv2

    from flowavoid.config import load_config
    from flowavoid.evaluation.detect import evaluate_detection

    config = load_config(preset="default", overrides=overrides_of(values))
    cv2.setRNGSeed(0)  # robust fits draw from OpenCV's generator: same start, same result
    return evaluate_detection(folder, fmt, config=config, sequences=sequences)


def tuned_values(path: Path = TUNED_PATH) -> dict[str, dict[str, Any]]:
    from flowavoid.presets import read_tuned

    return read_tuned(path)


# --------------------------------------------------------------------------------------------
# Planner stage (closed loop on tuning seeds)
# --------------------------------------------------------------------------------------------


def closed_loop_score(result: Mapping[str, Any], label: str) -> float:
    s = (result.get("summary") or {}).get(label) or {}
    return float(s.get("success_rate") or 0.0) - float(s.get("collision_rate") or 0.0) \
        + 0.1 * float(s.get("mean_progress") or 0.0)


def fly_values(values: Mapping[tuple[str, str], Any], seeds: list[int], max_time_s: float,
               fixed: Mapping[tuple[str, str], Any] | None = None) -> dict[str, Any]:
    """Closed-loop runs of the default pipeline with ``values`` (and ``fixed``: the values an earlier
    stage of this run chose) on every benchmark scenario."""
    import cv2

    from flowavoid.config import load_config
    from flowavoid.pipeline import Pipeline
    from flowavoid.sim.batch import run_batch

    config = load_config(preset="default", overrides=overrides_of({**(fixed or {}), **values}))
    cv2.setRNGSeed(0)
    return run_batch("all", len(seeds), seeds[0], lambda _name: Pipeline(config), planners=["candidate"],
                     max_time_s=max_time_s, env_settings={"fps": 15.0})


# --------------------------------------------------------------------------------------------
# Writing the results
# --------------------------------------------------------------------------------------------


def write_tuned(path: Path, values: Mapping[str, Mapping[str, Any]], header: list[str]) -> Path:
    """Write ``{section: {field: value}}`` as the TOML file :mod:`flowavoid.presets` reads."""
    lines = [f"# {h}" for h in header] + [""]
    for section in sorted(values):
        lines.append(f"[{section}.params]")
        for name, value in sorted(values[section].items()):
            text = ("true" if value else "false") if isinstance(value, bool) else \
                (f'"{value}"' if isinstance(value, str) else repr(value))
            lines.append(f"{name} = {text}")
        lines.append("")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines).rstrip() + "\n", encoding="utf-8")
    return path


def _values_json(values: Mapping[tuple[str, str], Any]) -> dict[str, Any]:
    return {f"{s}.{n}": v for (s, n), v in sorted(values.items())}


def _write_results(out: Path, stage: str, args: Any, history: list[dict[str, Any]], check: dict[str, Any],
                   settings: dict[str, Any]) -> None:
    import datetime as dt

    from flowavoid.evaluation.bench import write_json

    sys.path.insert(0, str(REPO_ROOT / "benchmarks"))
    from run_all import git_state, machine_info  # the same provenance as every benchmark

    command = "python benchmarks/tune.py" + (" --quick" if args.quick else "") + \
        (f" --stages {args.stages}" if args.stages != "detection" else "") + f" --seed {args.seed}" + \
        (" --no-real-check" if args.no_real_check else "")
    meta = {"suite_command": command, "commands": [command], "machine": machine_info(), "quick": bool(args.quick),
            "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"), **git_state(), "failures": []}
    rows = [{"trial": t["trial"], "phase": t["phase"], "score": round(t["score"], 4), **_values_json(t["values"])}
            for t in history]
    write_json(out / f"tune_{stage}.json", {
        "benchmark": f"tune_{stage}", "kind": "tune", "title": f"Tuning search: {stage} (simulator tuning seeds)",
        "split": "tuning", "split_detail": settings["tuning_detail"], **meta, "settings": settings,
        "result": {"rows": rows, "best_trial": best_trial(history)["trial"]}})
    write_json(out / f"tune_{stage}_validation.json", {
        "benchmark": f"tune_{stage}_validation", "kind": "tune_check",
        "title": f"Tuning check: {stage}, best candidate vs code defaults (held-out selection data)",
        # A check that picks the preset's values is part of tuning: its data are never reported elsewhere.
        "split": "tuning", "split_detail": "selection check on " + settings["check_detail"], **meta,
        "settings": settings,
        "result": check})


# --------------------------------------------------------------------------------------------
# Stages
# --------------------------------------------------------------------------------------------


def recorded_history(path: Path, space: Mapping[tuple[str, str], Any]) -> list[dict[str, Any]]:
    """The search of an earlier run, from its ``tune_detection.json`` (the search is deterministic: re-running
    it gives these trials again; ``--reuse-search`` skips that to re-run only the check)."""
    import json

    rows = json.loads(path.read_text(encoding="utf-8"))["result"]["rows"]
    return [{"trial": r["trial"], "phase": r["phase"], "score": float(r["score"]) if r["score"] is not None else -math.inf,
             "values": {key: r[f"{key[0]}.{key[1]}"] for key in sorted(space)}} for r in rows]


def check_sets(args: Any, work: Path, plan: dict[str, Any]) -> list[tuple[str, str, Path, str, list[str] | None]]:
    """Data of the check: ``(label, detail, path, format)``; simulator clips on validation seeds apart from
    the reported ones, and the DAVIS tuning sequences (never the validation ones) when the data is there."""
    from flowavoid.evaluation.data import data_root
    from flowavoid.splits import require_validation_seeds, sequences_in_split, validation_seeds

    seeds = require_validation_seeds(validation_seeds(plan["seeds"], offset=CHECK_SEED_OFFSET))
    sets = [("simulator", f"simulator validation seeds {seeds} (the benchmarks report 1000 up)",
             export_clips(work / "validation", plan["scenarios"], seeds, plan["frames"]), "folder", None)]
    root = data_root()
    davis = None if root is None or args.quick or args.no_real_check else Path(root) / "davis"
    if davis is not None and davis.is_dir():
        names = sequences_in_split("davis", (p.name for p in (davis / "Annotations" / "480p").iterdir()
                                             if p.is_dir()), "tuning")
        if names:
            sets.append(("DAVIS", f"DAVIS-2016 tuning sequences ({', '.join(names)})", davis, "davis", names))
    return sets


def tune_detection(args: Any, work: Path) -> dict[str, Any]:
    from flowavoid.splits import require_tuning_seeds, tuning_seeds, validation_seeds

    plan = QUICK if args.quick else FULL
    trials = args.trials if args.trials is not None else plan["trials"]
    train_seeds = require_tuning_seeds(tuning_seeds(plan["seeds"]))
    space = space_of(DETECTION_SECTIONS)
    start = code_defaults(space)
    if args.reuse_search is not None:
        history = recorded_history(args.reuse_search, space)
        print(f"detection: the search of {args.reuse_search} ({len(history)} candidates)", flush=True)
    else:
        print(f"detection: exporting {', '.join(plan['scenarios'])} on tuning seeds {train_seeds}, "
              f"{plan['frames']} frames each; {len(space)} settings, {1 + 2 * trials} candidates", flush=True)
        train = export_clips(work / "tuning", plan["scenarios"], train_seeds, plan["frames"])
        history = search(space, start, lambda v: detection_score(evaluate_values(v, train)["summary"]), trials,
                         args.seed)
    best = best_trial(history)
    keys = ("J", "J_all_frames", "precision", "recall", "idf1", "id_switches_per_100", "fragmentation_median",
            "fragmentation_p90")
    rows, better_everywhere = [], True
    sets = check_sets(args, work, plan)
    for label, _detail, path, fmt, sequences in sets:
        scores = {}
        for candidate, values in (("code defaults", start), ("best candidate", best["values"])):
            summary = evaluate_values(values, path, fmt, sequences)["summary"]
            scores[candidate] = detection_score(summary)
            rows.append({"data": label, "candidate": candidate, "score": round(scores[candidate], 4),
                         **{k: summary.get(k) for k in keys}})
        better_everywhere &= scores["best candidate"] >= scores["code defaults"]
        print(f"detection: check on {label}: code defaults {scores['code defaults']:.4f}, best candidate "
              f"{scores['best candidate']:.4f}", flush=True)
    chosen = "best candidate" if better_everywhere else "code defaults"
    print(f"detection: the preset takes the {chosen}", flush=True)
    values = best["values"] if chosen == "best candidate" else start
    check_result = {"rows": rows, "chosen": chosen, "values": _values_json(values), "code_defaults": _values_json(start)}
    settings = {"scenarios": list(plan["scenarios"]), "tuning_seeds": train_seeds, "frames": plan["frames"],
                "trials": trials, "seed": args.seed,
                "check_seeds": validation_seeds(plan["seeds"], offset=CHECK_SEED_OFFSET),
                "space": {f"{s}.{n}": d.as_dict() for (s, n), d in sorted(space.items())},
                "score": "mean of J (frames with an object), box F1 and IDF1",
                "tuning_detail": f"simulator tuning seeds {train_seeds}",
                "check_detail": "; ".join(detail for _, detail, _, _, _ in sets)}
    return {"values": values, "history": history, "check": check_result, "settings": settings}


def tune_planner(args: Any, _work: Path, fixed: Mapping[tuple[str, str], Any] | None = None) -> dict[str, Any]:
    from flowavoid.splits import require_tuning_seeds, require_validation_seeds, tuning_seeds, validation_seeds

    trials = args.planner_trials
    train_seeds = require_tuning_seeds(tuning_seeds(1 if args.quick else 2, offset=10))
    check_seeds = require_validation_seeds(validation_seeds(1 if args.quick else 2, offset=CHECK_SEED_OFFSET))
    max_time_s = 10.0 if args.quick else 40.0
    space = space_of(PLANNER_SECTIONS)
    start = code_defaults(space)
    print(f"planner: {len(space)} settings, {1 + 2 * trials} candidates, closed loop on tuning seeds {train_seeds}",
          flush=True)
    history = search(space, start, lambda v: closed_loop_score(fly_values(v, train_seeds, max_time_s, fixed),
                                                               "candidate"), trials, args.seed)
    best = best_trial(history)
    flown = {label: fly_values(values, check_seeds, max_time_s, fixed) for label, values in
             (("code defaults", start), ("best candidate", best["values"]))}
    scores = {label: closed_loop_score(r, "candidate") for label, r in flown.items()}
    chosen = "best candidate" if scores["best candidate"] >= scores["code defaults"] else "code defaults"
    values = best["values"] if chosen == "best candidate" else start
    check_result = {"rows": [{"candidate": label, "score": round(scores[label], 4),
                              **(flown[label]["summary"].get("candidate") or {})} for label in flown],
                    "chosen": chosen, "values": _values_json(values), "code_defaults": _values_json(start)}
    settings = {"scenarios": "all benchmark scenarios", "tuning_seeds": train_seeds, "check_seeds": check_seeds,
                "max_time_s": max_time_s, "trials": trials, "seed": args.seed,
                "space": {f"{s}.{n}": d.as_dict() for (s, n), d in sorted(space.items())},
                "score": "success rate - collision rate + 0.1 mean progress",
                "tuning_detail": f"simulator tuning seeds {train_seeds}",
                "check_detail": f"simulator validation seeds {check_seeds} (the benchmarks report 1000 up)"}
    return {"values": values, "history": history, "check": check_result, "settings": settings}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny clips and two trials: an end-to-end check")
    parser.add_argument("--stages", default="detection", help=f"comma-separated: {', '.join(STAGES)}")
    parser.add_argument("--trials", type=int, default=None, help="random candidates (and as many local ones)")
    parser.add_argument("--planner-trials", type=int, default=3, help="planner stage: random candidates")
    parser.add_argument("--seed", type=int, default=0, help="seed of the search")
    parser.add_argument("--reuse-search", type=Path, default=None,
                        help="take the search from this tune_detection.json and run only the validation check")
    parser.add_argument("--no-real-check", action="store_true",
                        help="check on the simulator check seeds only, not on the DAVIS tuning sequences")
    parser.add_argument("--results", type=Path, default=None,
                        help="folder for the tune_*.json files (default: benchmarks/results; --quick: none)")
    parser.add_argument("--tuned", type=Path, default=None,
                        help=f"tuned values file (default: {TUNED_PATH.relative_to(REPO_ROOT)}; --quick: none)")
    args = parser.parse_args(argv)
    stages = [s.strip() for s in args.stages.split(",") if s.strip()]
    if not stages or any(s not in STAGES for s in stages):
        parser.error(f"--stages: expected some of {', '.join(STAGES)}, got {args.stages!r}")
    results_dir = args.results or (None if args.quick else REPO_ROOT / "benchmarks" / "results")
    tuned_path = args.tuned or (None if args.quick else TUNED_PATH)
    started = time.perf_counter()
    values = {k: dict(v) for k, v in tuned_values().items()}  # stages not run keep their values
    work = Path(tempfile.mkdtemp(prefix="flowavoid-tune-"))
    try:
        chosen: dict[tuple[str, str], Any] = {}
        for stage in stages:
            out = tune_detection(args, work) if stage == "detection" else tune_planner(args, work, chosen)
            chosen.update(out["values"])
            sections = DETECTION_SECTIONS if stage == "detection" else PLANNER_SECTIONS
            for section in sections:
                values[section] = {n: v for (s, n), v in out["values"].items() if s == section}
            if results_dir is not None:
                _write_results(results_dir, stage, args, out["history"], out["check"], out["settings"])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if tuned_path is not None:
        write_tuned(tuned_path, values, [
            "Generated by `python benchmarks/tune.py` (do not edit by hand): values chosen on simulator tuning",
            "seeds and kept only where no worse on validation seeds; benchmarks/results/tune_*.json hold the search.",
            "flowavoid.presets puts them into the default preset."])
        print(f"wrote {tuned_path}")
    print(f"done in {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
