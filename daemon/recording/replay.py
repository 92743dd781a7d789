"""Replay a CAN + raw GNSS recording through the daemon: what would it have decided?

The same :class:`~daemon.core.loop.GuidanceCore` runs over a :class:`ReplayBus`
(``poll(now)`` hands out the recorded input frames of that tick; ``send`` puts
nothing on any wire, it only counts and keeps the frame for comparison) and a
:class:`ReplayGnss` (the recorded serial reads of that tick through the real
:class:`~drivers.gnss.decoder.GnssDecoder`).  Time is a
:class:`~daemon.core.timing.SimClock` on the recording's own time base (see
:mod:`daemon.recording.tap`): one tick at each recorded TRACK_CMD (mowerd sends
one per period, so these are the live loop's ticks), at the loop rate where
there is none, and a jump over gaps longer than ``MAX_GAP_S`` (the daemon was
not running).  ``now`` given to the core is seconds since the recording start.

mowerd's own frames in the recording (TRACK_CMD, MOWERD_STATUS, IMPLEMENT_CMD)
are not inputs: they are compared with what the replay sends at the same tick,
and they stand in for the operator, whose control-socket requests are not on
the bus (see :class:`OperatorInference`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import structlog

from daemon.commands import OperatorCommand
from daemon.config import Config
from daemon.core.loop import GuidanceCore
from daemon.core.metrics import xte_stats
from daemon.core.modes import Transition
from daemon.core.timing import RateKeeper, SimClock
from daemon.paths.model import ReferencePath
from dbc import load_database
from drivers.canbus import BusCounters
from drivers.gnss.decoder import GnssDecoder
from drivers.recording import MAGIC, RecordingError, can_files, gnss_files, iter_gnss_bytes
from drivers.values import RUN_STATES, DriveMode, FaultCode, GnssRecord, MachineState

S = MachineState
Op = OperatorCommand
OWN_FRAMES = ("TRACK_CMD", "MOWERD_STATUS", "IMPLEMENT_CMD")
ALIGN_TOLERANCE_S = 1e-3  # a recorded item belongs to the tick it is stamped with (+- rounding)
GRID_TOLERANCE_S = 5e-6  # recording time keeps ~0.25 µs at epoch magnitude, .log 1 µs
OVERRUN_SLACK = 0.25  # a tick this many periods after its deadline: the loop overran
MAX_GAP_S = 5.0  # no recorded item for this long: the daemon was not running, jump
TRACK_CMD_WINDOW = 2.5  # the next recorded TRACK_CMD within this many periods is the next tick
MAX_LISTED = 200  # longest list of events / differences kept in the report
_BLF_SIGNATURE = b"LOGG"


# --------------------------------------------------------------------------- reading


@dataclass
class ReadCounts:
    can_frames: int = 0  # frames read from the CAN recording
    can_bad_lines: int = 0  # .log lines python-can could not parse (skipped)
    can_read_errors: int = 0  # files whose reading stopped early (corrupt BLF, I/O error)
    bad_timestamps: int = 0  # non-finite timestamps (frames and GNSS reads skipped)
    gnss_read_errors: int = 0  # GNSS files that vanished or changed since they were checked
    gnss_reads: int = 0
    gnss_bytes: int = 0


def check_recordings(can_path: str | Path, gnss_path: str | Path | None) -> None:
    """Raise :class:`RecordingError` naming the file unless every file can be opened as what
    it claims to be (contents are checked while replaying, and counted)."""
    files = can_files(can_path)
    if not files:
        raise RecordingError(f"{can_path}: no CAN recording (can-*.blf / can-*.log) in it")
    for f in files:
        if f.suffix not in (".blf", ".log"):
            raise RecordingError(f"{f}: not a CAN recording (.blf or .log expected)")
        try:
            with open(f, "rb") as src:
                head = src.read(len(_BLF_SIGNATURE))
        except OSError as exc:
            raise RecordingError(f"{f}: cannot read: {exc.strerror or exc}") from exc
        if f.suffix == ".blf" and head != _BLF_SIGNATURE:
            raise RecordingError(f"{f}: not a BLF file (no LOGG signature)")
    if gnss_path is None:
        return
    gfiles = gnss_files(gnss_path)
    if not gfiles:
        raise RecordingError(f"{gnss_path}: no GNSS recording (gnss-*-NNNN.bin) in it")
    for f in gfiles:
        try:
            with open(f, "rb") as src:
                head = src.read(len(MAGIC))
        except OSError as exc:
            raise RecordingError(f"{f}: cannot read: {exc.strerror or exc}") from exc
        if head != MAGIC:
            raise RecordingError(f"{f}: not a mowerd GNSS recording (bad magic)")


def read_can(path: str | Path, counts: ReadCounts) -> Iterator[can.Message]:
    """Every frame of a CAN recording; bad lines and corrupt tails are counted, never raised."""
    for f in can_files(path):
        try:
            if f.suffix == ".log":
                yield from _log_frames(f, counts)
            else:
                for msg in can.BLFReader(str(f)):
                    counts.can_frames += 1
                    yield msg
        # python-can's BLF reader raises BLFParseError, struct.error, zlib.error, ValueError
        # ... on a corrupt object: nothing after it can be trusted, so the file ends there.
        except Exception:
            counts.can_read_errors += 1


def _log_frames(f: Path, counts: ReadCounts) -> Iterator[can.Message]:
    """python-can's candump reader, restarted after each line it rejects (it raises)."""
    with open(f, encoding="ascii", errors="replace") as src:
        while True:
            try:
                for msg in can.CanutilsLogReader(src):
                    counts.can_frames += 1
                    yield msg
                return
            except (ValueError, IndexError, TypeError):
                counts.can_bad_lines += 1


