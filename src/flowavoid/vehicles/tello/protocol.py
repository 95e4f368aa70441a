"""The Tello SDK (2.0) text protocol: ports, state parsing and the ``rc`` stick mapping (pure functions).

See :mod:`flowavoid.vehicles.tello` for the protocol's overview.
"""

from __future__ import annotations

import math

from flowavoid.errors import FormatError, ShapeError
from flowavoid.types import Command, CommandLabel, Telemetry

__all__ = [
    "TELLO_AUTOLAND_S",
    "TELLO_COMMAND_PORT",
    "TELLO_HOST",
    "TELLO_STATE_PORT",
    "TELLO_VIDEO_PORT",
    "format_rc",
    "parse_tello_state",
    "rc_from_command",
    "telemetry_from_state",
]

TELLO_HOST = "192.168.10.1"
TELLO_COMMAND_PORT = 8889
TELLO_STATE_PORT = 8890
TELLO_VIDEO_PORT = 11111
#: The Tello lands by itself after this long without a command.
TELLO_AUTOLAND_S = 15.0
RC_LIMIT = 100
#: Largest datagram we read on any socket (Tello video datagrams are at most 1460 bytes).
UDP_RECV_BYTES = 65536
#: Poll period of the receiver threads: bounds how long ``close()`` waits for them.
RECEIVER_POLL_S = 0.05
VIDEO_SOCKET_BUFFER_BYTES = 1 << 20
#: Sent command texts kept for inspection (about 5 minutes of rc at 30 Hz).
SENT_HISTORY = 10_000
#: At most this many late replies are thrown away before a command (bounds the loop).
DRAIN_MAX_DATAGRAMS = 64
CM_PER_M = 100.0
DM_PER_M = 10.0




def parse_tello_state(packet: bytes | str) -> dict[str, float]:
    """Parse one Tello state packet into ``{field: value}``.

    Fields are ``key:value`` pairs separated by ``;``; unknown keys are kept, fields whose value
    is not a single number (SDK 3.0's ``mpry:0,0,0``) are skipped, and missing fields are simply
    absent.

    Raises
    ------
    FormatError
        If the packet is not ASCII text or holds no numeric ``key:value`` field at all.
    """
    if isinstance(packet, bytes):
        try:
            text = packet.decode("ascii")
        except UnicodeDecodeError:
            raise FormatError(f"Tello state: expected ASCII text, got {packet[:32]!r}") from None
    elif isinstance(packet, str):
        text = packet
    else:
        raise FormatError(f"Tello state: expected bytes or str, got {type(packet).__name__}")
    fields: dict[str, float] = {}
    for item in text.strip().split(";"):
        key, sep, value = item.partition(":")
        key = key.strip()
        if not sep or not key:
            continue
        try:
            number = float(value)
        except ValueError:
            continue
        if math.isfinite(number):
            fields[key] = number
    if not fields:
        raise FormatError(f"Tello state: expected 'key:value;' fields, got {text[:64]!r}")
    return fields


def telemetry_from_state(fields: dict[str, float], *, timestamp_s: float, flying: bool | None = None,
                         velocity_signs: tuple[float, float, float] = (1.0, 1.0, -1.0),
                         mode: str = "sdk") -> Telemetry:
    """Convert parsed Tello state fields to :class:`~flowavoid.types.Telemetry`.

    Parameters
    ----------
    fields:
        From :func:`parse_tello_state`: ``pitch``/``roll``/``yaw`` degrees, ``vgx``/``vgy``/``vgz``
        decimetres per second, ``h`` centimetres above take-off, ``bat`` percent.  Missing ones
        become NaN.
    timestamp_s:
        When the packet was received (monotonic seconds).
    flying:
        Whether the drone is in the air, when the caller knows; otherwise inferred from ``h``.
    velocity_signs:
        Multipliers taking ``(vgx, vgy, vgz)`` to ``(forward, right, up)``.  The Tello reports its
        velocities in its own frame with z pointing down (so the default flips ``vgz``); reports
        differ on whether vgx/vgy follow the body or the take-off heading, so check on your
        firmware and change the signs here.
    """
    nan = math.nan

    def get(key: str, scale: float = 1.0) -> float:
        value = fields.get(key)
        return nan if value is None else value * scale + 0.0  # + 0.0: no negative zero

    height_m = get("h", 1.0 / CM_PER_M)
    if flying is None:
        flying = bool(math.isfinite(height_m) and height_m > 0.0)
    sx, sy, sz = velocity_signs
    return Telemetry(
        timestamp_s=timestamp_s,
        battery_pct=get("bat"),
        height_m=height_m,
        roll_deg=get("roll"),
        pitch_deg=get("pitch"),
        yaw_deg=get("yaw"),
        forward_mps=get("vgx", sx / DM_PER_M),
        lateral_mps=get("vgy", sy / DM_PER_M),
        vertical_mps=get("vgz", sz / DM_PER_M),
        armed=flying,
        flying=flying,
        mode=mode,
        velocity_step_mps=1.0 / DM_PER_M,  # vgx, vgy, vgz come in whole dm/s
    )


def _percent(value: float, full_scale: float) -> int:
    return int(max(-RC_LIMIT, min(RC_LIMIT, round(value / full_scale * RC_LIMIT))))


def rc_from_command(command: Command, *, max_speed_mps: float = 1.0,
                    max_yaw_rate_dps: float = 100.0) -> tuple[int, int, int, int]:
    """The Tello ``rc a b c d`` stick values for a body-frame velocity command.

    ``a`` = right (+) / left (-), ``b`` = forward (+) / back (-), ``c`` = up (+) / down (-),
    ``d`` = yaw clockwise (+); each is ``round(value / full_scale * 100)`` clamped to
    ``-100..100``.  ``HOVER``, ``BRAKE``, ``LAND`` and ``STOP`` give all zeros.

    Parameters
    ----------
    max_speed_mps:
        The speed that stick 100 gives (all three axes).
    max_yaw_rate_dps:
        The yaw rate that stick 100 gives.
    """
    if not isinstance(command, Command):
        raise TypeError(f"rc_from_command: expected a Command, got {type(command).__name__}")
    if not (max_speed_mps > 0.0 and max_yaw_rate_dps > 0.0):
        raise ShapeError(f"rc_from_command: expected positive full-scale values, got "
                         f"max_speed_mps={max_speed_mps}, max_yaw_rate_dps={max_yaw_rate_dps}")
    if command.label in (CommandLabel.HOVER, CommandLabel.BRAKE, CommandLabel.LAND, CommandLabel.STOP):
        return (0, 0, 0, 0)
    return (
        _percent(command.lateral_mps, max_speed_mps),
        _percent(command.forward_mps, max_speed_mps),
        _percent(command.vertical_mps, max_speed_mps),
        _percent(command.yaw_rate_dps, max_yaw_rate_dps),
    )


def format_rc(rc: tuple[int, int, int, int]) -> str:
    """The command text for stick values: ``(1, -2, 0, 3)`` -> ``"rc 1 -2 0 3"``."""
    return "rc " + " ".join(str(int(v)) for v in rc)
