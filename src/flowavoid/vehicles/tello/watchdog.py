"""The stick watchdog: a Tello holds its last ``rc`` sticks until told otherwise, so when the flight
loop stalls (a slow frame, a starved process) a thread sends ``rc 0 0 0 0`` (hover) in its place."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from flowavoid.errors import VehicleError

log = logging.getLogger(__name__)

__all__ = ["StickWatchdog"]

ZERO_STICKS = (0, 0, 0, 0)


class StickWatchdog:
    """Send zero sticks when non-zero ones were the last sent more than ``timeout_s`` ago.

    Parameters
    ----------
    send_rc:
        Sends stick values (the link's ``rc``; must be thread-safe).
    timeout_s:
        Longest a non-zero stick command is held without a new one.

    Call :meth:`sent` after every ``rc`` the vehicle sends, :meth:`start` when flying and
    :meth:`stop` before landing or closing.  ``hovers`` counts the zero sticks it sent.
    """

    def __init__(self, send_rc: Callable[[tuple[int, int, int, int]], None], timeout_s: float) -> None:
        self._send_rc = send_rc
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._last: tuple[int, int, int, int] = ZERO_STICKS
        self._last_s = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.hovers = 0
        self.error: BaseException | None = None

    def sent(self, rc: tuple[int, int, int, int]) -> None:
        with self._lock:
            self._last, self._last_s = tuple(rc), time.monotonic()  # type: ignore[assignment]

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="flowavoid-tello-watchdog", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        poll_s = min(0.05, self.timeout_s / 4)
        while not self._stop.wait(poll_s):
            with self._lock:
                due = self._last != ZERO_STICKS and time.monotonic() - self._last_s > self.timeout_s
            if not due:
                continue
            try:
                self._send_rc(ZERO_STICKS)
            except VehicleError as exc:  # recorded; the vehicle's next step sees the link's own error
                self.error = exc
                log.error("Tello watchdog: sending a hover failed: %s", exc)
                return
            self.hovers += 1
            log.warning("Tello watchdog: no new command for %.2f s; sent a hover", self.timeout_s)
            self.sent(ZERO_STICKS)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self._thread = None
