"""Middlebury ``.flo`` optical-flow files.

Layout: float32 tag 202021.25 ("PIEH" in ASCII), int32 width, int32 height, then ``W*H*2``
float32 values, interleaved u, v, row-major.  Values with magnitude over 1e9 mean "unknown".
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flowavoid.errors import FormatError, ShapeError
from flowavoid.io.util import read_bytes

__all__ = ["read_flo", "write_flo", "FLO_TAG", "UNKNOWN_FLOW_THRESHOLD"]

FLO_TAG = 202021.25
UNKNOWN_FLOW_THRESHOLD = 1e9
_MAX_SIDE = 1 << 16


def read_flo(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``.flo`` file.

    Returns
    -------
    flow:
        ``(H, W, 2)`` float32, x then y; unknown vectors set to 0.
    valid:
        ``(H, W)`` bool, False where the file marks the flow unknown (or non-finite).
    """
    p = Path(path)
    data = read_bytes(p).tobytes()  # regular files only, bounded size
    if len(data) < 12:
        raise FormatError(f"{p}: too short for a .flo header ({len(data)} bytes)")
    tag = np.frombuffer(data, "<f4", 1, 0)[0]
    if tag != np.float32(FLO_TAG):
        raise FormatError(f"{p}: bad magic number {tag!r}; expected {FLO_TAG} ('PIEH') for a Middlebury .flo file")
    width, height = (int(v) for v in np.frombuffer(data, "<i4", 2, 4))
    if not (0 < width < _MAX_SIDE and 0 < height < _MAX_SIDE):
        raise FormatError(f"{p}: implausible size {width}x{height} in the header")
    expected = 12 + width * height * 8
    if len(data) < expected:
        raise FormatError(f"{p}: truncated: header says {width}x{height} ({expected} bytes) but the file has {len(data)} bytes")
    if len(data) > expected:
        raise FormatError(f"{p}: {len(data) - expected} unexpected trailing bytes after {width}x{height} flow")
    flow = np.frombuffer(data, "<f4", width * height * 2, 12).reshape(height, width, 2).astype(np.float32)
    valid = np.all(np.isfinite(flow), axis=2) & np.all(np.abs(flow) < UNKNOWN_FLOW_THRESHOLD, axis=2)
    flow = np.where(valid[..., None], flow, 0.0).astype(np.float32)
    return flow, valid


def write_flo(path: str | Path, flow: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write ``(H, W, 2)`` flow as ``.flo``; where ``valid`` is False, write the unknown marker."""
    if not isinstance(flow, np.ndarray) or flow.ndim != 3 or flow.shape[2] != 2:
        raise ShapeError(f"write_flo: expected flow of shape (H, W, 2), got {getattr(flow, 'shape', type(flow))}")
    out = flow.astype("<f4", copy=True)
    if valid is not None:
        if valid.shape != flow.shape[:2]:
            raise ShapeError(f"write_flo: valid mask is {valid.shape}, flow is {flow.shape[:2]}")
        out[~valid.astype(bool)] = 1e10
    h, w = flow.shape[:2]
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "wb") as fh:
        fh.write(np.array([FLO_TAG], "<f4").tobytes())
        fh.write(np.array([w, h], "<i4").tobytes())
        fh.write(out.tobytes())
