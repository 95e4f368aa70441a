"""The learned detector against the residual detector, on validation data only; inference runtimes.

    python benchmarks/bench_learned.py                    # writes benchmarks/results/learned.json
    python benchmarks/run_all.py --only learned           # the same, from the suite

* **Detection**: the ``default`` pipeline with its ``residual`` detector and with
  ``--detector learned``, scored by ``flowavoid eval detect`` on the DAVIS sample (8 sequences,
  moving camera), CDnet highway (static camera) and a simulator export of validation seeds
  (1000-1002 of ``crossing``, ``park``, ``thrown_ball``, oracle pilot).  None of it was used to
  train or tune the network (it saw only simulator seeds 100-999).
  On CDnet the SuBSENSE-style background model (``--detector subsense``) runs too.
* **Runtime**: median milliseconds of one network inference (128 x 96 input) with OpenCV's DNN
  module and with onnxruntime, one thread each, interleaved call by call in one process.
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
#: (label, detector, --set options) of each pipeline compared.
PIPELINES = (("residual (default)", None, ()), ("learned", "learned", ()),
             ("learned, network every 2nd frame", "learned", ("detection.params.network_every=2",)))
#: Static-camera background models, on CDnet only.
STATIC_CAMERA = (("subsense", "subsense", ()),)


def measure_runtimes(repeats: int = 50) -> dict[str, Any]:
    """Median ms per inference for each installed runtime, both on one thread, interleaved call by
    call (so that load from other processes hits both alike); CPU time of the calling thread beside
    the wall clock."""
    import cv2
    import numpy as np

    from flowavoid.learn.features import FEATURE_CHANNELS, FEATURE_SIZE
    from flowavoid.learn.infer import SegmenterModel

    x = np.random.default_rng(0).standard_normal((len(FEATURE_CHANNELS), FEATURE_SIZE[1], FEATURE_SIZE[0]))
    x = x.astype(np.float32)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    models: dict[str, Any] = {}
    out: dict[str, Any] = {}
    for runtime in ("opencv", "onnxruntime"):
        try:
            models[runtime] = SegmenterModel(runtime=runtime, threads=1)  # type: ignore[arg-type]
        except ImportError as exc:
            out[runtime] = {"error": str(exc)}
    wall: dict[str, list[float]] = {k: [] for k in models}
    cpu: dict[str, list[float]] = {k: [] for k in models}
    try:
        for i in range(repeats + 5):
            for name, model in models.items():
                w0, c0 = time.perf_counter(), time.thread_time()
                model.logits(x)
                if i >= 5:  # warm-up calls are not counted
                    wall[name].append((time.perf_counter() - w0) * 1e3)
                    cpu[name].append((time.thread_time() - c0) * 1e3)
    finally:
        cv2.setNumThreads(threads)
    for name in models:
        out[name] = {"median_ms": round(statistics.median(wall[name]), 3),
                     "median_cpu_ms": round(statistics.median(cpu[name]), 3), "repeats": repeats, "threads": 1}
    return out


def _evaluate(path: Path, fmt: str, detector: str | None, max_frames: int | None,
              sets: tuple[str, ...] = ()) -> dict[str, Any]:
    from flowavoid.cli.app import build_overrides, make_pipeline
    from flowavoid.evaluation.detect import evaluate_detection

    config = make_pipeline(None, "default", build_overrides(detector=detector, sets=list(sets))).config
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
        for label, detector, sets in PIPELINES + (STATIC_CAMERA if fmt == "cdnet" else ()):
            print(f"learned: {key} {label}", flush=True)
            shown = "$SIM_DATA" if fmt == "folder" else str(path)
            commands.append(f"flowavoid eval detect {shown} --format {fmt} --pipeline default"
                            + (f" --detector {detector}" if detector else "")
                            + "".join(f" --set {x}" for x in sets)
                            + (f" --max-frames {max_frames}" if max_frames else ""))
            image_only = detector == "subsense"
            runs.append({"label": label, "detector": detector or "residual",
                         "flow": None if image_only else "dis_fast (default)",
                         "result": _evaluate(path, fmt, detector, max_frames, sets)})
        results[key] = {"runs": runs}
    results["runtimes_ms"] = measure_runtimes(20 if suite.quick else 50)
    suite.write("learned", "learned", "Learned motion segmenter against the residual detector (validation data)",
                commands, {"max_frames": max_frames, "wall_s": round(time.perf_counter() - t0, 1),
                           "sim_scenarios": list(SIM_SCENARIOS), "sim_seeds": list(SIM_SEEDS)},
                results, split="validation",
                split_detail="DAVIS sample (8 sequences), CDnet highway, simulator seeds 1000-1002; "
                             f"the network was trained on simulator seeds {_trained_seeds()} only (for the "
                             "residual detector, four DAVIS sequences and CDnet highway are tuning data)")


def _trained_seeds() -> str:
    """The packaged network's training seeds, from its model card."""
    import json

    from flowavoid.learn.infer import packaged_model_path

    card = json.loads(packaged_model_path().with_name("segmenter.card.json").read_text(encoding="utf-8"))
    parts = card["data"].get("parts") or [{"seeds": card["data"]["train_seeds"]}]
    return ", ".join(f"{p['seeds'][0]}-{p['seeds'][1]}" for p in parts)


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
