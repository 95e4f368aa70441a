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

from flowavoid.logs.base import LoggedFrame, LogGroup, ResultLog, logged_frame, open_log

__all__ = ["ResultLog", "LoggedFrame", "LogGroup", "logged_frame", "open_log"]
