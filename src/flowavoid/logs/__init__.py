"""Robotics-standard logs of a run or a flight: Rerun (``.rrd``) and MCAP with Foxglove schemas.

Each is an optional extra (``flowavoid[rerun]``, ``flowavoid[mcap]``) imported on use; a missing
one raises :class:`~flowavoid.errors.MissingDependencyError` naming the extra.  Both log the
same things per processed frame on one timeline (the frame's own timestamp): the image, the
detection masks, boxes with track ids, the FOE, each track's time to contact and the command.

::

    with open_log("run.rrd") as log:          # or "run.mcap", or "viewer" (spawn / connect Rerun)
        run_pipeline(source, pipeline, on_result=log.log)
"""

from __future__ import annotations

from pathlib import Path

from flowavoid.errors import ConfigError
from flowavoid.logs.base import LoggedFrame, LogGroup, ResultLog, logged_frame

__all__ = ["ResultLog", "LoggedFrame", "LogGroup", "logged_frame", "open_log"]


def open_log(target: str | Path) -> ResultLog:
    """A log for ``target``: ``*.rrd`` (Rerun file), ``viewer`` (spawn or connect a Rerun viewer)
    or ``*.mcap`` (MCAP with Foxglove schemas)."""
    text = str(target)
    if text == "viewer":
        from flowavoid.logs.rerun_log import RerunLog

        return RerunLog(None)
    suffix = Path(text).suffix.lower()
    if suffix == ".rrd":
        from flowavoid.logs.rerun_log import RerunLog

        return RerunLog(Path(text))
    if suffix == ".mcap":
        from flowavoid.logs.mcap_log import McapLog

        return McapLog(Path(text))
    raise ConfigError(f"log target {text!r}: expected a .rrd or .mcap file, or 'viewer'", key="log")
