"""systemd's sd_notify protocol: readiness, watchdog and status datagrams.

Ten lines of ``socket`` instead of the ``sdnotify`` package, which swallows
every error unless ``debug=True``; here ``notify`` reports failure as ``False``
so the daemon can log it once, and never raises into the control loop.
"""

from __future__ import annotations

import os
import socket


def notify(state: str) -> bool:
    """Send ``state`` (e.g. ``"READY=1"``, ``"WATCHDOG=1"``, ``"STATUS=..."``) to systemd.

    Returns True when a datagram was sent; False when not run under systemd
    (no ``NOTIFY_SOCKET``) or the send failed.
    """
    address = os.environ.get("NOTIFY_SOCKET", "")
    if not address or address[0] not in "/@":
        return False
    if address[0] == "@":  # abstract namespace: a leading NUL byte
        address = "\0" + address[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.sendto(state.encode(), socket.MSG_DONTWAIT, address)  # never block the loop
    except (OSError, UnicodeEncodeError):
        return False
    return True


def watchdog_interval() -> float | None:
    """The watchdog timeout in seconds systemd expects pings within, or None when off.

    Follows sd_watchdog_enabled(3): ``WATCHDOG_USEC`` is the timeout; when
    ``WATCHDOG_PID`` is set it must be this process.  Ping at half the value.
    """
    try:
        usec = int(os.environ.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    pid = os.environ.get("WATCHDOG_PID")
    if usec <= 0 or (pid is not None and pid != str(os.getpid())):
        return None
    return usec / 1_000_000
