"""The project's exception hierarchy.

Every error raised for bad caller input is a :class:`FlowavoidError` and also a subclass of the
matching built-in exception, so ``except ValueError`` keeps working for callers that do not know
this package.  Messages say what was expected and what came, and where possible what to do.
"""

from __future__ import annotations

__all__ = [
    "FlowavoidError",
    "ConfigError",
    "UnknownNameError",
    "ShapeError",
    "FrameSizeError",
    "SourceError",
    "CorruptFrameError",
    "FormatError",
    "OutputPathError",
    "MissingDependencyError",
    "VehicleError",
    "VehicleTimeoutError",
    "EnvironmentStateError",
]


class FlowavoidError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(FlowavoidError, ValueError):
    """A configuration value is missing, unknown or out of range.

    ``key`` is the dotted path of the offending field (``flow.params.preset``), when known.
    """

    def __init__(self, message: str, *, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


class UnknownNameError(FlowavoidError, LookupError):
    """A name was looked up in a registry that does not hold it."""

    def __init__(self, role: str, name: str, valid: list[str]) -> None:
        self.role = role
        self.name = name
        self.valid = valid
        super().__init__(
            f"unknown {role} {name!r}; expected one of: {', '.join(valid) if valid else '(none registered)'}"
        )

    def __str__(self) -> str:  # LookupError would quote the message otherwise
        return str(self.args[0])


class ShapeError(FlowavoidError, ValueError):
    """An array has the wrong shape, dtype or value range."""


class FrameSizeError(ShapeError):
    """A frame source delivered a frame whose size differs from the earlier frames."""


class SourceError(FlowavoidError, OSError):
    """A frame source cannot be opened or delivers no frame."""


class CorruptFrameError(SourceError):
    """One frame of a stream cannot be decoded. Sources report it and skip the frame."""


class FormatError(FlowavoidError, ValueError):
    """A data file is malformed: bad magic number, truncated data, size mismatch."""


class OutputPathError(FlowavoidError, ValueError):
    """An output path would destroy data: it is an input, another output, an existing file
    (without ``--overwrite``), a symlink or a special file (see :mod:`flowavoid.io.paths`)."""


class MissingDependencyError(FlowavoidError, ImportError):
    """An optional dependency is not installed; the message names the extra to install."""

    def __init__(self, package: str, extra: str, purpose: str) -> None:
        super().__init__(
            f"{purpose} needs the optional package {package!r}; "
            f"install it with: pip install 'flowavoid[{extra}]'"
        )


class VehicleError(FlowavoidError, RuntimeError):
    """A vehicle (or simulator) refused a command or broke its protocol."""


class VehicleTimeoutError(VehicleError, TimeoutError):
    """A vehicle did not answer within its timeout."""


class EnvironmentStateError(FlowavoidError, RuntimeError):
    """An environment was used out of order: ``step`` before ``reset``, or after ``close``."""
