"""A user's ``djitellopy.Tello`` object as a :class:`~flowavoid.vehicles.tello.link.TelloLink`."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from flowavoid.errors import VehicleError, VehicleTimeoutError
from flowavoid.types import Frame
from flowavoid.vehicles.tello.protocol import RECEIVER_POLL_S

__all__ = ["DjitellopyLink"]


class DjitellopyLink:
    """A user's ``djitellopy.Tello`` object, used duck-typed (djitellopy is not a dependency).

    Uses ``connect``, ``streamon``/``streamoff``, ``get_frame_read().frame``, ``takeoff``,
    ``land``, ``emergency``, ``send_rc_control``, ``query_battery`` (or ``get_battery``) and the
    state getters ``get_pitch/roll/yaw``, ``get_speed_x/y/z``, ``get_height``, ``get_battery``.
    The frame reader gives no capture time, so a frame's age counts from when this adapter first
    saw that frame object (a lower bound of the true age).  The object is not ended on close: it
    belongs to the caller.
    """

    def __init__(self, tello: Any, settings: Any) -> None:
        for name in ("send_rc_control", "takeoff", "land", "get_frame_read"):
            if not callable(getattr(tello, name, None)):
                raise TypeError(f"TelloVehicle.from_djitellopy: expected a djitellopy Tello (with {name}()), "
                                f"got {type(tello).__name__}")
        self.tello = tello
        self.s = settings
        self._reader: Any = None
        self._last_image: Any = None
        self._frame: Frame | None = None
        self._frame_s = math.nan
        self._frames = 0

    def _call(self, name: str, *args: Any) -> Any:
        method: Callable[..., Any] | None = getattr(self.tello, name, None)
        if method is None:
            raise VehicleError(f"djitellopy Tello object has no {name}()")
        try:
            return method(*args)
        except TimeoutError as exc:
            raise VehicleTimeoutError(f"djitellopy {name}() timed out: {exc}") from exc
        except Exception as exc:  # djitellopy raises TelloException (a plain Exception)
            raise VehicleError(f"djitellopy {name}() failed: {exc}") from exc

    def connect(self) -> None:
        if callable(getattr(self.tello, "connect", None)):
            self._call("connect")

    def start_video(self) -> None:
        self._call("streamon")
        self._reader = self._call("get_frame_read")

    def stop_video(self) -> None:
        if self._reader is not None and callable(getattr(self.tello, "streamoff", None)):
            self._call("streamoff")
        self._reader = None

    def takeoff(self) -> None:
        self._call("takeoff")

    def land(self) -> None:
        self._call("land")

    def emergency(self) -> None:
        self._call("emergency")

    def rc(self, values: tuple[int, int, int, int]) -> None:
        self._call("send_rc_control", *(int(v) for v in values))

    def ping(self) -> None:
        self._call("query_battery" if callable(getattr(self.tello, "query_battery", None)) else "get_battery")

    def state(self) -> tuple[dict[str, float] | None, float]:
        getters = {"pitch": "get_pitch", "roll": "get_roll", "yaw": "get_yaw", "vgx": "get_speed_x",
                   "vgy": "get_speed_y", "vgz": "get_speed_z", "h": "get_height", "bat": "get_battery",
                   "tof": "get_distance_tof"}
        fields: dict[str, float] = {}
        for key, name in getters.items():
            if callable(getattr(self.tello, name, None)):
                value = self._call(name)
                if isinstance(value, (int, float)) and math.isfinite(value):
                    fields[key] = float(value)
        return (fields or None), time.monotonic()

    def _poll_frame(self) -> None:
        if self._reader is None:
            return
        image = getattr(self._reader, "frame", None)
        if image is None or image is self._last_image:
            return
        from flowavoid.frames.base import to_bgr

        self._last_image = image
        now = time.monotonic()
        bgr = to_bgr(np.asarray(image), channel_order=self.s.djitellopy_channel_order)
        self._frame = Frame(bgr, now, self._frames)
        self._frame_s = now
        self._frames += 1

    def newest_frame(self) -> tuple[Frame | None, float]:
        self._poll_frame()
        return self._frame, self._frame_s

    def wait_frame(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while True:
            self._poll_frame()
            if self._frame is not None:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(RECEIVER_POLL_S)

    def stats(self) -> dict[str, Any]:
        return {"frames_seen": self._frames, "djitellopy": True}

    def close(self) -> None:
        self._reader = None

