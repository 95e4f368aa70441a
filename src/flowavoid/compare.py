"""Several dense flow backends side by side in one video (like the study's combined videos)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from flowavoid.config import PreprocessConfig
from flowavoid.errors import ConfigError

__all__ = ["compare_backends"]


def compare_backends(source: str, names: list[str], out: str | Path, *, max_frames: int | None = None,
                     max_width: int | None = 320, colors: str = "hsv", progress: bool = True) -> dict[str, Any]:
    """Run each dense backend in ``names`` on ``source`` and write a tiled video to ``out``.

    The first tile is the input frame; each further tile is one backend's flow coloured with the
    study's HSV scheme (``colors="hsv"``) or the Middlebury wheel (``"middlebury"``), titled with
    the backend's name and its time for that frame.

    Returns ``{"frames": int, "backends": [...], "ms_p50": {name: ms}}``.
    """
    from flowavoid.flow.base import FLOW_BACKENDS
    from flowavoid.frames.base import open_source
    from flowavoid.frames.preprocess import Preprocessor
    from flowavoid.io.video import VideoWriter
    from flowavoid.runner import ProgressBar
    from flowavoid.viz import flow_to_color, flow_to_hsv, tile_grid

    if not names:
        raise ConfigError("--flows: expected at least one backend name")
    if colors not in ("hsv", "middlebury"):
        raise ConfigError(f"--colors: expected hsv or middlebury, got {colors!r}")
    backends = []
    for name in names:
        backend = FLOW_BACKENDS.create(name)
        if backend.kind != "dense":
            raise ConfigError(f"--flows: {name!r} is a {backend.kind} backend; compare renders dense flow only")
        backends.append(backend)
    colorize = flow_to_hsv if colors == "hsv" else flow_to_color
    try:
        prep = Preprocessor(PreprocessConfig(max_width=max_width))
    except ValidationError as exc:
        raise ConfigError(f"--max-width: {exc.errors()[0]['msg']} (got {max_width!r}); 0 = native width",
                          key="max_width") from None
    times: dict[str, list[float]] = {n: [] for n in names}
    n_frames = 0
    with open_source(source) as src, VideoWriter(out, fps=src.fps or 30.0) as writer:
        total = getattr(src, "length", None)
        total = total() if callable(total) else total
        with ProgressBar(progress, max_frames or total, "compare") as advance:
            prev = None
            for i, frame in enumerate(src):
                if max_frames is not None and i >= max_frames:
                    break
                proc, _ = prep(frame)
                advance(1)
                if prev is None:
                    prev = proc
                    continue
                tiles: list[np.ndarray | None] = [prev.image]
                titles = ["input"]
                for name, backend in zip(names, backends):
                    t0 = time.perf_counter()
                    field = backend.compute(prev, proc)
                    ms = (time.perf_counter() - t0) * 1e3
                    times[name].append(ms)
                    tiles.append(colorize(field.flow))
                    titles.append(f"{name} {ms:.0f} ms")
                writer.write(tile_grid(tiles, titles))
                n_frames += 1
                prev = proc
    return {"frames": n_frames, "backends": names,
            "ms_p50": {n: float(np.median(v)) if v else float("nan") for n, v in times.items()}}
