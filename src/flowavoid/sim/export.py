"""Export simulated flights as datasets with exact ground truth.

Layout, per sequence ``<out>/<scenario>_s<seed>/`` (frame numbers ``%05d`` from 0)::

    frames/00000.png       the rendered frame (BGR as PNG)
    masks/00000.png        uint8 instance labels: 0 background, 1..254 one per moving object
    flow/00000.flo         true flow from frame i to i+1 (i < last), Middlebury .flo; points
                           that go behind the camera are marked unknown
    occlusions/00000.png   255 where the pixel of frame i is occluded (or leaves the image) at i+1
    depth/00000.png        uint16 depth in millimetres (0 = sky / beyond 65.535 m)
    truth.jsonl            one JSON object per frame: frame, timestamp_s, camera pose, drone
                           state, objects (id, name, kind, moving, label, box xyxy, pixels,
                           distance_m, ttc_s (null = never), position_m, velocity_mps)

and ``<out>/manifest.json`` listing every sequence with the camera and the layout.  ``frames/``
+ ``masks/`` is the "folder" format of the detection evaluation (DAVIS-like: mask > 0 =
moving); ``frames/`` + ``flow/`` (+ ``occlusions/``) is the flow evaluation's layout
(Sintel-like: flow from frame i to i+1, white = occluded).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError
from flowavoid.io.flo import write_flo

log = logging.getLogger(__name__)

__all__ = ["export_dataset", "LAYOUT", "MANIFEST_VERSION", "sequence_name", "existing_sequences"]

MANIFEST_VERSION = 1
DEPTH_SCALE_MM = 1000.0

LAYOUT = {
    "frames": "frames/%05d.png: BGR frame i",
    "masks": "masks/%05d.png: uint8 instance labels of independently moving objects (0 = background)",
    "flow": "flow/%05d.flo: exact optical flow from frame i to i+1 (x, y pixels), i < last",
    "occlusions": "occlusions/%05d.png: 255 where pixel i is occluded or out of the image at i+1",
    "depth": "depth/%05d.png: uint16 depth along the optical axis in millimetres, 0 = sky or > 65.535 m",
    "truth": "truth.jsonl: per frame camera pose, drone state and objects (box xyxy pixel edges, ttc_s null = inf)",
    "pixel_convention": "origin at the top-left pixel's centre; x right, y down",
}


def _write_png(path: Path, image: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def _write_frame(seq: Path, index: int, env: Any, truth_file: Any) -> None:
    truth = env.truth()
    _write_png(seq / "frames" / f"{index:05d}.png", env.sensors.last_image)
    _write_png(seq / "masks" / f"{index:05d}.png", truth.moving_labels)
    depth_mm = np.where(np.isfinite(truth.depth_m), truth.depth_m * DEPTH_SCALE_MM, 0.0)
    depth_mm = np.where(depth_mm > 65535.0, 0.0, np.rint(depth_mm)).astype(np.uint16)
    _write_png(seq / "depth" / f"{index:05d}.png", depth_mm)
    truth_file.write(json.dumps(truth.to_json(), allow_nan=False) + "\n")


def export_dataset(scenario: str, seeds: Sequence[int], out_dir: str | Path, *, frames: int = 60,
                   pilot: str = "oracle", speed_mps: float = 1.2, fps: float = 15.0, width: int = 320,
                   height: int = 240, hfov_deg: float = 82.6, scenario_settings: dict[str, Any] | None = None,
                   sensors: str = "ideal",
                   on_sequence: Callable[[str, int], None] | None = None) -> Path:
    """Fly ``scenario`` once per seed and write the dataset; returns the manifest's path.

    Parameters
    ----------
    scenario, seeds:
        Which worlds.
    out_dir:
        Root folder (created); an existing manifest there is extended (it must describe the same
        camera: size, field of view and frame rate), sequences of the same name are replaced.
        Each sequence records its own scenario, pilot, sensor profile and scenario settings.
    frames:
        Frames per sequence (fewer when the flight ends first: goal or collision).
    pilot, speed_mps:
        Scripted flight (:mod:`flowavoid.sim.pilots`): ``oracle`` avoids obstacles,
        ``straight``/``weave`` fly at the goal.
    fps, width, height, hfov_deg:
        Camera and frame rate.
    sensors:
        Sensor profile (:mod:`flowavoid.sim.sensors`): every captured frame is written as the
        receiver decodes it (blur, exposure, noise, H.264); drops and latency are link timing,
        which a dataset of every frame at its capture time does not have.
    on_sequence:
        Called with ``(name, frames written)`` after each sequence.
    """
    from flowavoid.sim.env import SimEnv
    from flowavoid.sim.scenarios import SCENARIOS

    scenario = SCENARIOS.resolve(scenario)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ConfigError("export: expected at least one seed", key="seeds")
    if frames < 2:
        raise ConfigError(f"export: expected frames >= 2 (flow needs pairs), got {frames}", key="frames")
    root = Path(out_dir)
    _check_same_camera(_read_manifest(root / "manifest.json"), root, width=width, height=height, hfov_deg=hfov_deg,
                       fps=fps)
    root.mkdir(parents=True, exist_ok=True)
    sequences = []
    camera_json: dict[str, float] = {}
    for seed in seeds:
        name = sequence_name(scenario, seed)
        seq = root / name
        _empty_sequence_folders(seq)
        env = SimEnv(scenario=scenario, scenario_settings=scenario_settings or {}, width=width, height=height,
                     hfov_deg=hfov_deg, fps=fps, flow_truth=True, max_time_s=frames / fps + 1.0,
                     sensors=sensors)
        camera_json = _camera_json(env.camera)
        written, ended_by = _fly_sequence(env, seq, seed, frames=frames, pilot=pilot, speed_mps=speed_mps)
        sequences.append({"name": name, "path": name, "scenario": scenario, "seed": seed, "frames": written,
                          "ended_by": ended_by, "pilot": pilot, "speed_mps": speed_mps, "sensors": sensors,
                          "scenario_settings": dict(scenario_settings or {})})
        log.info("exported %s: %d frames (%s)", name, written, ended_by)
        if on_sequence is not None:
            on_sequence(name, written)
    return _write_manifest(root / "manifest.json", sequences, scenario, {
        "frames": frames, "size": [width, height], "fps": fps, "hfov_deg": hfov_deg, "camera": camera_json,
        "pilot": pilot, "speed_mps": speed_mps, "sensors": sensors})


def sequence_name(scenario: str, seed: int) -> str:
    """The folder (and manifest) name of one exported sequence."""
    return f"{scenario}_s{int(seed)}"


def existing_sequences(out_dir: str | Path) -> list[str]:
    """Names of the sequences the manifest in ``out_dir`` lists ([] without one)."""
    return [s["name"] for s in _read_manifest(Path(out_dir) / "manifest.json").get("sequences", [])]


def _check_same_camera(manifest: dict[str, Any], root: Path, *, width: int, height: int, hfov_deg: float,
                       fps: float) -> None:
    """One manifest describes one camera: refuse to extend it with another size, field of view or rate."""
    if not manifest:
        return
    want = {"size": [int(width), int(height)], "hfov_deg": float(hfov_deg), "fps": float(fps)}
    have = {k: manifest.get(k) for k in want}
    if have != want:
        raise ConfigError(f"{root / 'manifest.json'}: the export there has camera {have}, this one {want}; "
                          f"one manifest describes one camera: export to another folder")


def _empty_sequence_folders(seq: Path) -> None:
    """Create the sequence's data folders, emptied: a previous export of it may have been longer."""
    for sub in ("frames", "masks", "flow", "occlusions", "depth"):
        folder = seq / sub
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.iterdir():
            if old.is_file():
                old.unlink()


