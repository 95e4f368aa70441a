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
  ``benchmarks/bench_flow_speed.py --json FILE`` when present, else measured here).

Each file holds ``{"benchmark", "kind", "title", "commands", "suite_command", "date", "machine",
"quick", "settings", "result", "failures"}``: ``commands`` are the ``flowavoid`` command lines
that reproduce the table (run from the repository root), ``result`` what they return.
A benchmark whose data is missing is skipped with a message; a backend that fails is recorded
in ``failures`` and the rest goes on.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT / "src") not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(REPO_ROOT / "src"))

BENCHMARKS = ("flow", "detect", "bench", "speed")
SPEED_SIZES = ((320, 240), (640, 480))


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


def _command(*parts: Any) -> str:
    return " ".join(shlex.quote(str(p)) for p in parts if p is not None and p != "")


class Suite:
    """Shared state of one run: where results go, the metadata every file carries."""

    def __init__(self, data: Path | None, out: Path, quick: bool, argv: list[str]) -> None:
        self.data = data
        self.out = out
        self.quick = quick
        self.suite_command = _command("python", "benchmarks/run_all.py", *argv)
        self.machine = machine_info()
        self.date = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")

    def data_path(self, sub: str) -> Path | None:
        if self.data is None:
            return None
        p = self.data / sub
        return p if p.exists() else None

    def write(self, name: str, kind: str, title: str, commands: list[str], settings: dict[str, Any],
              result: Any, failures: list[dict[str, str]] | None = None) -> Path:
        from flowavoid.evaluation.bench import write_json

        doc = {"benchmark": name, "kind": kind, "title": title, "commands": commands,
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
                    _merge_flow(results), failures)


def run_detect(suite: Suite) -> None:
    from flowavoid.errors import FlowavoidError
    from flowavoid.evaluation.detect import evaluate_detection

    import flowavoid.detection.background  # noqa: F401  registers mog2 / knn
    from flowavoid.cli.app import build_overrides, make_pipeline

    jobs = [
        ("detect_davis", "Moving-object detection: DAVIS 2016 sample (moving camera)", "davis", "davis",
         [("baseline", "baseline", None), ("default", "default", None)], 30 if suite.quick else None),
        ("detect_cdnet_highway", "Moving-object detection: CDnet 2014 highway (static camera)", "cdnet/highway",
         "cdnet", [("baseline", "baseline", None), ("default", "default", None), ("knn", "baseline", "knn"),
                   ("mog2", "baseline", "mog2")], 520 if suite.quick else None),
    ]
    for name, title, sub, fmt, pipelines, max_frames in jobs:
        path = suite.data_path(sub)
        if path is None:
            print(f"{name}: no {sub}/ in the data folder; skipped", flush=True)
            continue
        t0 = time.perf_counter()
        runs, failures, commands = [], [], []
        for label, preset, detector in pipelines:
            print(f"{name}: {label}", flush=True)
            commands.append(_command("flowavoid", "eval", "detect", _rel(path), "--format", fmt, "--pipeline", preset,
                                     *(("--detector", detector) if detector else ()),
                                     *(("--max-frames", max_frames) if max_frames else ())))
            try:
                config = make_pipeline(None, preset, build_overrides(detector=detector)).config
                result = evaluate_detection(path, fmt, config=config, max_frames=max_frames)
            except FlowavoidError as exc:
                failures.append({"pipeline": label, "error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"})
                print(f"  {label}: FAILED {failures[-1]['error']}", flush=True)
                continue
            from flowavoid.detection.base import DETECTORS

            image_only = getattr(DETECTORS.get(config.detection.name), "needs", "dense") == "image"
            runs.append({"label": label, "preset": preset, "detector": config.detection.name,
                         "flow": None if image_only else config.flow.name, "result": result})
        suite.write(name, "detect", title, commands,
                    {"max_frames": max_frames, "every": 1, "wall_s": round(time.perf_counter() - t0, 1)},
                    {"runs": runs}, failures)


def run_bench(suite: Suite) -> None:
    from flowavoid.errors import FlowavoidError
    from flowavoid.evaluation.bench import bench

    size, frames, repeats = (640, 480), (30 if suite.quick else 120), (2 if suite.quick else 3)
    pipelines = "default,baseline"
    print(f"bench: {pipelines} at {size[0]}x{size[1]}, {frames} frames x {repeats} rounds", flush=True)
    command = _command("flowavoid", "bench", "--size", f"{size[0]}x{size[1]}", "--frames", frames,
                       "--pipelines", pipelines, "--repeats", repeats)
    t0 = time.perf_counter()
    try:
        result = bench(None, size, frames, pipelines, repeats)
    except FlowavoidError as exc:
        print(f"bench: FAILED {type(exc).__name__}: {exc}", flush=True)
        return
    suite.write(f"bench_{size[0]}x{size[1]}", "bench", f"End-to-end speed at {size[0]}x{size[1]} (demo clip, H.264)",
                [command], {"size": list(size), "frames": frames, "repeats": repeats, "threads": 1,
                            "source": "demo (H.264)", "wall_s": round(time.perf_counter() - t0, 1)}, result)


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
                        result)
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
                result, failures)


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
    suite = Suite(Path(data) if data is not None else None, args.out, args.quick, args_list)
    print(f"machine: {suite.machine['cpu']}, {suite.machine['cores']} cores, OpenCV {suite.machine['opencv']}", flush=True)
    started = time.perf_counter()
    steps = {"flow": run_flow, "detect": run_detect, "bench": run_bench, "speed": run_speed}
    for name in BENCHMARKS:
        if name in only:
            steps[name](suite)
    print(f"done in {time.perf_counter() - started:.0f} s; now: python benchmarks/make_report.py", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
