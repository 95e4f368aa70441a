"""Learned perception: a class-agnostic motion segmenter trained on simulator data.

Layout::

    features   the network's input, computed from a frame pair exactly as the pipeline sees it
               (DIS flow, the ego-motion residual, photometric residuals): used for training
               data *and* at inference, so the two cannot drift apart
    datagen    domain-randomised clips from the simulator (training seeds only) -> features +
               the exact masks of independently moving objects
    model      the small encoder-decoder (torch, training only), ONNX export
    train      the seeded training loop, loss curve and model card
    infer      torch-free inference (OpenCV DNN or onnxruntime) on the packaged weights

Importing this package imports nothing heavy; torch is needed only for ``model`` and ``train``
(``pip install "flowavoid[train]"``).
"""

from __future__ import annotations

__all__: list[str] = []
