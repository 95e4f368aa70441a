"""The ``flowavoid`` command line.

``main()`` returns an exit code: 0 on success, 2 for bad input (a one-line message, no
traceback unless ``--debug`` is given anywhere on the command line), 130 on Ctrl-C.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Sequence

__all__ = ["main"]


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Writes to whatever ``sys.stderr`` is at the time (tests and callers may replace it)."""

    @property  # type: ignore[override]
    def stream(self):  # type: ignore[no-untyped-def]
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # type: ignore[no-untyped-def]
        pass


def _setup_logging(debug: bool) -> None:
    root = logging.getLogger("flowavoid")
    if not debug:
        # OpenCV prints its own lines for every unreadable image; we report those frames ourselves.
        import cv2

        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    if not any(getattr(h, "_flowavoid", False) for h in root.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s" if not debug else
                                               "%(asctime)s %(name)s %(levelname)s: %(message)s"))
        handler._flowavoid = True  # type: ignore[attr-defined]
        root.addHandler(handler)
    root.setLevel(logging.DEBUG if debug else logging.WARNING)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with ``argv`` (default ``sys.argv[1:]``); return the exit code."""
    import typer
    from pydantic import ValidationError

    from flowavoid.errors import FlowavoidError

    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    _setup_logging(debug)
    from flowavoid.cli.app import app

    try:
        result = app(args=args, prog_name="flowavoid", standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code)
    except typer.Abort:
        print("aborted", file=sys.stderr)
        return 130
    except typer.TyperException as exc:  # usage errors: unknown option, bad parameter type
        return _usage_error(exc)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (FlowavoidError, OSError) as exc:
        if debug:
            raise
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except ValidationError as exc:  # a settings model built from user input outside the config loader
        if debug:
            raise
        from flowavoid.registry import format_validation_error

        print(f"error: {_one_line(format_validation_error('', exc))}", file=sys.stderr)
        return 2
    if result == 130:  # typer turns Ctrl-C into a quiet exit status 130
        print("interrupted", file=sys.stderr)
    return int(result) if isinstance(result, int) else 0


def _usage_error(exc: Exception) -> int:
    """One line for a usage error (``error: ... (see 'flowavoid run --help')``); help for no arguments."""
    # typer vendors its own click: recognise its usage errors by what they offer, not by class.
    code = int(getattr(exc, "exit_code", 2) or 2)
    usage = callable(getattr(exc, "format_message", None)) and hasattr(exc, "ctx")
    if type(exc).__name__ == "NoArgsIsHelpError" or not usage:
        show = getattr(exc, "show", None)
        if callable(show):
            show()
        else:
            print(f"error: {_one_line(exc)}", file=sys.stderr)
        return code
    ctx = exc.ctx  # type: ignore[attr-defined]
    hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
    message = exc.format_message()  # type: ignore[attr-defined]
    print(f"error: {_one_line(Exception(message))}{hint}", file=sys.stderr)
    return code


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}"
    return " ".join(text.split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
