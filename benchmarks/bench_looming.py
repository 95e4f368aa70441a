"""Near-field safety (issue 10): frame-wide looming on zooms, simulator approaches and static scenes.

::

    python benchmarks/bench_looming.py                # writes benchmarks/results/looming.json
    python benchmarks/bench_looming.py --quick        # fewer sequences, seeds and frames
    python benchmarks/run_all.py --only looming       # the same, from the suite

Four parts, all through the default pipeline (``Pipeline.from_preset("default")``):

* **Zoom sequences** (synthetic, exact answer): a camera approaching a frontal textured plane at
  constant speed (:func:`flowavoid.testing.zoom_sequence`), times to contact 0.5-5 s at 15 and
  30 fps, four textures, clean / with sensor noise / through H.264.  Median relative error of
  the frame-wide TTC (``FrameResult.looming``) against the exact one, and its coverage (frames
  with a finite estimate).  The texture seeds (100+) are not those the thresholds were set on.
* **Simulator approaches** on validation seeds (1000+): ``wall``, ``pole`` and ``wall_gap`` flown
  straight ahead at 1 m/s; in every frame where the object ahead is less than 2 s away (exact
  TTC from the simulator's truth), is there a looming detection over it?
* **Static scenes** (nothing approaching): CDnet highway (static camera), DAVIS (every frame,
  and the frames where the camera holds nearly still), Middlebury pairs: the rate of frames with
  any looming detection; every frame that fires is listed (``fired``: its looming's source, TTC,
  FOE, region and why).
* **Generated scenes** (:mod:`flowavoid.evaluation.looming_scenes`, seeds 1000+): a static or
  hovering camera with objects crossing, an object flying past toward the camera's plane, a
  cluster of "traffic" passing below it, swaying foliage, hover jitter: false looming per kind,
  reported apart from the shared samples; and the positive control, an object on a collision
  course (how often it gets a looming detection, and a detection with a TTC under 3 s).

``--looming-param KEY=VALUE`` (repeatable) overrides a looming setting for a comparison run
(``--looming-param max_open_arc_deg=360`` is the release before the collision-course test);
write such runs elsewhere with ``--out``.

Rates come with 95 % Wilson intervals (:mod:`flowavoid.evaluation.stats`).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO_ROOT = HERE.parent
if str(REPO_ROOT / "src") not in sys.path:
    sys.path.insert(0, str(REPO_ROOT / "src"))

import numpy as np  # noqa: E402

ZOOM_TEXTURES = ("noise", "wood", "concrete", "leaves")
ZOOM_TTC0_S = (5.0, 3.5, 2.0, 1.2, 0.8)
ZOOM_CONDITIONS = {"clean": (0.0, 0.0), "noise": (4.0, 0.0), "h264": (0.0, 300.0)}
SIM_SCENARIOS = ("wall", "pole", "wall_gap")
APPROACH_TTC_S = 2.0


def _texture(name: str, seed: int) -> np.ndarray:
    from flowavoid.sim.textures import make_texture
    from flowavoid.testing import textured_image

    return textured_image(512, 512, seed=seed) if name == "noise" else make_texture(name, size=512, seed=seed)


def _pipeline(overrides: dict[str, Any] | None) -> Any:
    """The default pipeline, with ``overrides`` applied to its looming settings."""
    from flowavoid.pipeline import Pipeline

    return Pipeline.from_preset("default", {"looming": {"params": dict(overrides)}} if overrides else None)


def run_zoom(quick: bool, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Frame-wide TTC on zoom sequences: median relative error and coverage per condition."""
    from flowavoid.testing import zoom_sequence
    from flowavoid.types import Frame

    textures = ZOOM_TEXTURES[:2] if quick else ZOOM_TEXTURES
    rows, all_errors, timed, total = [], [], 0, 0
    pipeline = _pipeline(overrides)
    for ti, tex_name in enumerate(textures):
        texture = _texture(tex_name, 100 + ti)
        for fps in (15.0, 30.0):
            for cond, (noise_std, kbps) in ZOOM_CONDITIONS.items():
                errors, n, finite = [], 0, 0
                for ttc0 in ZOOM_TTC0_S:
                    n_frames = max(3, int(round(0.3 * fps)) + 1)  # the first 0.3 s of the approach
                    frames, ttc = zoom_sequence(texture, ttc0_s=ttc0, fps=fps, n_frames=n_frames, noise_std=noise_std,
                                                h264_kbps=kbps, seed=ti)
                    pipeline.reset()
                    for i, image in enumerate(frames):
                        result = pipeline.process(Frame(image, i / fps, i))
                        if result is None or not 0.5 <= ttc[i] <= 5.0:
                            continue
                        n += 1
                        est = result.looming.ttc_s if result.looming is not None else math.inf
                        if math.isfinite(est):
                            finite += 1
                        errors.append(abs(est / ttc[i] - 1.0) if math.isfinite(est) else math.inf)
                med = float(np.median(errors)) if errors else float("nan")
                rows.append({"texture": tex_name, "fps": fps, "condition": cond, "frames": n,
                             "median_rel_error": med, "coverage": finite / n if n else 0.0})
                all_errors += errors
                timed += finite
                total += n
    return {"rows": rows, "median_rel_error": float(np.median(all_errors)) if all_errors else float("nan"),
            "coverage": timed / total if total else 0.0, "frames": total,
            "target": "median relative error <= 0.20"}


