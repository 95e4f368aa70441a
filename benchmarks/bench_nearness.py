"""Nearness from motion parallax against the simulator's depth: is what it calls near, near?

The default planner flies each episode in closed loop with the nearness measured on every
frame but its near runs not given to the memory (``planner.params.nearness_max_m = 0``); the
default's parallax check (``near_field.parallax_check``) still reads it, so since the ninth
round an estimate can steer the flight it is scored on by making the memory forget a segment. Per frame, each column bin's estimate (``tau_s`` x the
speed the telemetry reports, as the planner converts it) is compared with the truth of the
newest rendered frame: the median distance along the rays of the bin's pixels within
``band_deg`` of the horizon (the renderer's depth; under latency the delivered frame is a few
metres-per-second times 0.15-0.3 s older, which this ignores).

Per sensor profile:

* **false near**: bins read nearer than 0.8 m where the truth is farther than 1.5 m (fraction of
  measured bins), and frames with a run of such bins at least 5 deg wide, alone and two frames
  in a row (overlapping), which is what the threat planner takes into its memory;
* **seen**: bins whose truth is nearer than 1 m that read nearer than 1.5 m;
* **error**: the median of ``|estimate / truth - 1|`` where both are finite and the truth is
  under 2 m;
* **false clear**: of the bins whose truth is nearer than 1 m and lies within a third of the
  bin's reach (``Nearness.reach_s`` x the speed: where the near-field memory's parallax check,
  ``near_field.parallax_check``, takes a bin's word), those read farther than twice the truth:
  how often the check would see through something that is there.

    python benchmarks/bench_nearness.py                      # validation seeds 1000-1001
    python benchmarks/bench_nearness.py --seeds 6,7 --json n.json

Seeds 0-999 are the simulator's tuning split (the two-frame rule was set on seeds 6-10); report
seeds >= 1000.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
if str(HERE.parent / "src") not in sys.path:
    sys.path.insert(0, str(HERE.parent / "src"))

SCENARIOS = ("crossing", "forest", "kite", "park", "thrown_ball", "wall_gap")
FALSE_NEAR_M, FAR_M, NEAR_M, SEEN_M, ERROR_BELOW_M, MIN_RUN_DEG = 0.8, 1.5, 1.0, 1.5, 2.0, 5.0
CHECK_MARGIN, CHECK_FACTOR = 3.0, 2.0  # the parallax check's defaults (NearFieldSettings)


def true_bins(depth_m: np.ndarray, camera: Any, edges_deg: np.ndarray, band_deg: float) -> np.ndarray:
    """Per column bin, the median distance along the rays of its pixels near the horizon."""
    h, w = depth_m.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    rx, ry = (xs - camera.cx) / camera.fx, (ys - camera.cy) / camera.fy
    dist = depth_m * np.sqrt(1.0 + rx * rx + ry * ry)
    band = np.abs(np.degrees(np.arctan(ry))) <= band_deg
    bearing = np.degrees(np.arctan(rx[0]))
    out = np.full(len(edges_deg) - 1, np.inf)
    for b in range(len(out)):
        cols = (bearing >= edges_deg[b]) & (bearing < edges_deg[b + 1])
        vals = dist[:, cols][band[:, cols]]
        if vals.size:
            out[b] = float(np.median(vals))
    return out


def _runs(mask: np.ndarray, edges_deg: np.ndarray) -> list[tuple[float, float]]:
    """The runs of ``mask``'s bins at least ``MIN_RUN_DEG`` wide, ``(left_deg, right_deg)``."""
    from flowavoid.types import Nearness

    runs = Nearness(np.where(mask, 0.0, np.inf), np.asarray(edges_deg, np.float64)).runs(1.0)
    return [(left, right) for left, right, _ in runs if right - left >= MIN_RUN_DEG]


