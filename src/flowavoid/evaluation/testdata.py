"""Tiny data sets with exact ground truth, written to disk, for tests of the evaluation commands.

They use the package's plain folder layout (:mod:`flowavoid.io.folder`), so everything that reads
real benchmark data can be exercised offline with a known answer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flowavoid.testing import shift_image, textured_image, translate_flow

__all__ = ["write_shift_flow_dataset"]


def write_shift_flow_dataset(root: str | Path, *, shift_px: tuple[float, float] = (3.0, 4.0),
                             size: tuple[int, int] = (128, 96), n_frames: int = 3, sequence: str = "shift",
                             invalid_border_px: int = 6, seed: int = 0) -> Path:
    """Write a folder-layout flow data set of one textured image translating by ``shift_px`` per frame.

    ``<root>/<sequence>/frames/00000.png ...`` and ``flow/00000.flo ...`` (one per frame but the
    last).  The true flow is the constant ``shift_px`` everywhere; pixels within
    ``invalid_border_px`` of the border (where the shifted image repeats reflected content) are
    stored as unknown, and their vectors are written as garbage first so that a reader that
    ignored validity would be caught.

    Parameters
    ----------
    root:
        Folder to write (created as needed).
    shift_px:
        ``(dx, dy)`` pixels per frame.
    size:
        ``(width, height)``.
    n_frames:
        Frames (``n_frames - 1`` flow pairs); at least 2.
    sequence:
        The sequence folder's name.
    invalid_border_px:
        Width of the invalid band along the border.
    seed:
        Texture seed.

    Returns
    -------
    The ``root`` path.
    """
    from flowavoid.io.folder import write_folder_frame

    if n_frames < 2:
        raise ValueError(f"n_frames: expected at least 2, got {n_frames}")
    w, h = size
    dx, dy = shift_px
    base = textured_image(h, w, seed=seed)
    valid = np.zeros((h, w), bool)
    b = invalid_border_px
    valid[b:h - b, b:w - b] = True
    flow = translate_flow(h, w, dx, dy)
    flow[~valid] = (1000.0, -1000.0)  # never read: stored as unknown
    seq_dir = Path(root) / sequence
    for i in range(n_frames):
        image = shift_image(base, dx * i, dy * i)
        last = i == n_frames - 1
        write_folder_frame(seq_dir, f"{i:05d}", image, flow=None if last else flow, valid=None if last else valid)
    return Path(root)
