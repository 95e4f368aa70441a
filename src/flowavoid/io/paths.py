"""Output paths that never destroy data.

Every command that writes files checks its outputs once, before it reads a single frame::

    check_outputs({"--out": out, "--events": events}, inputs=[source, config], overwrite=overwrite)

and writes small files (summaries, manifests) with :func:`atomic_write_text`: a temporary file
in the same folder, renamed over the target only when it is complete, and never over a symlink
or a special file (a device, a FIFO, a socket).

The rules, each raising :class:`~flowavoid.errors.OutputPathError` with one line that names
the option and the fix:

* an output may not be one of the inputs (``run in.mp4 --out in.mp4``), nor lie inside an input
  folder (a PNG written into an image-sequence folder becomes a frame of it);
* two outputs of one command may not be the same file (``--out x --events x``);
* an existing output is replaced only with ``overwrite=True`` (``--overwrite``);
* an output that exists as a symlink, a folder or a special file is refused, whatever
  ``overwrite`` says: only regular files are written.
"""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Iterable, Mapping
from pathlib import Path

from flowavoid.errors import OutputPathError

__all__ = ["check_outputs", "check_output_dir", "atomic_write_text", "atomic_write_bytes", "same_file",
           "writable_target"]


def _resolved(path: str | Path) -> Path:
    return Path(os.path.abspath(Path(path).expanduser())).resolve(strict=False)


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` name one file (through symlinks, ``..`` and hard links).

    >>> same_file("a/../b.txt", "b.txt")
    True
    >>> same_file("a.txt", "b.txt")
    False
    """
    pa, pb = Path(a).expanduser(), Path(b).expanduser()
    try:
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
    except OSError:
        pass  # unreadable: fall back to comparing the resolved names below
    return _resolved(pa) == _resolved(pb)


def writable_target(path: str | Path, *, what: str = "output", overwrite: bool = False) -> Path:
    """``path`` as a :class:`Path` once it is safe to create or (with ``overwrite``) replace.

    Raises
    ------
    OutputPathError
        ``path`` is a symlink, a folder or a special file, or exists and ``overwrite`` is False.
    """
    p = Path(path).expanduser()
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        return p
    except OSError as exc:
        raise OutputPathError(f"{what} {p}: cannot check the path ({exc.strerror or exc})") from None
    if stat.S_ISLNK(st.st_mode):
        raise OutputPathError(f"{what} {p}: is a symlink; write to a regular file (not replaced through links)")
    if stat.S_ISDIR(st.st_mode):
        raise OutputPathError(f"{what} {p}: is a folder; expected a file name")
    if not stat.S_ISREG(st.st_mode):
        raise OutputPathError(f"{what} {p}: is a special file (device, FIFO or socket); write regular files only")
    if not overwrite:
        raise OutputPathError(f"{what} {p}: already exists; add --overwrite to replace it, or choose another name")
    return p


def _input_paths(inputs: Iterable[str | Path | None]) -> list[Path]:
    out = []
    for spec in inputs:
        if spec is None or (isinstance(spec, str) and "://" in spec):
            continue
        p = Path(spec).expanduser()
        try:
            if p.exists():
                out.append(p)
        except (OSError, ValueError):  # a name too long or with a NUL byte is no file: the reader says so
            continue
    return out


def check_outputs(outputs: Mapping[str, str | Path | None], *, inputs: Iterable[str | Path | None] = (),
                  overwrite: bool = False) -> dict[str, Path]:
    """Check one command's output files together; return the ones given, as paths.

    Parameters
    ----------
    outputs:
        Option name (for the message, ``"--out"``) -> the file it writes, or None when unused.
    inputs:
        Everything the command reads: source files or folders, config files. Specs that are not
        existing paths (``"demo"``, a camera index, a URL) are ignored.
    overwrite:
        Replace existing regular files (never symlinks or special files).

    Raises
    ------
    OutputPathError
        An output is an input or inside an input folder, two outputs are one file, or an output
        is not a writable regular file (see :func:`writable_target`).
    """
    given = {name: Path(p).expanduser() for name, p in outputs.items() if p is not None}
    sources = _input_paths(inputs)
    seen: dict[Path, str] = {}
    for name, path in given.items():
        for src in sources:
            if same_file(path, src):
                raise OutputPathError(f"{name} {path}: is also an input of this command; writing it would "
                                      "destroy the input: choose another file")
            if src.is_dir() and _resolved(src) in _resolved(path).parents:
                raise OutputPathError(f"{name} {path}: lies inside the input folder {src}; "
                                      "write outside it (the file would change the input)")
        key = _resolved(path)
        for other_key, other in seen.items():
            if key == other_key or same_file(path, given[other]):
                raise OutputPathError(f"{name} {path}: is also the file of {other}; give each output its own file")
        seen[key] = name
        writable_target(path, what=name, overwrite=overwrite)
    return given


def check_output_dir(path: str | Path, *, what: str = "--out", inputs: Iterable[str | Path | None] = (),
                     overwrite: bool = False, names: Iterable[str] = ()) -> Path:
    """Check an output folder: not an input, not a file or symlink, and without ``names`` in it
    unless ``overwrite`` (each of ``names`` that exists must be a regular file).
    """
    p = Path(path).expanduser()
    if p.is_symlink() or (p.exists() and not p.is_dir()):
        raise OutputPathError(f"{what} {p}: expected a folder (not a file or a symlink)")
    for src in _input_paths(inputs):
        if same_file(p, src) or (src.is_dir() and _resolved(src) in _resolved(p).parents):
            raise OutputPathError(f"{what} {p}: is an input of this command (or inside one); choose another folder")
    for name in names:
        writable_target(p / name, what=what, overwrite=overwrite)
    return p


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename.

    The target is checked just before the rename: a symlink or special file there is refused
    (:class:`OutputPathError`) and left as it is. Readers never see a half-written file.
    """
    p = Path(path).expanduser()
    p.parent.mkdir(parents=True, exist_ok=True)
    writable_target(p, what="output", overwrite=True)
    # os.open with 0o666 (not mkstemp's 0o600): the file gets the permissions the umask gives.
    tmp = p.parent / f".{p.name}.{secrets.token_hex(4)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        writable_target(p, what="output", overwrite=True)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p


def atomic_write_text(path: str | Path, text: str, *, encoding: str = "utf-8") -> Path:
    """:func:`atomic_write_bytes` for text."""
    return atomic_write_bytes(path, text.encode(encoding))
