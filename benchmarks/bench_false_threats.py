"""False threats per frame under each sensor effect: which part of a real camera link makes the
perception see obstacles that are not there.

The drone flies a fixed course (straight ahead at a constant speed, the planner's command
ignored, so every variant sees the same flight) through simulator worlds; the default
pipeline's perception runs on the frames as delivered. A threat is *false* when, in the frame it
was seen on, less than 10 % of its box covers a moving object or a scene object nearer than
``--near`` metres (the renderer's segmentation and depth). Per variant: threats and false
threats per frame, and the fraction of frames whose false threats alone would keep the threat
planner from calling the way ahead clear (forward cost >= ``clear_cost``) or would cap its speed
(a corridor threat with a time to contact under ``caution_ttc_s``, or a frame-wide looming that
short, from ``looming_caution_confidence``, over nothing near; and ``caution_hold_s`` after).

Variants: ``ideal``; ``tello``; ``tello`` without one effect (``-h264``, ``-drift``, ``-noise``,
``-blur``, ``-gyro``, ``-latency``, ``-image``: drift, noise and blur, ``-position``: the position
reported, ``-imu``: exact velocity, yaw and gyro); one effect alone (``+h264``, ``+drift``).

    python benchmarks/bench_false_threats.py --seeds 0,1,2 --json false_threats.json
    python benchmarks/bench_false_threats.py --config my.toml --variants ideal,tello

Seeds 0-999 are the simulator's tuning split (where the diagnosis was made); report seeds >= 1000.
``python benchmarks/run_all.py --only false_threats`` measures the default preset and the default
as it was before the near-field settings (``benchmarks/configs/before_near_field.toml``: no
texture gate on looming) on validation seeds 1000-1002.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: Sensor settings per variant, on top of the named profile.
_DROP = {"h264": {"h264_bitrate_kbps": 0.0}, "drift": {"exposure_drift": 0.0}, "noise": {"pixel_noise": 0.0},
         "blur": {"exposure_s": 0.0}, "gyro": {"gyro_noise_dps_rt_s": 0.0, "gyro_bias_dps": 0.0},
         "latency": {"latency_s": 0.0, "latency_jitter_s": 0.0, "frame_drop_prob": 0.0},
         "image": {"exposure_drift": 0.0, "pixel_noise": 0.0, "exposure_s": 0.0}, "position": {"position": True},
         "imu": {"velocity_step_mps": 0.0, "velocity_delay_s": 0.0, "yaw_step_deg": 0.0, "gyro_noise_dps_rt_s": 0.0,
                 "gyro_bias_dps": 0.0}}
_ALONE = {"h264": {"h264_bitrate_kbps": 150.0, "h264_gop": 30}, "drift": {"exposure_drift": 0.12}}
SCENARIOS = ("crossing", "forest", "kite", "park", "thrown_ball", "wall_gap")


def variant_sensors(name: str) -> tuple[str, dict[str, Any]]:
    """``(profile, overrides)`` of a variant name (module docstring)."""
    if name in ("ideal", "tello"):
        return name, {}
    if name.startswith("tello-") and name[6:] in _DROP:
        return "tello", dict(_DROP[name[6:]])
    if name.startswith("+") and name[1:] in _ALONE:
        return "ideal", dict(_ALONE[name[1:]])
    raise SystemExit(f"unknown variant {name!r}: expected ideal, tello, tello-<{'|'.join(_DROP)}> or +<{'|'.join(_ALONE)}>")


def is_false(box: tuple[float, float, float, float], truth: tuple[np.ndarray, np.ndarray, np.ndarray],
             near_m: float) -> bool:
    """Whether under 10 % of ``box`` covers a moving object or a scene object nearer than ``near_m``."""
    seg, depth, moving = truth
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    rows, cols = slice(max(0, y0), max(0, y1) + 1), slice(max(0, x0), max(0, x1) + 1)
    real = ((seg[rows, cols] > 0) & (depth[rows, cols] < near_m)) | (moving[rows, cols] > 0)
    return real.size == 0 or float(real.mean()) < 0.1


def fly_course(scenario: str, seed: int, pipeline: Any, sensors: tuple[str, dict[str, Any]], *,
               seconds: float, speed_mps: float, difficulty: int) -> list[CourseFrame]:
    """Each processed frame along a straight course, with the truth of that frame."""
    from flowavoid.sim.env import SimEnv
    from flowavoid.types import Command, CommandLabel

    profile, overrides = sensors
    env = SimEnv(scenario=scenario, fps=15.0, sensors=profile, sensor_settings=overrides,
                 scenario_settings={"difficulty": difficulty}, max_time_s=seconds + 1.0, flow_truth=False)
    command = Command(forward_mps=speed_mps, lateral_mps=0.0, vertical_mps=0.0, yaw_rate_dps=0.0,
                      label=CommandLabel.FORWARD, reason="fixed course")
    truths: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    out, last = [], None
    try:
        obs = env.reset(seed=seed)
        pipeline.reset()
        while True:
            t = env.truth()
            truths[t.index] = (t.segmentation, t.depth_m, t.moving_labels)
            frame = obs.frame
            if frame is not None and frame.index != last:
                last = frame.index
                result = pipeline.process(frame, obs.telemetry, rotation=obs.info.get("rotation_since_previous"))
                if result is not None and frame.timestamp_s > 0.5 and frame.index in truths:
                    out.append(CourseFrame(float(frame.timestamp_s), tuple(result.threats), result.looming,
                                           float(result.scale), truths[frame.index]))
            for old in [i for i in truths if i < t.index - 30]:
                del truths[old]
            step = env.step(command)
            obs = step.observation
            if step.terminated or step.truncated or env.state.time_s >= seconds:
                return out
    finally:
        env.close()


@dataclass(frozen=True)
class CourseFrame:
    """One processed frame of the course: its time, threats and frame-wide looming, ``scale``
    (source pixels per processing pixel: the boxes are in the latter) and the truth
    ``(segmentation, depth, moving labels)`` of that frame."""

    time_s: float
    threats: tuple
    looming: Any
    scale: float
    truth: tuple[np.ndarray, np.ndarray, np.ndarray]


def false_caution(frame: CourseFrame, settings: Any, near_m: float) -> bool:
    """Whether a false cause calls for the planner's caution (speed cap) in this frame: a false
    corridor threat with a short time to contact, or a frame-wide looming short and confident
    enough for caution whose region covers nothing near."""
    s = settings
    for t in frame.threats:
        if (t.in_corridor and math.isfinite(t.ttc_s) and t.ttc_s < s.caution_ttc_s
                and is_false(tuple(v * frame.scale for v in t.box), frame.truth, near_m)):
            return True
    lo = frame.looming
    if (s.looming_caution_confidence >= 1.0 or lo is None or not lo.valid or not math.isfinite(lo.ttc_s)
            or lo.ttc_s >= s.caution_ttc_s or lo.confidence < s.looming_caution_confidence):
        return False
    h, w = frame.truth[0].shape
    region = lo.region if lo.region is not None else (0.0, 0.0, w / frame.scale - 1.0, h / frame.scale - 1.0)
    return is_false(tuple(v * frame.scale for v in region), frame.truth, near_m)


def summarise(frames: list[CourseFrame], *, near_m: float, planner: Any) -> dict[str, Any]:
    """Per-frame rates of threats and false threats, and what the false ones alone would do
    (capped: a false caution in the frame, or one within the planner's ``caution_hold_s`` before)."""
    from flowavoid.avoidance.planner import direction_costs

    s = planner.settings
    kw = dict(sigma_deg=s.proximity_sigma_deg, ttc_horizon_s=s.ttc_horizon_s, unknown_ttc_urgency=s.unknown_ttc_urgency,
              close_urgency=s.close_urgency, unknown_ttc_combine=s.unknown_ttc_combine)
    n = max(1, len(frames))
    counts = dict(threats=0, false=0, false_looming=0, false_corridor=0, blocked=0, caution=0)
    until = -math.inf
    for k, frame in enumerate(frames):
        fake = [t for t in frame.threats if is_false(tuple(v * frame.scale for v in t.box), frame.truth, near_m)]
        counts["threats"] += len(frame.threats)
        counts["false"] += len(fake)
        counts["false_looming"] += sum(t.source == "looming" for t in fake)
        counts["false_corridor"] += sum(t.in_corridor for t in fake)
        counts["blocked"] += direction_costs(fake, {"forward": (0.0, 0.0)}, **kw)["forward"] >= s.clear_cost
        if k and frame.time_s < frames[k - 1].time_s:
            until = -math.inf  # the next course
        if false_caution(frame, s, near_m):
            until = frame.time_s + s.caution_hold_s
        counts["caution"] += frame.time_s <= until
    rates = {f"{k}_per_frame": round(v / n, 3) for k, v in counts.items() if k in ("threats", "false", "false_looming", "false_corridor")}
    return {"frames": len(frames), **rates, "frames_blocked_by_false": round(counts["blocked"] / n, 3),
            "frames_capped_by_false": round(counts["caution"] / n, 3)}


def measure(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """Every variant's :func:`summarise` over the scenarios and seeds of ``args``."""
    from flowavoid.sim.cli import make_pipeline_factory

    factory = make_pipeline_factory("default", args.config)
    rows = {}
    for name in args.variants.split(","):
        sensors = variant_sensors(name)
        frames = []
        for scenario in args.scenarios.split(","):
            for seed in (int(v) for v in args.seeds.split(",")):
                pipeline = factory("default")
                frames += fly_course(scenario, seed, pipeline, sensors, seconds=args.seconds,
                                     speed_mps=args.speed, difficulty=args.difficulty)
        rows[name] = summarise(frames, near_m=args.near, planner=pipeline.planner)
        print(f"false threats: {args.config or 'default'} {name} {rows[name]}", flush=True)
    return rows


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variants", default="ideal,tello,tello-h264,tello-drift,tello-noise,tello-latency,+h264,+drift")
    p.add_argument("--scenarios", default=",".join(SCENARIOS))
    p.add_argument("--seeds", default="1000,1001,1002", help="simulator seeds (>= 1000: validation)")
    p.add_argument("--difficulty", type=int, default=1)
    p.add_argument("--seconds", type=float, default=6.0, help="course length, simulated seconds")
    p.add_argument("--speed", type=float, default=0.7, help="forward speed, m/s")
    p.add_argument("--near", type=float, default=6.0, help="a scene object nearer than this (m) is a real threat")
    p.add_argument("--config", type=Path, default=None, help="pipeline TOML instead of the default preset")
    p.add_argument("--json", type=Path, default=None)
    return p


#: The configurations ``run_all.py`` compares: the default preset, and the default without its texture gate.
SUITE_CONFIGS = {"default": None, "before the near-field settings (no texture gate)": "benchmarks/configs/before_near_field.toml"}


def run_suite(suite: Any) -> None:
    """``false_threats.json`` through ``run_all.Suite`` (validation seeds 1000-1002)."""
    repo = Path(__file__).resolve().parent.parent
    runs, commands = {}, []
    for label, config in SUITE_CONFIGS.items():
        argv = [] if config is None else ["--config", str(repo / config)]
        args = parser().parse_args(argv + (["--seeds", "1000"] if suite.quick else []))
        runs[label] = measure(args)
        commands.append("python benchmarks/bench_false_threats.py" + ("" if config is None else f" --config {config}")
                        + (" --seeds 1000" if suite.quick else ""))
    settings = {k: v for k, v in vars(args).items() if k not in ("config", "json", "seeds", "scenarios", "variants")}
    settings.update(seeds=[int(v) for v in args.seeds.split(",")], scenarios=args.scenarios.split(","),
                    variants=args.variants.split(","))
    suite.write("false_threats", "false_threats", "False threats per frame under each sensor effect (fixed straight course)",
                commands, settings, {"configs": runs}, split="validation",
                split_detail="simulator seeds 1000-1002 (the diagnosis and the texture gate's threshold were made on seeds 0-2)")


def main(argv: list[str] | None = None) -> None:
    args = parser().parse_args(argv)
    rows = measure(args)
    if args.json is not None:
        settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
        args.json.write_text(json.dumps({"command": " ".join(sys.argv), "settings": settings, "variants": rows}, indent=2))


if __name__ == "__main__":
    main()
