"""Stage 1: frames. Sources that deliver :class:`~flowavoid.types.Frame` values."""

from flowavoid.frames.base import SOURCES, FrameSource, open_source

__all__ = ["SOURCES", "FrameSource", "open_source"]
