"""The operator's commands: one vocabulary for the control socket, the service, the core and
mowerctl.

A member's value is the ``"cmd"`` of a control-socket request and the name of its mowerctl
sub-command.  :data:`LOOP_COMMANDS` are decided by the control loop
(:meth:`daemon.core.loop.GuidanceCore.request`), :data:`PATH_COMMANDS` by the path store (in
the control process's worker); ``status`` is answered from the loop's published status.
"""

from __future__ import annotations

from enum import StrEnum


class OperatorCommand(StrEnum):
    STATUS = "status"
    PATHS = "paths"
    UPLOAD = "upload"
    SELECT = "select"
    START = "start"
    PAUSE = "pause"
    RESUME = "resume"
    STOP = "stop"
    RESET = "reset"
    ALIGN = "align"  # start with the alignment creep (single antenna, no heading yet)


_C = OperatorCommand
LOOP_COMMANDS = frozenset({_C.START, _C.PAUSE, _C.RESUME, _C.STOP, _C.RESET, _C.ALIGN})
PATH_COMMANDS = frozenset({_C.PATHS, _C.UPLOAD, _C.SELECT})
_VALUES = frozenset(c.value for c in OperatorCommand)


def expected(commands: frozenset[OperatorCommand] | None = None) -> str:
    """``"expected one of status, paths, ..."``: the valid ones (all, or ``commands``), in
    the enum's order."""
    valid = [c.value for c in OperatorCommand if commands is None or c in commands]
    return "expected one of " + ", ".join(valid)


def parse_command(value: object, commands: frozenset[OperatorCommand] | None = None
                  ) -> OperatorCommand:
    """``value`` as a command (of ``commands``, if given); ValueError naming the valid ones."""
    if isinstance(value, str) and value in _VALUES:
        command = OperatorCommand(value)
        if commands is None or command in commands:
            return command
    raise ValueError(f"unknown command {str(value)[:40]!r}; {expected(commands)}")