class _CanStream:
    """Recorded frames in order, with a lookahead for the next tick."""

    def __init__(self, frames: Iterator[can.Message], counts: ReadCounts):
        self._frames = frames
        self._counts = counts
        self.buffer: deque[can.Message] = deque()
        self.exhausted = False

    def fill_until(self, t: float) -> None:
        while not self.exhausted and (not self.buffer or self.buffer[-1].timestamp <= t):
            msg = next(self._frames, None)
            if msg is None:
                self.exhausted = True
            elif math.isfinite(msg.timestamp):
                self.buffer.append(msg)
            else:
                self._counts.bad_timestamps += 1

    def next_time(self) -> float | None:
        self.fill_until(-math.inf)
        return self.buffer[0].timestamp if self.buffer else None

    def take_until(self, t: float) -> list[can.Message]:
        self.fill_until(t)
        out = []
        while self.buffer and self.buffer[0].timestamp <= t:
            out.append(self.buffer.popleft())
        return out


# --------------------------------------------------------------------------- replay edges


class ReplayBus:
    """A :class:`~drivers.canbus.BusPort`: recorded frames in, nothing out.

    ``send`` returns True (the daemon carries on as if the frame went out), counts
    it in ``counters.frames_tx`` and keeps it until :meth:`take_sent`.  No python-can
    bus is ever opened.  Error frames in the recording count and latch ``bus_fault``
    as on the real bus.
    """

    def __init__(self) -> None:
        self._pending: deque[can.Message] = deque()
        self._sent: list[can.Message] = []
        self.bus_fault = False
        self.counters = BusCounters(opens=1)  # frames_tx: frames the daemon would have sent

    def deliver(self, frames: Iterable[can.Message]) -> None:
        self._pending.extend(frames)

    def poll(self, now: float, max_frames: int = 256) -> list[can.Message]:
        out: list[can.Message] = []
        while self._pending and len(out) < max_frames:
            msg = self._pending.popleft()
            if msg.is_error_frame:
                self.counters.error_frames += 1
                self.bus_fault = True
                continue
            out.append(msg)
        self.counters.frames_rx += len(out)
        return out

    def send(self, msg: can.Message, now: float) -> bool:
        self.counters.frames_tx += 1
        self._sent.append(msg)
        return True

    def take_sent(self) -> list[can.Message]:
        sent, self._sent = self._sent, []
        return sent

    def clear_fault(self) -> None:
        self.bus_fault = False


