"""The segmenter network (torch; training only) and its ONNX export.

A small U-Net: a stride-2 stem, then three 2x downsamplings (16, 32, 64, 96 channels),
nearest-neighbour upsampling with skip connections, batch norm folded into the convolutions at
export.  At the default ``width=16`` it has about 390 000 parameters (1.6 MB as float32 ONNX)
and costs about 0.13 GMAC per frame.  Input ``(N, C, 96, 128)`` features
(:mod:`flowavoid.learn.features`), output ``(N, 1, 48, 64)`` logits of "moves independently"
(half the input size: the flow is no finer than that; callers upsample the probability).  Every layer is one OpenCV DNN and onnxruntime support (Conv, Relu, MaxPool,
Resize nearest, Concat).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from flowavoid.errors import MissingDependencyError

__all__ = ["import_torch", "build_segmenter", "export_onnx", "count_parameters"]


def import_torch() -> Any:
    """``torch``, or :class:`MissingDependencyError` naming the ``train`` extra."""
    try:
        import torch
    except ImportError as exc:
        raise MissingDependencyError(
            f"training the segmenter needs torch ({exc}); install it with: pip install \"flowavoid[train]\"") from None
    return torch


def build_segmenter(in_channels: int, *, width: int = 16) -> Any:
    """A fresh ``torch.nn.Module`` U-Net (see the module doc); output at half the input size."""
    torch = import_torch()
    nn = torch.nn

    def block(cin: int, cout: int) -> Any:
        return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                             nn.Conv2d(cout, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    c1, c2, c3, c4 = width, 2 * width, 4 * width, 6 * width

    class UNet(nn.Module):  # type: ignore[misc,name-defined]
        def __init__(self) -> None:
            super().__init__()
            self.stem = nn.Sequential(nn.Conv2d(in_channels, c1, 3, stride=2, padding=1, bias=False),
                                      nn.BatchNorm2d(c1), nn.ReLU(inplace=True))
            self.e1, self.e2, self.e3, self.e4 = block(c1, c1), block(c1, c2), block(c2, c3), block(c3, c4)
            self.pool = nn.MaxPool2d(2)
            self.up = nn.Upsample(scale_factor=2, mode="nearest")
            self.d3, self.d2, self.d1 = block(c4 + c3, c3), block(c3 + c2, c2), block(c2 + c1, c1)
            self.head = nn.Conv2d(c1, 1, 1)

        def forward(self, x: Any) -> Any:
            x1 = self.e1(self.stem(x))
            x2 = self.e2(self.pool(x1))
            x3 = self.e3(self.pool(x2))
            x4 = self.e4(self.pool(x3))
            y = self.d3(torch.cat([self.up(x4), x3], 1))
            y = self.d2(torch.cat([self.up(y), x2], 1))
            y = self.d1(torch.cat([self.up(y), x1], 1))
            return self.head(y)

    return UNet()


def count_parameters(model: Any) -> int:
    return int(sum(p.numel() for p in model.parameters()))


def export_onnx(model: Any, path: str | Path, in_channels: int, size: tuple[int, int]) -> Path:
    """Write ``model`` (eval mode) as ONNX with a fixed ``(1, C, h, w)`` input named ``features``."""
    torch = import_torch()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model.eval()
    w, h = size
    dummy = torch.zeros(1, in_channels, h, w)
    torch.onnx.export(model, (dummy,), str(path), input_names=["features"], output_names=["logits"],
                      opset_version=17, dynamo=False, do_constant_folding=True)
    return path