def _truth(env: Any, obs: Any) -> Any:
    """This frame's simulator truth, through the environment's door where it has one."""
    door = getattr(env, "truth", None)
    return door() if callable(door) else obs.info["truth"]


def _looming_over(result: Any, box: tuple[float, float, float, float]) -> bool:
    """Whether a looming detection overlaps ``box`` (pixel edges at the processing resolution)."""
    for det in result.detections:
        if det.kind != "looming":
            continue
        x0, y0, x1, y1 = (float(v) for v in det.box)
        if x0 <= box[2] and x1 >= box[0] and y0 <= box[3] and y1 >= box[1]:
            return True
    return False


def run_sim(quick: bool, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Looming detections in frames whose exact TTC to the object ahead is below 2 s."""
    from flowavoid.evaluation.stats import rate
    from flowavoid.sim.env import SimEnv
    from flowavoid.splits import require_validation_seeds
    from flowavoid.types import Command, CommandLabel

    seeds = require_validation_seeds(range(1000, 1002 if quick else 1005))
    rows, hits, trials = [], 0, 0
    pipeline = _pipeline(overrides)
    forward = Command(forward_mps=1.0, label=CommandLabel.FORWARD, reason="benchmark: straight ahead")
    for scenario in SIM_SCENARIOS:
        s_hits, s_trials, errors, collided = 0, 0, [], 0
        for seed in seeds:
            with SimEnv(scenario=scenario, fps=15.0, max_time_s=20.0) as env:
                obs = env.reset(seed=seed)
                pipeline.reset()
                for _ in range(400):
                    result = pipeline.process(obs.frame, obs.telemetry,
                                              rotation=obs.info.get("rotation_since_previous"))
                    truth = _truth(env, obs)
                    ahead = [o for o in truth.objects if o.box is not None and math.isfinite(o.ttc_s)]
                    if result is not None and ahead:
                        obj = min(ahead, key=lambda o: o.ttc_s)
                        if obj.ttc_s < APPROACH_TTC_S:
                            s_trials += 1
                            s_hits += int(_looming_over(result, obj.box))
                            est = result.looming.ttc_s if result.looming is not None else math.inf
                            if math.isfinite(est) and obj.ttc_s > 0.2:
                                errors.append(abs(est / obj.ttc_s - 1.0))
                    step = env.step(forward)
                    obs = step.observation
                    if step.terminated or step.truncated:
                        collided += int(bool(step.info.get("collided_with")))
                        break
        rows.append({"scenario": scenario, "seeds": list(seeds), "frames_ttc_below_2s": s_trials,
                     "looming": rate(s_hits, s_trials).as_dict(),
                     "frame_ttc_median_rel_error": float(np.median(errors)) if errors else float("nan"),
                     "episodes_ending_in_contact": collided})
        hits += s_hits
        trials += s_trials
    return {"rows": rows, "looming": rate(hits, trials).as_dict(), "target": "looming in >= 95 % of frames with TTC < 2 s",
            "flown": "straight ahead at 1 m/s whatever the pipeline says (perception only)"}


def _frames_from(paths: list[Path], size: tuple[int, int] | None = None) -> list[np.ndarray]:
    import cv2

    out = []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is not None:
            out.append(img if size is None else cv2.resize(img, size, interpolation=cv2.INTER_AREA))
    return out


MAX_FIRED_LISTED = 30


def _fired(index: int, result: Any, estimator: Any) -> dict[str, Any]:
    """What a frame with a looming detection saw: the frame-wide looming and the residual detector's part."""
    looming = result.looming
    entry: dict[str, Any] = {"frame": index}
    if looming is not None:
        entry.update({k: v for k, v in looming.to_json().items() if k in ("source", "ttc_s", "confidence", "foe", "region", "why")})
    if estimator is not None and "open_arc_deg" in estimator.debug:
        entry["open_arc_deg"] = estimator.debug["open_arc_deg"]
    if looming is None or not looming.source:  # the frame-wide looming did not fire: say what did
        dets = result.detections
        entry["source"] = "residual detector (FOE-based looming)"
        entry["region"] = [[round(float(v), 1) for v in dets.xyxy[j]] for j in range(len(dets)) if dets.kinds[j] == "looming"]
    return entry


def _static_rate(pipeline: Any, frames: list[np.ndarray], fps: float = 25.0, *,
                 still_px: float | None = None) -> tuple[int, int, int, int, list[dict[str, Any]]]:
    """(frames with looming, frames, still-camera frames with looming, still-camera frames, the frames that fired)."""
    from flowavoid.types import Frame

    pipeline.reset()
    loom = n = still_loom = still = 0
    fired: list[dict[str, Any]] = []
    for i, image in enumerate(frames):
        result = pipeline.process(Frame(image, i / fps, i))
        if result is None:
            continue
        n += 1
        hit = "looming" in result.detections.kinds
        loom += int(hit)
        if hit and len(fired) < MAX_FIRED_LISTED:
            fired.append(_fired(i, result, pipeline.looming))
        if still_px is not None and result.ego.valid and result.ego.matrix is not None:
            h, w = result.frame.height, result.frame.width
            pts = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1], [w / 2, h / 2, 1]], float).T
            moved = result.ego.matrix @ pts
            motion = float(np.median(np.hypot(*(moved[:2] / moved[2] - pts[:2]))))
            if motion < still_px:
                still += 1
                still_loom += int(hit)
    return loom, n, still_loom, still, fired