class _Measure:
    """The pipeline the episode flies, with each frame's nearness scored against the truth."""

    def __init__(self, pipeline: Any) -> None:
        self.pipeline, self.env = pipeline, None
        self.rows: list[tuple[np.ndarray, np.ndarray, bool, np.ndarray]] = []  # (estimate m, truth m, valid, reach m)
        self.edges_deg: np.ndarray | None = None  # the bins' bearings, from the first measurement

    def bind(self, env: Any) -> None:
        self.env = env

    def reset(self) -> None:
        self.pipeline.reset()

    def process(self, frame: Any, telemetry: Any = None, **kw: Any) -> Any:
        out = self.pipeline.process(frame, telemetry, **kw)
        near = None if out is None else out.nearness
        if near is not None and telemetry is not None:
            up = telemetry.vertical_mps if math.isfinite(telemetry.vertical_mps) else 0.0
            speed = math.sqrt(telemetry.forward_mps ** 2 + telemetry.lateral_mps ** 2 + up ** 2)
            truth = self.env.truth()
            band = self.pipeline.nearness.band_deg
            cam = out.camera
            depth = truth.depth_m
            if depth.shape != (cam.height, cam.width):
                import cv2

                depth = cv2.resize(depth, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
            est = np.full(near.bins, np.inf)
            finite = np.isfinite(near.tau_s)
            est[finite] = near.tau_s[finite] * speed
            reach = np.zeros(near.bins) if near.reach_s is None else near.reach_s * speed
            self.rows.append((est, true_bins(depth, cam, near.edges_deg, band), near.valid, reach))
            self.edges_deg = near.edges_deg
        return out


def summarise(rows: list[tuple[np.ndarray, np.ndarray, bool, np.ndarray]], edges_deg: np.ndarray) -> dict[str, Any]:
    from flowavoid.evaluation.stats import rate

    est = np.array([r[0] for r in rows])
    tru = np.array([r[1] for r in rows])
    reach = np.array([r[3] for r in rows])
    measured = np.isfinite(est)
    false_bins = (est < FALSE_NEAR_M) & (tru > FAR_M)
    near = tru < NEAR_M
    checked = near & (tru * CHECK_MARGIN <= reach)
    both = measured & np.isfinite(tru) & (tru < ERROR_BELOW_M)
    frames_false = frames_false2 = 0
    prev: list[tuple[float, float]] = []
    for row in false_bins:
        runs = _runs(row, edges_deg)
        frames_false += bool(runs)
        frames_false2 += any(a < d and b > c for a, b in runs for c, d in prev)
        prev = runs
    return {
        "frames": len(rows), "frames_valid": int(sum(r[2] for r in rows)),
        "false_near_bins": rate(int(false_bins.sum()), int(measured.sum())).as_dict(),
        "frames_false_near_run": rate(frames_false, len(rows)).as_dict(),
        "frames_false_near_run_twice": rate(frames_false2, len(rows)).as_dict(),
        "seen_bins": rate(int((near & (est < SEEN_M)).sum()), int(near.sum())).as_dict(),
        "median_rel_error": float(np.median(np.abs(est[both] / tru[both] - 1.0))) if both.any() else None,
        "false_clear_bins": rate(int((checked & (est > CHECK_FACTOR * tru)).sum()), int(checked.sum())).as_dict(),
    }


def run(profiles: list[str], seeds: list[int], level: int) -> dict[str, Any]:
    from flowavoid.pipeline import Pipeline
    from flowavoid.sim.closed_loop import run_episode

    out: dict[str, Any] = {}
    for profile in profiles:
        rows: list[tuple[np.ndarray, np.ndarray, bool, np.ndarray]] = []
        edges = None
        for scenario in SCENARIOS:
            for seed in seeds:
                pipe = Pipeline.from_preset("default", {"nearness": {"enabled": True},
                                                        "planner": {"params": {"nearness_max_m": 0.0}}})
                m = _Measure(pipe)
                run_episode(scenario, seed, m, difficulty=level, sensors=profile, max_time_s=40.0)
                rows += m.rows
                if m.edges_deg is not None:
                    edges = m.edges_deg
        out[profile] = summarise(rows, edges)
        print(profile, json.dumps(out[profile]), flush=True)
    return out


def run_suite(suite: Any) -> None:
    """``nearness.json`` through ``run_all.Suite`` (validation seeds 1000-1001; quick: seed 1000)."""
    seeds = [1000] if suite.quick else [1000, 1001]
    profiles = ["ideal", "tello"]
    result = run(profiles, seeds, 2)
    suite.write("nearness", "nearness", "Nearness from motion parallax against the simulator's depth",
                ["python benchmarks/bench_nearness.py" + (" --seeds 1000" if suite.quick else "")],
                {"profiles": profiles, "seeds": seeds, "level": 2, "scenarios": list(SCENARIOS)},
                {"profiles": result}, split="validation",
                split_detail=f"simulator seeds {seeds[0]}-{seeds[-1]} (the two-frame rule was set on seeds 6-10)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--profiles", default="ideal,tello")
    p.add_argument("--seeds", default="1000,1001")
    p.add_argument("--level", type=int, default=2)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    result = run(args.profiles.split(","), seeds, args.level)
    if args.json is not None:
        args.json.write_text(json.dumps({"command": " ".join(sys.argv), "seeds": seeds, "level": args.level,
                                         "profiles": result}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