def _camera_json(cam: Any) -> dict[str, float]:
    return {"width": cam.width, "height": cam.height, "hfov_deg": cam.hfov_deg, "fx": cam.fx,
            "fy": cam.fy, "cx": cam.cx, "cy": cam.cy}


def _fly_sequence(env: Any, seq: Path, seed: int, *, frames: int, pilot: str, speed_mps: float) -> tuple[int, str]:
    """Fly the scripted ``pilot`` in ``env`` (entered and closed here), writing every frame and its truth.

    Returns ``(frames written, ended_by)``: ``"frames"`` when all ``frames`` were flown, else
    ``"collision"``, ``"goal"`` or ``"time"``.
    """
    from flowavoid.sim.pilots import make_pilot

    written = 0
    ended_by = "frames"
    with env, open(seq / "truth.jsonl", "w", encoding="utf-8") as truth_file:
        obs = env.reset(seed=seed)
        flight = make_pilot(pilot, env, speed_mps=speed_mps)
        flight.reset()
        for i in range(frames):
            _write_frame(seq, i, env, truth_file)
            written = i + 1
            if i == frames - 1:
                break
            result = env.step(flight.process(obs.frame, obs.telemetry).command)
            obs = result.observation
            flow = env.flow_truth()
            write_flo(seq / "flow" / f"{i:05d}.flo", flow.flow, flow.defined)
            _write_png(seq / "occlusions" / f"{i:05d}.png", flow.occluded.astype(np.uint8) * 255)
            if result.terminated or result.truncated:
                info = result.info
                ended_by = "collision" if info["collided"] else ("goal" if info["goal_reached"] else "time")
                _write_frame(seq, i + 1, env, truth_file)
                written = i + 2
                break
    return written, ended_by


def _read_manifest(manifest_path: Path) -> dict[str, Any]:
    """The simulator manifest already at ``manifest_path`` ({} if none); :class:`ConfigError` if it is not one."""
    manifest: dict[str, Any] = {}
    if manifest_path.exists():
        try:
            manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{manifest_path}: not valid JSON ({exc}); remove it or export elsewhere") from None
        if manifest.get("format") != "flowavoid-sim":
            raise ConfigError(f"{manifest_path}: not a flowavoid simulator manifest; export to another folder")
    return manifest


def _write_manifest(manifest_path: Path, sequences: list[dict[str, Any]], scenario: str,
                    settings: dict[str, Any]) -> Path:
    """Extend (or start) the manifest with ``sequences`` (same names replaced) and the export ``settings``."""
    manifest = _read_manifest(manifest_path)
    previous = {s["name"]: s for s in manifest.get("sequences", [])}
    previous.update({s["name"]: s for s in sequences})
    manifest.update({
        "format": "flowavoid-sim", "version": MANIFEST_VERSION,
        "scenario": scenario if len({s["scenario"] for s in previous.values()}) == 1 else "mixed",
        "seeds": sorted({s["seed"] for s in previous.values()}),
        "sequences": sorted(previous.values(), key=lambda s: s["name"]),
        **settings, "depth_scale_mm": DEPTH_SCALE_MM, "layout": LAYOUT,
    })
    manifest_path.write_text(json.dumps(manifest, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return manifest_path