class ReplayGnss:
    """The recorded serial reads up to ``now`` through a real :class:`GnssDecoder`."""

    def __init__(self, reads: Iterator[tuple[float, bytes]], counts: ReadCounts, base_s: float,
                 max_line_bytes: int = 120):
        self.decoder = GnssDecoder(max_line_bytes=max_line_bytes)
        self.base_s = base_s
        self._reads = reads
        self._counts = counts
        self._next: tuple[float, bytes] | None = None
        self.exhausted = False
        self._advance()

    def _advance(self) -> None:
        self._next = None
        for t, data in self._reads:
            if math.isfinite(t):
                self._next = (t, data)
                return
            self._counts.bad_timestamps += 1
        self.exhausted = True

    def next_time(self) -> float | None:
        return self._next[0] if self._next is not None else None

    def poll(self, now: float) -> list[GnssRecord]:
        records: list[GnssRecord] = []
        until = now + self.base_s + ALIGN_TOLERANCE_S
        while self._next is not None and self._next[0] <= until:
            data = self._next[1]
            self._counts.gnss_reads += 1
            self._counts.gnss_bytes += len(data)
            records.extend(self.decoder.decode(data, now))
            self._advance()
        return records


def _gnss_reads(path: str | Path, counts: ReadCounts) -> Iterator[tuple[float, bytes]]:
    try:
        yield from iter_gnss_bytes(path)
    except (RecordingError, OSError):  # a file changed or vanished since it was checked
        counts.gnss_read_errors += 1


# --------------------------------------------------------------------------- decisions


class DecisionLog:
    """A :class:`~daemon.core.loop.TickObserver` keeping what the core decided: transitions,
    safety conditions raised and cleared, and the xte while FOLLOWING.  Used by the
    replay, and by tests on a live SIL run to compare with it."""

    def __init__(self) -> None:
        self.transitions: list[dict[str, Any]] = []
        self.conditions: list[dict[str, Any]] = []
        self.xte: list[float] = []
        self._active: frozenset[FaultCode] = frozenset()

    def on_transition(self, core: GuidanceCore, tr: Transition, now: float) -> None:
        self.transitions.append({
            "t": round(now, 4), "from": tr.from_state.name,
            "to": tr.to_state.name, "reason": tr.reason,
            "fault": tr.fault.name if tr.fault is not None else None})

    def on_tick(self, core: GuidanceCore, now: float) -> None:
        tick = core.tick
        active = frozenset(tick.verdict.active) if tick.verdict is not None else frozenset()
        if active != self._active:
            t = round(now, 4)
            for code in sorted(active - self._active):
                self.conditions.append({"t": t, "code": code.name, "event": "raised"})
            for code in sorted(self._active - active):
                self.conditions.append({"t": t, "code": code.name, "event": "cleared"})
            self._active = active
        if core.sm.state is S.FOLLOWING and tick.tracking is not None:
            self.xte.append(tick.tracking.xte)

    @property
    def faults(self) -> list[dict[str, Any]]:
        return [{"t": tr["t"], "code": tr["fault"], "reason": tr["reason"]}
                for tr in self.transitions if tr["fault"] is not None]

    def xte_stats(self) -> dict[str, Any] | None:
        return xte_stats(self.xte) if self.xte else None


class OperatorInference:
    """The operator's start / stop / reset, read off mowerd's own recorded frames.

    Control-socket requests are not on the bus, but their effect is: a run starts
    where the recorded TRACK_CMD DriveMode goes DRIVE or the recorded
    MOWERD_STATUS State leaves IDLE/FINISHED for ARMED/FOLLOWING/PAUSED (whichever
    comes first, once per run); a State going to IDLE is a ``stop`` (from a run or
    FINISHED) or a ``reset`` (from FAULT/ESTOP).  The request is issued before the
    tick that shows it; MOWERD_STATUS is sent at 10 Hz, so a start seen only there
    is replayed up to 100 ms late.  Pause/resume from the remote are REMOTE_CMD
    frames and replay by themselves; pause/resume from the control socket are not
    inferred (they show as state differences).  ``start_at`` replaces the inferred
    starts by starts at those times (s since the recording start).
    """

    def __init__(self, start_at: Sequence[float] | None = None):
        self.start_at = sorted(start_at) if start_at is not None else None
        self._state: MachineState | None = None
        self._mode: int | None = None
        self._in_run = False

    def requests(self, now: float, track_modes: Sequence[int],
                 states: Sequence[MachineState]) -> list[tuple[OperatorCommand, str]]:
        """(command, why) to issue before this tick's step."""
        out: list[tuple[OperatorCommand, str]] = []
        if self.start_at is not None:
            while self.start_at and self.start_at[0] <= now + ALIGN_TOLERANCE_S:
                out.append((Op.START, f"--start-at {self.start_at.pop(0):g}"))
        for mode in track_modes:
            if (self.start_at is None and mode == DriveMode.DRIVE and self._mode != DriveMode.DRIVE
                    and not self._in_run):
                out.append((Op.START, "recorded TRACK_CMD DriveMode DRIVE"))
                self._in_run = True
            self._mode = mode
        for state in states:
            prev, self._state = self._state, state
            if state in RUN_STATES:
                if not self._in_run and prev in (None, S.IDLE, S.FINISHED) \
                        and self.start_at is None:
                    out.append((Op.START, f"recorded State {state.name}"))
                self._in_run = True
                continue
            self._in_run = False
            if state is S.IDLE and prev in (S.FAULT, S.ESTOP):
                out.append((Op.RESET, f"recorded State {prev.name} -> IDLE"))
            elif state is S.IDLE and prev in (*RUN_STATES, S.FINISHED):
                out.append((Op.STOP, f"recorded State {prev.name} -> IDLE"))
        return out


