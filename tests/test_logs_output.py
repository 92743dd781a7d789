"""daemon.service.logs: JSON lines shape, level filtering, console mode."""

from __future__ import annotations

import json
from datetime import datetime, timedelta

import pytest
import structlog

from daemon.service.logs import configure_logging, flush_logging, get_logger


@pytest.fixture(autouse=True)
def _reset_structlog():
    yield
    flush_logging()
    structlog.reset_defaults()


def _out(capsys) -> str:
    """stdout so far, once the output thread wrote every queued line."""
    assert flush_logging(10.0)
    return capsys.readouterr().out


def test_json_lines_shape(capsys) -> None:
    configure_logging("info", force_json=True)
    log = get_logger("daemon.core.loop")
    log.info("state_change", old="IDLE", new="ARMED")
    log.warning("fault", code="IMU_TIMEOUT", age_s=0.12)
    lines = _out(capsys).splitlines()
    assert len(lines) == 2
    first, second = (json.loads(line) for line in lines)
    assert first["event"] == "state_change" and first["old"] == "IDLE" and first["new"] == "ARMED"
    assert first["level"] == "info" and first["logger"] == "daemon.core.loop"
    ts = datetime.fromisoformat(first["timestamp"].replace("Z", "+00:00"))
    assert ts.utcoffset() == timedelta(0)
    assert second["level"] == "warning" and second["age_s"] == 0.12


def test_level_filters_debug(capsys) -> None:
    configure_logging("info", force_json=True)
    get_logger("x").debug("per_iteration", i=1)
    assert _out(capsys) == ""
    configure_logging("debug", force_json=True)
    get_logger("x").debug("per_iteration", i=1)
    assert json.loads(_out(capsys))["i"] == 1


def test_exception_is_rendered_into_the_json(capsys) -> None:
    configure_logging("info", force_json=True)
    try:
        raise OSError("port vanished")
    except OSError:
        get_logger("drivers.gnss").exception("gnss_port_error")
    rec = json.loads(_out(capsys))
    assert rec["level"] == "error" and "port vanished" in rec["exception"]


def test_console_renderer_when_not_json(capsys) -> None:
    configure_logging("info", force_json=False)
    get_logger("x").info("hello", a=1)
    out = _out(capsys)
    assert "hello" in out and "a" in out
    with pytest.raises(json.JSONDecodeError):
        json.loads(out)


def test_non_tty_defaults_to_json(capsys) -> None:
    configure_logging("info")  # capsys stdout is not a TTY
    get_logger("x").info("hello")
    assert json.loads(_out(capsys))["event"] == "hello"


def test_bad_level_is_rejected() -> None:
    with pytest.raises(ValueError, match="verbose"):
        configure_logging("verbose")


