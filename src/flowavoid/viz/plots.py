"""Plots written to PNG files: per-frame series, run summaries and benchmark Pareto fronts.

matplotlib is imported inside each function, and figures are drawn with the Agg canvas
directly (``matplotlib.figure.Figure`` + ``FigureCanvasAgg``), never through ``pyplot``: this
selects the Agg backend for our figures only, works without a display, and leaves the
process-wide backend (and any interactive session of the caller) untouched.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError, ShapeError

__all__ = ["plot_series", "plot_run_summary", "plot_pareto", "pareto_front", "RUN_SUMMARY_PANELS"]

#: Panels of :func:`plot_run_summary`: (title, y label, event keys drawn in it).
RUN_SUMMARY_PANELS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("Motion", "mean displacement (px/frame)", ("mean_displacement_px",)),
    ("Steering balance", "flow magnitude sum", ("left_magnitude", "right_magnitude")),
    ("Detections", "count", ("n_detections",)),
)
_DPI = 100


def _new_figure(width_in: float, height_in: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: str | Path) -> Path:
    out = Path(path)
    if out.suffix.lower() != ".png":
        raise ConfigError(f"path: expected a .png file name, got {str(out)!r}", key="path")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png")
    return out


def _as_series(name: str, values: Any) -> np.ndarray:
    """1-D float64 values; None becomes NaN (a gap in the line)."""
    if isinstance(values, (str, bytes)) or not isinstance(values, (Sequence, np.ndarray)):
        raise ShapeError(f"series[{name!r}]: expected a sequence of numbers, got {type(values).__name__}")
    try:
        arr = np.array([np.nan if v is None else v for v in values], dtype=np.float64)
    except (TypeError, ValueError):
        raise ShapeError(f"series[{name!r}]: expected numbers (or None for gaps), got {list(values)[:5]!r}...") from None
    if arr.ndim != 1:
        raise ShapeError(f"series[{name!r}]: expected a 1-D sequence, got shape {arr.shape}")
    return arr


def plot_series(series: Mapping[str, Sequence[float]], path: str | Path, *, title: str = "",
                xlabel: str = "frame", ylabel: str = "", x: Sequence[float] | None = None) -> Path:
    """Write a line plot of one or more per-frame series to a PNG file.

    Parameters
    ----------
    series:
        Name -> values; each is drawn as one line against its index (or ``x``).  None and NaN
        values leave gaps.  Series may have different lengths.
    path:
        Output ``.png`` file; missing parent folders are created.
    title, xlabel, ylabel:
        Axis annotations.
    x:
        Optional shared x values (e.g. timestamps in seconds); must be as long as the longest
        series.

    Returns
    -------
    The path written.
    """
    if not isinstance(series, Mapping) or not series:
        raise ShapeError(f"series: expected a non-empty mapping of name -> values, got {series!r}")
    data = {str(k): _as_series(str(k), v) for k, v in series.items()}
    longest = max(len(v) for v in data.values())
    xs = None if x is None else _as_series("x", x)
    if xs is not None and len(xs) < longest:
        raise ShapeError(f"x: expected at least {longest} values (the longest series), got {len(xs)}")
    fig = _new_figure(8.0, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    for name, values in data.items():
        xv = np.arange(len(values)) if xs is None else xs[: len(values)]
        ax.plot(xv, values, label=name, linewidth=1.2, marker="." if len(values) < 30 else None)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if len(data) > 1 or next(iter(data)):
        ax.legend(loc="best", fontsize="small")
    fig.tight_layout()
    return _save(fig, path)


def _event_values(events: Sequence[Mapping[str, Any]], key: str) -> np.ndarray | None:
    """Per-event float values of ``key`` (NaN where absent or None); None if no event has it."""
    values = np.full(len(events), np.nan)
    seen = False
    for i, event in enumerate(events):
        if key not in event or event[key] is None:
            continue
        v = event[key]
        if isinstance(v, bool):
            v = float(v)
        if not isinstance(v, (int, float, np.integer, np.floating)):
            raise ShapeError(f"events[{i}][{key!r}]: expected a number, got {v!r}")
        values[i] = float(v)
        seen = True
    return values if seen else None


def plot_run_summary(events: Sequence[Mapping[str, Any]], path: str | Path, *, title: str = "",
                     panels: Sequence[tuple[str, str, Sequence[str]]] = RUN_SUMMARY_PANELS) -> Path:
    """Write stacked per-frame plots of a run's events to a PNG file.

    By default three panels (:data:`RUN_SUMMARY_PANELS`): mean displacement, left / right
    flow-magnitude sums, number of detections.  Keys absent from every event are skipped,
    and a panel with none of its keys is left out; events lacking a key leave a gap.  The x
    axis is each event's ``"frame"`` (or ``"index"``) when present, else its position.

    Parameters
    ----------
    events:
        One mapping per frame, as in the pipeline's events log.
    path:
        Output ``.png`` file; missing parent folders are created.
    title:
        Figure title.
    panels:
        ``(title, y label, keys)`` per panel, top to bottom.

    Returns
    -------
    The path written.
    """
    if isinstance(events, Mapping) or not isinstance(events, Sequence):
        raise ShapeError(f"events: expected a list of dicts, got {type(events).__name__}")
    for i, event in enumerate(events):
        if not isinstance(event, Mapping):
            raise ShapeError(f"events[{i}]: expected a dict, got {type(event).__name__}")
    xs = None
    for frame_key in ("frame", "index"):
        xs = _event_values(events, frame_key)
        if xs is not None:
            break
    if xs is None or np.isnan(xs).any():
        xs = np.arange(len(events), dtype=np.float64)
    drawn = []
    for panel_title, ylabel, keys in panels:
        lines = [(k, v) for k in keys if (v := _event_values(events, k)) is not None]
        if lines:
            drawn.append((panel_title, ylabel, lines))
    fig = _new_figure(9.0, 2.4 * max(1, len(drawn)) + 0.6)
    if not drawn:
        ax = fig.add_subplot(1, 1, 1)
        ax.text(0.5, 0.5, f"no per-frame quantities in {len(events)} events", ha="center", va="center")
        ax.set_axis_off()
    else:
        axes = [fig.add_subplot(len(drawn), 1, 1)]
        axes += [fig.add_subplot(len(drawn), 1, i + 1, sharex=axes[0]) for i in range(1, len(drawn))]
        for ax, (panel_title, ylabel, lines) in zip(axes, drawn):
            for key, values in lines:
                ax.plot(xs, values, label=key, linewidth=1.1)
            ax.set_title(panel_title, fontsize="medium", loc="left")
            ax.set_ylabel(ylabel, fontsize="small")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="upper right", fontsize="x-small")
        axes[-1].set_xlabel("frame")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def pareto_front(xs: Sequence[float], ys: Sequence[float], *, lower_x_is_better: bool = True,
                 higher_y_is_better: bool = True) -> list[int]:
    """Indices of the non-dominated points, sorted by x (best trade-offs first along x).

    A point is dominated when another is at least as good on both axes and strictly better on
    one.  Non-finite points are never on the front.

    Parameters
    ----------
    xs, ys:
        Coordinates, equally long (e.g. milliseconds per frame and accuracy).
    lower_x_is_better, higher_y_is_better:
        Which direction is better on each axis.

    Returns
    -------
    Indices into ``xs`` / ``ys``.
    """
    x = np.asarray(xs, np.float64).reshape(-1)
    y = np.asarray(ys, np.float64).reshape(-1)
    if x.shape != y.shape:
        raise ShapeError(f"pareto_front: expected xs and ys of equal length, got {x.size} and {y.size}")
    gx = -x if lower_x_is_better else x  # "greater is better" on both axes from here on
    gy = y if higher_y_is_better else -y
    finite = np.isfinite(gx) & np.isfinite(gy)
    front = []
    for i in np.flatnonzero(finite):
        at_least = (gx[finite] >= gx[i]) & (gy[finite] >= gy[i])
        strictly = (gx[finite] > gx[i]) | (gy[finite] > gy[i])
        if not np.any(at_least & strictly):
            front.append(int(i))
    return sorted(front, key=lambda i: (x[i], y[i]))


def plot_pareto(points: Sequence[Mapping[str, Any]], path: str | Path, xlabel: str = "x", ylabel: str = "y", *,
                log_x: bool = False, title: str = "", lower_x_is_better: bool = True,
                higher_y_is_better: bool = True) -> Path:
    """Write a labelled scatter plot with its Pareto front to a PNG file (for benchmarks).

    Parameters
    ----------
    points:
        Mappings with ``"label"`` (str), ``"x"`` and ``"y"`` (numbers), e.g. one per flow
        backend: ``{"label": "dis", "x": 4.1, "y": 0.82}``.
    path:
        Output ``.png`` file; missing parent folders are created.
    xlabel, ylabel:
        Axis labels, with units (``"ms per frame"``).
    log_x:
        Logarithmic x axis (x values must then be positive).
    title:
        Figure title.
    lower_x_is_better, higher_y_is_better:
        Which direction is better on each axis (e.g. time lower, accuracy higher; pass
        ``higher_y_is_better=False`` for an error such as end-point error).

    Returns
    -------
    The path written.
    """
    if isinstance(points, Mapping) or not isinstance(points, Sequence) or not points:
        raise ShapeError("points: expected a non-empty list of {'label', 'x', 'y'} dicts")
    labels, xs, ys = [], [], []
    for i, p in enumerate(points):
        if not isinstance(p, Mapping) or not {"label", "x", "y"} <= set(p):
            raise ShapeError(f"points[{i}]: expected a dict with keys 'label', 'x', 'y', got {p!r}")
        try:
            xv, yv = float(p["x"]), float(p["y"])
        except (TypeError, ValueError):
            raise ShapeError(f"points[{i}]: expected numeric 'x' and 'y', got {p['x']!r}, {p['y']!r}") from None
        if log_x and not xv > 0:
            raise ShapeError(f"points[{i}]: expected x > 0 for a logarithmic x axis, got {xv!r}")
        labels.append(str(p["label"]))
        xs.append(xv)
        ys.append(yv)
    front = pareto_front(xs, ys, lower_x_is_better=lower_x_is_better, higher_y_is_better=higher_y_is_better)
    on_front = set(front)
    fig = _new_figure(7.0, 5.0)
    ax = fig.add_subplot(1, 1, 1)
    others = [i for i in range(len(xs)) if i not in on_front]
    if others:
        ax.scatter([xs[i] for i in others], [ys[i] for i in others], color="0.55", zorder=2, label="dominated")
    if front:
        ax.plot([xs[i] for i in front], [ys[i] for i in front], "-o", color="tab:red", zorder=3, label="Pareto front")
    for label, xv, yv in zip(labels, xs, ys):
        if math.isfinite(xv) and math.isfinite(yv):
            ax.annotate(label, (xv, yv), textcoords="offset points", xytext=(5, 4), fontsize="small")
    if log_x:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(loc="best", fontsize="small")
    fig.tight_layout()
    return _save(fig, path)