@dataclass
class _Diff:
    """Recorded vs replayed TRACK_CMD and state, tick by tick."""

    track_ticks: int = 0
    mode_mismatches: int = 0
    first_mode_mismatch_t: float | None = None
    max_left: float = 0.0
    max_right: float = 0.0
    sq_sum: float = 0.0
    status_frames: int = 0
    state_mismatch_frames: int = 0
    state_intervals: list[dict[str, Any]] = field(default_factory=list)
    recorded_changes: list[dict[str, Any]] = field(default_factory=list)
    _open: dict[str, Any] | None = None
    _last_recorded: tuple[str, str] | None = None

    def track(self, now: float, rec: dict[str, float], mine: dict[str, float]) -> None:
        self.track_ticks += 1
        dl = abs(rec["LeftSpeed"] - mine["LeftSpeed"])
        dr = abs(rec["RightSpeed"] - mine["RightSpeed"])
        self.max_left, self.max_right = max(self.max_left, dl), max(self.max_right, dr)
        self.sq_sum += dl * dl + dr * dr
        if rec["DriveMode"] != mine["DriveMode"]:
            self.mode_mismatches += 1
            if self.first_mode_mismatch_t is None:
                self.first_mode_mismatch_t = round(now, 4)

    def status(self, now: float, recorded: tuple[str, str], replayed: tuple[str, str]) -> None:
        self.status_frames += 1
        t = round(now, 4)
        if recorded != self._last_recorded:
            self._last_recorded = recorded
            if len(self.recorded_changes) < MAX_LISTED:
                self.recorded_changes.append({"t": t, "state": recorded[0],
                                              "fault": recorded[1]})
        if recorded == replayed:
            self._close(t)
            return
        self.state_mismatch_frames += 1
        o = self._open
        if o is not None and (o["recorded"], o["replayed"]) == (_label(recorded),
                                                                _label(replayed)):
            return
        self._close(t)
        self._open = {"t_start": t, "t_end": None, "recorded": _label(recorded),
                      "replayed": _label(replayed)}

    def _close(self, t: float) -> None:
        if self._open is not None:
            self._open["t_end"] = t
            if len(self.state_intervals) < MAX_LISTED:
                self.state_intervals.append(self._open)
            self._open = None

    def finish(self, t: float) -> None:
        self._close(t)

    def summary(self) -> dict[str, Any]:
        n = self.track_ticks
        return {"track_cmd": {
                    "ticks_compared": n, "drive_mode_mismatches": self.mode_mismatches,
                    "first_mode_mismatch_t": self.first_mode_mismatch_t,
                    "left_max_abs_mps": round(self.max_left, 4),
                    "right_max_abs_mps": round(self.max_right, 4),
                    "rms_mps": round(math.sqrt(self.sq_sum / (2 * n)), 5) if n else None},
                "state": {"status_frames_compared": self.status_frames,
                          "mismatch_frames": self.state_mismatch_frames,
                          "intervals": self.state_intervals}}


def _label(state_fault: tuple[str, str]) -> str:
    state, fault = state_fault
    return state if fault == "NONE" else f"{state} ({fault})"


