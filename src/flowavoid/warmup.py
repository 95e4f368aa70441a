"""Pay the one-time costs (lazy imports, first allocations) before a flight's first frame.

Heavy modules are imported where they are used, so that ``import flowavoid`` stays quick; the
first frame of a flight would then pay for them (0.3-0.6 s for ``scipy.optimize`` in the
tracker), and the supervisor would hover at step 1.  :func:`warm_up` imports them up front and,
given a pipeline, runs it once on two synthetic frames, then resets it.
"""

from __future__ import annotations

import importlib
import logging
import time
from typing import Any

log = logging.getLogger(__name__)

__all__ = ["warm_up", "WARM_MODULES"]

#: Modules the pipeline imports lazily on its first frames.
WARM_MODULES = ("cv2", "scipy.optimize", "scipy.sparse.csgraph", "scipy.spatial", "scipy.ndimage")


def warm_up(pipeline: Any = None, *, size: tuple[int, int] = (160, 120)) -> float:
    """Import the lazily imported modules and, with ``pipeline``, run it on two frames and reset it.

    Returns the seconds it took.  A module that is not installed is skipped (the stage that
    needs it reports that itself when it is used).
    """
    started = time.perf_counter()
    for name in WARM_MODULES:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            log.debug("warm_up: %s not available (%s)", name, exc)
    if pipeline is not None and callable(getattr(pipeline, "process", None)):
        from flowavoid.testing import shift_image, textured_image
        from flowavoid.types import Frame

        w, h = size
        base = textured_image(h, w, seed=0)
        for i in range(3):
            pipeline.process(Frame(shift_image(base, 2.0 * i, 0.0), timestamp_s=i / 30.0, index=i))
        pipeline.reset()
    elapsed = time.perf_counter() - started
    log.debug("warm_up: %.3f s", elapsed)
    return elapsed
