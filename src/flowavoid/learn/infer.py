"""Torch-free inference of the segmenter: OpenCV's DNN module (default) or onnxruntime.

Measured on the packaged network (``benchmarks/bench_learned.py``): OpenCV DNN is the faster of
the two on this 2-core CPU, so it is the default and onnxruntime stays optional (``runtime=
"onnxruntime"`` when it is installed).  Both give the same logits to float rounding.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from flowavoid.errors import MissingDependencyError, ShapeError

__all__ = ["SegmenterModel", "packaged_model_path", "sigmoid"]


def packaged_model_path() -> Path:
    """The weights shipped in the package, ``flowavoid/models/segmenter.onnx``."""
    return Path(str(resources.files("flowavoid.models").joinpath("segmenter.onnx")))


def sigmoid(x: np.ndarray) -> np.ndarray:
    return (1.0 / (1.0 + np.exp(-np.clip(x, -30.0, 30.0)))).astype(np.float32)


class SegmenterModel:
    """One loaded network: ``logits(features)`` for ``(C, h, w)`` or ``(N, C, h, w)`` float32 input."""

    def __init__(self, path: str | Path | None = None, *, runtime: Literal["opencv", "onnxruntime"] = "opencv",
                 threads: int = 1) -> None:
        self.path = Path(path) if path is not None else packaged_model_path()
        if not self.path.is_file():
            raise FileNotFoundError(f"segmenter weights not found at {self.path}; train them with "
                                    f"benchmarks/train_segmenter.py or pass model_path")
        self.runtime = runtime
        if runtime == "opencv":
            import cv2

            self._net = cv2.dnn.readNetFromONNX(str(self.path))
            self._session = None
        elif runtime == "onnxruntime":
            try:
                import onnxruntime as ort
            except ImportError:
                raise MissingDependencyError("onnxruntime", "onnxruntime",
                                             "the segmenter's runtime 'onnxruntime' (the default 'opencv' needs "
                                             "nothing more)") from None
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = threads
            self._session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
            self._net = None
        else:
            raise ShapeError(f"SegmenterModel.runtime: expected 'opencv' or 'onnxruntime', got {runtime!r}")

    def logits(self, features: np.ndarray) -> np.ndarray:
        """``(N, 1, h/2, w/2)`` float32 logits (``(1, h/2, w/2)`` squeezed to ``(h/2, w/2)`` for one sample)."""
        x = np.asarray(features, np.float32)
        single = x.ndim == 3
        if single:
            x = x[None]
        if x.ndim != 4:
            raise ShapeError(f"SegmenterModel.logits: expected (C, h, w) or (N, C, h, w), got {x.shape}")
        if self._net is not None:
            outs = []
            for sample in x:  # the exported graph has a fixed batch of one
                self._net.setInput(np.ascontiguousarray(sample[None]))
                outs.append(np.array(self._net.forward(), np.float32))
            out = np.concatenate(outs)
        else:
            assert self._session is not None
            out = np.concatenate([self._session.run(None, {"features": np.ascontiguousarray(s[None])})[0]
                                  for s in x]).astype(np.float32)
        return out[0, 0] if single else out

    def probability(self, features: np.ndarray) -> np.ndarray:
        return sigmoid(self.logits(features))
