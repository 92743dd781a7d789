"""Live coverage in a process of its own: pose samples in, the figures of the run out.

The loop already publishes its status to the control process at a bounded rate
(:mod:`daemon.service.control_process`: a ``snapshot`` at most every
``STATUS_PUBLISH_S``, with the estimated pose, the deck state, the machine state and
the active path).  The control process hands each snapshot's few fields on to this process
(``python -m daemon.service.coverage_process``, its child, at ``nice`` +10) without
blocking: a full link drops the sample and counts it.  Here
:class:`~daemon.telemetry.live_coverage.LiveCoverage` does the geometry (shapely, with its
own GIL and CPU share), and the figures come back for the ``status`` reply
(``coverage``), with the time of the newest sample they include.  Nothing of it runs in
mowerd's process: the loop neither waits for it nor sends it anything it did not send
before, and a stopped, slow or dead coverage process costs the loop nothing (it is
restarted after 0.5, 1, 2, then 5 s).

A **run** begins with a sample in a run state (ARMED, ALIGNING, FOLLOWING, PAUSED) after one
that was not (a ``start``: the tracker begins at the path's start again), or with another
active path; it ends with the first sample in another state (its figures are kept until the
next run).  The field is the one the active coverage mission was planned for
(:func:`daemon.planning.coverage.driven.mission_field`): the file its path file names, or a
file of that name in ``<state_dir>/fields/`` (the mower need not have the planning PC's
directories), with the checksum the mission records.

Messages, both ways over a ``SOCK_SEQPACKET`` pair (pickled tuples)::

    control -> coverage  ("sample", t, state, path_id, e, n, deck_on)
    coverage -> control  ("figures", shown)
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pickle
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from daemon.service.control_process import (
    RESTART_BACKOFF_S,
    add_log_options,
    begin_child,
    encode,
    end_child,
    log_args,
)

COVERAGE_NICE = 10  # relative to the control process
PUBLISH_S = 0.5  # the figures go back at most this often (and at each run's start and end)
MESSAGE_BYTES = 1 << 16
CLOSE_JOIN_S = 2.0  # close() waits this long for the reading thread
RUN_STATE_NAMES = frozenset({"ARMED", "ALIGNING", "FOLLOWING", "PAUSED"})


# =============================================================================== control side


class CoverageLink:
    """The control process's end: spawn the coverage process, feed it, keep its figures.

    :meth:`feed` never blocks (the control process's reading thread calls it per snapshot);
    a thread of its own reads the figures and restarts the process when it exits.
    """

    def __init__(self, state_dir: str, *, log: Any,
                 log_options: tuple[str, bool | None] = ("info", None),
                 nice: int = COVERAGE_NICE) -> None:
        self._state_dir = state_dir
        self._log = log
        self._log_options = log_options
        self._nice = nice
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._closing = threading.Event()
        self._reader = threading.Thread(target=self._read, name="coverage", daemon=True)
        self._shown: dict[str, Any] = {"state": "none"}
        self.counters = {"starts": 0, "exits": 0, "samples": 0, "dropped": 0}

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def start(self) -> None:
        self._spawn()
        self._reader.start()

    def _spawn(self) -> socket.socket | None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        argv = [sys.executable, "-m", "daemon.service.coverage_process", "--ipc-fd",
                str(theirs.fileno()), "--state-dir", self._state_dir, "--nice",
                str(self._nice), *log_args(self._log_options)]
        try:
            proc = subprocess.Popen(argv, pass_fds=(theirs.fileno(),),
                                    stdin=subprocess.DEVNULL, close_fds=True)
        except OSError as exc:
            ours.close()
            self._log.error("coverage_process_start_failed", error=str(exc))
            return None
        finally:
            theirs.close()
        with self._lock:
            self._sock, self._proc = ours, proc
        self.counters["starts"] += 1
        return ours

    def feed(self, status: dict[str, Any], t: float) -> None:
        """One loop status snapshot (taken at ``t``, ``time.monotonic()``): its sample, sent
        without waiting; dropped and counted when the coverage process does not keep up."""
        pose = status.get("pose") or {}
        message = encode(("sample", t, status.get("state"), status.get("active_path_id"),
                          pose.get("e_m", float("nan")), pose.get("n_m", float("nan")),
                          bool(status.get("deck_on")) and bool(pose)))
        with self._lock:
            sock = self._sock
            try:
                if sock is None:
                    raise BlockingIOError
                sock.send(message, socket.MSG_DONTWAIT)
            except OSError:  # full (BlockingIOError), or gone: the reader restarts it
                self.counters["dropped"] += 1
                return
        self.counters["samples"] += 1

    def shown(self, now: float) -> dict[str, Any]:
        """The ``coverage`` part of the status reply: the figures and how old they are."""
        shown = dict(self._shown)
        as_of = shown.pop("as_of_t", None)
        shown["age_s"] = None if as_of is None else round(max(0.0, now - as_of), 3)
        return shown

    def status(self) -> dict[str, Any]:
        return {"pid": self.pid, "nice": self._nice, **self.counters}

    def _read(self) -> None:
        """The figures, until the process exits; then restart it (back-off) unless closing."""
        failures = 0
        while not self._closing.is_set():
            sock = self._sock
            if sock is not None and self._figures(sock):
                failures = 0
            if self._closing.is_set():
                return
            with self._lock:
                if sock is not None:
                    sock.close()
                self._sock = None
            end_child(self._proc, 2.0)
            self.counters["exits"] += 1
            backoff = RESTART_BACKOFF_S[min(failures, len(RESTART_BACKOFF_S) - 1)]
            failures += 1
            self._log.error("coverage_process_exited", restart_in_s=backoff)
            if not self._closing.wait(backoff):
                self._spawn()

    def _figures(self, sock: socket.socket) -> bool:
        """Read the figures from ``sock`` until it closes; whether any came."""
        got = False
        while True:
            try:
                data = sock.recv(MESSAGE_BYTES)
            except InterruptedError:
                continue
            except OSError:
                data = b""
            if not data:
                return got
            message = pickle.loads(data)  # written by our own child process
            if message[0] == "figures":
                self._shown, got = message[1], True

    def close(self) -> None:
        """Stop the reading thread, then close its socket and end the process.  In that order:
        a socket closed under a thread that reads it lets the read land on whatever next takes
        the descriptor."""
        self._closing.set()
        with self._lock:
            if self._sock is not None:
                with contextlib.suppress(OSError):
                    self._sock.shutdown(socket.SHUT_RDWR)  # wakes the reader: it returns
        if self._reader.is_alive():
            self._reader.join(CLOSE_JOIN_S)
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None
        end_child(self._proc, 2.0)


# =============================================================================== coverage side


class RunCoverage:
    """The samples of one mowerd, cut into runs; each run's :class:`LiveCoverage`."""

    def __init__(self, state_dir: str) -> None:
        self._state_dir = Path(state_dir)
        self._state: str | None = None
        self._path_id: str | None = None
        self._runs = 0
        self._live: Any = None  # LiveCoverage of the current (or last) run
        self._shown: dict[str, Any] = {"state": "none"}

    def sample(self, t: float, state: str | None, path_id: str | None, e: float, n: float,
               deck_on: bool) -> bool:
        """One sample; True when a run began or ended with it."""
        running = state in RUN_STATE_NAMES
        began = running and (self._state not in RUN_STATE_NAMES or path_id != self._path_id)
        ended = not running and self._state in RUN_STATE_NAMES
        self._state = state
        if began:
            self._begin(t, path_id)
        if self._live is not None and (running or ended):
            try:
                self._live.add(t, e, n, deck_on and running)
                if ended:
                    self._live.flush(t)
            except Exception as exc:  # a geometry error ends this run's figures, not the
                self._live = None  # process
                self._shown = {**self._shown, "state": "unavailable",
                               "error": f"{type(exc).__name__}: {exc}"}
        if self._live is not None:
            self._shown = {**self._shown, **self._live.figures(), "as_of_t": self._live.as_of_t,
                           "state": "running" if running else "ended"}
        elif ended and self._shown.get("state") == "running":
            self._shown = {**self._shown, "state": "ended"}
        return began or ended

    def _begin(self, t: float, path_id: str | None) -> None:
        from daemon.telemetry.live_coverage import LiveCoverage

        self._path_id = path_id
        self._runs += 1
        self._live = None
        shown: dict[str, Any] = {"state": "running", "run": self._runs, "path_id": path_id,
                                 "since_t": t}
        if path_id is None:
            shown.update(state="unavailable", error="no active path")
        else:
            try:
                model, width = self._field(path_id)
            except Exception as exc:  # whatever the path or its field: named, not raised
                shown.update(state="unavailable", error=f"{type(exc).__name__}: {exc}")
            else:
                if model is None:  # nothing to measure against: not shown
                    shown.update(state="none", error="the active path is not a coverage "
                                 "mission (its planner is not 'coverage')")
                else:
                    self._live = LiveCoverage(model, width)
                    shown["deck_width_m"] = width
        self._shown = shown

    def _field(self, path_id: str) -> tuple[Any, float]:
        """The active mission's field model (None: not a coverage mission) and deck width."""
        from daemon.planning.coverage.driven import mission_field

        text = (self._state_dir / "paths" / f"{path_id}.json").read_text(encoding="utf-8")
        planner = json.loads(text).get("planner") or {}
        info = planner.get("field")
        if isinstance(info, dict) and isinstance(info.get("source"), str) \
                and not Path(info["source"]).exists():
            local = self._state_dir / "fields" / Path(info["source"]).name
            if local.exists():
                planner = {**planner, "field": {**info, "source": str(local)}}
        model = mission_field(planner)
        return model, float(planner.get("deck_width_m", 0.0))

    def shown(self) -> dict[str, Any]:
        return self._shown


def serve(sock: socket.socket, runs: RunCoverage) -> None:
    """Read samples until the link closes; send the figures back at most every PUBLISH_S."""
    sent_t = -float("inf")
    while True:
        data = sock.recv(MESSAGE_BYTES)
        if not data:
            return
        message = pickle.loads(data)  # written by our own control process
        if message[0] != "sample":
            continue
        changed = runs.sample(*message[1:7])
        now = time.monotonic()
        if changed or now - sent_t >= PUBLISH_S:
            sent_t = now
            sock.send(encode(("figures", runs.shown())))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m daemon.service.coverage_process",
                                 description="mowerd's live coverage (started by its control"
                                 " process)")
    ap.add_argument("--ipc-fd", type=int, required=True)
    ap.add_argument("--state-dir", required=True)
    ap.add_argument("--nice", type=int, default=COVERAGE_NICE)
    add_log_options(ap)
    args = ap.parse_args(argv)
    begin_child(args, args.nice)  # the control process decides: EOF ends it
    sock = socket.socket(fileno=args.ipc_fd)
    with contextlib.suppress(OSError):  # a broken link: the control process is gone
        serve(sock, RunCoverage(args.state_dir))
    return 0


if __name__ == "__main__":
    sys.exit(main())
