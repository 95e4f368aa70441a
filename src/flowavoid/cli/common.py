"""What every command line front end shares: config overrides, pipelines, limits, signals.

``cli/app.py``, ``cli/fly_cli.py``, ``sim/cli.py`` and ``evaluation/cli.py`` import from here;
this module imports none of them (no cycle).  Limits on free-form input keep a bad argument a
one-line error instead of a hang or a blow-up of memory or time.
"""

from __future__ import annotations

import math
import signal
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from flowavoid.errors import ConfigError

__all__ = ["build_overrides", "make_pipeline", "parse_sets", "parse_toml_value", "check_finite",
           "terminate_as_exit", "MAX_SET_VALUE_CHARS", "MAX_SET_ITEMS", "MAX_DURATION_S"]

#: Longest ``--set`` value: a config value is a name or a number, not a document.
MAX_SET_VALUE_CHARS = 4096
#: Most ``--set`` options in one command.
MAX_SET_ITEMS = 256
#: Longest duration any command accepts (one day): ``--seconds inf`` would never end.
MAX_DURATION_S = 86_400.0


def parse_toml_value(raw: str, *, option: str = "--set") -> Any:
    """``raw`` as a TOML literal (``1``, ``2.5``, ``true``, ``"x"``, ``[1, 2]``), else the bare string.

    >>> parse_toml_value("1.5"), parse_toml_value("dis_fast"), parse_toml_value("[1, 2]")
    (1.5, 'dis_fast', [1, 2])
    """
    if len(raw) > MAX_SET_VALUE_CHARS:
        raise ConfigError(f"{option}: value of {len(raw)} characters; expected at most {MAX_SET_VALUE_CHARS}")
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw
    except RecursionError:
        raise ConfigError(f"{option}: value nested too deeply; expected a plain TOML value") from None


def parse_sets(sets: list[str] | None, *, option: str = "--set") -> dict[str, Any]:
    """``--set flow.params.finest_scale=1`` -> nested dict; values are TOML literals (or bare strings).

    A key given twice, or a key that is both a value and a table (``--set flow=x --set
    flow.name=y``), raises :class:`~flowavoid.errors.ConfigError`.

    >>> parse_sets(["flow.name=dis", "flow.params.finest_scale=1"])
    {'flow': {'name': 'dis', 'params': {'finest_scale': 1}}}
    """
    items = list(sets or [])
    if len(items) > MAX_SET_ITEMS:
        raise ConfigError(f"{option}: {len(items)} options; expected at most {MAX_SET_ITEMS}")
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"{option} {item[:60]!r}: expected KEY=VALUE, e.g. flow.params.finest_scale=1")
        key, raw = item.split("=", 1)
        parts = [p.strip() for p in key.strip().split(".")]
        if len(key) > 200 or not all(parts) or not all(p.replace("_", "").replace("-", "").isalnum() for p in parts):
            raise ConfigError(f"{option} {key[:60]!r}: expected a dotted key of names, e.g. flow.params.finest_scale")
        value = parse_toml_value(raw, option=f"{option} {key}")
        node = out
        for depth, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"{option} {key}: conflicts with {option} {'.'.join(parts[:depth + 1])}=... "
                                  "(a value cannot also hold keys)", key=key)
            node = child
        if parts[-1] in node:
            raise ConfigError(f"{option} {key}: given twice (or conflicts with a longer key); give each key once",
                              key=key)
        node[parts[-1]] = value
    return out


def build_overrides(*, flow: str | None = None, detector: str | None = None, egomotion: str | None = None,
                    tracker: str | None = None, planner: str | None = None, max_width: int | None = None,
                    sets: list[str] | None = None) -> dict[str, Any]:
    """Map CLI options onto config fields (one option, one field); ``--set`` applies last."""
    from flowavoid.config import merge_config

    o: dict[str, Any] = {}
    for section, name in (("flow", flow), ("detection", detector), ("egomotion", egomotion),
                          ("tracking", tracker), ("planner", planner)):
        if name:
            o[section] = {"name": name}
    if max_width is not None:
        o["preprocess"] = {"max_width": max_width if max_width > 0 else None}
    return merge_config(o, parse_sets(sets))


def make_pipeline(config: Path | None, pipeline: str | None, overrides: dict[str, Any]) -> Any:
    """The :class:`~flowavoid.pipeline.Pipeline` for a config file, a preset and CLI overrides."""
    from flowavoid.config import load_config
    from flowavoid.pipeline import Pipeline

    return Pipeline(load_config(config, preset=pipeline, overrides=overrides))


def check_finite(value: float | None, option: str, *, low: float = 0.0, high: float = MAX_DURATION_S,
                 unit: str = "s") -> float | None:
    """``value`` when finite and in ``(low, high]``; :class:`ConfigError` naming ``option`` otherwise.

    >>> check_finite(12.0, "--seconds")
    12.0
    """
    if value is None:
        return None
    if not math.isfinite(value) or not low < value <= high:
        raise ConfigError(f"{option}: expected a finite value above {low:g} and at most {high:g} {unit}, "
                          f"got {value}", key=option.lstrip("-"))
    return float(value)


@contextmanager
def terminate_as_exit() -> Iterator[None]:
    """Turn SIGTERM into ``SystemExit(143)`` while the block runs, so ``finally`` blocks and
    summaries run as they do on Ctrl-C; outside the main thread it does nothing."""
    try:
        previous = signal.signal(signal.SIGTERM, _raise_exit)
    except ValueError:  # not the main thread: signals cannot be handled here
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _raise_exit(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)