# --------------------------------------------------------------------------- the engine


@dataclass
class ReplayReport:
    can_file: str
    nmea_file: str | None
    path_id: str | None
    recording_start: float  # recording time of the first item (epoch-like, s)
    duration_s: float
    ticks: int
    gaps: int
    state_changes: list[dict[str, Any]]
    faults: list[dict[str, Any]]
    conditions: list[dict[str, Any]]
    operator: list[dict[str, Any]]
    recorded_state_changes: list[dict[str, Any]]
    comparison: dict[str, Any]
    xte: dict[str, Any] | None
    counts: dict[str, Any]
    final_state: str

    def to_dict(self) -> dict[str, Any]:
        """The ``mowerctl replay --json`` object."""
        return dict(vars(self))

    def format_text(self) -> str:
        c = self.counts
        lines = [f"replayed {self.can_file}" + (f" + {self.nmea_file}" if self.nmea_file else "")
                 + f": {self.duration_s:.2f} s, {self.ticks} ticks"
                 + (f", {self.gaps} gaps jumped" if self.gaps else ""),
                 f"path: {self.path_id or '(none: the core cannot start)'}",
                 f"final state: {self.final_state}", "", "state changes (replayed):"]
        lines += [f"  {s['t']:10.3f}  {s['from']} -> {s['to']}  {s['reason']}"
                  for s in self.state_changes] or ["  (none)"]
        lines += ["state changes (recorded MOWERD_STATUS):"]
        lines += [f"  {s['t']:10.3f}  {_label((s['state'], s['fault']))}"
                  for s in self.recorded_state_changes] or ["  (none)"]
        lines += ["operator requests (inferred):"]
        lines += [f"  {o['t']:10.3f}  {o['cmd']} ({o['why']}): "
                  + ("ok" if o["ok"] else f"refused: {o['error']}") for o in self.operator] \
            or ["  (none)"]
        lines += ["safety conditions:"]
        lines += [f"  {x['t']:10.3f}  {x['code']} {x['event']}" for x in self.conditions] \
            or ["  (none)"]
        tc, st = self.comparison["track_cmd"], self.comparison["state"]
        lines += ["", f"TRACK_CMD vs recorded: {tc['ticks_compared']} ticks, "
                  f"{tc['drive_mode_mismatches']} DriveMode mismatches, max |dL| "
                  f"{tc['left_max_abs_mps']} |dR| {tc['right_max_abs_mps']} m/s, "
                  f"rms {tc['rms_mps']} m/s",
                  f"state vs recorded: {st['mismatch_frames']} of "
                  f"{st['status_frames_compared']} status frames differ"]
        lines += [f"  {i['t_start']:10.3f} .. {i['t_end']}: recorded {i['recorded']}, "
                  f"replayed {i['replayed']}" for i in st["intervals"]]
        if self.xte is not None:
            x = self.xte
            lines += [f"xte while following: rms {x['rms_m']} m, max {x['max_m']} m, "
                      f"p95 {x['p95_m']} m ({x['samples']} ticks)"]
        lines += ["", "counts:"] + [f"  {k}: {v}" for k, v in c.items()]
        return "\n".join(lines)


def _quiet_log() -> Any:
    """The core logs every transition; the report lists them, so nothing is printed."""
    return structlog.wrap_logger(structlog.ReturnLogger(), processors=[])


def replay(cfg: Config, can_path: str | Path, gnss_path: str | Path | None = None,
           path: ReferencePath | None = None, *,
           start_at: Sequence[float] | None = None) -> ReplayReport:
    """Replay a recording through a fresh core.  :class:`RecordingError` for a file that
    cannot be opened; anything inside the files is counted, never raised."""
    check_recordings(can_path, gnss_path)
    counts = ReadCounts()
    stream = _CanStream(read_can(can_path, counts), counts)
    reads = _gnss_reads(gnss_path, counts) if gnss_path is not None else iter(())
    first_gnss = next(reads, None)
    starts = [t for t in (stream.next_time(), first_gnss[0] if first_gnss else None)
              if t is not None and math.isfinite(t)]
    base = min(starts) if starts else 0.0
    if first_gnss is not None:
        reads = _chain(first_gnss, reads)
    gnss = ReplayGnss(reads, counts, base, cfg.gnss.max_line_bytes)
    bus = ReplayBus()
    log = DecisionLog()
    core = GuidanceCore(cfg, bus, gnss, observer=log, log=_quiet_log())
    if path is not None:
        core.set_path(path)  # a fresh core is IDLE: never refused
    return _Engine(cfg, core, bus, gnss, stream, counts, log, base,
                   OperatorInference(start_at)).run(str(can_path), gnss_path, path)


