"""Pipeline configuration: one TOML file whose sections mirror the pipeline's stages.

Example (``flowavoid run clip.mp4 --config my.toml``)::

    base = "default"          # start from a built-in preset ("default" or "baseline")

    [preprocess]
    max_width = 320           # process at most 320 px wide (frames are resized)

    [flow]
    name = "dis_fast"         # any registered flow backend (flowavoid backends)
    [flow.params]
    finest_scale = 1

    [detection]
    name = "residual"

    [planner]
    name = "threat"

Pluggable stages (``flow``, ``egomotion``, ``detection``, ``tracking``, ``planner``) are a
``name`` plus ``params`` validated against that component's own settings model.  Unknown keys
and bad values raise :class:`~flowavoid.errors.ConfigError` naming the dotted key.
"""

from __future__ import annotations

import copy
import stat
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from flowavoid.errors import ConfigError, UnknownNameError
from flowavoid.registry import Registry, format_validation_error

__all__ = [
    "StageConfig", "PreprocessConfig", "CameraConfig", "ThreatConfig", "LoomingConfig", "SupervisorConfig",
    "PipelineConfig", "load_config", "preset_names", "merge_config",
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class StageConfig(_Strict):
    """A pluggable stage: the registered component's name and its settings."""

    name: str
    params: dict[str, Any] = Field(default_factory=dict)


class PreprocessConfig(_Strict):
    """What happens to each frame before flow."""

    max_width: int | None = Field(None, ge=32, le=8192, description="resize frames wider than this (keeps aspect); None = native")
    normalize: Literal["none", "mean", "clahe"] = Field(
        "none", description="brightness normalisation before flow: none, mean (match the previous frame's mean and spread), clahe")


class CameraConfig(_Strict):
    """Camera optics (the intrinsics are derived for the processing resolution)."""

    hfov_deg: float = Field(82.6, gt=1.0, lt=179.0, description="horizontal field of view (Tello: 82.6)")


class ThreatConfig(_Strict):
    """How tracks and looming regions become threats."""

    corridor_half_width_deg: float = Field(18.0, gt=0, le=90, description="half-angle of the flight corridor, horizontal")
    corridor_half_height_deg: float = Field(15.0, gt=0, le=90, description="half-angle of the flight corridor, vertical")
    min_confidence: float = Field(0.0, ge=0, le=1, description="drop threats below this confidence")
    max_ttc_s: float = Field(10.0, gt=0, description="ignore threats whose time to contact exceeds this")
    confirmed_only: bool = Field(True, description="only confirmed tracks are threats (the tracker's min_hits)")
    min_hits: int = Field(0, ge=0, le=100, description="a track is a threat (and covers the corridor) only once matched this many times (0: the tracker's confirmation alone; 3 in the default preset) ... Under the tello profile (straight course, tuning seeds 0-1) 80 % of the false track threats had been matched under 4 times, against 42 % of the real ones")
    min_hits_unless_ttc_s: float = Field(2.0, ge=0, le=60, description="... unless its time to contact is under this (a fast object on a collision course is not kept waiting)")
    close_size_deg: float = Field(25.0, gt=0, le=180, description="an obstacle in the corridor at least this wide with unknown time to contact is close, never clear")


class LoomingConfig(_Strict):
    """Frame-wide looming from the flow's expansion (see flowavoid.egomotion.looming)."""

    enabled: bool = Field(True, description="time the flow's expansion every frame; a short, confident time to contact becomes a looming detection")
    params: dict[str, Any] = Field(default_factory=dict)


class NearnessConfig(_Strict):
    """Nearness from motion parallax, beside the path too (see flowavoid.egomotion.nearness)."""

    enabled: bool = Field(False, description="measure per column how soon the drone reaches what it passes (distance / own speed, from the derotated flow's parallax); the threat planner's near-field memory takes the near ones")
    params: dict[str, Any] = Field(default_factory=dict)


class SupervisorConfig(_Strict):
    """The safety supervisor between planner and vehicle (see flowavoid.avoidance.supervisor)."""

    params: dict[str, Any] = Field(default_factory=dict)


class PipelineConfig(_Strict):
    """The whole pipeline, stage by stage."""

    name: str = Field("custom", description="a label for outputs and benchmarks")
    preprocess: PreprocessConfig = Field(default_factory=PreprocessConfig)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    flow: StageConfig
    egomotion: StageConfig = Field(default_factory=lambda: StageConfig(name="none"))
    detection: StageConfig
    tracking: StageConfig = Field(default_factory=lambda: StageConfig(name="none"))
    threat: ThreatConfig = Field(default_factory=ThreatConfig)
    looming: LoomingConfig = Field(default_factory=LoomingConfig)
    nearness: NearnessConfig = Field(default_factory=NearnessConfig)
    planner: StageConfig
    supervisor: SupervisorConfig = Field(default_factory=SupervisorConfig)

    def stage_registries(self) -> dict[str, Registry[Any]]:
        from flowavoid.avoidance.base import PLANNERS
        from flowavoid.detection.base import DETECTORS
        from flowavoid.egomotion.base import EGOMOTION
        from flowavoid.flow.base import FLOW_BACKENDS
        from flowavoid.tracking.base import TRACKERS

        return {"flow": FLOW_BACKENDS, "egomotion": EGOMOTION, "detection": DETECTORS,
                "tracking": TRACKERS, "planner": PLANNERS}

    def check(self) -> PipelineConfig:
        """Resolve every stage's name and validate its params; raise ConfigError naming the key."""
        for stage, registry in self.stage_registries().items():
            cfg: StageConfig = getattr(self, stage)
            try:
                cls = registry.get(cfg.name)
            except UnknownNameError as exc:
                raise ConfigError(f"{stage}.name: {exc}", key=f"{stage}.name") from None
            try:
                cls.Settings.model_validate(cfg.params)  # type: ignore[attr-defined]
            except ValidationError as exc:
                raise format_validation_error(f"{stage}.params", exc) from None
        from flowavoid.avoidance.supervisor import SafetySupervisor

        try:
            SafetySupervisor.Settings.model_validate(self.supervisor.params)
        except ValidationError as exc:
            raise format_validation_error("supervisor.params", exc) from None
        from flowavoid.egomotion.looming import LoomingEstimator

        try:
            LoomingEstimator.Settings.model_validate(self.looming.params)
        except ValidationError as exc:
            raise format_validation_error("looming.params", exc) from None
        from flowavoid.egomotion.nearness import NearnessSettings

        try:
            NearnessSettings.model_validate(self.nearness.params)
        except ValidationError as exc:
            raise format_validation_error("nearness.params", exc) from None
        return self


def preset_names() -> list[str]:
    from flowavoid.presets import PRESETS

    return sorted(PRESETS)


def merge_config(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``override`` into a copy of ``base``.

    When an override changes a stage's ``name``, the old component's params are dropped (they
    belong to the other component); only the override's own params apply.
    """
    out = copy.deepcopy(dict(base))
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            old = out[key]
            if "name" in value and value["name"] != old.get("name"):
                old = {k: v for k, v in old.items() if k != "params"}
            out[key] = merge_config(old, value)
        else:
            out[key] = copy.deepcopy(value)
    return out


#: Largest config file read: a pipeline config is a few hundred bytes.
MAX_CONFIG_BYTES = 1_000_000


def _read_toml(path: str | Path) -> dict[str, Any]:
    """The TOML document at ``path``; one :class:`ConfigError` line for anything else.

    Only regular files are opened (a FIFO or a device would block the read for good), at most
    :data:`MAX_CONFIG_BYTES`; the text must be UTF-8 and nest at most a few levels.
    """
    p = Path(path).expanduser()
    try:
        st = p.stat()
    except FileNotFoundError:
        raise ConfigError(f"{p}: config file not found") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read config file ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        what = "a folder" if stat.S_ISDIR(st.st_mode) else "a special file (FIFO, device or socket)"
        raise ConfigError(f"{p}: is {what}; expected a TOML config file")
    if st.st_size > MAX_CONFIG_BYTES:
        raise ConfigError(f"{p}: config file of {st.st_size} bytes; expected at most {MAX_CONFIG_BYTES}")
    try:
        with p.open("rb") as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
        text = data.decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read config file ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start}); expected a TOML config file") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ConfigError(f"{p}: nested too deeply; expected a pipeline config") from None
    if _depth(doc) > MAX_CONFIG_DEPTH:
        raise ConfigError(f"{p}: nested {_depth(doc)} levels deep; a pipeline config needs at most {MAX_CONFIG_DEPTH}")
    return doc


#: Deepest nesting of tables and arrays accepted in a config (``flow.params.x = [..]`` is 4).
MAX_CONFIG_DEPTH = 8


def _depth(value: Any, limit: int = 64) -> int:
    if limit <= 0 or not isinstance(value, (dict, list)):
        return 0
    children = value.values() if isinstance(value, dict) else value
    return 1 + max((_depth(c, limit - 1) for c in children), default=0)


def load_config(path: str | Path | None = None, *, preset: str | None = None,
                overrides: Mapping[str, Any] | None = None) -> PipelineConfig:
    """Build a validated :class:`PipelineConfig`.

    Order: the preset (``preset``, else the file's ``base`` key, else ``"default"``), then the
    TOML file at ``path``, then ``overrides`` (CLI options, as nested dicts).
    """
    from flowavoid.presets import PRESETS

    file_data: dict[str, Any] = _read_toml(path) if path is not None else {}
    base_name = preset or file_data.pop("base", None) or "default"
    file_data.pop("base", None)
    if base_name not in PRESETS:
        raise ConfigError(f"base: unknown preset {base_name!r}; expected one of: {', '.join(sorted(PRESETS))}", key="base")
    data = merge_config(PRESETS[base_name], file_data)
    if overrides:
        data = merge_config(data, overrides)
    try:
        config = PipelineConfig.model_validate(data)
    except ValidationError as exc:
        raise format_validation_error("", exc) from None
    return config.check()