def run_static(data: Path | None, quick: bool, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """False looming on footage where nothing approaches the camera."""
    from flowavoid.evaluation.stats import rate

    if data is None:
        return {"skipped": "no evaluation data"}
    pipeline = _pipeline(overrides)
    rows = []
    cdnet = sorted((data / "cdnet" / "highway" / "input").glob("in*.jpg"))
    if cdnet:
        step = 4 if quick else 1
        frames = _frames_from(cdnet[:1700:step][: 150 if quick else 600])
        loom, n, _, _, fired = _static_rate(pipeline, frames, 25.0 / step)
        rows.append({"sequence": "cdnet/highway", "camera": "static", "false_looming": rate(loom, n).as_dict(),
                     "fired": fired})
    davis = data / "davis" / "JPEGImages" / "480p"
    if davis.is_dir():
        still_hits = still_n = 0
        for seq in sorted(p for p in davis.iterdir() if p.is_dir()):
            frames = _frames_from(sorted(seq.glob("*.jpg"))[: 30 if quick else None])
            loom, n, sl, sn, fired = _static_rate(pipeline, frames, 25.0, still_px=1.0)
            still_hits, still_n = still_hits + sl, still_n + sn
            rows.append({"sequence": f"davis/{seq.name}", "camera": "moving", "false_looming": rate(loom, n).as_dict(),
                         "still_camera_frames": sn, "still_camera_false_looming": rate(sl, sn).as_dict(),
                         "fired": fired})
        rows.append({"sequence": "davis (camera nearly still: median motion < 1 px/frame)", "camera": "static",
                     "false_looming": rate(still_hits, still_n).as_dict()})
    mb = data / "middlebury"
    if mb.is_dir():
        hits = n = 0
        for seq in sorted(p for p in mb.iterdir() if p.is_dir()):
            frames = _frames_from([seq / "frame10.png", seq / "frame11.png"])
            if len(frames) == 2:
                loom, k, _, _, _ = _static_rate(pipeline, frames, 25.0)
                hits, n = hits + loom, n + k
        rows.append({"sequence": "middlebury (4 pairs)", "camera": "static", "false_looming": rate(hits, n).as_dict()})
    static_rows = [r for r in rows if r["camera"] == "static" and "still_camera_frames" not in r]
    s_hits = sum(r["false_looming"]["successes"] for r in static_rows)
    s_n = sum(r["false_looming"]["trials"] for r in static_rows)
    m_rows = [r for r in rows if r["camera"] == "moving"]
    return {"rows": rows, "static_false_looming": rate(s_hits, s_n).as_dict(),
            "davis_all_frames_false_looming": rate(sum(r["false_looming"]["successes"] for r in m_rows),
                                                   sum(r["false_looming"]["trials"] for r in m_rows)).as_dict(),
            "target": "false looming < 1 % of frames on static scenes"}


GENERATED_SEEDS = range(1000, 1008)
GENERATED_FRAMES = 40
GENERATED_FPS = 25.0


def _overlapping(dets: Any, box: np.ndarray, *, kind: str | None = None, max_ttc_s: float = math.inf) -> bool:
    """Whether a detection (of ``kind``, with a TTC under ``max_ttc_s``) overlaps ``box``."""
    ttc = dets.ttc_s if dets.ttc_s is not None else np.full(len(dets), np.inf)
    for j in range(len(dets)):
        x0, y0, x1, y1 = (float(v) for v in dets.xyxy[j])
        if (kind is None or dets.kinds[j] == kind) and float(ttc[j]) < max_ttc_s \
                and x0 <= box[2] and x1 >= box[0] and y0 <= box[3] and y1 >= box[1]:
            return True
    return False


def _generated_kind(pipeline: Any, kind: str, seeds: range) -> dict[str, Any]:
    """One kind of generated scene over ``seeds``: false looming, or (head-on) how the approach is seen."""
    from flowavoid.evaluation.looming_scenes import make_scene
    from flowavoid.evaluation.stats import rate
    from flowavoid.types import Frame

    loom = n = pos = pos_loom = pos_timed = 0
    fired: list[dict[str, Any]] = []
    for seed in seeds:
        scene = make_scene(kind, seed=seed, fps=GENERATED_FPS, n_frames=GENERATED_FRAMES)
        pipeline.reset()
        for i, image in enumerate(scene.frames):
            result = pipeline.process(Frame(image, i / scene.fps, i))
            if result is None:
                continue
            if scene.approaching:
                box = scene.boxes[i]
                if scene.ttc_s[i] < APPROACH_TTC_S and np.isfinite(box).all():
                    pos += 1
                    pos_loom += int(_overlapping(result.detections, box, kind="looming"))
                    pos_timed += int(_overlapping(result.detections, box, max_ttc_s=3.0))
                continue
            n += 1
            hit = "looming" in result.detections.kinds
            loom += int(hit)
            if hit and len(fired) < MAX_FIRED_LISTED:
                fired.append({"seed": seed, **_fired(i, result, pipeline.looming)})
    if pos:
        return {"kind": kind, "seeds": [seeds.start, seeds.stop - 1], "frames_ttc_below_2s": pos,
                "looming": rate(pos_loom, pos).as_dict(), "detected_with_ttc_below_3s": rate(pos_timed, pos).as_dict()}
    return {"kind": kind, "seeds": [seeds.start, seeds.stop - 1], "false_looming": rate(loom, n).as_dict(), "fired": fired}


def run_generated(quick: bool, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """False looming on generated scenes with nothing on a collision course, and the head-on control."""
    from flowavoid.evaluation.looming_scenes import NEGATIVE_KINDS
    from flowavoid.evaluation.stats import rate

    seeds = range(GENERATED_SEEDS.start, GENERATED_SEEDS.start + 2) if quick else GENERATED_SEEDS
    pipeline = _pipeline(overrides)
    rows = [_generated_kind(pipeline, kind, seeds) for kind in NEGATIVE_KINDS]
    control = _generated_kind(pipeline, "head_on", seeds)
    hits = sum(r["false_looming"]["successes"] for r in rows)
    n = sum(r["false_looming"]["trials"] for r in rows)
    return {"rows": rows, "false_looming": rate(hits, n).as_dict(), "head_on": control,
            "frames_per_scene": GENERATED_FRAMES, "fps": GENERATED_FPS,
            "target": "false looming < 1 % of frames (nothing on a collision course)"}


def run(suite: Any, overrides: dict[str, Any] | None = None) -> None:
    """The benchmark, written through ``run_all.Suite`` as ``looming.json`` (``overrides``: looming settings)."""
    t0 = time.perf_counter()
    print("looming: zoom sequences", flush=True)
    zoom = run_zoom(suite.quick, overrides)
    print(f"looming: zoom median relative error {zoom['median_rel_error']:.3f}, coverage {zoom['coverage']:.3f}", flush=True)
    print("looming: simulator approaches (validation seeds)", flush=True)
    sim = run_sim(suite.quick, overrides)
    print(f"looming: simulator looming rate {sim['looming']['rate']:.3f} of {sim['looming']['trials']} frames", flush=True)
    print("looming: static scenes", flush=True)
    static = run_static(suite.data, suite.quick, overrides)
    if "static_false_looming" in static:
        print(f"looming: static false looming {static['static_false_looming']['rate']:.4f}", flush=True)
    print("looming: generated scenes (seeds 1000+)", flush=True)
    generated = run_generated(suite.quick, overrides)
    print(f"looming: generated false looming {generated['false_looming']['rate']:.4f}; head-on control: looming "
          f"{generated['head_on']['looming']['rate']:.3f}, detected with TTC < 3 s "
          f"{generated['head_on']['detected_with_ttc_below_3s']['rate']:.3f}", flush=True)
    cmd = "python benchmarks/bench_looming.py" + (" --quick" if suite.quick else "") + "".join(
        f" --looming-param {k}={v}" for k, v in (overrides or {}).items())
    suite.write("looming", "looming", "Near-field safety: frame-wide looming (zooms, simulator approaches, static scenes)",
                [cmd], {"pipeline": "default", "zoom_textures": list(ZOOM_TEXTURES), "zoom_ttc0_s": list(ZOOM_TTC0_S),
                        "zoom_conditions": {k: {"noise_std": v[0], "h264_kbps": v[1]} for k, v in ZOOM_CONDITIONS.items()},
                        "sim_scenarios": list(SIM_SCENARIOS), "approach_ttc_s": APPROACH_TTC_S,
                        "generated_seeds": [GENERATED_SEEDS.start, GENERATED_SEEDS.stop - 1],
                        "looming_overrides": dict(overrides or {}),
                        "wall_s": round(time.perf_counter() - t0, 1)},
                {"zoom": zoom, "sim": sim, "static": static, "generated": generated}, split="validation",
                split_detail="simulator seeds 1000+ and real sequences (never tuned on for looming; CDnet highway is "
                             "tuning data of the residual detector's static-camera settings); zoom sequences are "
                             "synthetic with texture seeds 100+ (the looming thresholds were set on zooms with seeds "
                             "0-4 and on the unit tests' scenes); generated static scenes with seeds 1000+ (the "
                             "collision-course test was checked on seeds 0-5 and simulator seeds 0-4)")


def main(argv: list[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=None, help="evaluation data (default: $FLOWAVOID_DATA or ../shared/data)")
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "benchmarks" / "results", help="results folder")
    parser.add_argument("--quick", action="store_true", help="fewer sequences, seeds and frames")
    parser.add_argument("--looming-param", action="append", default=[], metavar="KEY=VALUE",
                        help="override a looming setting (a comparison run: write it elsewhere with --out)")
    args = parser.parse_args(args_list)
    overrides = {}
    for item in args.looming_param:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--looming-param: expected KEY=VALUE, got {item!r}")
        try:
            overrides[key.strip()] = float(value)
        except ValueError:
            overrides[key.strip()] = value.strip()
    sys.path.insert(0, str(HERE))
    import run_all

    from flowavoid.evaluation.data import data_root

    data = args.data if args.data is not None else data_root()
    suite = run_all.Suite(Path(data) if data is not None else None, args.out, args.quick, args_list)
    run(suite, overrides or None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
