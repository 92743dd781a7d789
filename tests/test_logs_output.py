"""daemon.logs: JSON lines shape, level filtering, console mode."""

from __future__ import annotations

import json
from datetime import datetime, timedelta

import pytest
import structlog

from daemon.logs import configure_logging, get_logger


@pytest.fixture(autouse=True)
def _reset_structlog():
    yield
    structlog.reset_defaults()


def test_json_lines_shape(capsys) -> None:
    configure_logging("info", force_json=True)
    log = get_logger("daemon.runtime")
    log.info("state_change", old="IDLE", new="ARMED")
    log.warning("fault", code="IMU_TIMEOUT", age_s=0.12)
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2
    first, second = (json.loads(line) for line in lines)
    assert first["event"] == "state_change" and first["old"] == "IDLE" and first["new"] == "ARMED"
    assert first["level"] == "info" and first["logger"] == "daemon.runtime"
    ts = datetime.fromisoformat(first["timestamp"].replace("Z", "+00:00"))
    assert ts.utcoffset() == timedelta(0)
    assert second["level"] == "warning" and second["age_s"] == 0.12


def test_level_filters_debug(capsys) -> None:
    configure_logging("info", force_json=True)
    get_logger("x").debug("per_iteration", i=1)
    assert capsys.readouterr().out == ""
    configure_logging("debug", force_json=True)
    get_logger("x").debug("per_iteration", i=1)
    assert json.loads(capsys.readouterr().out)["i"] == 1


def test_exception_is_rendered_into_the_json(capsys) -> None:
    configure_logging("info", force_json=True)
    try:
        raise OSError("port vanished")
    except OSError:
        get_logger("drivers.gnss").exception("gnss_port_error")
    rec = json.loads(capsys.readouterr().out)
    assert rec["level"] == "error" and "port vanished" in rec["exception"]


def test_console_renderer_when_not_json(capsys) -> None:
    configure_logging("info", force_json=False)
    get_logger("x").info("hello", a=1)
    out = capsys.readouterr().out
    assert "hello" in out and "a" in out
    with pytest.raises(json.JSONDecodeError):
        json.loads(out)


def test_non_tty_defaults_to_json(capsys) -> None:
    configure_logging("info")  # capsys stdout is not a TTY
    get_logger("x").info("hello")
    assert json.loads(capsys.readouterr().out)["event"] == "hello"


def test_bad_level_is_rejected() -> None:
    with pytest.raises(ValueError, match="verbose"):
        configure_logging("verbose")


def test_a_closed_stdout_drops_the_line_instead_of_raising(monkeypatch) -> None:
    import io

    from daemon.logs import StdoutLogger, configure_logging, get_logger

    configure_logging("info", force_json=True)
    closed = io.StringIO()
    closed.close()
    monkeypatch.setattr("sys.stdout", closed)
    before = StdoutLogger.dropped
    get_logger("t").info("state_change", to_state="FAULT")  # must not raise
    assert StdoutLogger.dropped == before + 1
