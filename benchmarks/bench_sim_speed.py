"""Speed of the simulator: rendering plus exact ground truth per frame, on one core.

Flies each scenario with a cheap scripted command (forward with a yaw weave; on a collision
the next seed starts) and times every step: the TinyRenderer render (with texture-level
updates and the sky), the ground truth (flow with occlusions, masks, boxes, distances, time to
contact: asked for every frame, as a dataset export does) and the whole step (kinematics and
contact sweep included).  With ``--no-flow`` (the closed-loop setting) nothing asks for the
truth, which the simulator then does not compute beyond the contact distances.  Prints median
milliseconds and frames per second, and writes JSON with ``--json``.

    python benchmarks/bench_sim_speed.py --frames 120 --json bench_sim_speed.json
    python benchmarks/bench_sim_speed.py --episode park --sensors tello   # one closed-loop episode, per part

Threads are pinned to one (numpy/BLAS, OpenCV) before anything heavy is imported; TinyRenderer
itself is single-threaded.  Times are the thread's CPU time (``time.thread_time``), which is
what one core spends and does not grow when other processes share the machine; wall-clock
medians are reported beside them.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import cv2  # noqa: E402

from flowavoid.sim import truth as truth_module  # noqa: E402
from flowavoid.sim.env import SimEnv  # noqa: E402
from flowavoid.types import Command, CommandLabel  # noqa: E402


def bench(scenario: str, frames: int, width: int, height: int, fps: float, flow_truth: bool,
          ground: str = "analytic") -> dict:
    env = SimEnv(scenario=scenario, width=width, height=height, fps=fps, flow_truth=flow_truth, max_time_s=1e6,
                 ground=ground)
    render_ms: list[float] = []
    flow_ms: list[float] = []
    step_ms: list[float] = []
    wall_ms: list[float] = []
    seed = 0
    env.reset(seed=seed)

    def timed_render(render):
        def wrapper(*a, **k):
            t = time.thread_time()
            out = render(*a, **k)
            render_ms.append((time.thread_time() - t) * 1e3)
            return out
        return wrapper

    original_flow = truth_module.compute_flow

    def timed_flow(*a, **k):
        t = time.thread_time()
        out = original_flow(*a, **k)
        flow_ms.append((time.thread_time() - t) * 1e3)
        return out

    import flowavoid.sim.env as env_module

    env_module.compute_flow = timed_flow
    try:
        env.scene.render = timed_render(env.scene.render)
        warmup = 5
        i = 0
        while len(step_ms) < frames:
            t_s = env.state.time_s
            cmd = Command(forward_mps=1.5, yaw_rate_dps=30.0 * math.sin(1.3 * t_s), label=CommandLabel.FORWARD)
            t, w = time.thread_time(), time.perf_counter()
            result = env.step(cmd)
            if flow_truth:
                env.truth()  # the dataset setting asks for every frame's truth; a closed loop (--no-flow) never does
            dt, dw = (time.thread_time() - t) * 1e3, (time.perf_counter() - w) * 1e3
            i += 1
            if i > warmup:
                step_ms.append(dt)
                wall_ms.append(dw)
            if result.terminated or result.truncated:
                seed += 1
                env.reset(seed=seed)
                env.scene.render = timed_render(env.scene.render)
                i = 0
        n = len(step_ms)
        render_ms, flow_ms = render_ms[-n:], flow_ms[-n:] if flow_ms else []
    finally:
        env_module.compute_flow = original_flow
        env.close()
    med_step = statistics.median(step_ms)
    med_render = statistics.median(render_ms)
    return {
        "scenario": scenario, "frames": len(step_ms), "episodes": seed + 1,
        "render_ms": round(med_render, 2), "flow_truth_ms": round(statistics.median(flow_ms), 2) if flow_ms else None,
        "step_ms": round(med_step, 2), "truth_and_step_ms": round(med_step - med_render, 2),
        "render_fps": round(1e3 / med_render, 1), "step_fps": round(1e3 / med_step, 1),
        "step_p90_ms": round(sorted(step_ms)[int(0.9 * (len(step_ms) - 1))], 2),
        "step_wall_ms": round(statistics.median(wall_ms), 2),
    }


def episode_breakdown(scenario: str, seed: int, planner: str, sensors: str, difficulty: int) -> dict:
    """CPU milliseconds per step of one closed-loop episode (as ``flowavoid sim bench`` flies it),
    by part: render, H.264 link, rest of the sensor model, contact sweep, rest of the simulator
    step, the pipeline and the flight loop around them."""
    from collections import Counter

    from flowavoid.sim import closed_loop, scene as scene_module, sensors as sensors_module
    from flowavoid.sim.executors import PipelineFactory

    spent: Counter = Counter()

    def timed(owner: object, name: str, key: str) -> None:
        original = getattr(owner, name)

        def wrapper(*a, **k):
            t = time.thread_time()
            try:
                return original(*a, **k)
            finally:
                spent[key] += time.thread_time() - t
        setattr(owner, name, wrapper)

    for owner, name, key in ((scene_module.Scene, "render", "render"), (sensors_module.H264Link, "transmit", "h264"),
                             (sensors_module.SensorModel, "capture", "sensors"), (SimEnv, "_sweep", "sweep"),
                             (SimEnv, "_step", "sim_step")):
        timed(owner, name, key)
    pipeline = PipelineFactory("default")(planner)
    timed(pipeline, "process", "pipeline")
    t0 = time.thread_time()
    r = closed_loop.run_episode(scenario, seed, pipeline, planner_name=planner, max_time_s=40.0,
                                env_settings={"fps": 15.0}, difficulty=difficulty, sensors=sensors)
    total = time.thread_time() - t0
    steps = max(r.steps, 1)
    ms = {k: round(v / steps * 1e3, 2) for k, v in spent.items()}
    h264 = ms.get("h264", 0.0)  # no H.264 link in the ideal profile
    parts = {"render": ms["render"], "h264": h264, "sensors_other": round(ms["sensors"] - h264, 2),
             "sweep": ms["sweep"], "sim_other": round(ms["sim_step"] - ms["render"] - ms["sensors"] - ms["sweep"], 2),
             "pipeline": ms.get("pipeline", 0.0)}
    parts["loop_other"] = round(total / steps * 1e3 - ms["sim_step"] - parts["pipeline"], 2)
    return {"scenario": scenario, "seed": seed, "planner": planner, "sensors": sensors, "difficulty": difficulty,
            "steps": r.steps, "frames_delivered": r.frames_delivered, "ended_by": r.ended_by,
            "episode_cpu_s": round(total, 2), "per_step_ms": parts, "step_ms": round(total / steps * 1e3, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["park", "forest", "crossing", "wall_gap"])
    ap.add_argument("--frames", type=int, default=120, help="timed steps per scenario")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--fps", type=float, default=15.0, help="simulated frame rate (sets the motion per step)")
    ap.add_argument("--no-flow", action="store_true", help="skip the exact flow (closed-loop setting)")
    ap.add_argument("--ground", default="analytic", choices=("analytic", "raster"),
                    help="ground drawing (raster: TinyRenderer tiles, the old path)")
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--episode", metavar="SCENARIO", help="instead: the per-step CPU breakdown of one closed-loop "
                                                          "episode (validation seed 1000, default pipeline)")
    ap.add_argument("--sensors", default="tello", help="with --episode: sensor profile")
    ap.add_argument("--planner", default="default", help="with --episode: default or baseline")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    if args.episode:
        row = episode_breakdown(args.episode, 1000, args.planner, args.sensors, 2)
        print(json.dumps(row))
        if args.json:
            args.json.write_text(json.dumps(row, indent=2) + "\n")
        return 0
    rows = [bench(s, args.frames, args.width, args.height, args.fps, not args.no_flow, args.ground)
            for s in args.scenarios]
    print(f"{'scenario':<12} {'render ms':>10} {'flow ms':>8} {'step ms':>8} {'p90 ms':>7} {'step fps':>9} "
          f"{'wall ms':>8}")
    for r in rows:
        print(f"{r['scenario']:<12} {r['render_ms']:>10.2f} {r['flow_truth_ms'] or 0:>8.2f} {r['step_ms']:>8.2f} "
              f"{r['step_p90_ms']:>7.2f} {r['step_fps']:>9.1f} {r['step_wall_ms']:>8.2f}")
    overall = statistics.median([r["step_ms"] for r in rows])
    print(f"median over scenarios: {overall:.2f} ms CPU per frame = {1e3 / overall:.1f} fps "
          f"({args.width}x{args.height}, flow truth {'off' if args.no_flow else 'on'}, one thread; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)")
    if args.json:
        out = {"benchmark": "sim_speed", "machine": platform.processor() or platform.machine(),
               "python": platform.python_version(), "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d"),
               "settings": {"width": args.width, "height": args.height, "fps": args.fps,
                            "flow_truth": not args.no_flow, "frames": args.frames, "ground": args.ground},
               "clock": "thread CPU time", "load_average": round(os.getloadavg()[0], 2),
               "rows": rows, "median_step_ms": round(overall, 2), "median_step_fps": round(1e3 / overall, 1)}
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
