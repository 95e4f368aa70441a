"""Closed-loop comparison of pipeline configs on the simulator's *tuning* seeds: the decisions' numbers.

A setting becomes the default only by a rule declared before its run, on tuning seeds
(``flowavoid.splits.SIM_TUNING_SEEDS``), never on the validation seeds that
``flowavoid sim bench`` reports. This flies every benchmark scenario x difficulty level x seed
for each config and sensor profile (the same episodes for all) and prints goals, collisions and
mean progress per config and profile, and which episodes changed against the first config.

    python benchmarks/compare_tuning.py --configs default,benchmarks/configs/nearness.toml \\
        --seeds 6,7,8,9,10,11 --sensors tello,ideal --workers 2 --json compare.json

``default`` is the default preset; anything else a TOML config (``base = "default"`` and its
changes). About 13-20 minutes per 108 episodes of ``tello`` with 2 workers on this machine.

``--reference earlier.json`` takes the first config's episodes from an earlier run's JSON
(this script's) instead of flying them all again: ``--verify N`` of them (spread over the
list) are flown again first, and any that does not reproduce exactly (outcome, progress, time)
stops the run, so the reference holds only for the code it was measured on.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
if str(HERE.parent / "src") not in sys.path:
    sys.path.insert(0, str(HERE.parent / "src"))


def outcome(row: dict[str, Any]) -> str:
    """``goal``, ``collision:<what>`` or how else the episode ended."""
    if row["success"]:
        return "goal"
    if row["collided"]:
        return f"collision:{row.get('collided_with')}"
    return str(row["ended_by"])


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Goals, collisions and mean progress of ``rows``."""
    n = len(rows)
    return {"episodes": n, "goals": sum(bool(r["success"]) for r in rows),
            "collisions": sum(bool(r["collided"]) for r in rows),
            "progress": round(sum(float(r["progress"]) for r in rows) / n, 3) if n else None}


def changes(base: list[dict[str, Any]], other: list[dict[str, Any]]) -> list[str]:
    """The episodes whose outcome differs, ``scenario seed level: before -> after``."""
    return [f"{a['scenario']} {a['seed']} {a['difficulty']}: {outcome(a)} -> {outcome(b)}"
            for a, b in zip(base, other) if outcome(a) != outcome(b)]


def key(row: dict[str, Any]) -> tuple[str, int, int]:
    """An episode's ``(scenario, seed, difficulty)``."""
    return str(row["scenario"]), int(row["seed"]), int(row["difficulty"])


def reproduces(old: dict[str, Any], new: dict[str, Any]) -> bool:
    """Whether episode ``new`` ended as ``old`` did (outcome, progress and time)."""
    return (outcome(old) == outcome(new) and abs(float(old["progress"]) - float(new["progress"])) < 1e-3
            and abs(float(old["time_s"]) - float(new["time_s"])) < 1e-3)


def reference_rows(path: Path, config: str, profile: str, specs: list[Any]) -> list[dict[str, Any]]:
    """The rows of ``config`` under ``profile`` in an earlier run's JSON, in ``specs``' order."""
    data = json.loads(path.read_text())
    try:
        rows = data["profiles"][profile][config]["rows"]
    except KeyError:
        raise SystemExit(f"{path}: no rows for config {config!r} under {profile!r}") from None
    by_key = {key(r): r for r in rows}
    missing = [s for s in specs if (s.scenario, s.seed, s.difficulty) not in by_key]
    if missing:
        raise SystemExit(f"{path}: {len(missing)} of the episodes are missing (first: {missing[0]})")
    return [by_key[(s.scenario, s.seed, s.difficulty)] for s in specs]


def verified(rows: list[dict[str, Any]], specs: list[Any], factory: Any, workers: int, n: int) -> None:
    """Fly ``n`` of ``specs`` again (evenly spread) and stop unless each reproduces its row."""
    from flowavoid.sim.executors import execute

    picks = sorted({round(i * (len(specs) - 1) / max(1, n - 1)) for i in range(n)}) if n > 0 else []
    again = [r.to_json() for r in execute([specs[i] for i in picks], factory, workers=workers)]
    bad = [f"{' '.join(map(str, key(rows[i])))}: {outcome(rows[i])} {rows[i]['progress']} -> {outcome(r)} {r['progress']}"
           for i, r in zip(picks, again) if not reproduces(rows[i], r)]
    if bad:
        raise SystemExit("the reference does not reproduce on this code:\n  " + "\n  ".join(bad))
    print(f"reference: {len(picks)} of {len(rows)} episodes flown again, all reproduced", flush=True)


def run(configs: list[str], seeds: list[int], sensors: list[str], workers: int,
        reference: Path | None = None, verify: int = 6) -> dict[str, Any]:
    from flowavoid.sim.closed_loop import EpisodeSpec, benchmark_scenarios
    from flowavoid.sim.executors import PipelineFactory, execute
    from flowavoid.splits import require_tuning_seeds

    seeds = require_tuning_seeds(seeds)
    out: dict[str, Any] = {}
    for profile in sensors:
        specs = [EpisodeSpec(sc, seed, "default", level, profile, 40.0)
                 for sc in benchmark_scenarios() for level in (1, 2, 3) for seed in seeds]
        by_config = {}
        for i, config in enumerate(configs):
            t0 = time.perf_counter()
            factory = PipelineFactory() if config == "default" else PipelineFactory(config=config)
            if i == 0 and reference is not None:
                rows = reference_rows(reference, config, profile, specs)
                verified(rows, specs, factory, workers, verify)
            else:
                rows = [r.to_json() for r in execute(specs, factory, workers=workers)]
            by_config[config] = {"summary": {**summary(rows), "wall_s": round(time.perf_counter() - t0, 1)},
                                 "rows": rows, **({"reference": str(reference)} if i == 0 and reference else {})}
            print(f"{profile:6s} {config}: {by_config[config]['summary']}", flush=True)
        first = by_config[configs[0]]["rows"]
        for config in configs[1:]:
            by_config[config]["changes"] = changes(first, by_config[config]["rows"])
            print(f"{profile:6s} {config} against {configs[0]}:", *by_config[config]["changes"], sep="\n  ")
        out[profile] = by_config
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--configs", default="default", help="comma list: default and/or TOML config files")
    p.add_argument("--seeds", default="6,7,8,9,10,11", help="tuning seeds (0-999)")
    p.add_argument("--sensors", default="tello,ideal")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--reference", type=Path, default=None,
                   help="an earlier run's JSON: the first config's rows from it (verified, see --verify)")
    p.add_argument("--verify", type=int, default=6, help="with --reference: episodes flown again to check it")
    args = p.parse_args(argv)
    result = run(args.configs.split(","), [int(s) for s in args.seeds.split(",")], args.sensors.split(","),
                 args.workers, reference=args.reference, verify=args.verify)
    if args.json is not None:
        args.json.write_text(json.dumps({"command": " ".join(sys.argv), "split": "tuning", "profiles": result}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
