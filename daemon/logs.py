"""Structured logging for mowerd (structlog).

``configure_logging()`` once at start-up, then ``get_logger(__name__)`` anywhere.
Output goes to stdout: one JSON object per line when stdout is not a TTY
(journald under systemd collects it), structlog's console renderer on a TTY.
Every event carries ``timestamp`` (ISO 8601, UTC), ``level``, ``logger`` and
``event``.

The logging rule: log one event per state change, fault, operator command or
I/O incident (port vanished, bus re-opened) -- never one event per loop
iteration at INFO or above.  Per-iteration values go to telemetry, not to the log.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

import structlog

LEVELS = ("debug", "info", "warning", "error", "critical")


class StdoutLogger:
    """structlog's output end: one line to the *current* ``sys.stdout`` per event.

    A closed or broken stdout (journald restarted, a pipe reader gone) drops the
    line and counts it in ``dropped`` instead of raising into the control loop:
    losing a log line must never stop the machine.
    """

    dropped = 0

    def msg(self, message: str) -> None:
        try:
            sys.stdout.write(message + "\n")
            sys.stdout.flush()
        except (OSError, ValueError):  # ValueError: write to a closed file
            StdoutLogger.dropped += 1

    debug = info = warning = warn = error = err = critical = exception = fatal = msg


def configure_logging(level: str = "info", force_json: bool | None = None) -> None:
    """Set up structlog.  ``force_json`` None: JSON unless stdout is a TTY."""
    if level not in LEVELS:
        raise ValueError(f"log level {level!r} is not one of {', '.join(LEVELS)}")
    as_json = (not sys.stdout.isatty()) if force_json is None else force_json
    renderer: Any = (structlog.processors.JSONRenderer() if as_json
                     else structlog.dev.ConsoleRenderer())
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.StackInfoRenderer(),
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(getattr(logging, level.upper())),
        logger_factory=lambda *_args: StdoutLogger(),
        cache_logger_on_first_use=False,
    )


def get_logger(name: str) -> Any:
    """A bound structlog logger whose events carry ``logger=name``."""
    return structlog.get_logger().bind(logger=name)
