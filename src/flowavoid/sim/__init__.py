"""The simulator: textured PyBullet scenes with exact ground truth and a kinematic drone.

Layout::

    textures      procedural textures (grass, bark, brick, noise, sky, ...)
    geometry      rigid poses, primitive shapes, signed distances, ray casts (pure numpy)
    trajectories  scripted, seeded motion of independently moving objects
    scenarios     the named scenario registry (``SCENARIOS``: forest, crossing, park, ...)
    camera        pinhole camera <-> PyBullet view/projection matrices, depth linearisation
    scene         builds a scenario in a headless PyBullet client and renders it (TinyRenderer)
    truth         exact optical flow, occlusions, masks, boxes, time to contact
    drone         first-order kinematics with limits
    env           ``SimEnv``, the environment (``Vehicle`` interface, registered as "sim")
    pilots        scripted flights (straight, privileged "oracle") for datasets and demos
    source        the ``"sim"`` frame source (``open_source("sim:park")``)
    export        dataset export in the layouts the evaluation commands read
    sensors       sensor and link models (ideal, tello): what the flight loop gets
    navigation    goal bearing from the reported position or dead reckoning
    difficulty    difficulty measures of a generated world (free gaps, density, speeds)
    closed_loop   one closed-loop episode and its result
    executors     many episodes: serially, in worker processes or as Ray tasks, with retries
    batch         batches: every planner on the same worlds
    protocol      the declared benchmark protocol (``flowavoid sim bench``) and its tables
    cli           the ``flowavoid sim`` sub-commands

Importing this package imports nothing heavy: PyBullet is imported only when a scene is built.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["SCENARIOS", "SimEnv", "Scene", "FrameTruth", "FlowTruth", "ObjectTruth", "export_dataset",
           "run_episode", "run_batch", "EpisodeResult"]

_LAZY = {
    "SCENARIOS": "flowavoid.sim.scenarios",
    "SimEnv": "flowavoid.sim.env",
    "Scene": "flowavoid.sim.scene",
    "FrameTruth": "flowavoid.sim.truth",
    "FlowTruth": "flowavoid.sim.truth",
    "ObjectTruth": "flowavoid.sim.truth",
    "export_dataset": "flowavoid.sim.export",
    "run_episode": "flowavoid.sim.closed_loop",
    "run_batch": "flowavoid.sim.batch",
    "EpisodeResult": "flowavoid.sim.closed_loop",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'flowavoid.sim' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
