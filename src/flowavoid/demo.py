"""``flowavoid demo``: a simulated park flight, flown by the full pipeline, with nothing to download.

The drone takes off in the simulator's ``park`` scenario (trees, benches, a thrower with a
ball, a dog, a kite) and flies toward the goal 20 m ahead under the default pipeline and the
safety supervisor, in closed loop: its commands change what it sees next.  Outputs, in ``out``:

* ``annotated.mp4``  H.264: detections, tracks with time to contact, FOE, command;
* ``events.jsonl``   one line per step: detections, tracks, threats, command, supervisor, timing;
* ``summary.json``   the flight (collided, progress, clearance) and per-stage timings;
* ``raw.mp4``, ``commands.jsonl``, ``flight.json``  as ``flowavoid fly --record`` writes them;
* ``plot.png`` and ``snapshot.png``  per-frame quantities and one annotated frame.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["run_demo", "sim_clock"]


def sim_clock(env: Any) -> Any:
    """A clock reading the simulator's time (seconds), 0 before the first reset.

    The flight loop's timers (flight time, the supervisor's frame age, landing timeout) then run
    on simulated time: ``--seconds 12`` flies 12 simulated seconds on any machine, however loaded.
    """
    def now() -> float:
        state = getattr(env, "state", None)
        return float(getattr(state, "time_s", 0.0)) if state is not None else 0.0

    return now


class _DemoOutputs:
    """What each step of the demo flight writes: the annotated video, the snapshot, the series."""

    def __init__(self, out: Path, video: Any, annotator: Any, advance: Any, *, out_width: int | None,
                 snapshot_after: float) -> None:
        self.out, self.video, self.annotator, self.advance = out, video, annotator, advance
        self.out_width = out_width
        self.snapshot_after = snapshot_after
        self.snapshot_written = False
        self.timings: dict[str, list[float]] = {}
        self.series: list[dict[str, Any]] = []
        self._sources: dict[int, Any] = {}  # source-resolution frames by index, until their result comes

    def on_step(self, step: Any) -> None:
        from flowavoid.fly import CommandedView
        from flowavoid.viz.output import output_image

        if step.new_frame and step.frame is not None:
            self._sources[step.frame.index] = step.frame
        result = step.result
        if result is None:
            return
        self.advance(1)
        source = self._sources.pop(result.frame.index, None)
        for old in [i for i in self._sources if i < result.frame.index]:
            del self._sources[old]
        image = self.annotator.annotate(output_image(source, result, self.out_width),
                                        CommandedView(result, step.supervised.command))
        self.video.write(image, timestamp_s=result.frame.timestamp_s)
        for stage, ms in result.timings_ms.items():
            self.timings.setdefault(stage, []).append(ms)
        self.series.append(result.to_event())
        if not self.snapshot_written and len(self.series) >= self.snapshot_after and len(result.obstacles()):
            import cv2

            cv2.imwrite(str(self.out / "snapshot.png"), image)
            self.snapshot_written = True

    def finish_snapshot(self) -> None:
        """A snapshot from the middle of the video when no frame with obstacles came late enough."""
        if self.snapshot_written or not self.series:
            return
        import cv2

        from flowavoid.frames.video import VideoSource

        frames = list(VideoSource(path=str(self.out / "annotated.mp4")))
        cv2.imwrite(str(self.out / "snapshot.png"), frames[len(frames) // 2].image)


def _annotator(view: str) -> Any:
    from flowavoid.fly import GS_LAYERS
    from flowavoid.viz import Annotator

    layers = tuple(GS_LAYERS)
    if view != "frame":
        layers = ("hsv" if view == "hsv" else "color", *layers)
    return Annotator(layers=layers)


def _goal_bearing(scenario: str, seed: int) -> Any:
    from flowavoid.fly import goal_bearing_toward
    from flowavoid.sim.env import telemetry_position
    from flowavoid.sim.scenarios import SCENARIOS

    goal = telemetry_position(SCENARIOS.create(scenario).build(seed).goal_m)
    return goal_bearing_toward(goal[:2])


def run_demo(out: str | Path, *, max_time_s: float = 12.0, scenario: str = "park", seed: int = 0,
             pipeline: str = "default", view: str = "frame", progress: bool = True,
             out_width: int | None = None) -> dict[str, Any]:
    """Fly the demo (``max_time_s`` simulated seconds) and write its outputs; returns the summary."""
    from contextlib import ExitStack

    from flowavoid.avoidance.supervisor import SafetySupervisor
    from flowavoid.config import load_config
    from flowavoid.fly import fly
    from flowavoid.io.video import VideoWriter
    from flowavoid.pipeline import Pipeline
    from flowavoid.runner import ProgressBar
    from flowavoid.sim.env import SimEnv

    out = Path(out).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    config = load_config(preset=pipeline)
    pipe = Pipeline(config)
    # The course runs 20 m from take-off: a geofence tighter than that would end the demo early.
    supervisor = SafetySupervisor({"geofence_radius_m": 40.0, **config.supervisor.params})
    env = SimEnv(scenario=scenario, max_time_s=max_time_s, flow_truth=False)
    fps = float(env.settings.fps)
    with ExitStack() as stack:
        video = stack.enter_context(VideoWriter(out / "annotated.mp4", fps=fps))
        advance = stack.enter_context(ProgressBar(progress, int(max_time_s * fps), f"demo: {scenario} flight"))
        outputs = _DemoOutputs(out, video, _annotator(view), advance, out_width=out_width,
                               snapshot_after=0.6 * max_time_s * fps)
        summary = fly(env, pipe, supervisor, record_dir=out, max_time_s=max_time_s, seed=seed,
                      goal_bearing_deg=_goal_bearing(scenario, seed), control_rate_hz=1e6,
                      handle_signals=True, on_step=outputs.on_step, clock=sim_clock(env), record_fps=fps)
    outputs.finish_snapshot()
    return _write_summary(out, summary, outputs, scenario=scenario, seed=seed, pipeline_name=config.name)


def _write_summary(out: Path, summary: Any, outputs: _DemoOutputs, *, scenario: str, seed: int,
                   pipeline_name: str) -> dict[str, Any]:
    from flowavoid.runner import summarise_timings
    from flowavoid.viz.plots import plot_run_summary

    series, timings = outputs.series, outputs.timings
    plot_run_summary(series, out / "plot.png", title=f"flowavoid demo: {scenario} flight")
    data = summary.to_json()
    total = [sum(v) for v in zip(*timings.values())] if timings else []
    data.update({
        "scenario": scenario, "seed": seed, "pipeline": pipeline_name,
        "frames": len(series),
        "detections": int(sum(e["n_detections"] for e in series)),
        "timing_ms": summarise_timings(timings),
        "pipeline_fps_p50": round(1000.0 / float(np.median(total)), 2) if total else None,
        "outputs": {**data.get("outputs", {}), "annotated": str(out / "annotated.mp4"),
                    "plot": str(out / "plot.png"), "snapshot": str(out / "snapshot.png")},
    })
    (out / "summary.json").write_text(json.dumps(data, indent=2, default=str) + "\n")
    return data
