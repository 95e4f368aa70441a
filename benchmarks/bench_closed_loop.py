"""The closed-loop benchmark protocol (``flowavoid sim bench``) as a results file.

Flies :data:`flowavoid.sim.protocol.PROTOCOLS` (every benchmark scenario x 3 difficulty levels x
trials, validation seeds 1000+ only, the default pipeline and the study's baseline on the same
worlds) under the ``tello`` and ``ideal`` sensor profiles, and writes
``results/closed_loop_protocol.json`` in the format of ``run_all.py`` (split, git commit,
machine, command), which ``make_report.py`` turns into the BENCHMARKS.md section.

    python benchmarks/bench_closed_loop.py --protocol full --workers 2          # 324 episodes per profile
    python benchmarks/bench_closed_loop.py --protocol quick                     # development
    python benchmarks/bench_closed_loop.py --protocol full --trials 1 --workers 2   # a smaller full run

``run_all.py --only closed_loop_protocol`` runs it as part of the suite (``--quick`` there
means the quick protocol).  The wall-clock time is recorded: the machine may be shared.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
if str(HERE.parent / "src") not in sys.path:
    sys.path.insert(0, str(HERE.parent / "src"))
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))


#: The pipelines every protocol run flies on the same worlds: the default and the study's.
PLANNERS = ("default", "baseline")


def fly(protocol: str, sensors: list[str], workers: int, trials: int | None, scenarios: list[str] | None,
        failure_videos: str | None, executor: str = "process", partial: Path | None = None,
        stall_s: float | None = None, end_unreachable: bool = False) -> dict[str, Any]:
    """Run the protocol; print one line per episode (and append it to ``partial``, JSON lines)."""
    import json

    from flowavoid.sim.executors import PipelineFactory
    from flowavoid.sim.protocol import run_protocol

    def show(r: Any) -> None:
        print(f"  {r.scenario:<12} d{r.difficulty} seed {r.seed:<5} {r.planner:<9} {r.sensors:<6} {r.ended_by:<9} "
              f"progress {r.progress:.2f}  {r.wall_s:.0f} s wall", flush=True)
        if partial is not None:
            with open(partial, "a", encoding="utf-8") as f:
                f.write(json.dumps(r.to_json(), allow_nan=False) + "\n")

    return run_protocol(protocol, PipelineFactory("default"), planners=PLANNERS, sensors=sensors,
                        trials=trials, scenarios=scenarios, workers=workers, executor=executor,
                        failure_video_dir=failure_videos, on_episode=show, stall_s=stall_s,
                        end_unreachable=end_unreachable)


def from_partial(path: Path, protocol: str, sensors: list[str], trials: int | None,
                 scenarios: list[str] | None, wall_s: float) -> dict[str, Any]:
    """A report from the episodes a run finished (its JSON lines), when it was stopped early."""
    import json
    from dataclasses import replace

    from flowavoid.sim.closed_loop import EpisodeResult
    from flowavoid.sim.protocol import PROTOCOLS, protocol_summary

    rows = [EpisodeResult.from_json(json.loads(line)) for line in path.read_text().splitlines() if line.strip()]
    p = PROTOCOLS[protocol]
    if trials is not None:
        p = replace(p, trials=trials)
    if scenarios:
        p = replace(p, scenarios=tuple(scenarios))
    planned = len(p.specs(PLANNERS, sensors))
    return {"protocol": {**p.to_json(), "planned_episodes": planned, "stopped_early": len(rows) < planned},
            "planners": list(PLANNERS), "sensors": sensors, "split": "validation", "episodes": len(rows),
            "wall_s": wall_s, "executor": "process", "rows": [r.to_json() for r in rows],
            "summary": protocol_summary(rows)}


def _command(protocol: str, sensors: list[str], workers: int, trials: int | None, scenarios: list[str] | None,
             stall_s: float | None = None, end_unreachable: bool = False) -> str:
    parts = ["flowavoid", "sim", "bench", "--protocol", protocol, "--sensors", ",".join(sensors),
             "--workers", str(workers)]
    if trials is not None:
        parts += ["--trials", str(trials)]
    if scenarios:
        parts += ["--scenario", ",".join(scenarios)]
    if stall_s is not None:
        parts += ["--stall-s", f"{stall_s:g}"]
    if end_unreachable:
        parts += ["--end-unreachable"]
    return " ".join(parts + ["--json", "closed_loop_protocol.json"])


def write(suite: Any, report: dict[str, Any], protocol: str, sensors: list[str], workers: int,
          trials: int | None, scenarios: list[str] | None, stall_s: float | None = None,
          end_unreachable: bool = False) -> Path:
    settings = {"protocol": report["protocol"], "planners": report["planners"], "sensors": sensors,
                "ran_on_commit": report.get("ran_on_commit"),
                "workers": workers, "executor": report["executor"], "wall_s": report["wall_s"],
                "episodes": report["episodes"], "source": "benchmarks/bench_closed_loop.py"}
    seeds = report["protocol"]["seeds"]
    return suite.write("closed_loop_protocol", "closed_loop_protocol",
                       "Closed-loop benchmark protocol: success against difficulty, sensor profiles tello and ideal",
                       [_command(protocol, sensors, workers, trials, scenarios, stall_s, end_unreachable)], settings,
                       {"rows": report["rows"], "summary": report["summary"]}, split="validation",
                       split_detail=f"simulator validation seeds {seeds[0]}-{seeds[-1]} per scenario and level")


def run_closed_loop_protocol(suite: Any) -> None:
    """``run_all.py`` entry: the quick protocol with ``--quick``, else the full one, 2 workers."""
    protocol = "quick" if suite.quick else "full"
    sensors = ["tello", "ideal"]
    print(f"closed_loop_protocol: {protocol} protocol, sensors {', '.join(sensors)}", flush=True)
    report = fly(protocol, sensors, 2, None, None, None)
    write(suite, report, protocol, sensors, 2, None, None)


def _head() -> str | None:
    import subprocess

    out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=HERE, capture_output=True, text=True, check=False)
    return out.stdout.strip() or None


def main(argv: list[str] | None = None) -> int:
    from run_all import Suite

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", default="full", choices=("quick", "full"))
    parser.add_argument("--sensors", default="tello,ideal", help="comma list of sensor profiles")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--trials", type=int, default=None, help="seeds per scenario and level (overrides)")
    parser.add_argument("--scenario", default=None, help="comma list (default: every benchmark scenario)")
    parser.add_argument("--failure-videos", default=None, help="folder for the failed episodes' videos")
    parser.add_argument("--out", type=Path, default=HERE / "results")
    parser.add_argument("--partial", type=Path, default=None, help="append each finished episode here (JSON lines)")
    parser.add_argument("--from-partial", type=float, default=None, metavar="WALL_S",
                        help="do not fly: write the results from --partial (a run stopped early after WALL_S s)")
    parser.add_argument("--commit", default=None, help="the commit the episodes ran on (default: HEAD now)")
    parser.add_argument("--stall-s", type=float, default=None,
                        help="end episodes as stalled after S s without 0.5 m of progress (a protocol change)")
    parser.add_argument("--end-unreachable", action="store_true",
                        help="end episodes once the goal is out of reach in the time left (a protocol change)")
    args = parser.parse_args(argv)
    sensors = [s.strip() for s in args.sensors.split(",") if s.strip()]
    scenarios = [s.strip() for s in args.scenario.split(",")] if args.scenario else None
    suite = Suite(None, args.out, args.protocol == "quick", list(argv if argv is not None else sys.argv[1:]))
    if args.from_partial is not None:
        report = from_partial(args.partial, args.protocol, sensors, args.trials, scenarios, args.from_partial)
    else:
        report = fly(args.protocol, sensors, args.workers, args.trials, scenarios, args.failure_videos,
                     partial=args.partial, stall_s=args.stall_s, end_unreachable=args.end_unreachable)
    report["ran_on_commit"] = args.commit or _head()
    write(suite, report, args.protocol, sensors, args.workers, args.trials, scenarios, args.stall_s,
          args.end_unreachable)
    print(f"{report['episodes']} episodes in {report['wall_s']:.0f} s with {args.workers} worker(s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
