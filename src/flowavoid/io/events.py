"""Event logs as JSON Lines: one JSON object per line, written whole and flushed.

::

    with EventsWriter("run/events.jsonl") as events:
        events.write({"t_s": frame.timestamp_s, "command": command})   # Command.to_json() is used
    records = read_events("run/events.jsonl")

Each record is serialised completely before anything is written, then written with one call
and flushed, so the file holds only whole lines even when the process dies between records.
Values that JSON cannot hold are converted by :func:`to_jsonable`: numpy scalars and arrays
become numbers and lists, enums their value, objects with ``to_json()`` what it returns, other
dataclasses a dict of their fields, paths strings, and inf / nan ``null``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import enum
import json
import math
import os
from collections.abc import Iterator, Mapping
from pathlib import Path, PurePath
from typing import IO, Any

import numpy as np

from flowavoid.errors import ConfigError, FormatError

__all__ = ["EventsWriter", "read_events", "iter_events", "to_jsonable"]


def to_jsonable(value: Any, *, _where: str = "record") -> Any:
    """A copy of ``value`` made only of JSON types (dict with str keys, list, str, int, float, bool, None).

    Non-finite floats become ``None``. Raises :class:`~flowavoid.errors.FormatError` naming the
    offending key for a value with no JSON form.
    """
    if value is None:
        return None
    if isinstance(value, enum.Enum):
        return to_jsonable(value.value, _where=_where)
    if isinstance(value, bool):
        return bool(value)
    if isinstance(value, str):
        return str(value)
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.generic):
        return to_jsonable(value.item(), _where=_where)
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise FormatError(f"{_where}: expected a numeric or bool array, got dtype {value.dtype}")
        return to_jsonable(value.tolist(), _where=_where)
    to_json = getattr(value, "to_json", None)
    if callable(to_json) and not isinstance(value, type):
        return to_jsonable(to_json(), _where=_where)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_jsonable(getattr(value, f.name), _where=f"{_where}.{f.name}")
                for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            name = _key(key, _where)
            out[name] = to_jsonable(item, _where=f"{_where}.{name}")
        return out
    if isinstance(value, (list, tuple)):
        return [to_jsonable(item, _where=f"{_where}[{i}]") for i, item in enumerate(value)]
    if isinstance(value, (set, frozenset)):
        items = [to_jsonable(item, _where=f"{_where}[]") for item in value]
        try:
            return sorted(items)
        except TypeError:
            return items
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, (_dt.datetime, _dt.date, _dt.time)):
        return value.isoformat()
    raise FormatError(f"{_where}: expected a JSON-compatible value, got {type(value).__name__}")


def _ends_with_newline(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"


def _key(key: Any, where: str) -> str:
    if isinstance(key, enum.Enum):
        key = key.value
    if isinstance(key, np.generic):
        key = key.item()
    if isinstance(key, str):
        return key
    if isinstance(key, (bool, int, float)) or key is None:
        return json.dumps(key)
    raise FormatError(f"{where}: expected str keys, got a key of type {type(key).__name__}")


class EventsWriter:
    """Append records to a JSON Lines file.

    Parameters
    ----------
    path:
        Output file; its folder must exist.
    append:
        Add to an existing file instead of starting a new one.
    fsync:
        Also ask the OS to put each line on disk (survives power loss, costs a disk sync per
        record); without it a line survives the process dying but not the machine.
    """

    def __init__(self, path: str | Path, *, append: bool = False, fsync: bool = False) -> None:
        self.path = Path(path).expanduser()
        if not self.path.parent.is_dir():
            raise ConfigError(f"EventsWriter path: expected an existing folder, got {str(self.path.parent)!r}")
        if self.path.is_dir():
            raise ConfigError(f"EventsWriter path: expected a file name, got the folder {str(self.path)!r}")
        self.fsync = fsync
        self.records_written = 0
        self._file: IO[str] | None = open(self.path, "a" if append else "w", encoding="utf-8", newline="\n")
        if append and self._file.tell() > 0 and not _ends_with_newline(self.path):
            # A writer that died mid-line (not this one: it writes whole lines) may have left a
            # fragment; start on a fresh line so the records after it stay readable.
            self._file.write("\n")
            self._file.flush()

    @property
    def closed(self) -> bool:
        return self._file is None

    def write(self, record: Mapping[str, Any]) -> None:
        """Serialise ``record`` (a mapping with str keys) as one line, write it and flush."""
        if self._file is None:
            raise ValueError(f"EventsWriter {self.path}: write after close")
        if not isinstance(record, Mapping):
            raise FormatError(f"EventsWriter.write: expected a dict record, got {type(record).__name__}")
        line = json.dumps(to_jsonable(record), ensure_ascii=False, allow_nan=False, separators=(",", ":"))
        self._file.write(line + "\n")
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        self.records_written += 1

    def close(self) -> None:
        """Close the file. Safe to call more than once."""
        if self._file is not None:
            file, self._file = self._file, None
            file.close()

    def __enter__(self) -> EventsWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"EventsWriter({str(self.path)!r}, records={self.records_written})"


def iter_events(path: str | Path) -> Iterator[dict[str, Any]]:
    """Yield the records of a JSON Lines file one by one (blank lines are skipped).

    Raises
    ------
    FormatError
        The file cannot be read, or a line is not a JSON object; the message names the line.
    """
    p = Path(path)
    if p.exists() and not p.is_file():  # a FIFO or a device would block the read for good
        raise FormatError(f"{p}: is not a regular file; expected a JSON Lines events file")
    try:
        file = open(p, "rb")
    except OSError as exc:
        raise FormatError(f"{p}: cannot read ({exc.strerror or exc})") from None
    with file:
        for number, raw in enumerate(file, start=1):
            try:
                line = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise FormatError(f"{p}: line {number}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except RecursionError:
                raise FormatError(f"{p}: line {number}: nested too deeply to be an event record") from None
            except json.JSONDecodeError as exc:
                tail = "" if raw.endswith(b"\n") else " (the last line is incomplete: its writer was probably interrupted)"
                raise FormatError(f"{p}: line {number}: not valid JSON ({exc.msg} at column {exc.colno}){tail}") from None
            if not isinstance(record, dict):
                raise FormatError(f"{p}: line {number}: expected a JSON object, got {type(record).__name__}")
            yield record


def read_events(path: str | Path) -> list[dict[str, Any]]:
    """All records of a JSON Lines file, in order. See :func:`iter_events`."""
    return list(iter_events(path))
