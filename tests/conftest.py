"""Shared fixtures. Tests that need ../shared/data skip with a reason when it is absent."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(autouse=True)
def _one_thread_opencv():
    """Keep OpenCV single-threaded in tests so results do not depend on the core count."""
    import cv2

    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    yield
    cv2.setNumThreads(n)


@pytest.fixture
def data_root():
    from pathlib import Path

    env = os.environ.get("FLOWAVOID_DATA")
    candidates = [Path(env)] if env else []
    here = Path(__file__).resolve()
    candidates += [p / "shared" / "data" for p in here.parents]
    for c in candidates:
        if (c / "README.md").exists():
            return c
    pytest.skip("benchmark data not found: set FLOWAVOID_DATA or place it at ../shared/data")
