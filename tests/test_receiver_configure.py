"""``mowerctl receiver configure`` against a pty standing in for a ZED-F9P: the bytes it
writes are parsed back by pyubx2, the receiver's ACK / NAK / silence decide the exit."""

from __future__ import annotations

import io
import os
import pty
import select
import threading
import tty
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from pyubx2 import GET, SET, UBXMessage, UBXReader

from daemon.cli import main
from daemon.cli.receiver import configuration


class FakeF9P:
    """Reads UBX from the pty's far end, keeps every CFG-VALSET, answers each with
    ``answers[i]`` ("ack", "nak" or "none"; "ack" once they run out)."""

    def __init__(self, answers: tuple[str, ...] = ()) -> None:
        self.master, self.slave = pty.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        self.link = os.ttyname(self.slave)
        self.answers = list(answers)
        self.raw = bytearray()
        self.messages: list[UBXMessage] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        pending = b""
        while not self.stop.is_set():
            if not select.select([self.master], [], [], 0.05)[0]:
                continue
            try:
                data = os.read(self.master, 4096)
            except OSError:
                return
            self.raw += data
            pending += data
            while len(pending) >= 8 and pending.startswith(b"\xb5\x62"):
                size = 8 + int.from_bytes(pending[4:6], "little")
                if len(pending) < size:
                    break
                frame, pending = pending[:size], pending[size:]
                msg = UBXReader.parse(frame, msgmode=SET)
                self.messages.append(msg)
                answer = self.answers.pop(0) if self.answers else "ack"
                if answer != "none":
                    reply = UBXMessage("ACK", "ACK-ACK" if answer == "ack" else "ACK-NAK", GET,
                                       clsID=0x06, msgID=0x8A)
                    # NMEA noise first, as a receiver sends it between its answers
                    os.write(self.master, b"$GNGGA,,,,,,0,00,99.99,,,,,,*56\r\n"
                             + reply.serialize())

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        os.close(self.master)
        os.close(self.slave)


@contextmanager
def f9p(*answers: str) -> Iterator[FakeF9P]:
    fake = FakeF9P(answers)
    try:
        yield fake
    finally:
        fake.close()


def _values(msg: UBXMessage) -> dict[str, int]:
    return {k: v for k, v in vars(msg).items() if k.startswith("CFG_")}


def test_configure_sends_what_mowerd_and_mowerd_ntrip_need(
        capsys: pytest.CaptureFixture[str]) -> None:
    with f9p() as fake:
        assert main(["receiver", "configure", "--port", fake.link, "--timeout", "10"]) == 0
    sent = [_values(m) for m in fake.messages]
    assert all(m.identity == "CFG-VALSET" for m in fake.messages)
    assert all((m.ram, m.bbr, m.flash) == (1, 1, 1) for m in fake.messages)
    assert sent == [dict(items) for _, items in configuration()]
    merged = {k: v for d in sent for k, v in d.items()}
    assert merged["CFG_RATE_MEAS"] == 100 and merged["CFG_RATE_NAV"] == 1  # 10 Hz
    for m in ("GGA", "RMC", "VTG", "GST"):
        assert merged[f"CFG_MSGOUT_NMEA_ID_{m}_USB"] == 1
    assert merged["CFG_MSGOUT_NMEA_ID_GSV_USB"] == 0
    assert merged["CFG_UART2INPROT_RTCM3X"] == 1
    assert merged["CFG_MSGOUT_NMEA_ID_GGA_UART2"] == 10  # every 10th epoch: 1 Hz
    assert merged["CFG_MSGOUT_NMEA_ID_RMC_UART2"] == 0
    out = capsys.readouterr().out
    assert out.count(": ACK") == len(sent)


def test_uart1_output_sets_its_baud_rate_last() -> None:
    plan = configuration(output="uart1", rate_hz=5.0, output_baud=230400, gga_interval_s=2)
    assert plan[-1] == ("UART1 baud rate", [("CFG_UART1_BAUDRATE", 230400)])
    merged = {k: v for _, items in plan for k, v in items}
    assert merged["CFG_RATE_MEAS"] == 200 and merged["CFG_MSGOUT_NMEA_ID_GGA_UART2"] == 10
    assert merged["CFG_MSGOUT_NMEA_ID_GGA_UART1"] == 1


def test_dry_run_prints_messages_pyubx2_reads_back(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["receiver", "configure", "--dry-run", "--layers", "ram"]) == 0
    lines = capsys.readouterr().out.splitlines()
    frames = bytes.fromhex("".join(ln for ln in lines if ln and ln[0] in "0123456789abcdef"))
    parsed = [msg for _, msg in UBXReader(io.BytesIO(frames), msgmode=SET)]
    assert [_values(m) for m in parsed] == [dict(items) for _, items in configuration()]
    assert all((m.ram, m.bbr, m.flash) == (1, 0, 0) for m in parsed)


def test_a_nak_names_the_refused_message(capsys: pytest.CaptureFixture[str]) -> None:
    with f9p("ack", "nak") as fake:
        assert main(["receiver", "configure", "--port", fake.link, "--timeout", "10"]) == 1
    assert len(fake.messages) == 2  # nothing sent after the refusal
    assert "refused (ACK-NAK) NMEA for mowerd on USB" in capsys.readouterr().err


def test_silence_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    with f9p("none") as fake:
        assert main(["receiver", "configure", "--port", fake.link, "--timeout", "0.5"]) == 3
    err = capsys.readouterr().err
    assert "no answer to navigation rate and NMEA format" in err and "baud" in err


@pytest.mark.parametrize(("argv", "message"), [
    (["--rate-hz", "30"], "--rate-hz"), (["--rate-hz", "3"], "whole number of milliseconds"),
    (["--layers", "rom"], "--layers"), ([], "needs --port")])
def test_bad_arguments(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["receiver", "configure", *argv]) == 2
    assert message in capsys.readouterr().err
