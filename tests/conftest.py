"""Fixtures that several test modules use (the helpers they share are in helpers.py)."""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TextIO

import pytest
from hypothesis import settings
from service_rig import Rig, running_rig
from sil_rig import LongRun, long_run

from daemon.service.logs import _FORWARDER, flush_logging

# The suite gives one verdict per commit: property tests draw their examples from a fixed
# seed ("repeatable", the default). "explore" draws fresh ones on every run (make fuzz);
# "long" also raises the GNSS properties to 10,000 examples (tests/test_gnss_property.py).
# A failure found by exploring is kept as an @example, so that it is checked on every run.
settings.register_profile("repeatable", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.register_profile("long", derandomize=False, print_blob=True, max_examples=10_000,
                          deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))


@pytest.fixture(autouse=True)
def _library_logging_left_alone() -> Iterator[None]:
    """A daemon started in-process (configure_logging) forwards library ``logging`` records
    into its log sink, on stdout, for the rest of the process; a later test of a CLI command
    that parses its stdout (``--json``) must not get a python-can warning in it."""
    yield
    root = logging.getLogger()
    if _FORWARDER in root.handlers:
        root.removeHandler(_FORWARDER)


@pytest.fixture
def before_start() -> Callable[[Path], None] | None:
    """Called with tmp_path before the ``rig``'s service starts; a test parametrizes it."""
    return None


@pytest.fixture
def rig(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        before_start: Callable[[Path], None] | None) -> Iterator[Rig]:
    """The service and the plant running in ``tmp_path`` (service_rig.running_rig)."""
    with running_rig(tmp_path, monkeypatch, before_start) as r:
        yield r


@pytest.fixture
def full_pipe() -> Iterator[tuple[int, TextIO]]:
    """A pipe that nobody reads, already full: (read end, writable file of the write end).

    The test body makes it sys.stdout (pytest's capture re-installs its own
    sys.stdout between the setup and call phases).
    """
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        while True:
            os.write(w, b"\n" * 65536)
    except BlockingIOError:
        pass
    os.set_blocking(w, True)
    pipe = os.fdopen(w, "w")
    stdout = sys.stdout
    try:
        yield r, pipe
    finally:
        os.close(r)  # a writer still blocked gets EPIPE now
        flush_logging(10.0)
        sys.stdout = stdout
        pipe.close()


@pytest.fixture(scope="session")
def ten_minute_run() -> LongRun:
    """sil_rig.long_run(), once: tests/test_sil_long_run.py and test_sil_runtime.py share it
    (tens of seconds of CPU, the longest run of the suite)."""
    return long_run()
