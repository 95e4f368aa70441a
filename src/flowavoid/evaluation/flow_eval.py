"""``flowavoid eval flow``: flow backends scored against ground truth, for accuracy and for time.

Every backend sees every pair of the data set through its stateless
:meth:`~flowavoid.flow.base.FlowBackend.compute` ``(image1, image2)``, with the images as the
data set stores them (``(H, W, 3)`` uint8 BGR; any gray conversion is part of the backend's
time).  For each pair:

* **EPE**: mean endpoint error in pixels over the pair's valid pixels (Middlebury's and Sintel's
  "all" pixels, occluded ones included), from :func:`~flowavoid.evaluation.metrics.endpoint_error`.
  A sparse backend is scored at the points it tracked (status True): the error of each point's
  displacement against the true flow at that point's pixel (rounded position, valid pixels only).
  That is *not* comparable with a dense EPE (corners are the easy pixels); tables mark it.
* **ms**: the median over ``repeats`` calls of the wall time of one ``compute`` call, with
  OpenCV on ``threads`` threads (one by default: the flight computer is small).  Each backend is
  warmed up once, on the first pair, before anything is timed.

The summary per backend is the mean EPE over pairs (each pair weighted equally, as Middlebury's
tables do) and the median ms over pairs.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.types import FlowField, SparseFlow

log = logging.getLogger(__name__)

__all__ = ["evaluate_flow", "sparse_endpoint_error", "default_flow_backends", "parse_names"]


def parse_names(text: str | Sequence[str] | None, what: str) -> list[str] | None:
    """``"a,b, c"`` (or a list) -> ``["a", "b", "c"]`` without duplicates; None stays None.

    Raises
    ------
    ConfigError
        The list is given but names nothing.
    """
    if text is None:
        return None
    items = text.split(",") if isinstance(text, str) else list(text)
    names = list(dict.fromkeys(str(n).strip() for n in items if str(n).strip()))
    if not names:
        raise ConfigError(f"{what}: expected a comma-separated list of names, got {text!r}")
    return names


def default_flow_backends() -> list[str]:
    """Every registered dense flow backend, sorted by name."""
    from flowavoid.flow.base import FLOW_BACKENDS

    return [name for name, cls in FLOW_BACKENDS.items() if getattr(cls, "kind", "dense") == "dense"]


def sparse_endpoint_error(sparse: SparseFlow, gt: np.ndarray, valid: np.ndarray) -> tuple[float, int]:
    """Endpoint error of tracked points against a dense true flow.

    Parameters
    ----------
    sparse:
        Points tracked from the first image to the second.
    gt:
        ``(H, W, 2)`` float true flow, x then y, pixels.
    valid:
        ``(H, W)`` bool, where ``gt`` is known.

    Returns
    -------
    ``(epe, n)``: the mean over the ``n`` points whose status is True, whose rounded position
    lies in the image and whose true flow is valid, of ``|displacement - gt|`` in pixels (NaN
    when ``n`` is 0).
    """
    if not isinstance(gt, np.ndarray) or gt.ndim != 3 or gt.shape[2] != 2:
        raise ShapeError(f"gt: expected an (H, W, 2) flow array, got {getattr(gt, 'shape', type(gt).__name__)}")
    if not isinstance(valid, np.ndarray) or valid.shape != gt.shape[:2]:
        raise ShapeError(f"valid: expected shape {gt.shape[:2]}, got {getattr(valid, 'shape', type(valid).__name__)}")
    tracked = sparse.valid()
    if len(tracked) == 0:
        return math.nan, 0
    h, w = gt.shape[:2]
    xi = np.rint(tracked.points[:, 0]).astype(np.int64)
    yi = np.rint(tracked.points[:, 1]).astype(np.int64)
    inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
    xi, yi = xi[inside], yi[inside]
    disp = tracked.displacement[inside].astype(np.float64)
    keep = valid[yi, xi].astype(bool)
    if not keep.any():
        return math.nan, 0
    err = disp[keep] - gt[yi[keep], xi[keep]].astype(np.float64)
    return float(np.hypot(err[:, 0], err[:, 1]).mean()), int(keep.sum())


def _score(result: Any, backend: str, pair: Any) -> float:
    from flowavoid.evaluation.metrics import endpoint_error

    if isinstance(result, FlowField):
        if result.shape != pair.shape:
            raise ShapeError(f"{backend}: returned flow of size {result.shape[1]}x{result.shape[0]} for the "
                             f"{pair.shape[1]}x{pair.shape[0]} pair {pair.name}; expected the input's size")
        return float(endpoint_error(result.flow, pair.flow, pair.valid))
    if isinstance(result, SparseFlow):
        return sparse_endpoint_error(result, pair.flow, pair.valid)[0]
    raise ShapeError(f"{backend}: expected FlowField or SparseFlow from compute(), got {type(result).__name__}")


def evaluate_flow(path: str | Path, format: str | None = None, backends: Sequence[str] | str | None = None, *,
                  repeats: int = 1, threads: int = 1, pass_name: str | None = None,
                  sequences: Sequence[str] | None = None, max_pairs: int | None = None,
                  progress: bool = False) -> dict[str, Any]:
    """Score flow backends on a flow data set with ground truth.

    Parameters
    ----------
    path:
        The data set's folder (see :func:`~flowavoid.io.datasets.open_flow_dataset`).
    format:
        ``"middlebury"``, ``"sintel"``, ``"kitti"`` or ``"folder"``; None detects it.
    backends:
        Registered flow backend names (or one comma-separated string); None = every
        registered dense backend.  Sparse backends are scored at their tracked points.
    repeats:
        Timed calls per pair and backend; ``ms`` is their median.
    threads:
        OpenCV threads during the measurement (restored afterwards).
    pass_name:
        Sintel only: ``"clean"`` (default) or ``"final"``.
    sequences:
        Only these sequences (Middlebury, Sintel and the folder layout).
    max_pairs:
        Only the first this many pairs (for quick checks).
    progress:
        Print one line per pair to stderr.

    Returns
    -------
    ``{"rows": [{"backend", "sequence", "epe", "ms"}], "summary": {backend: {"epe", "ms"}}}``:
    one row per backend and pair (``sequence`` is the pair's name, e.g. ``"alley_1/frame_0001"``),
    EPE in pixels (NaN where no pixel is valid), ms per ``compute`` call.

    Raises
    ------
    ConfigError
        Bad ``repeats`` / ``threads`` / ``max_pairs``, a non-flow format, ``pass_name`` for another format, or
        no backend to evaluate.
    UnknownNameError
        A backend is not registered.
    SourceError, FormatError
        The data set is missing or malformed.
    """
    from flowavoid.flow.base import FLOW_BACKENDS
    from flowavoid.io.datasets import open_flow_dataset

    _check_counts(repeats=repeats, threads=threads, max_pairs=max_pairs)
    names = _backend_names(backends)
    fmt = _checked_format(path, format)
    dataset = open_flow_dataset(path, fmt, **_dataset_options(fmt, pass_name, sequences))
    instances = {name: FLOW_BACKENDS.create(name) for name in names}
    n_pairs = len(dataset) if max_pairs is None else min(len(dataset), max_pairs)
    rows, per_backend = _measure(instances, dataset, n_pairs, repeats=repeats, threads=threads, progress=progress)
    return {"rows": rows, "summary": _summary(per_backend)}


def _measure(instances: dict[str, Any], dataset: Any, n_pairs: int, *, repeats: int, threads: int,
             progress: bool) -> tuple[list[dict[str, Any]], dict[str, tuple[list[float], list[float]]]]:
    """Every backend on each of the first ``n_pairs`` pairs: ``(rows, {backend: (epes, ms)})``.

    OpenCV runs on ``threads`` threads meanwhile (restored afterwards).  Every backend is warmed
    up once on the first pair before anything is timed.
    """
    import cv2

    rows: list[dict[str, Any]] = []
    per_backend: dict[str, tuple[list[float], list[float]]] = {name: ([], []) for name in instances}
    saved_threads = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    try:
        for k in range(n_pairs):
            pair = dataset[k]
            if k == 0:
                for backend in instances.values():
                    backend.compute(pair.image1, pair.image2)  # warm-up: allocations, lazy imports
            for name, backend in instances.items():
                epe, ms = _time_pair(name, backend, pair, repeats)
                per_backend[name][0].append(epe)
                per_backend[name][1].append(ms)
                rows.append({"backend": name, "sequence": pair.name, "epe": _round(epe, 4), "ms": _round(ms, 3)})
                if progress:
                    from rich.console import Console

                    Console(stderr=True).print(f"{pair.name} {name}: EPE {epe:.3f} px, {ms:.1f} ms")
    finally:
        cv2.setNumThreads(saved_threads)
    return rows, per_backend


def _checked_format(path: str | Path, format: str | None) -> str:
    """``format``, or the one detected at ``path``; :class:`ConfigError` unless it is a flow format."""
    from flowavoid.io.datasets import FLOW_FORMATS, detect_format

    fmt = format if format is not None else detect_format(path)
    if fmt not in FLOW_FORMATS:
        raise ConfigError(f"format: expected one of {', '.join(FLOW_FORMATS)}, got {fmt!r}", key="format")
    return fmt


def _check_counts(*, repeats: int, threads: int, max_pairs: int | None) -> None:
    """Raise :class:`ConfigError` unless ``repeats``, ``threads`` and ``max_pairs`` (if given) are positive integers."""
    if not isinstance(repeats, int) or repeats < 1:
        raise ConfigError(f"repeats: expected a positive integer, got {repeats!r}")
    if not isinstance(threads, int) or threads < 1:
        raise ConfigError(f"threads: expected a positive integer, got {threads!r}")
    if max_pairs is not None and (not isinstance(max_pairs, int) or max_pairs < 1):
        raise ConfigError(f"max_pairs: expected a positive integer, got {max_pairs!r}")


def _backend_names(backends: Sequence[str] | str | None) -> list[str]:
    """The registered names of the backends asked for (every dense one for None), without duplicates."""
    from flowavoid.flow.base import FLOW_BACKENDS

    names = parse_names(backends, "backends")
    if names is None:
        names = default_flow_backends()
        if not names:
            raise ConfigError("backends: no dense flow backend is registered; see `flowavoid backends flow`")
    return list(dict.fromkeys(FLOW_BACKENDS.resolve(n) for n in names))


def _dataset_options(fmt: str, pass_name: str | None, sequences: Sequence[str] | None) -> dict[str, Any]:
    """Keyword arguments for :func:`~flowavoid.io.datasets.open_flow_dataset`, checked against ``fmt``."""
    options: dict[str, Any] = {}
    if pass_name is not None:
        if fmt != "sintel":
            raise ConfigError(f"pass: only Sintel has passes (clean, final); got --pass {pass_name!r} for {fmt}")
        if pass_name not in ("clean", "final"):
            raise ConfigError(f"pass: expected clean or final, got {pass_name!r}")
        options["pass_name"] = pass_name
    if sequences is not None:
        if fmt == "kitti":
            raise ConfigError("sequences: KITTI pairs have no sequences; leave --sequences out")
        options["sequences"] = list(sequences)
    return options


def _time_pair(name: str, backend: Any, pair: Any, repeats: int) -> tuple[float, float]:
    """``(epe px, median ms)`` of ``repeats`` timed ``compute`` calls of one backend on one pair."""
    times_ms = []
    result = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = backend.compute(pair.image1, pair.image2)
        times_ms.append((time.perf_counter() - t0) * 1e3)
    epe = _score(result, name, pair)
    return epe, float(np.median(times_ms))


def _summary(per_backend: dict[str, tuple[list[float], list[float]]]) -> dict[str, dict[str, float]]:
    """Per backend: the mean EPE over pairs with a finite one and the median ms over pairs."""
    summary = {}
    for name, (epes, times) in per_backend.items():
        finite = [e for e in epes if math.isfinite(e)]
        summary[name] = {"epe": _round(float(np.mean(finite)) if finite else math.nan, 4),
                         "ms": _round(float(np.median(times)), 3)}
    return summary


def _round(value: float, digits: int) -> float:
    return value if not math.isfinite(value) else round(float(value), digits)
