"""Trained weights shipped with the package (``segmenter.onnx``: see ``segmenter.card.json``)."""
