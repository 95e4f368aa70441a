"""Where the evaluation data (benchmark samples with ground truth) lives.

The data is never part of the repository.  It is found, in order:

1. in the folder named by the environment variable ``FLOWAVOID_DATA`` (when set, it is the
   only place looked at, so a test run can point elsewhere deliberately);
2. in a ``shared/data`` folder beside one of this source file's parent folders: for a checkout
   at ``<dir>/flowavoid`` that is ``<dir>/shared/data``, i.e. ``<repo root>/../shared/data``.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["DATA_ENV_VAR", "data_root", "require_data"]

DATA_ENV_VAR = "FLOWAVOID_DATA"


def data_root() -> Path | None:
    """The evaluation data folder, or None when it cannot be found.

    ``FLOWAVOID_DATA`` wins when set (None if it names no folder); otherwise the nearest
    ``<parent>/shared/data`` folder walking up from this file.
    """
    env = os.environ.get(DATA_ENV_VAR)
    if env:
        p = Path(env).expanduser()
        return p if p.is_dir() else None
    for parent in Path(__file__).resolve().parents:
        candidate = parent / "shared" / "data"
        if candidate.is_dir():
            return candidate
    return None


def require_data(subpath: str | Path = "") -> Path:
    """``data_root() / subpath`` for a test, or ``pytest.skip`` saying why it is absent.

    Parameters
    ----------
    subpath:
        A file or folder inside the data root, e.g. ``"middlebury/RubberWhale"``.
    """
    import pytest

    root = data_root()
    if root is None:
        env = os.environ.get(DATA_ENV_VAR)
        where = (f"{DATA_ENV_VAR}={env!r} is not a folder" if env
                 else f"{DATA_ENV_VAR} is unset and no shared/data folder was found above {Path(__file__).resolve().parent}")
        pytest.skip(f"evaluation data not available: {where}")
    path = root / subpath
    if not path.exists():
        pytest.skip(f"evaluation data {subpath!s} not available: {path} does not exist")
    return path
