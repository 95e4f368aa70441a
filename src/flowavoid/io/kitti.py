"""KITTI optical-flow files and layout (Geiger et al. 2012; Menze and Geiger 2015).

Flow PNG: 16-bit, 3 channels.  In the file's RGB order: ``u = (R - 2**15) / 64``,
``v = (G - 2**15) / 64``, ``valid = B > 0``.  OpenCV decodes channels as BGR, so in a cv2 array
channel 2 is u, channel 1 is v and channel 0 the validity.

Layout (KITTI 2015; KITTI 2012 names the image folder ``colored_0``)::

    <root>/image_2/000000_10.png, 000000_11.png   the two frames
    <root>/flow_occ/000000_10.png                 flow of all pixels (occluded ones too)
    <root>/flow_noc/000000_10.png                 flow of the pixels visible in both frames

``<root>`` may also be the folder that holds ``training/``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import FormatError, ShapeError
from flowavoid.io.base import DATASET_FORMATS, DatasetFormat, FlowDataset, FlowPairRef
from flowavoid.io.util import check_image_header, decode_image, list_files, read_bytes

__all__ = ["read_kitti_flow", "write_kitti_flow", "KittiFlowDataset", "KITTI_FLOW_SCALE", "KITTI_MAX_FLOW_PX"]

KITTI_FLOW_SCALE = 64.0
"""Stored units per pixel of flow."""
_OFFSET = 2**15
KITTI_MAX_FLOW_PX = (65535 - _OFFSET) / KITTI_FLOW_SCALE
"""Largest representable flow component, pixels (the smallest is ``-512``)."""


def read_kitti_flow(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI flow PNG.

    Returns
    -------
    flow:
        ``(H, W, 2)`` float32, x then y, pixels; 0 where not valid.
    valid:
        ``(H, W)`` bool.

    Raises
    ------
    FormatError
        The file is missing, undecodable, or not a 16-bit 3-channel PNG.
    """
    import cv2

    p = Path(path)
    data = read_bytes(p)
    check_image_header(p, data)
    raw = decode_image(data, cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise FormatError(f"{p}: cannot decode as a PNG ({data.size} bytes); expected a KITTI flow PNG")
    if raw.ndim != 3 or raw.shape[2] != 3 or raw.dtype != np.uint16:
        channels = 1 if raw.ndim == 2 else raw.shape[2]
        raise FormatError(f"{p}: expected a 16-bit 3-channel KITTI flow PNG, got {channels} channel(s) of {raw.dtype}")
    valid = raw[..., 0] > 0
    flow = np.empty(raw.shape[:2] + (2,), np.float32)
    flow[..., 0] = (raw[..., 2].astype(np.float32) - _OFFSET) / KITTI_FLOW_SCALE
    flow[..., 1] = (raw[..., 1].astype(np.float32) - _OFFSET) / KITTI_FLOW_SCALE
    flow[~valid] = 0.0
    return flow, valid


def write_kitti_flow(path: str | Path, flow: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write ``(H, W, 2)`` flow (pixels, x then y) as a KITTI flow PNG.

    Components are rounded to 1/64 pixel.  Where ``valid`` is False (default: every finite
    vector is valid) the pixel is stored as invalid.

    Raises
    ------
    ShapeError
        Bad shapes, or a valid vector that is not finite or outside ``[-512, 511.98]`` pixels
        (the format's range).
    """
    import cv2

    if not isinstance(flow, np.ndarray) or flow.ndim != 3 or flow.shape[2] != 2:
        raise ShapeError(f"write_kitti_flow: expected flow of shape (H, W, 2), got {getattr(flow, 'shape', type(flow))}")
    f = flow.astype(np.float64)
    if valid is None:
        ok = np.all(np.isfinite(f), axis=2)
    else:
        if not isinstance(valid, np.ndarray) or valid.shape != flow.shape[:2]:
            raise ShapeError(f"write_kitti_flow: expected valid of shape {flow.shape[:2]}, "
                             f"got {getattr(valid, 'shape', type(valid))}")
        ok = valid.astype(bool)
        if not np.all(np.isfinite(f[ok])):
            raise ShapeError("write_kitti_flow: expected finite flow wherever valid is True, got NaN or inf")
    enc = np.rint(np.where(ok[..., None], f, 0.0) * KITTI_FLOW_SCALE + _OFFSET)
    if enc.size and (enc.min() < 0 or enc.max() > 65535):
        lo, hi = np.abs(f[ok]).max(), KITTI_MAX_FLOW_PX
        raise ShapeError(f"write_kitti_flow: flow components must lie in [-512, {hi:.3f}] px; got magnitude {lo:.3f}")
    out = np.empty(flow.shape[:2] + (3,), np.uint16)
    out[..., 0] = ok
    out[..., 1] = enc[..., 1]
    out[..., 2] = enc[..., 0]
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    success, buf = cv2.imencode(".png", out)
    if not success:
        raise FormatError(f"{p}: cv2 could not encode the flow PNG")
    buf.tofile(p)


def _occluded_from_noc(path: Path) -> np.ndarray:
    # flow_noc marks only pixels visible in both frames; everything it leaves out is occluded
    # (or has no ground truth, which ``valid`` from flow_occ already excludes).
    return ~read_kitti_flow(path)[1]


class KittiFlowDataset(FlowDataset):
    """KITTI flow training pairs, named ``%06d`` after the pair number.

    Parameters
    ----------
    root:
        The ``training`` folder (holding ``image_2/`` and ``flow_occ/``) or its parent.
    flow_dir:
        ``"flow_occ"`` (all pixels with ground truth, the benchmark's "Fl-all") or
        ``"flow_noc"`` (visible pixels only).  With ``flow_occ``, when ``flow_noc/`` is also
        present, each pair's ``occluded`` is the pixels that ``flow_noc`` leaves out.

    Raises
    ------
    FormatError
        A missing image or flow folder, or a flow file without both frames.
    """

    format = "kitti"

    def __init__(self, root: str | Path, *, flow_dir: str = "flow_occ") -> None:
        if flow_dir not in ("flow_occ", "flow_noc"):
            raise ShapeError(f"flow_dir: expected 'flow_occ' or 'flow_noc', got {flow_dir!r}")
        self.flow_dir = flow_dir
        super().__init__(root)

    def _expected_layout(self) -> str:
        return f"image_2/%06d_10.png, image_2/%06d_11.png and {self.flow_dir}/%06d_10.png"

    def _scan(self) -> list[FlowPairRef]:
        base = self.root
        if not (base / self.flow_dir).is_dir() and (base / "training" / self.flow_dir).is_dir():
            base = base / "training"
        flow_root = base / self.flow_dir
        if not flow_root.is_dir():
            raise FormatError(f"{base}: no {self.flow_dir}/ folder; expected the KITTI flow training layout")
        image_root = next((base / d for d in ("image_2", "colored_0") if (base / d).is_dir()), None)
        if image_root is None:
            raise FormatError(f"{base}: no image_2/ (KITTI 2015) or colored_0/ (KITTI 2012) folder")
        noc_root = base / "flow_noc"
        refs = []
        for flow_path in list_files(flow_root, (".png",)):
            stem = flow_path.stem
            if not stem.endswith("_10"):
                continue  # KITTI's multiview extension ships other frame numbers; pairs are _10 -> _11
            number = stem[:-3]
            image1, image2 = image_root / f"{number}_10.png", image_root / f"{number}_11.png"
            for path, what in ((image1, "first frame"), (image2, "second frame")):
                if not path.is_file():
                    raise FormatError(f"{path}: missing ({what} of the pair whose flow is {flow_path})")
            noc = noc_root / flow_path.name
            use_noc = self.flow_dir == "flow_occ" and noc.is_file()
            refs.append(FlowPairRef(
                name=number, sequence=number, index=0, image1_path=image1, image2_path=image2,
                flow_path=flow_path, flow_reader=read_kitti_flow,
                occlusion_path=noc if use_noc else None,
                occlusion_reader=_occluded_from_noc if use_noc else None,
            ))
        return refs


@DATASET_FORMATS.register("kitti")
class KittiFormat(DatasetFormat):
    """KITTI 2012/2015 flow: ``image_2/`` (or ``colored_0/``) + ``flow_occ/`` or ``flow_noc/``."""

    kind = "flow"
    signature = "image_2/ + flow_occ/"
    priority = 40

    @staticmethod
    def matches(path: Path) -> bool:
        return (((path / "image_2").is_dir() or (path / "colored_0").is_dir())
                and ((path / "flow_occ").is_dir() or (path / "flow_noc").is_dir()))

    @classmethod
    def open_flow(cls, path: str | Path, **options: Any) -> FlowDataset:
        return KittiFlowDataset(path, **options)
