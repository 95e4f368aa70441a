"""Built-in pipeline presets.

``baseline`` is the original study's pipeline with the study's parameters: Farneback flow
(0.5, 3, 15, 3, 5, 1.2, 0), no ego-motion compensation, HSV -> gray -> Gaussian blur 7x7 ->
Otsu -> dilation (10x10, 4 iterations) -> connected components -> area filter, no tracking,
and left/right flow-balance steering in a region of interest.  It is kept unchanged so that
every improvement can be shown side by side with it.

``default`` is the best pipeline we have measured (see BENCHMARKS.md for the numbers that chose
it).  The values of its tunable settings (those declared with
:func:`flowavoid.settings.tunable`) come from ``presets/tuned.toml``, which
``benchmarks/tune.py`` writes after a search on simulator tuning seeds and a check on
validation seeds; without that file the settings classes' own defaults apply.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from flowavoid.errors import ConfigError

__all__ = ["PRESETS", "BASELINE", "DEFAULT", "HOVER", "TUNED_PATH", "read_tuned"]

#: The tuned values of the default preset (``[section.params]`` tables), written by benchmarks/tune.py.
TUNED_PATH = Path(__file__).with_name("presets") / "tuned.toml"


def read_tuned(path: str | Path = TUNED_PATH, *, required: bool = False) -> dict[str, dict[str, Any]]:
    """``{section: {field: value}}`` from a tuned-values file; empty when there is none, unless ``required``."""
    p = Path(path)
    if not p.is_file():
        if required:
            raise ConfigError(f"{p}: the default preset's tuned values are missing (a broken install: "
                              "reinstall flowavoid, or regenerate them with python benchmarks/tune.py)")
        return {}
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc}); regenerate it with python benchmarks/tune.py") from None
    out = {}
    for section, table in data.items():
        params = table.get("params") if isinstance(table, dict) else None
        if not isinstance(params, dict) or set(table) != {"params"}:
            raise ConfigError(f"{p}: [{section}]: expected only a [{section}.params] table", key=section)
        out[section] = dict(params)
    return out


def _with_tuned(preset: dict[str, Any], tuned: dict[str, dict[str, Any]]) -> dict[str, Any]:
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in preset.items()}
    for section, params in tuned.items():
        if section not in out:
            raise ConfigError(f"{TUNED_PATH}: [{section}.params]: the default preset has no {section!r} stage",
                              key=section)
        out[section]["params"] = {**out[section].get("params", {}), **params}
    return out

BASELINE: dict[str, Any] = {
    "name": "baseline",
    "preprocess": {"max_width": None, "normalize": "none"},
    "flow": {"name": "farneback"},
    "egomotion": {"name": "none"},
    "detection": {"name": "baseline"},
    "tracking": {"name": "none"},
    "looming": {"enabled": False},  # the study had no looming cue
    "planner": {"name": "baseline"},
}

DEFAULT: dict[str, Any] = {
    "name": "default",
    "preprocess": {"max_width": 320, "normalize": "none"},
    # DIS "fast" at finest scale 1, patch stride 6, without variational refinement: the best
    # J and F per millisecond measured on the DAVIS and CDnet samples (BENCHMARKS.md, trade-off).
    "flow": {"name": "dis_fast", "params": {"finest_scale": 1, "patch_stride": 6, "variational_refinement_iterations": 0}},
    "egomotion": {"name": "auto"},
    # Looming is timed only where the image has texture to measure flow on (flat sky and smooth
    # gradients, where an exposure change passes for expansion, never loom).
    "detection": {"name": "residual", "params": {"looming_min_texture": 1.0}},
    # Held through a stop only after 8 matches (about 0.5 s at 15 fps): under a compressed,
    # noisy stream, flickers confirmed by two frames were held 2 s each and filled the corridor
    # (issue 12; BENCHMARKS.md, closed loop).
    "tracking": {"name": "kalman", "params": {"hold_min_hits": 8}},
    # Near field: the frame-wide looming's undeclared readings within 0.6 m go into the memory,
    # which holds while the drone hovers.  With the texture gate, chosen on simulator tuning
    # seeds 6-9 (levels 1-3, 72 episodes per sensor profile): tello 0 -> 5 goals and 5 -> 2
    # collisions, ideal 34 -> 49 goals and 5 -> 0 collisions (issue 12; BENCHMARKS.md).
    # One box in the corridor with an unknown time to contact (under the tello profile often a
    # compression artefact) no longer turns the drone by itself: its urgency 0.08 is under the
    # clear cost 0.1 (at 0.15 it was over).  Chosen on tuning seeds 6-11 (levels 1-3, 108
    # episodes per profile): tello 6 -> 13 goals and 7 -> 4 collisions, ideal 71 -> 78 goals and
    # 0 -> 2 collisions (issue 12, sixth round; BENCHMARKS.md).
    # Nearness from motion parallax: what the drone passes close by (a trunk at the edge of the
    # view, which does not loom) goes into the memory too, without the bins of moving objects.
    # Chosen on tuning seeds 6-11 (levels 1-3, 108 episodes per profile) by the rule declared
    # before the run (collisions in all under 7, goals on each profile at most 2 fewer): tello
    # 14 -> 13 goals and 5 -> 4 collisions, ideal 78 -> 76 goals and 2 -> 2 collisions (issue 12,
    # eighth round; with the moving objects' bins kept it failed: ideal 74 goals).
    "nearness": {"enabled": True},
    # The memory's segments checked against the parallax in their direction (a phantom ahead of a
    # hovering or sidestepping drone is seen through and forgotten), and tracks matched only twice
    # kept out of the threats unless on a collision course within 2 s (under a compressed stream
    # 62 % of the false track threats had two matches, against 26 % of the real ones). Chosen on
    # tuning seeds 6-11 (levels 1-3, 108 episodes per profile) by the rule declared before the run
    # (collisions in all <= 6, tello goals >= 16, ideal goals >= 74): tello 13 -> 37 goals and
    # 4 -> 4 collisions, ideal 76 -> 84 goals and 2 -> 1 collisions (issue 12, ninth
    # round; benchmarks/configs/parallax_check_young3.toml, the fourth candidate on these seeds).
    "threat": {"min_hits": 3},
    "planner": {"name": "threat", "params": {"memory_looming_confidence": 0.2, "memory_looming_max_m": 0.6,
                                             "unknown_ttc_urgency": 0.08, "nearness_skip_moving": True,
                                             "near_field": {"still_mps": 0.05, "parallax_check": True}}},
}

DEFAULT = _with_tuned(DEFAULT, read_tuned(required=True))

#: A hovering drone (a static camera): the SuBSENSE-style background model (``subsense``,
#: images only, so no flow is computed) and the default tracker and planner.  Chosen on
#: hovering simulator scenes (tuning seeds); CDnet highway is its validation clip (BENCHMARKS.md).
#: The model needs the camera to hold still: ``flowavoid run --pipeline hover`` once hovering.
HOVER: dict[str, Any] = {
    "name": "hover",
    "preprocess": dict(DEFAULT["preprocess"]),
    "flow": dict(DEFAULT["flow"]),  # not computed: the detector looks at the images alone
    "egomotion": {"name": "none"},
    "detection": {"name": "subsense"},
    "tracking": dict(DEFAULT["tracking"]),
    "looming": {"enabled": False},  # no flow, no focus of expansion
    "planner": dict(DEFAULT["planner"]),
}

PRESETS: dict[str, dict[str, Any]] = {"baseline": BASELINE, "default": DEFAULT, "hover": HOVER}
