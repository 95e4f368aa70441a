"""flowavoid: unsupervised sense-and-avoid for small drones from optical flow.

The package is laid out as the pipeline it runs, one sub-package per stage::

    frames -> flow -> egomotion -> detection -> tracking -> avoidance -> vehicles

with ``types`` holding the typed values handed between stages, ``pipeline`` wiring the
stages together, ``viz`` drawing them, ``io`` reading and writing data formats, ``evaluation``
measuring them and ``sim`` simulating flights with exact ground truth.

Importing the package does nothing but define names: no threads, sockets or logging handlers.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
