"""The learned detector against the residual detector, on validation data only; inference runtimes.

    python benchmarks/bench_learned.py                    # writes benchmarks/results/learned.json
    python benchmarks/run_all.py --only learned           # the same, from the suite

* **Detection**: the ``default`` pipeline with its ``residual`` detector and with
  ``--detector learned``, scored by ``flowavoid eval detect`` on the DAVIS sample (8 sequences,
  moving camera), CDnet highway (static camera) and a simulator export of validation seeds
  (1000-1002 of ``crossing``, ``park``, ``thrown_ball``, oracle pilot).  None of it was used to
  train or tune the network (it saw only simulator seeds 100-999).
* **Runtime**: median milliseconds of one network inference (128 x 96 input) with OpenCV's DNN
  module and with onnxruntime (one thread), measured in the same process.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
if str(HERE.parent / "src") not in sys.path:
    sys.path.insert(0, str(HERE.parent / "src"))

SIM_SCENARIOS = ("crossing", "park", "thrown_ball")
SIM_SEEDS = (1000, 1001, 1002)
PIPELINES = (("residual (default)", None), ("learned", "learned"))


def measure_runtimes(repeats: int = 50) -> dict[str, Any]:
    """Median ms per inference for each runtime that is installed (the same input, same process)."""
    import numpy as np

    from flowavoid.learn.features import FEATURE_CHANNELS, FEATURE_SIZE
    from flowavoid.learn.infer import SegmenterModel

    x = np.random.default_rng(0).standard_normal((len(FEATURE_CHANNELS), FEATURE_SIZE[1], FEATURE_SIZE[0]))
    x = x.astype(np.float32)
    out: dict[str, Any] = {}
    for runtime in ("opencv", "onnxruntime"):
        try:
            model = SegmenterModel(runtime=runtime)  # type: ignore[arg-type]
        except ImportError as exc:
            out[runtime] = {"error": str(exc)}
            continue
        for _ in range(5):
            model.logits(x)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            model.logits(x)
            times.append((time.perf_counter() - t0) * 1e3)
        out[runtime] = {"median_ms": round(statistics.median(times), 3), "repeats": repeats}
    return out


def _evaluate(path: Path, fmt: str, detector: str | None, max_frames: int | None) -> dict[str, Any]:
    from flowavoid.cli.app import build_overrides, make_pipeline
    from flowavoid.evaluation.detect import evaluate_detection

    config = make_pipeline(None, "default", build_overrides(detector=detector)).config
    return evaluate_detection(path, fmt, config=config, max_frames=max_frames)


def _sim_export(folder: Path, frames: int) -> list[str]:
    from flowavoid.sim.export import export_dataset

    commands = []
    for scenario in SIM_SCENARIOS:
        export_dataset(scenario, SIM_SEEDS, folder, frames=frames)
        commands.append(f"flowavoid sim export {scenario} --seeds {SIM_SEEDS[0]}-{SIM_SEEDS[-1]} --frames {frames} "
                        f"--out $SIM_DATA")
    return commands


def run_learned(suite: Any) -> None:
    """Write ``learned.json`` (kind ``learned``) through the suite."""
    t0 = time.perf_counter()
    max_frames = 30 if suite.quick else None
    datasets: list[tuple[str, Path, str]] = []
    for key, sub, fmt in (("davis", "davis", "davis"), ("cdnet_highway", "cdnet/highway", "cdnet")):
        p = suite.data_path(sub)
        if p is None:
            print(f"learned: no {sub}/ in the data folder; skipped", flush=True)
        else:
            datasets.append((key, p, fmt))
    commands: list[str] = []
    sim_dir = Path(tempfile.mkdtemp(prefix="flowavoid-learned-sim-"))
    commands += _sim_export(sim_dir, 20 if suite.quick else 60)
    datasets.append(("sim_validation", sim_dir, "folder"))
    results: dict[str, Any] = {}
    for key, path, fmt in datasets:
        runs = []
        for label, detector in PIPELINES:
            print(f"learned: {key} {label}", flush=True)
            shown = "$SIM_DATA" if fmt == "folder" else str(path)
            commands.append(f"flowavoid eval detect {shown} --format {fmt} --pipeline default"
                            + (f" --detector {detector}" if detector else "")
                            + (f" --max-frames {max_frames}" if max_frames else ""))
            runs.append({"label": label, "detector": detector or "residual", "flow": "dis_fast (default)",
                         "result": _evaluate(path, fmt, detector, max_frames)})
        results[key] = {"runs": runs}
    results["runtimes_ms"] = measure_runtimes(20 if suite.quick else 50)
    suite.write("learned", "learned", "Learned motion segmenter against the residual detector (validation data)",
                commands, {"max_frames": max_frames, "wall_s": round(time.perf_counter() - t0, 1),
                           "sim_scenarios": list(SIM_SCENARIOS), "sim_seeds": list(SIM_SEEDS)},
                results, split="validation",
                split_detail="DAVIS sample (8 sequences), CDnet highway, simulator seeds 1000-1002; "
                             "the network was trained on simulator seeds 100-459 only")


def main(argv: list[str] | None = None) -> int:
    import argparse

    from run_all import Suite

    from flowavoid.evaluation.data import data_root

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=HERE / "results")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    data = args.data if args.data is not None else data_root()
    suite = Suite(Path(data) if data is not None else None, args.out, args.quick, list(argv or sys.argv[1:]))
    run_learned(suite)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
