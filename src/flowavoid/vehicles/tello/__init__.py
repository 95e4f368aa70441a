"""DJI / Ryze Tello over its text SDK (2.0) on UDP, without djitellopy.

Protocol (SDK 2.0 user guide):

* **Commands** go to ``host:command_port`` (``192.168.10.1:8889``) from one local UDP socket; the
  Tello replies to that socket with ``ok``, ``error...`` or a value (``battery?`` -> ``87``).
  ``rc a b c d`` (left/right, forward/back, up/down, yaw; each ``-100..100``) gets no reply.
* **State** arrives as text packets (about 10 Hz) on the local port ``state_port`` (8890):
  ``pitch:%d;roll:%d;yaw:%d;vgx:%d;vgy:%d;vgz:%d;templ:%d;temph:%d;tof:%d;h:%d;bat:%d;baro:%.2f;
  time:%d;agx:%.2f;agy:%.2f;agz:%.2f;\\r\\n``.
* **Video** is a raw H.264 (Annex B) byte stream split into UDP datagrams on the local port
  ``video_port`` (11111), after ``streamon``.
* The Tello lands by itself after 15 s without a command: see :meth:`TelloVehicle.keepalive`.

When ``state_port`` / ``video_port`` are not the standard 8890 / 11111 (port 0 picks free ones),
the adapter asks the Tello to send there with the SDK 3.0 command ``port <state> <video>``
(Tello EDU / Robomaster TT firmware).  A plain SDK 2.0 Tello answers ``error`` and the adapter
raises :class:`~flowavoid.errors.VehicleError`; use the standard ports with it.  The loopback
emulator (:mod:`flowavoid.vehicles.tello_emulator`) implements the command so tests can use
ephemeral ports.

Safety: nothing moves unless the vehicle is built with ``arm=True``.  Unarmed, ``reset``
connects, streams video and state and never takes off; ``step`` sends no ``rc`` at all, only the
keep-alive query ``battery?`` when one is due.

The package, one module per part: :mod:`~flowavoid.vehicles.tello.protocol` (ports, state
parsing, stick mapping), :mod:`~flowavoid.vehicles.tello.receivers` (one generic latest-value
UDP receiver, for state and for H.264 video), :mod:`~flowavoid.vehicles.tello.link` (the SDK over
UDP), :mod:`~flowavoid.vehicles.tello.adapter` (a user's djitellopy object) and
:mod:`~flowavoid.vehicles.tello.vehicle` (:class:`TelloVehicle`).
"""

from flowavoid.vehicles.tello.adapter import DjitellopyLink
from flowavoid.vehicles.tello.link import TelloLink, UdpLink
from flowavoid.vehicles.tello.protocol import (
    TELLO_AUTOLAND_S,
    TELLO_COMMAND_PORT,
    TELLO_HOST,
    TELLO_STATE_PORT,
    TELLO_VIDEO_PORT,
    format_rc,
    parse_tello_state,
    rc_from_command,
    telemetry_from_state,
)
from flowavoid.vehicles.tello.receivers import (
    H264UdpReceiver,
    LatestValueReceiver,
    TelloStateReceiver,
    annexb_last_sps,
)
from flowavoid.vehicles.tello.vehicle import TelloVehicle

__all__ = [
    "TELLO_AUTOLAND_S",
    "TELLO_COMMAND_PORT",
    "TELLO_HOST",
    "TELLO_STATE_PORT",
    "TELLO_VIDEO_PORT",
    "DjitellopyLink",
    "H264UdpReceiver",
    "LatestValueReceiver",
    "TelloLink",
    "TelloStateReceiver",
    "TelloVehicle",
    "UdpLink",
    "annexb_last_sps",
    "format_rc",
    "parse_tello_state",
    "rc_from_command",
    "telemetry_from_state",
]
