"""The correction client's published state: what ``mowerd-ntrip`` writes and mowerd reads.

One small JSON object (:class:`CorrectionState`), replaced whole and atomically (temporary
file, rename) every second and on each change of state, in the client's runtime directory
(default ``/run/mowerd-ntrip/state.json``, a tmpfs).  A reader never sees half a file and
never waits for the writer.  Times are ``CLOCK_MONOTONIC`` seconds (Python's
``time.monotonic``): one clock for every process of the machine, and not stepped when the
wall clock is (a mower computer without a real-time clock steps it at boot).

:func:`read_state` is what mowerd calls (once a second, from its loop): one bounded read of
at most :data:`MAX_STATE_BYTES`, never an exception; a client that stopped publishing shows
as ``stale``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from typing import Any

STATE_FORMAT = "mowerd-ntrip-state"
STATE_VERSION = 1
MAX_STATE_BYTES = 16384
STALE_AFTER_S = 5.0  # a state file older than this: the client is not running (or hangs)

# state: where the client is; reason (with state "waiting"): why it is not streaming
STATES = ("connecting", "streaming", "waiting", "stopped")
REASONS = ("unauthorized", "unreachable", "mountpoint_unknown", "caster_closed", "no_data",
           "refused", "protocol_error")


@dataclass(frozen=True)
class CorrectionState:
    state: str  # one of STATES
    reason: str | None  # one of REASONS while waiting, else None
    detail: str | None  # the last failure in one line (kept after a reconnect)
    caster: str  # host:port/mountpoint
    ntrip_version: str
    since: float  # when the state was entered (monotonic)
    published: float  # when this was written (monotonic)
    last_rtcm: float | None  # the last complete, CRC-valid RTCM3 frame written (monotonic)
    rtcm_frames: int
    rtcm_bytes: int  # every payload byte written to the receiver
    rtcm_bad_crc: int
    connects: int  # streams opened (a 200 with data) since the client started
    gga_sent: int
    gga_source: str | None  # "receiver", "fixed" or None (nothing to send yet / not sent)
    receiver_port: str
    receiver_connected: bool
    receiver_write_timeouts: int  # RTCM writes dropped because the port did not take them
    retry_in_s: float | None  # while waiting: the back-off before the next attempt
    pid: int

    def to_json(self) -> bytes:
        doc = {"format": STATE_FORMAT, "version": STATE_VERSION, **dataclasses.asdict(self)}
        return json.dumps(doc, separators=(",", ":")).encode()

    @classmethod
    def from_json(cls, data: bytes) -> CorrectionState:
        """Raises ValueError naming what is wrong."""
        doc = json.loads(data)
        if not isinstance(doc, dict) or doc.get("format") != STATE_FORMAT:
            raise ValueError(f"not a {STATE_FORMAT} document")
        if doc.get("version") != STATE_VERSION:
            raise ValueError(f"version {doc.get('version')!r}, this mowerd reads "
                             f"{STATE_VERSION}")
        values: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in doc:
                raise ValueError(f"no {f.name!r}")
            value = doc[f.name]
            if not _fits(value, str(f.type)):
                raise ValueError(f"{f.name!r} = {value!r} is not {f.type}")
            values[f.name] = float(value) if "float" in str(f.type) and value is not None \
                else value
        if values["state"] not in STATES:
            raise ValueError(f"state {values['state']!r} is not one of {STATES}")
        return cls(**values)


def _fits(value: Any, annotation: str) -> bool:
    """Does a JSON value fit a field annotated ``annotation`` ("float | None", "int", ...)?"""
    for name in annotation.split(" | "):
        if value is None:
            if name == "None":
                return True
        elif isinstance(value, bool):  # bool is an int in Python, not in this format
            if name == "bool":
                return True
        elif (name == "str" and isinstance(value, str)) or (
                name == "int" and isinstance(value, int)) or (
                name == "float" and isinstance(value, int | float) and _finite(value)):
            return True
    return False


def _finite(value: float) -> bool:
    """A number the status reply can carry: not NaN, not infinite, not an integer beyond a
    float (``float()`` of it overflows)."""
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def read_state(path: str, now: float) -> dict[str, Any]:
    """What ``status`` shows of the correction client at monotonic time ``now``; never raises.

    ``state`` is the client's, or ``absent`` (no file: the client is not installed or has
    not started), ``unreadable`` (``error`` says why) or ``stale`` (the client stopped
    publishing ``status_age_s`` ago).  ``age_s``: how old the last RTCM3 frame written to
    the receiver is (None before the first)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW)
    except FileNotFoundError:
        return {"state": "absent", "file": path}
    except OSError as exc:
        return {"state": "unreadable", "file": path, "error": exc.strerror or str(exc)}
    try:
        data = os.read(fd, MAX_STATE_BYTES + 1)
    except OSError as exc:
        return {"state": "unreadable", "file": path, "error": exc.strerror or str(exc)}
    finally:
        os.close(fd)
    if len(data) > MAX_STATE_BYTES:
        return {"state": "unreadable", "file": path,
                "error": f"larger than {MAX_STATE_BYTES} bytes"}
    try:
        st = CorrectionState.from_json(data)
    except ValueError as exc:
        return {"state": "unreadable", "file": path, "error": str(exc)}
    status_age = now - st.published
    return {"state": "stale" if status_age > STALE_AFTER_S else st.state,
            "reason": st.reason, "detail": st.detail, "caster": st.caster,
            "ntrip_version": st.ntrip_version,
            "age_s": None if st.last_rtcm is None else round(now - st.last_rtcm, 3),
            "status_age_s": round(status_age, 3), "since_s": round(now - st.since, 3),
            "rtcm_frames": st.rtcm_frames, "rtcm_bytes": st.rtcm_bytes,
            "rtcm_bad_crc": st.rtcm_bad_crc, "connects": st.connects,
            "gga_sent": st.gga_sent, "gga_source": st.gga_source,
            "receiver_port": st.receiver_port, "receiver_connected": st.receiver_connected,
            "receiver_write_timeouts": st.receiver_write_timeouts,
            "retry_in_s": st.retry_in_s, "pid": st.pid}
