"""UDP helpers shared by the responder and the robot emulator: kernel arrival stamps.

With ``SO_TIMESTAMPNS`` the kernel stamps each datagram when it arrives, so latency
and deadline checks measure the wire, not the moment a descheduled process got round
to reading it. ``MSG_TRUNC`` tells an oversize datagram from one that just fits.
"""

from __future__ import annotations

import socket
import struct
from typing import Any

SO_TIMESTAMPNS = 35  # Linux SO_TIMESTAMPNS_OLD == SCM_TIMESTAMPNS; absent from ``socket``


def _arrival_ns(ancdata: list[tuple[int, int, bytes]]) -> int:
    """The kernel receive stamp (CLOCK_REALTIME ns) from SCM_TIMESTAMPNS, 0 if absent."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = struct.unpack_from("qq", data)
            return int(sec * 1_000_000_000 + nsec)
    return 0


def enable_rx_timestamps(sock: socket.socket) -> int:
    """Ask the kernel to stamp each datagram's arrival; the ancillary size to read (0: off)."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return 0
    return socket.CMSG_SPACE(16)


def recv_stamped(sock: socket.socket, buf: bytearray, ancsize: int) -> tuple[int, Any, int, bool]:
    """One datagram into ``buf``: (bytes, address, arrival CLOCK_REALTIME ns, truncated)."""
    if ancsize:
        n, anc, flags, addr = sock.recvmsg_into([buf], ancsize)
        return n, addr, _arrival_ns(anc), bool(flags & socket.MSG_TRUNC)
    n, addr = sock.recvfrom_into(buf)
    return n, addr, 0, n >= len(buf)
