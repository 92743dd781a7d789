"""Budgeted reads from a non-blocking stream socket (the control server and its worker link)."""

from __future__ import annotations

import contextlib
import socket

CHUNK = 65536


def drain(sock: socket.socket, buf: bytearray, budget: int, *, peek_close: bool = False) -> bool:
    """Append at most ``budget`` bytes from ``sock`` to ``buf``; True when the peer has gone.

    Stops early when the socket has nothing more (``BlockingIOError``); an ``OSError`` counts
    as the peer gone.  With ``peek_close``, a short read is followed by a one-byte peek, so
    that data and a close that arrived together are both seen in the same call.
    """
    for _ in range(max(1, budget // CHUNK)):
        try:
            chunk = sock.recv(CHUNK)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return True
        if not chunk:
            return True
        buf += chunk
        if len(chunk) < CHUNK:
            if peek_close:
                with contextlib.suppress(BlockingIOError, InterruptedError, OSError):
                    return sock.recv(1, socket.MSG_PEEK) == b""
            return False
    return False
