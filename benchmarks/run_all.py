"""Run every benchmark and write one JSON file per benchmark; then ``make_report.py`` builds BENCHMARKS.md.

::

    python benchmarks/run_all.py                 # everything (tens of minutes on 2 cores)
    python benchmarks/run_all.py --quick         # fewer pairs, frames and repeats: an end-to-end check
    python benchmarks/run_all.py --only flow,bench
    python benchmarks/make_report.py             # BENCHMARKS.md + docs/img/*.png from the JSON

Benchmarks (file in the results folder):

* ``flow_middlebury.json``, ``flow_sintel_clean.json``, ``flow_sintel_final.json``: EPE and
  single-thread ms of every registered flow backend (``flowavoid eval flow``);
* ``detect_davis.json``: J, box precision / recall and fps of the ``baseline`` and ``default``
  pipelines on the DAVIS sample (``flowavoid eval detect``);
* ``detect_cdnet_highway.json``: F-measure etc. of ``baseline``, ``default`` and the static-camera
  references ``knn`` and ``mog2`` on CDnet highway;
* ``bench_640x480.json``: end-to-end fps, default vs baseline, alternating rounds (``flowavoid bench``);
* ``flow_speed.json``: ms per backend at 320x240 and 640x480 (the flow helper's
  ``benchmarks/bench_flow_speed.py --json FILE`` when present, else measured here);
* ``sim_detect.json`` and ``sim_ttc.json`` (``--only sim_export``): simulator exports with exact
  truth, written to ``--sim-data DIR`` (default: a temporary folder, removed afterwards; never
  the repository): ``crossing``, ``thrown_ball`` and ``park`` flown by the oracle pilot, scored
  with ``flowavoid eval detect --format folder`` (default and baseline); the same scenarios
  flown straight at the obstacles (so that times to contact fall below the horizon) scored
  with ``flowavoid eval ttc`` (default);
* ``sim_speed.json``: the simulator's render + ground-truth speed at 320x240
  (``benchmarks/bench_sim_speed.py``);
* ``closed_loop.json``: closed-loop success rates of the default and baseline pipelines on
  every benchmark scenario (``flowavoid sim run --scenario all``);
* ``tradeoff_davis.json``: J and fps on DAVIS for flow backend x processing width
  (``flowavoid eval detect --set flow.name=... --set preprocess.max_width=...``).
* ``learned.json``: the learned segmenter (``--detector learned``) against the residual detector
  on DAVIS, CDnet highway and simulator validation seeds, and its inference runtimes
  (``benchmarks/bench_learned.py``);
* ``closed_loop_protocol.json``: ``flowavoid sim bench``, the closed-loop protocol (benchmark
  scenarios x 3 difficulty levels x validation seeds, default and baseline, sensor profiles tello
  and ideal; ``benchmarks/bench_closed_loop.py``; the full protocol takes hours on 2 cores);
* ``false_threats.json``: false threats per frame on a fixed simulator course under each sensor
  effect, default preset and texture gate (``benchmarks/bench_false_threats.py``);
* ``sensor_ablation.json``: closed-loop goals under the tello profile with one effect off at a
  time (``benchmarks/bench_sensor_ablation.py``);
* ``nearness.json``: nearness from motion parallax per column against the renderer's depth on
  the default's own flights (false near, seen, false clear, error; ``benchmarks/bench_nearness.py``);
* ``looming.json``: near-field safety: frame-wide TTC on zoom sequences, looming detections in
  simulator approaches (validation seeds) and false looming on static scenes
  (``benchmarks/bench_looming.py``);

Each file holds ``{"benchmark", "kind", "title", "split", "split_detail", "git_commit", "git_dirty",
"commands", "suite_command", "date", "machine", "quick", "settings", "result", "failures"}``:
``split`` is ``"tuning"`` or ``"validation"`` (:mod:`flowavoid.splits`: every real sequence and
the simulator seeds 1000-1999 are validation data), ``git_commit`` the commit the numbers ran
on (``git_dirty``: with uncommitted changes to tracked files), ``commands`` the ``flowavoid``
command lines that reproduce the table (run from the repository root), ``result`` what they
return.

**Adding a benchmark** (one entry + one section): write ``benchmarks/bench_<name>.py`` or a
``run_<name>(suite)`` function here that ends in ``suite.write(name, kind, title, commands,
settings, result, split=..., split_detail=...)``, add it to :data:`BENCHMARKS` and to ``steps``
in :func:`main`, and give ``make_report.py`` a section function for its ``kind`` (registered in
its ``SECTIONS``).
A benchmark whose data is missing is skipped with a message; a backend that fails is recorded
in ``failures`` and the rest goes on.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT / "src") not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(REPO_ROOT / "src"))

BENCHMARKS = ("flow", "detect", "bench", "speed", "sim_export", "sim_speed", "closed_loop", "tradeoff", "learned",
              "closed_loop_protocol", "looming", "false_threats", "sensor_ablation", "nearness")
SPEED_SIZES = ((320, 240), (640, 480))

#: The baseline at the default preset's processing width (``flowavoid bench`` takes config files).
SAME_WIDTH_BASELINE = "benchmarks/configs/baseline_320.toml"
SIM_EXPORT_SCENARIOS = ("crossing", "thrown_ball", "park")
#: Backends and processing widths of the trade-off study (full run; quick: the first two of each
#: ``TRADEOFF_QUICK_*``).  ``dis_fast`` keeps the default preset's parameters.
TRADEOFF_BACKENDS = ("dis_ultrafast", "dis_fast", "dis_medium", "farneback")
TRADEOFF_WIDTHS = (160, 240, 320, 427)
TRADEOFF_QUICK_BACKENDS = ("dis_fast", "farneback")
TRADEOFF_QUICK_WIDTHS = (160, 320)


def machine_info() -> dict[str, Any]:
    """CPU model (from /proc/cpuinfo where there is one), core counts, library versions."""
    import cv2
    import numpy as np

    cpu = ""
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace").splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count() or 0
    return {"cpu": cpu or platform.processor() or platform.machine(), "cores": os.cpu_count() or 0,
            "usable_cores": usable, "opencv": cv2.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "platform": platform.platform()}


def _rel(path: Path) -> str:
    """``path`` relative to the repository root (commands run from there) when it lies inside it or
    beside it (``../shared/data``); otherwise absolute."""
    try:
        rel = os.path.relpath(path, REPO_ROOT)
    except ValueError:  # another drive on Windows
        return str(path)
    parts = Path(rel).parts
    return rel if parts.count("..") <= 1 else str(Path(path).resolve())


class _Raw(str):
    """A command-line word written as is (a shell variable such as ``$SIM_DATA/detect``)."""


def git_state() -> dict[str, Any]:
    """``{"git_commit": sha or None, "git_dirty": whether tracked files differ from it}``."""
    def git(*args: str) -> str | None:
        try:
            proc = subprocess.run(["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, timeout=20, check=False)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return proc.stdout.strip() if proc.returncode == 0 else None

    status = git("status", "--porcelain", "--untracked-files=no")
    return {"git_commit": git("rev-parse", "HEAD"), "git_dirty": None if status is None else bool(status)}


def sequences_split(dataset: str, names: list[str]) -> tuple[str, str]:
    """(split, detail) of real sequences; all of them must be in one split."""
    from flowavoid.splits import split_of_sequence

    splits = {split_of_sequence(dataset, n) for n in names}
    if len(splits) != 1:
        raise SystemExit(f"error: {dataset} sequences {names} span both splits; report them apart")
    split = splits.pop()
    return split, f"{dataset}: {len(names)} sequence(s) ({', '.join(names)}), none used for tuning" \
        if split == "validation" else f"{dataset}: tuning sequences {', '.join(names)}"


def seeds_split(seeds: list[int]) -> tuple[str, str]:
    """(split, detail) of simulator seeds; all of them must be in one split."""
    from flowavoid.splits import split_of_sim_seed

    splits = {split_of_sim_seed(s) for s in seeds}
    if len(splits) != 1:
        raise SystemExit(f"error: simulator seeds {seeds} span both splits; report them apart")
    split = splits.pop()
    return split, f"simulator seeds {_seed_text(seeds)} ({split} range)"


#: The split of speed-only benchmarks on synthetic input (nothing is tuned on their frames).
SPEED_SPLIT = ("validation", "speed on a synthetic clip; nothing was tuned on it")


def _split_kw(split: tuple[str, str]) -> dict[str, str]:
    return {"split": split[0], "split_detail": split[1]}


def _command(*parts: Any) -> str:
    return " ".join(p if isinstance(p, _Raw) else shlex.quote(str(p)) for p in parts if p is not None and p != "")


def _error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


def _fresh_rng() -> None:
    """Reset OpenCV's global random generator to its start-up state before each evaluation.

    Robust fits draw from it and ``Pipeline.reset()`` does not reseed it, so without this a
    result would depend on what ran before it in this process; with it, each table matches its
    command run on its own.
    """
    import cv2

    cv2.setRNGSeed(0)


class Suite:
    """Shared state of one run: where results go, the metadata every file carries."""

    def __init__(self, data: Path | None, out: Path, quick: bool, argv: list[str],
                 sim_data: Path | None = None) -> None:
        self.data = data
        self.out = out
        self.quick = quick
        self.sim_data = sim_data
        self.suite_command = _command("python", "benchmarks/run_all.py", *argv)
        self.machine = machine_info()
        self.date = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")

    def data_path(self, sub: str) -> Path | None:
        if self.data is None:
            return None
        p = self.data / sub
        return p if p.exists() else None

    def write(self, name: str, kind: str, title: str, commands: list[str], settings: dict[str, Any],
              result: Any, failures: list[dict[str, str]] | None = None, *, split: str | None = None,
              split_detail: str = "") -> Path:
        """Write one results file; ``split`` says which data it was measured on (None: not recorded,
        which the report shows and the tests reject)."""
        from flowavoid.evaluation.bench import write_json

        if split not in (None, "tuning", "validation"):
            raise ValueError(f"split: expected 'tuning' or 'validation', got {split!r}")
        doc = {"benchmark": name, "kind": kind, "title": title, "split": split or "not recorded",
               "split_detail": split_detail, **git_state(), "commands": commands,
               "suite_command": self.suite_command, "date": self.date, "machine": self.machine,
               "quick": self.quick, "settings": settings, "result": result, "failures": failures or []}
        path = write_json(self.out / f"{name}.json", doc)
        print(f"wrote {_rel(path)}", flush=True)
        return path


def _backend_groups() -> tuple[list[str], list[str], dict[str, str]]:
    """(fast backends, reference-only backends, kind of each), in registry order."""
    from flowavoid.flow.base import FLOW_BACKENDS

    fast, reference, kinds = [], [], {}
    for name, cls in FLOW_BACKENDS.items():
        kinds[name] = getattr(cls, "kind", "dense")
        (reference if getattr(cls, "reference_only", False) else fast).append(name)
    return fast, reference, kinds


def _merge_flow(results: list[dict[str, Any]]) -> dict[str, Any]:
    rows = [r for res in results for r in res["rows"]]
    summary = {k: v for res in results for k, v in res["summary"].items()}
    return {"rows": rows, "summary": summary}


def _evaluate_flow_isolated(path: Path, fmt: str, names: list[str], **kw: Any) -> tuple[dict[str, Any], list[dict[str, str]]]:
    """All backends in one call; if that fails, one at a time so one broken backend costs only itself."""
    import cv2

    from flowavoid.errors import FlowavoidError
    from flowavoid.evaluation.flow_eval import evaluate_flow

    try:
        return evaluate_flow(path, fmt, names, **kw), []
    except (FlowavoidError, cv2.error) as exc:
        print(f"  one of {', '.join(names)} failed ({type(exc).__name__}: {exc}); retrying one by one", flush=True)
    results, failures = [], []
    for name in names:
        try:
            results.append(evaluate_flow(path, fmt, [name], **kw))
        except (FlowavoidError, cv2.error) as exc:
            failures.append({"backend": name, "error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"})
            print(f"  {name}: FAILED {failures[-1]['error']}", flush=True)
    return _merge_flow(results), failures


def run_flow(suite: Suite) -> None:
    fast, reference, kinds = _backend_groups()
    if not fast and not reference:
        print("flow: no flow backend is registered; skipped", flush=True)
        return
    repeats = 1 if suite.quick else 3
    jobs = [("flow_middlebury", "Optical flow: Middlebury (other, training)", "middlebury", "middlebury", None,
             2 if suite.quick else None),
            ("flow_sintel_clean", "Optical flow: MPI-Sintel clean (training sample)", "sintel", "sintel", "clean",
             1 if suite.quick else None),
            ("flow_sintel_final", "Optical flow: MPI-Sintel final (training sample)", "sintel", "sintel", "final",
             1 if suite.quick else None)]
    for name, title, sub, fmt, pass_name, max_pairs in jobs:
        path = suite.data_path(sub)
        if path is None:
            print(f"{name}: no {sub}/ in the data folder; skipped", flush=True)
            continue
        print(f"{name}: {len(fast) + len(reference)} backends", flush=True)
        t0 = time.perf_counter()
        results, failures, commands = [], [], []
        # Reference-only backends (seconds per pair) are timed once per pair; the rest `repeats` times.
        for group, group_repeats in ((fast, repeats), (reference, 1)):
            if not group:
                continue
            res, fail = _evaluate_flow_isolated(path, fmt, group, repeats=group_repeats, threads=1,
                                                pass_name=pass_name, max_pairs=max_pairs)
            results.append(res)
            failures += fail
            commands.append(_command("flowavoid", "eval", "flow", _rel(path), "--format", fmt,
                                     *(("--pass", pass_name) if pass_name else ()), "--backends", ",".join(group),
                                     "--repeats", group_repeats, "--threads", 1,
                                     *(("--max-pairs", max_pairs) if max_pairs else ())))
        suite.write(name, "flow", title, commands,
                    {"repeats": repeats, "reference_repeats": 1, "threads": 1, "max_pairs": max_pairs,
                     "kinds": kinds, "reference_only": reference, "wall_s": round(time.perf_counter() - t0, 1)},
                    _merge_flow(results), failures,
                    **_split_kw(sequences_split(sub.split("/")[0], sorted({r["sequence"] for res in results
                                                                           for r in res["rows"]}) or [sub])))


def _davis_sequences(path: Path, split: str) -> list[str]:
    """The DAVIS sequences under ``path`` that belong to ``split``."""
    from flowavoid.splits import sequences_in_split

    return sequences_in_split("davis", (p.name for p in (path / "Annotations" / "480p").iterdir() if p.is_dir()),
                              split)


def run_detect(suite: Suite) -> None:
    from flowavoid.errors import FlowavoidError
    from flowavoid.evaluation.detect import evaluate_detection

    import flowavoid.detection.background  # noqa: F401  registers mog2 / knn
    from flowavoid.cli.app import build_overrides, make_pipeline

    davis = [("baseline", "baseline", None), ("default", "default", None)]
    # DAVIS is reported per split (flowavoid.splits): the sequences the first release swept on apart.
    jobs = [
        ("detect_davis", "Moving-object detection: DAVIS 2016 sample, validation sequences (moving camera)", "davis",
         "davis", davis, 30 if suite.quick else None, "validation"),
        ("detect_davis_tuning", "Moving-object detection: DAVIS 2016 sample, tuning sequences (moving camera)",
         "davis", "davis", davis, 30 if suite.quick else None, "tuning"),
        ("detect_cdnet_highway", "Moving-object detection: CDnet 2014 highway (static camera)", "cdnet/highway",
         "cdnet", [("baseline", "baseline", None), ("default", "default", None), ("knn", "baseline", "knn"),
                   ("mog2", "baseline", "mog2"),
                   # subsense (the hover preset) chose nothing on this clip: validation data for it
                   ("hover (subsense, not tuned on this clip)", "hover", None)], 520 if suite.quick else None, None),
    ]
    for name, title, sub, fmt, pipelines, max_frames, split in jobs:
        path = suite.data_path(sub)
        if path is None:
            print(f"{name}: no {sub}/ in the data folder; skipped", flush=True)
            continue
        sequences = _davis_sequences(path, split) if split else None
        if sequences == []:
            print(f"{name}: no {split} sequences in {sub}/; skipped", flush=True)
            continue
        t0 = time.perf_counter()
        runs, failures, commands = [], [], []
        for label, preset, detector in pipelines:
            print(f"{name}: {label}", flush=True)
            commands.append(_command("flowavoid", "eval", "detect", _rel(path), "--format", fmt, "--pipeline", preset,
                                     *(("--detector", detector) if detector else ()),
                                     *(("--sequences", ",".join(sequences)) if sequences else ()),
                                     *(("--max-frames", max_frames) if max_frames else ())))
            try:
                config = make_pipeline(None, preset, build_overrides(detector=detector)).config
                result = evaluate_detection(path, fmt, config=config, max_frames=max_frames, sequences=sequences)
            except FlowavoidError as exc:
                failures.append({"pipeline": label, "error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"})
                print(f"  {label}: FAILED {failures[-1]['error']}", flush=True)
                continue
            from flowavoid.detection.base import DETECTORS

            image_only = getattr(DETECTORS.get(config.detection.name), "needs", "dense") == "image"
            runs.append({"label": label, "preset": preset, "detector": config.detection.name,
                         "flow": None if image_only else config.flow.name, "result": result})
        names = sorted({row["sequence"] for r in runs for row in r["result"]["rows"]}) or [sub.split("/")[-1]]
        suite.write(name, "detect", title, commands,
                    {"max_frames": max_frames, "every": 1, "wall_s": round(time.perf_counter() - t0, 1)},
                    {"runs": runs}, failures,
                    **_split_kw(sequences_split(sub.split("/")[0], [sub.split("/")[1]] if "/" in sub else names)))


def run_bench(suite: Suite) -> None:
    from flowavoid.errors import FlowavoidError
    from flowavoid.evaluation.bench import bench

    size, frames, repeats = (640, 480), (30 if suite.quick else 120), (2 if suite.quick else 3)
    # The baseline also at the default's processing width, so the ratio can be read both ways.
    pipelines = f"default,baseline,{SAME_WIDTH_BASELINE}"
    print(f"bench: {pipelines} at {size[0]}x{size[1]}, {frames} frames x {repeats} rounds", flush=True)
    command = _command("flowavoid", "bench", "--size", f"{size[0]}x{size[1]}", "--frames", frames,
                       "--pipelines", pipelines, "--repeats", repeats)
    t0 = time.perf_counter()
    try:
        result = bench(None, size, frames, [REPO_ROOT / p if p.endswith(".toml") else p for p in pipelines.split(",")],
                       repeats)
    except FlowavoidError as exc:
        print(f"bench: FAILED {type(exc).__name__}: {exc}", flush=True)
        return
    result.update(processing_widths(result, size[0]))
    suite.write(f"bench_{size[0]}x{size[1]}", "bench", f"End-to-end speed at {size[0]}x{size[1]} (demo clip, H.264)",
                [command], {"size": list(size), "frames": frames, "repeats": repeats, "threads": 1, "read_ahead": 2,
                            "source": "demo (H.264)", "wall_s": round(time.perf_counter() - t0, 1)}, result,
                **_split_kw(SPEED_SPLIT))


def processing_widths(result: dict[str, Any], frame_width: int) -> dict[str, Any]:
    """Each benched pipeline's processing width, and default's frame rate over the baseline's at the
    same width (``ratio_same_width``), beside the headline ratio (default at 320 px, baseline at
    the frame's full width)."""
    from flowavoid.config import load_config

    widths = {}
    for row in result.get("rows", []):
        label = row["pipeline"]
        path = REPO_ROOT / SAME_WIDTH_BASELINE if label == Path(SAME_WIDTH_BASELINE).stem else None
        config = load_config(path) if path is not None else load_config(preset=label)
        widths[label] = min(frame_width, config.preprocess.max_width or frame_width)
    fps = {r["pipeline"]: r["fps"] for r in result.get("rows", [])}
    same = Path(SAME_WIDTH_BASELINE).stem
    ratio = round(fps["default"] / fps[same], 3) if fps.get("default") and fps.get(same) else None
    return {"processing_width_px": widths, "ratio_same_width": ratio, "same_width_baseline": same}


def measure_flow_speed(sizes: tuple[tuple[int, int], ...] = SPEED_SIZES, repeats: int = 10,
                       reference_repeats: int = 2) -> tuple[dict[str, Any], list[dict[str, str]]]:
    """ms per ``compute`` call of every registered backend on a textured translating pair, one thread.

    Returns ``({"rows": [{"backend", "kind", "size", "ms_p50", "ms_min"}]}, failures)``.
    """
    import cv2
    import numpy as np

    from flowavoid.errors import FlowavoidError
    from flowavoid.flow.base import FLOW_BACKENDS
    from flowavoid.testing import shift_image, textured_image

    rows, failures = [], []
    saved = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for w, h in sizes:
            a = textured_image(h, w, seed=0)
            b = shift_image(a, 2.0, 1.0)
            for name, cls in FLOW_BACKENDS.items():
                n = reference_repeats if getattr(cls, "reference_only", False) else repeats
                try:
                    backend = FLOW_BACKENDS.create(name)
                    backend.compute(a, b)  # warm-up
                    times = []
                    for _ in range(n):
                        t0 = time.perf_counter()
                        backend.compute(a, b)
                        times.append((time.perf_counter() - t0) * 1e3)
                except (FlowavoidError, cv2.error) as exc:
                    failures.append({"backend": name, "size": f"{w}x{h}", "error": f"{type(exc).__name__}: {exc}"})
                    continue
                rows.append({"backend": name, "kind": getattr(cls, "kind", "dense"), "size": f"{w}x{h}",
                             "ms_p50": round(float(np.median(times)), 3), "ms_min": round(float(np.min(times)), 3),
                             "calls": n})
    finally:
        cv2.setNumThreads(saved)
    return {"rows": rows}, failures


def run_speed(suite: Suite) -> None:
    from flowavoid.flow.base import FLOW_BACKENDS

    if not len(FLOW_BACKENDS):
        print("speed: no flow backend is registered; skipped", flush=True)
        return
    helper = REPO_ROOT / "benchmarks" / "bench_flow_speed.py"
    title = "Flow backend speed (one thread)"
    if helper.is_file():
        target = suite.out / "flow_speed.raw.json"
        argv = [sys.executable, str(helper), "--json", str(target), *(["--quick"] if suite.quick else [])]
        print(f"speed: {_command(*argv)}", flush=True)
        t0 = time.perf_counter()
        proc = subprocess.run(argv, cwd=REPO_ROOT, check=False)
        if proc.returncode == 0 and target.is_file():
            import json

            result = json.loads(target.read_text(encoding="utf-8"))
            target.unlink()
            suite.write("flow_speed", "flow_speed", title,
                        [_command("python", "benchmarks/bench_flow_speed.py", *(["--quick"] if suite.quick else []))],
                        {"source": "benchmarks/bench_flow_speed.py", "wall_s": round(time.perf_counter() - t0, 1)},
                        result, **_split_kw(SPEED_SPLIT))
            return
        print(f"speed: bench_flow_speed.py exited {proc.returncode} without {target.name}; measuring here instead",
              flush=True)
    repeats = 3 if suite.quick else 10
    print(f"speed: every backend at {', '.join(f'{w}x{h}' for w, h in SPEED_SIZES)}, {repeats} calls", flush=True)
    t0 = time.perf_counter()
    result, failures = measure_flow_speed(SPEED_SIZES, repeats, 1 if suite.quick else 2)
    command = _command("python", "benchmarks/run_all.py", "--only", "speed", "--quick" if suite.quick else None)
    suite.write("flow_speed", "flow_speed", title, [command],
                {"sizes": [f"{w}x{h}" for w, h in SPEED_SIZES], "repeats": repeats, "threads": 1,
                 "input": "textured image shifted by (2, 1) px", "wall_s": round(time.perf_counter() - t0, 1)},
                result, failures, **_split_kw(SPEED_SPLIT))


# --------------------------------------------------------------------------------------------
# Simulator exports, simulator speed, closed loop, trade-off
# --------------------------------------------------------------------------------------------


def _sim_folder(suite: Suite) -> tuple[Path, str, bool]:
    """(folder for the exports, the shell line that names it in the commands, whether it is temporary)."""
    if suite.sim_data is not None:
        suite.sim_data.mkdir(parents=True, exist_ok=True)
        return suite.sim_data, f"SIM_DATA={shlex.quote(str(suite.sim_data))}", False
    return (Path(tempfile.mkdtemp(prefix="flowavoid-sim-data-")),
            "SIM_DATA=$(mktemp -d)  # any folder outside the repository", True)


def _seed_text(seeds: list[int]) -> str:
    if len(seeds) > 1 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ",".join(str(x) for x in seeds)


def _export(folder: Path, seeds: list[int], frames: int, pilot: str) -> tuple[list[str], list[dict[str, Any]]]:
    """Export every scenario of :data:`SIM_EXPORT_SCENARIOS`; returns (commands, manifest sequences)."""
    import json

    from flowavoid.sim.export import export_dataset

    if folder.exists() and any(folder.iterdir()):
        manifest_path = folder / "manifest.json"
        ours = False
        if manifest_path.is_file():
            try:
                ours = json.loads(manifest_path.read_text(encoding="utf-8")).get("format") == "flowavoid-sim"
            except json.JSONDecodeError:
                ours = False
        if not ours:
            raise SystemExit(f"error: {folder} holds files that are not a simulator export; "
                             "expected an empty folder or an earlier export (--sim-data)")
        shutil.rmtree(folder)  # an earlier export: start afresh so that no stale sequence is scored
    folder.mkdir(parents=True, exist_ok=True)
    commands = []
    for scenario in SIM_EXPORT_SCENARIOS:
        print(f"  export {scenario} seeds {_seed_text(seeds)}, {frames} frames, pilot {pilot}", flush=True)
        export_dataset(scenario, seeds, folder, frames=frames, pilot=pilot)
        commands.append(_command("flowavoid", "sim", "export", scenario, "--seeds", _seed_text(seeds), "--frames",
                                 frames, *(("--pilot", pilot) if pilot != "oracle" else ()),
                                 "--out", _Raw(f"$SIM_DATA/{folder.name}")))
    manifest = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    sequences = [{k: s.get(k) for k in ("name", "frames", "ended_by")} for s in manifest.get("sequences", [])]
    return commands, sequences


def run_sim_export(suite: Suite) -> None:
    from flowavoid.cli.app import build_overrides, make_pipeline
    from flowavoid.errors import FlowavoidError
    from flowavoid.evaluation.detect import evaluate_detection
    from flowavoid.evaluation.ttc import DEFAULT_HORIZON_S, evaluate_ttc
    from flowavoid.splits import validation_seeds

    root, where, temporary = _sim_folder(suite)
    try:
        # Detection: the oracle pilot flies the course as a careful drone would.
        # Five seeds of 90 frames: with two of 60, only the park clips had an object that visibly
        # moved (94 object-frames; eval detect leaves the others out as don't care).
        seeds = validation_seeds(1 if suite.quick else 5)
        frames = 60 if suite.quick else 90  # movers are far and a few pixels big early on: fewer frames would score little
        print(f"sim_export: detection data in {root / 'detect'}", flush=True)
        t0 = time.perf_counter()
        commands, sequences = _export(root / "detect", seeds, frames, "oracle")
        commands = [where, *commands]
        runs, failures = [], []
        for label in ("default", "baseline"):
            print(f"sim_detect: {label}", flush=True)
            commands.append(_command("flowavoid", "eval", "detect", _Raw("$SIM_DATA/detect"), "--format", "folder",
                                     "--pipeline", label))
            try:
                config = make_pipeline(None, label, build_overrides()).config
                _fresh_rng()
                result = evaluate_detection(root / "detect", "folder", config=config)
            except FlowavoidError as exc:
                failures.append({"pipeline": label, "error": _error(exc)})
                print(f"  {label}: FAILED {failures[-1]['error']}", flush=True)
                continue
            runs.append({"label": label, "preset": label, "detector": config.detection.name,
                         "flow": config.flow.name, "result": result})
        suite.write("sim_detect", "detect",
                    f"Moving-object detection: simulator ({', '.join(SIM_EXPORT_SCENARIOS)}; exact masks)", commands,
                    {"scenarios": list(SIM_EXPORT_SCENARIOS), "seeds": seeds, "frames": frames, "pilot": "oracle",
                     "size": [320, 240], "fps": 15.0, "sequences": sequences,
                     "wall_s": round(time.perf_counter() - t0, 1)}, {"runs": runs}, failures,
                    **_split_kw(seeds_split(seeds)))

        # Time to contact: flown straight at the goal, through whatever stands on the line.
        seeds = validation_seeds(1, offset=1) if suite.quick else validation_seeds(2)
        frames = 150
        print(f"sim_export: time-to-contact data in {root / 'ttc'}", flush=True)
        t0 = time.perf_counter()
        commands, sequences = _export(root / "ttc", seeds, frames, "straight")
        commands = [where, *commands, _command("flowavoid", "eval", "ttc", _Raw("$SIM_DATA/ttc"), "--pipeline", "default")]
        print("sim_ttc: default", flush=True)
        failures = []
        result: Any = {"rows": [], "summary": {}}
        try:
            config = make_pipeline(None, "default", build_overrides()).config
            _fresh_rng()
            result = evaluate_ttc(root / "ttc", config=config)
        except FlowavoidError as exc:
            failures.append({"pipeline": "default", "error": _error(exc)})
            print(f"  default: FAILED {failures[-1]['error']}", flush=True)
        suite.write("sim_ttc", "ttc", f"Time to contact: simulator ({', '.join(SIM_EXPORT_SCENARIOS)}, flown straight)",
                    commands, {"scenarios": list(SIM_EXPORT_SCENARIOS), "seeds": seeds, "frames": frames,
                               "pilot": "straight", "size": [320, 240], "fps": 15.0, "sequences": sequences,
                               "horizon_s": DEFAULT_HORIZON_S, "wall_s": round(time.perf_counter() - t0, 1)},
                    result, failures, **_split_kw(seeds_split(seeds)))
    finally:
        if temporary:
            shutil.rmtree(root, ignore_errors=True)


def run_sim_speed(suite: Suite) -> None:
    import json

    helper = REPO_ROOT / "benchmarks" / "bench_sim_speed.py"
    if not helper.is_file():
        print("sim_speed: no benchmarks/bench_sim_speed.py; skipped", flush=True)
        return
    frames = 30 if suite.quick else 120
    args = ["--frames", str(frames), "--width", "320", "--height", "240"]
    with tempfile.TemporaryDirectory(prefix="flowavoid-sim-speed-") as tmp:
        target = Path(tmp) / "sim_speed.json"
        argv = [sys.executable, str(helper), *args, "--json", str(target)]
        print(f"sim_speed: {_command(*argv)}", flush=True)
        t0 = time.perf_counter()
        proc = subprocess.run(argv, cwd=REPO_ROOT, check=False)
        if proc.returncode != 0 or not target.is_file():
            print(f"sim_speed: bench_sim_speed.py exited {proc.returncode} without its JSON; skipped", flush=True)
            return
        result = json.loads(target.read_text(encoding="utf-8"))
    suite.write("sim_speed", "sim_speed", "Simulator speed: render + exact ground truth at 320x240 (one thread)",
                [_command("python", "benchmarks/bench_sim_speed.py", *args)],
                {"source": "benchmarks/bench_sim_speed.py", "frames": frames, "size": [320, 240],
                 "wall_s": round(time.perf_counter() - t0, 1)}, result,
                split="validation", split_detail="simulator speed only; nothing was tuned on it")


def run_closed_loop(suite: Suite) -> None:
    from flowavoid.errors import FlowavoidError
    from flowavoid.sim.cli import make_pipeline_factory
    from flowavoid.sim.batch import run_batch

    from flowavoid.splits import SIM_VALIDATION_SEEDS

    episodes = 1 if suite.quick else 3
    first_seed = SIM_VALIDATION_SEEDS.start  # planners are tuned on tuning seeds only
    planners = ["default", "baseline"]
    max_time_s, fps = 40.0, 15.0  # the `flowavoid sim run` defaults
    print(f"closed_loop: every benchmark scenario x {episodes} episode(s) x {', '.join(planners)}", flush=True)

    def show(r: Any) -> None:
        outcome = "ok" if r.success else ("collision" if r.collided else "timeout")
        print(f"  {r.scenario:<12} seed {r.seed:<3} {r.planner:<9} {outcome:<9} progress {r.progress:.2f} "
              f"min clearance {r.min_clearance_m:.2f} m", flush=True)

    t0 = time.perf_counter()
    _fresh_rng()
    try:
        result = run_batch("all", episodes, first_seed, make_pipeline_factory("default"), planners=planners,
                           max_time_s=max_time_s, env_settings={"fps": fps}, on_episode=show)
    except FlowavoidError as exc:
        print(f"closed_loop: FAILED {_error(exc)}", flush=True)
        return
    suite.write("closed_loop", "closed_loop", "Closed loop: default vs baseline pipeline on every benchmark scenario",
                [_command("flowavoid", "sim", "run", "--scenario", "all", "--episodes", episodes, "--seed", first_seed,
                          "--json", "closed_loop.json")],
                {"episodes": episodes, "first_seed": first_seed, "planners": planners, "max_time_s": max_time_s,
                 "fps": fps, "wall_s": round(time.perf_counter() - t0, 1)}, with_intervals(result),
                **_split_kw(seeds_split(list(range(first_seed, first_seed + episodes)))))


def with_intervals(result: dict[str, Any]) -> dict[str, Any]:
    """``result`` with, per planner, the success and collision rates as counts with 95 % Wilson
    intervals (``summary[planner]["success"]`` / ``["collision"]``), from its episode rows."""
    from flowavoid.evaluation.stats import rate

    out = dict(result)
    summary = {k: dict(v) for k, v in (result.get("summary") or {}).items()}
    for planner, stats in summary.items():
        rows = [r for r in result.get("rows", []) if r.get("planner") == planner]
        stats["success"] = rate(sum(bool(r.get("success")) for r in rows), len(rows)).as_dict()
        stats["collision"] = rate(sum(bool(r.get("collided")) for r in rows), len(rows)).as_dict()
    out["summary"] = summary
    return out


def run_tradeoff(suite: Suite) -> None:
    from flowavoid.cli.app import build_overrides, make_pipeline
    from flowavoid.errors import FlowavoidError
    from flowavoid.evaluation.detect import evaluate_detection

    path = suite.data_path("davis")
    if path is None:
        print("tradeoff: no davis/ in the data folder; skipped", flush=True)
        return
    # The trade-off chooses the flow backend and width, so it runs on the DAVIS tuning sequences only.
    sequences = _davis_sequences(path, "tuning")
    if not sequences:
        print("tradeoff: no DAVIS tuning sequences in the data folder; skipped", flush=True)
        return
    backends = TRADEOFF_QUICK_BACKENDS if suite.quick else TRADEOFF_BACKENDS
    widths = TRADEOFF_QUICK_WIDTHS if suite.quick else TRADEOFF_WIDTHS
    max_frames = 30 if suite.quick else None
    rows, failures, commands = [], [], []
    t0 = time.perf_counter()
    for backend in backends:
        for width in widths:
            sets = [f"flow.name={backend}", f"preprocess.max_width={width}"]
            print(f"tradeoff: {backend} at {width} px", flush=True)
            commands.append(_command("flowavoid", "eval", "detect", _rel(path), "--format", "davis", "--pipeline",
                                     "default", *[w for kv in sets for w in ("--set", kv)],
                                     "--sequences", ",".join(sequences),
                                     *(("--max-frames", max_frames) if max_frames else ())))
            try:
                config = make_pipeline(None, "default", build_overrides(sets=sets)).config
                _fresh_rng()
                result = evaluate_detection(path, "davis", config=config, max_frames=max_frames, sequences=sequences)
            except FlowavoidError as exc:
                failures.append({"backend": backend, "size": f"max width {width}", "error": _error(exc)})
                print(f"  FAILED {failures[-1]['error']}", flush=True)
                continue
            s = result["summary"]
            rows.append({"backend": backend, "max_width": width, "flow_params": dict(config.flow.params or {}),
                         "J": s.get("J"), "precision": s.get("precision"), "recall": s.get("recall"),
                         "fps": s.get("fps"), "J_all_frames": s.get("J_all_frames"),
                         "per_sequence": {r["sequence"]: r.get("J") for r in result["rows"]}})
    suite.write("tradeoff_davis", "tradeoff", "Speed / accuracy trade-off: flow backend x processing width (DAVIS tuning sequences)",
                commands, {"backends": list(backends), "widths": list(widths), "max_frames": max_frames,
                           "pipeline": "default", "fps_source": "flowavoid eval detect (pipeline only, decoding excluded)",
                           "wall_s": round(time.perf_counter() - t0, 1)}, {"rows": rows}, failures,
                **_split_kw(sequences_split("davis", sorted({q for r in rows for q in r["per_sequence"]}) or ["davis"])))


def run_closed_loop_protocol(suite: Suite) -> None:
    """``closed_loop_protocol.json``: ``flowavoid sim bench`` (``bench_closed_loop.py``; hours in full)."""
    from bench_closed_loop import run_closed_loop_protocol as run

    run(suite)


def run_learned(suite: Suite) -> None:
    """``learned.json``: the learned segmenter against the residual detector (``bench_learned.py``)."""
    from bench_learned import run_learned as run

    run(suite)


def run_looming(suite: Suite) -> None:
    """``looming.json``: near-field safety, frame-wide looming (``bench_looming.py``)."""
    from bench_looming import run as run

    run(suite)


def run_false_threats(suite: Suite) -> None:
    """``false_threats.json``: false threats per frame under each sensor effect (``bench_false_threats.py``)."""
    from bench_false_threats import run_suite as run

    run(suite)


def run_sensor_ablation(suite: Suite) -> None:
    """``sensor_ablation.json``: closed loop under tello with one effect off (``bench_sensor_ablation.py``)."""
    from bench_sensor_ablation import run_suite as run

    run(suite)


def run_nearness(suite: Suite) -> None:
    """``nearness.json``: parallax nearness against the simulator's depth (``bench_nearness.py``)."""
    from bench_nearness import run_suite as run

    run(suite)


def main(argv: list[str] | None = None) -> int:
    from flowavoid.evaluation.data import data_root

    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=None,
                        help="evaluation data folder (default: $FLOWAVOID_DATA or ../shared/data)")
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "benchmarks" / "results", help="results folder")
    parser.add_argument("--quick", action="store_true", help="fewer pairs, frames and repeats (an end-to-end check)")
    parser.add_argument("--only", default=",".join(BENCHMARKS),
                        help=f"comma-separated subset of: {', '.join(BENCHMARKS)}")
    parser.add_argument("--sim-data", type=Path, default=None,
                        help="where sim_export writes its simulator exports (kept); default: a temporary folder, "
                             "removed afterwards. Must lie outside the repository")
    args = parser.parse_args(args_list)
    only = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in only if s not in BENCHMARKS]
    if unknown:
        parser.error(f"--only: unknown benchmark(s) {', '.join(unknown)}; expected {', '.join(BENCHMARKS)}")
    data = args.data if args.data is not None else data_root()
    if data is not None and not Path(data).is_dir():
        parser.error(f"--data: {data} is not a folder")
    if data is None:
        print("no evaluation data found (set FLOWAVOID_DATA or use --data); only data-free benchmarks run", flush=True)
    if args.sim_data is not None:
        sim_data = args.sim_data.resolve()
        if sim_data == REPO_ROOT or REPO_ROOT in sim_data.parents:
            parser.error(f"--sim-data: {args.sim_data} lies inside the repository; expected a folder outside it")
    suite = Suite(Path(data) if data is not None else None, args.out, args.quick, args_list,
                  sim_data=args.sim_data.resolve() if args.sim_data is not None else None)
    print(f"machine: {suite.machine['cpu']}, {suite.machine['cores']} cores, OpenCV {suite.machine['opencv']}", flush=True)
    started = time.perf_counter()
    steps = {"flow": run_flow, "detect": run_detect, "bench": run_bench, "speed": run_speed,
             "sim_export": run_sim_export, "sim_speed": run_sim_speed, "closed_loop": run_closed_loop,
             "tradeoff": run_tradeoff, "learned": run_learned, "closed_loop_protocol": run_closed_loop_protocol,
             "looming": run_looming, "false_threats": run_false_threats, "sensor_ablation": run_sensor_ablation,
             "nearness": run_nearness}
    for name in BENCHMARKS:
        if name in only:
            steps[name](suite)
    print(f"done in {time.perf_counter() - started:.0f} s; now: python benchmarks/make_report.py", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
