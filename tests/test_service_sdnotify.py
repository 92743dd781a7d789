"""daemon.service.sdnotify against a real AF_UNIX datagram socket (path and abstract)."""

from __future__ import annotations

import os
import socket
import threading

import pytest
from helpers import wait_until

from daemon.service.sdnotify import notify, watchdog_interval
from hil.live import NotifyListener


@pytest.fixture
def receiver(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify.sock"
    sock.bind(str(path))
    sock.settimeout(2.0)
    yield sock, str(path)
    sock.close()


def test_ready_and_watchdog_reach_a_path_socket(receiver, monkeypatch):
    sock, path = receiver
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    assert notify("READY=1")
    assert notify("WATCHDOG=1\nSTATUS=following path abc")
    assert sock.recv(4096) == b"READY=1"
    assert sock.recv(4096) == b"WATCHDOG=1\nSTATUS=following path abc"


def test_abstract_namespace_socket(monkeypatch):
    name = f"mowerd-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(2.0)
        monkeypatch.setenv("NOTIFY_SOCKET", "@" + name)
        assert notify("STOPPING=1")
        assert sock.recv(4096) == b"STOPPING=1"


@pytest.mark.parametrize("value", [None, "", "relative/path", "/nonexistent/dir/notify.sock"])
def test_no_or_unusable_socket_returns_false(value, monkeypatch):
    if value is None:
        monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    else:
        monkeypatch.setenv("NOTIFY_SOCKET", value)
    assert notify("READY=1") is False


def test_unencodable_state_returns_false(receiver, monkeypatch):
    monkeypatch.setenv("NOTIFY_SOCKET", receiver[1])
    assert notify("STATUS=\udcff") is False


@pytest.mark.parametrize(
    ("usec", "pid", "expected"),
    [
        ("2000000", None, 2.0),
        ("500000", "self", 0.5),
        ("2000000", "1", None),  # meant for another process
        ("0", None, None),
        ("-5", None, None),
        ("abc", None, None),
        (None, None, None),
    ],
)
def test_watchdog_interval(usec, pid, expected, monkeypatch):
    for name, value in (("WATCHDOG_USEC", usec), ("WATCHDOG_PID", pid)):
        if value is None:
            monkeypatch.delenv(name, raising=False)
        else:
            monkeypatch.setenv(name, str(os.getpid()) if value == "self" else value)
    assert watchdog_interval() == expected


def test_a_closed_listener_has_stopped_reading_so_the_next_one_gets_every_datagram(
        tmp_path, monkeypatch):
    """The rigs' systemd end (hil.live.NotifyListener).  A listener closed while its thread
    still read let that read land on the next rig's socket (same descriptor) and swallow its
    READY=1 (a CI run's test_a_dead_control_process_is_restarted_and_the_loop_runs_on)."""
    for k in range(20):
        listener = NotifyListener(tmp_path / f"notify-{k}.sock")
        monkeypatch.setenv("NOTIFY_SOCKET", str(tmp_path / f"notify-{k}.sock"))
        assert notify("READY=1") and notify("WATCHDOG=1")
        wait_until("both datagrams", lambda: len(listener.notes) == 2)  # noqa: B023
        listener.close()
        assert listener.notes == ["READY=1", "WATCHDOG=1"]
        assert len(listener.arrivals("WATCHDOG=1")) == 1
        assert not [t for t in threading.enumerate() if t.name == "sd-notify"]
