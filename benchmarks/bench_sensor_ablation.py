"""Closed-loop success under each sensor effect: which part of a real camera link costs the goals.

The default pipeline flies the benchmark scenarios at levels 1-3 in closed loop under the
``tello`` profile and under ``tello`` with one effect switched back to ideal; every variant flies
the same worlds. Where :mod:`bench_false_threats` counts false threats on a fixed course, this
counts what they cost: goals, collisions, time-outs, progress. The variants are those of
``bench_false_threats.py`` (``tello-X``: the tello profile without X), where X may also be
``image`` (exposure drift, pixel noise and motion blur together), ``position`` (the position
reported: an exact goal bearing) and ``imu`` (exact velocity, yaw and gyro).

    python benchmarks/bench_sensor_ablation.py --seeds 1000 --workers 2 --json sensor_ablation.json

Seeds 0-999 are the simulator's tuning split; report seeds >= 1000 (``run_all.py --only
sensor_ablation`` flies validation seed 1000).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from bench_false_threats import SCENARIOS, variant_sensors

DEFAULT_VARIANTS = "tello,tello-latency,tello-h264,tello-image,tello-position,tello-imu"


def episode_specs(variants: list[str], seeds: list[int], levels: list[int], max_time_s: float) -> list[Any]:
    """One :class:`~flowavoid.sim.closed_loop.EpisodeSpec` per variant, scenario, level and seed."""
    from flowavoid.sim.closed_loop import EpisodeSpec

    specs = []
    for name in variants:
        profile, overrides = variant_sensors(name)
        env = (("sensor_settings", overrides),) if overrides else ()
        for scenario in SCENARIOS:
            for level in levels:
                specs += [EpisodeSpec(scenario, seed, "default", level, profile, max_time_s, env) for seed in seeds]
    return specs


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Goals (with a 95 % Wilson interval), collisions, time-outs and mean progress of some episodes."""
    from flowavoid.evaluation.stats import rate

    n = len(rows)
    progress = [float(r["progress"]) for r in rows if r.get("progress") is not None]
    return {"episodes": n, "success": rate(sum(bool(r["success"]) for r in rows), n).as_dict(),
            "collisions": sum(bool(r["collided"]) for r in rows),
            "timeouts": sum(r.get("ended_by") == "time" for r in rows),
            "errors": sum(r.get("ended_by") == "error" for r in rows),
            "mean_progress": round(sum(progress) / len(progress), 3) if progress else None}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Fly every variant's episodes; ``{"variants": {name: summary}, "rows": [...]}``."""
    from flowavoid.sim.cli import make_pipeline_factory
    from flowavoid.sim.executors import execute

    variants = args.variants.split(",")
    seeds = [int(v) for v in args.seeds.split(",")]
    levels = [int(v) for v in args.levels.split(",")]
    specs = episode_specs(variants, seeds, levels, args.max_time)
    per_variant = len(specs) // len(variants)
    t0 = time.perf_counter()
    results = execute(specs, make_pipeline_factory("default", args.config), workers=args.workers)
    rows = []
    for k, r in enumerate(results):
        rows.append({**r.to_json(), "variant": variants[k // per_variant]})
    summary = {name: summarise([r for r in rows if r["variant"] == name]) for name in variants}
    for name, s in summary.items():
        print(f"sensor ablation: {name:<16} goals {s['success']['successes']}/{s['episodes']} "
              f"collisions {s['collisions']} progress {s['mean_progress']}", flush=True)
    return {"variants": summary, "rows": rows, "wall_s": round(time.perf_counter() - t0, 1)}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variants", default=DEFAULT_VARIANTS)
    p.add_argument("--seeds", default="1000", help="simulator seeds (>= 1000: validation)")
    p.add_argument("--levels", default="1,2,3", help="difficulty levels")
    p.add_argument("--max-time", type=float, default=40.0, help="time limit per episode, simulated seconds")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--config", type=Path, default=None, help="pipeline TOML instead of the default preset")
    p.add_argument("--json", type=Path, default=None)
    return p


def run_suite(suite: Any) -> None:
    """``sensor_ablation.json`` through ``run_all.Suite`` (validation seed 1000; 1000 with --quick, one level)."""
    from flowavoid.splits import split_of_sim_seed

    argv = ["--seeds", "1000"] + (["--levels", "2", "--variants", "tello,tello-h264"] if suite.quick else [])
    args = parser().parse_args(argv)
    result = measure(args)
    command = "python benchmarks/bench_sensor_ablation.py " + " ".join(argv)
    settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "json"}
    seeds = [int(v) for v in args.seeds.split(",")]
    settings.update(seeds=seeds, levels=[int(v) for v in args.levels.split(",")], variants=args.variants.split(","))
    suite.write("sensor_ablation", "sensor_ablation", "Closed loop under each sensor effect (tello with one effect off)",
                [command], settings, result, split=split_of_sim_seed(seeds[0]),
                split_detail=f"simulator seeds {args.seeds}, levels {args.levels}, every benchmark scenario")


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    result = measure(args)
    if args.json is not None:
        settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
        args.json.write_text(json.dumps({"command": " ".join(sys.argv), "settings": settings, **result}, indent=2))


if __name__ == "__main__":
    main()
