"""daemon.service.control_process.ControlLink, the loop's end: bounded batches, cancels, garbage."""

from __future__ import annotations

import pickle
import socket

from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.service.control_process import ControlLink, ipc_pair
from daemon.service.logs import get_logger


def _linked() -> tuple[ControlLink, socket.socket]:
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    link = ControlLink(listener, log=get_logger("test"))
    loop_end, child_end = ipc_pair()
    link._sock = loop_end  # as start() leaves it, without a child process
    return link, child_end


def _send(sock: socket.socket, *message) -> None:
    sock.send(pickle.dumps(message))


def test_poll_reads_a_bounded_batch_and_drops_cancelled_requests_but_not_stops():
    link, child = _linked()
    _send(child, "cmd", 1, "start", 10.0, "uid=1")
    _send(child, "cmd", 2, "stop", 10.0, "uid=1")
    _send(child, "cancel", 1)
    _send(child, "cancel", 2)
    for rid in range(3, 10):
        _send(child, "cmd", rid, "pause", 10.0, "uid=2")
    first = link.poll(0.0, max_messages=6)
    assert [(r.rid, r.arg) for r in first] == [(2, "stop"), (3, "pause"), (4, "pause")]
    assert [r.rid for r in link.poll(0.0, max_messages=6)] == [5, 6, 7, 8, 9]
    assert link.poll(0.0) == []
    assert link.counters["cancelled"] == 1


def test_a_closed_child_end_schedules_a_restart_without_raising():
    link, child = _linked()
    child.close()
    assert link.poll(5.0) == []
    assert link.counters["exits"] == 1 and link._restart_at is not None


@settings(max_examples=100, deadline=None)
@given(st.lists(st.binary(min_size=1, max_size=200) | st.builds(
    lambda *m: pickle.dumps(m), st.sampled_from(["cmd", "set_path", "cancel", "ready", "x"]),
    st.integers() | st.text(max_size=5) | st.none()), min_size=1, max_size=20))
def test_garbage_from_the_child_is_counted_never_raised(messages):
    link, child = _linked()
    for data in messages:
        child.send(data)
    requests = link.poll(0.0, max_messages=len(messages))
    assert len(requests) + link.counters["bad_messages"] <= len(messages)
    link._sock.close()
    child.close()