def _chain(first: tuple[float, bytes],
           rest: Iterator[tuple[float, bytes]]) -> Iterator[tuple[float, bytes]]:
    yield first
    yield from rest


class _Engine:
    def __init__(self, cfg: Config, core: GuidanceCore, bus: ReplayBus, gnss: ReplayGnss,
                 stream: _CanStream, counts: ReadCounts, log: DecisionLog, base: float,
                 operator: OperatorInference):
        self.core, self.bus, self.gnss, self.stream = core, bus, gnss, stream
        self.counts, self.log, self.base, self.operator = counts, log, base, operator
        self.period = 1.0 / cfg.loop.rate_hz
        self.db = load_database()
        self.own_ids = {self.db.get_message_by_name(n).frame_id: n for n in OWN_FRAMES}
        self.track_id = self.db.get_message_by_name("TRACK_CMD").frame_id
        self.clock = SimClock(base)
        self.rate = RateKeeper(cfg.loop.rate_hz, self.clock,
                               reanchor_periods=cfg.loop.reanchor_periods)
        self.diff = _Diff()
        self.requests: list[dict[str, Any]] = []
        self.recorded_tx: dict[str, int] = dict.fromkeys(OWN_FRAMES, 0)
        self.would_send: dict[str, int] = dict.fromkeys(OWN_FRAMES, 0)
        self.own_decode_errors = 0
        self.input_frames = 0
        self.ticks = 0
        self.gaps = 0

    def _decode(self, msg: can.Message) -> dict[str, Any] | None:
        try:
            decoded = self.db.decode_message(msg.arbitration_id, bytes(msg.data),
                                             decode_choices=False)
        except Exception:  # cantools raises an open set of types on a garbled payload
            self.own_decode_errors += 1
            return None
        assert isinstance(decoded, dict), "the daemon's own frames are not container messages"
        return decoded

    def _split(self, frames: list[can.Message]) -> tuple[list[can.Message], dict[str, list]]:
        inputs: list[can.Message] = []
        own: dict[str, list[dict[str, Any]]] = {n: [] for n in OWN_FRAMES}
        for msg in frames:
            name = None if msg.is_error_frame or msg.is_extended_id else \
                self.own_ids.get(msg.arbitration_id)
            if name is None:
                inputs.append(msg)
                continue
            self.recorded_tx[name] += 1
            if (signals := self._decode(msg)) is not None:
                own[name].append(signals)
        return inputs, own

    def _next_tick(self, t: float) -> float | None:
        """The next tick: the next recorded TRACK_CMD if close, else one period on."""
        p = self.period
        self.stream.fill_until(t + TRACK_CMD_WINDOW * p)
        for msg in self.stream.buffer:
            if msg.timestamp > t + TRACK_CMD_WINDOW * p:
                break
            if msg.arbitration_id == self.track_id and not msg.is_extended_id \
                    and msg.timestamp > t + 0.5 * p:
                return msg.timestamp
        pending = [x for x in (self.stream.next_time(), self.gnss.next_time()) if x is not None]
        if not pending:
            return None
        nxt = min(pending)
        if nxt > t + MAX_GAP_S:
            self.gaps += 1
            return nxt
        return t + p

    def _loop_time(self, since_start: float) -> float:
        """The live loop's ``now``: on its grid of periods if it lies there (the SIL's
        RateKeeper on a SimClock), else rounded to the µs the recording keeps."""
        k = round(since_start / self.period)
        on_grid = k * self.period
        return on_grid if abs(on_grid - since_start) < GRID_TOLERANCE_S else round(since_start, 6)

    def run(self, can_name: str, gnss_path: str | Path | None,
            path: ReferencePath | None) -> ReplayReport:
        core, bus, base = self.core, self.bus, self.base
        t: float | None = self.clock.now()
        now = 0.0
        while t is not None:
            if self.ticks:  # the previous iteration ends: overran if this tick is late
                self.clock.sleep_until(t - OVERRUN_SLACK * self.period)
                self.rate.keep_time()
            core.overrun_streak = self.rate.overrun_streak
            now = self._loop_time(t - base)
            inputs, own = self._split(self.stream.take_until(t + ALIGN_TOLERANCE_S))
            self.input_frames += len(inputs)
            bus.deliver(inputs)
            modes = [int(s["DriveMode"]) for s in own["TRACK_CMD"]]
            states = [_state(s["State"]) for s in own["MOWERD_STATUS"]]
            for cmd, why in self.operator.requests(
                    now, modes, [s for s in states if s is not None]):
                reply = core.request(cmd, now, peer="replay")
                self.requests.append({"t": round(now, 4), "cmd": cmd, "why": why,
                                      "ok": reply["ok"], "error": reply.get("error")})
            core.step(now)
            self.ticks += 1
            self._compare(now, own, bus.take_sent())
            t = self._next_tick(t)
        self.diff.finish(round(now, 4))
        return self._report(can_name, gnss_path, path, now)

    def _compare(self, now: float, own: dict[str, list[dict[str, Any]]],
                 sent: list[can.Message]) -> None:
        mine_track = None
        for msg in sent:
            name = self.own_ids.get(msg.arbitration_id)
            if name is not None:
                self.would_send[name] += 1
                if name == "TRACK_CMD":
                    mine_track = self._decode(msg)
        if own["TRACK_CMD"] and mine_track is not None:
            self.diff.track(now, own["TRACK_CMD"][-1], mine_track)
        fault = self.core.sm.fault_code or FaultCode.NONE
        replayed = (self.core.sm.state.name, fault.name)
        for s in own["MOWERD_STATUS"]:
            state = _state(s["State"])
            self.diff.status(now, (state.name if state is not None else str(s["State"]),
                                   _fault_name(s["FaultCode"])), replayed)

    def _report(self, can_name: str, gnss_path: str | Path | None, path: ReferencePath | None,
                now: float) -> ReplayReport:
        core, c = self.core, self.counts
        monitors = core.inputs.monitors.values()
        gnss = self.gnss.decoder.counters
        counts = {
            "can_frames": c.can_frames, "can_input_frames": self.input_frames,
            "can_bad_lines": c.can_bad_lines, "can_read_errors": c.can_read_errors,
            "bad_timestamps": c.bad_timestamps,
            "crc_errors": sum(m.counters.crc_errors for m in monitors),
            "decode_errors": sum(m.counters.decode_errors for m in monitors),
            "counter_jumps": sum(m.counters.counter_jumps for m in monitors),
            "counter_repeats": sum(m.counters.repeats for m in monitors),
            "ignored_frames": core.inputs.ignored, "error_frames": self.bus.counters.error_frames,
            "recorded_tx": dict(self.recorded_tx), "recorded_tx_undecodable":
                self.own_decode_errors,
            "would_send": dict(self.would_send),
            "gnss_reads": c.gnss_reads, "gnss_bytes": c.gnss_bytes,
            "gnss_read_errors": c.gnss_read_errors,
            "gnss_sentences": gnss.get("sentences", 0),
            "gnss_bad_checksum": gnss.get("bad_checksum", 0),
            "gnss_records": core.counters.gnss_records,
            "internal_errors": core.counters.internal_errors,
        }
        log = self.log
        return ReplayReport(
            can_file=can_name, nmea_file=str(gnss_path) if gnss_path is not None else None,
            path_id=path.path_id if path is not None else None, recording_start=self.base,
            duration_s=round(now, 4), ticks=self.ticks, gaps=self.gaps,
            state_changes=log.transitions[:MAX_LISTED], faults=log.faults[:MAX_LISTED],
            conditions=log.conditions[:MAX_LISTED], operator=self.requests[:MAX_LISTED],
            recorded_state_changes=self.diff.recorded_changes, comparison=self.diff.summary(),
            xte=log.xte_stats(), counts=counts, final_state=core.sm.state.name)


def _state(value: Any) -> MachineState | None:
    try:
        return MachineState(int(value))
    except ValueError:
        return None


def _fault_name(value: Any) -> str:
    try:
        return FaultCode(int(value)).name
    except ValueError:
        return str(value)
