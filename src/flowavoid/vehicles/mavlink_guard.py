"""What the MAVLink adapter trusts: one autopilot's address, finite values, and (optionally) signatures.

* :class:`UdpPeerLock` wraps a pymavlink UDP connection so that, once locked onto the
  autopilot's address, datagrams from any other address are dropped (and counted) and every
  reply goes to that address only: a datagram from another sender can neither feed telemetry
  and heartbeats nor redirect (or copy) our setpoints.
* :func:`finite_message` rejects telemetry messages carrying NaN or infinite values.
* :func:`signing_key_bytes` turns the user's MAVLink 2 signing key (64 hex digits, or
  ``env:NAME`` to read them from an environment variable) into the 32-byte secret pymavlink's
  ``setup_signing`` takes.
"""

from __future__ import annotations

import errno
import logging
import math
import os
import re
import time
from typing import Any

from flowavoid.errors import ConfigError

log = logging.getLogger(__name__)

__all__ = ["UdpPeerLock", "finite_message", "signing_key_bytes", "FINITE_FIELDS"]

UDP_MAX_PACKET_BYTES = 65535
#: The float fields checked per telemetry message type.
FINITE_FIELDS: dict[str, tuple[str, ...]] = {
    "ATTITUDE": ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
}
_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")


def finite_message(msg: Any) -> bool:
    """Whether every float field :data:`FINITE_FIELDS` lists for this message type is finite."""
    for name in FINITE_FIELDS.get(msg.get_type(), ()):
        value = getattr(msg, name, 0.0)
        if isinstance(value, float) and not math.isfinite(value):
            return False
    return True


def signing_key_bytes(key: str) -> bytes:
    """The 32-byte MAVLink 2 signing secret from 64 hex digits (or ``env:NAME`` holding them).

    Raises
    ------
    ConfigError
        When the key (or the variable) is missing or not 64 hex digits.
    """
    source = "signing_key"
    if key.startswith("env:"):
        source = f"environment variable {key[4:]}"
        key = os.environ.get(key[4:], "")
    key = key.strip()
    if not _HEX_KEY.fullmatch(key):
        raise ConfigError(f"MAVLink {source}: expected 64 hex digits (a 32-byte secret, as the autopilot's "
                          f"SETUP_SIGNING uses), got {len(key)} characters", key="signing_key")
    return bytes.fromhex(key)


class UdpPeerLock:
    """Lock a pymavlink ``mavudp`` connection onto one remote address (see the module docstring).

    Installed by :meth:`install` (it replaces the connection's ``recv`` and ``write``); until
    :meth:`lock` is called every sender is accepted, as pymavlink does.

    Attributes
    ----------
    address:
        The locked ``(host, port)``, or None.
    last_sender:
        Where the last datagram came from (what :meth:`lock` locks onto).
    foreign_datagrams:
        Datagrams dropped because another address sent them.
    """

    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.address: tuple[str, int] | None = None
        self.last_sender: tuple[str, int] | None = None
        self.foreign_datagrams = 0
        self._server = bool(getattr(conn, "udp_server", False))
        self._write = conn.write

    @classmethod
    def install(cls, conn: Any) -> UdpPeerLock | None:
        """Wrap ``conn`` when it is a UDP connection (None for TCP and serial links)."""
        port = getattr(conn, "port", None)
        if port is None or not hasattr(port, "recvfrom") or not hasattr(conn, "udp_server"):
            return None
        lock = cls(conn)
        conn.recv = lock.recv
        conn.write = lock.write
        return lock

    def lock(self) -> None:
        """Accept only the address the last datagram came from, from now on."""
        if self.address is None and self.last_sender is not None:
            self.address = self.last_sender
            log.info("MAVLink: locked onto the autopilot at %s:%d", *self.address)

    def recv(self, n: int | None = None) -> bytes | str:
        try:
            data, sender = self.conn.port.recvfrom(UDP_MAX_PACKET_BYTES)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return ""
            raise
        if self.address is not None and sender != self.address:
            self.foreign_datagrams += 1
            level = logging.WARNING if self.foreign_datagrams == 1 else logging.DEBUG
            log.log(level, "MAVLink: dropped a datagram from %s:%d (locked onto %s:%d)", *sender, *self.address)
            return ""
        self.last_sender = sender
        if self._server:
            self.conn.clients.add(sender)  # what pymavlink's own recv does for udpin
            self.conn.clients_last_alive[sender] = time.time()
        return data

    def write(self, buf: bytes) -> None:
        if not self._server or self.address is None:
            self._write(buf)
            return
        try:
            self.conn.port.sendto(buf, self.address)
        except OSError as exc:
            if exc.errno not in (errno.ECONNREFUSED, errno.EAGAIN, errno.EWOULDBLOCK):
                raise
