"""One vocabulary of operator commands: the socket, the service, the core and mowerctl."""

from __future__ import annotations

import json

import pytest

from daemon import cli
from daemon.commands import LOOP_COMMANDS, PATH_COMMANDS, OperatorCommand, parse_command
from daemon.config import Config
from daemon.core.loop import GuidanceCore
from daemon.recording.replay import ReadCounts, ReplayBus, ReplayGnss
from daemon.service.control_socket import parse_request

ALL = "status, paths, upload, select, start, pause, resume, stop, reset, align"


def test_every_command_is_served_by_the_loop_the_store_or_the_status() -> None:
    assert LOOP_COMMANDS | PATH_COMMANDS | {OperatorCommand.STATUS} == set(OperatorCommand)
    assert not LOOP_COMMANDS & PATH_COMMANDS


@pytest.mark.parametrize("value", ["launch", "", "STOP", 3, None, ["stop"]])
def test_an_unknown_command_is_named_with_the_valid_ones(value: object) -> None:
    with pytest.raises(ValueError, match=f"^unknown command .*; expected one of {ALL}$"):
        parse_command(value)
    with pytest.raises(ValueError, match=f"expected one of {ALL}$"):
        parse_request(json.dumps({"cmd": value}).encode())


def test_a_request_line_carries_the_enum() -> None:
    request = parse_request(b'{"cmd": "stop"}')
    assert request["cmd"] is OperatorCommand.STOP


def test_the_core_refuses_what_is_not_a_loop_command_naming_its_own() -> None:
    core = GuidanceCore(Config(), ReplayBus(), ReplayGnss(iter(()), ReadCounts(), base_s=0.0))
    reply = core.request(OperatorCommand.STATUS, 0.0)
    assert reply == {"ok": False, "error": "unknown command 'status'; expected one of "
                     "start, pause, resume, stop, reset, align"}
    assert core.request(OperatorCommand.PAUSE, 0.0)["error"] == "pause refused: state IDLE"


def test_mowerctl_has_a_sub_command_per_operator_command() -> None:
    ctl = {name for name, module in cli.COMMANDS.items() if module == "ctl"}
    assert ctl == {c.value for c in OperatorCommand}
    for command in OperatorCommand:
        argv = [command.value, *(["x"] if command in PATH_COMMANDS - {OperatorCommand.PATHS}
                                 else [])]
        assert cli.build_parser(argv).parse_args(argv).func.__module__ == "daemon.cli.ctl"
