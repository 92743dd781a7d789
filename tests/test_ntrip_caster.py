"""mowerd-ntrip against real casters on localhost, fed real RTCM3 (tests/ntrip_rig.py).

pygnssutils' gnssserver (NTRIP 1 and 2) and RTKLIB's str2str (NTRIP 1; its mount point's
STR record asks for NMEA, and it relays what a client sends back to its input, so the
GGA is seen arriving at the caster).  The client runs as its own process; the receiver is
a pty.  str2str comes from Debian's rtklib (hil/vm/install-deps.sh): its tests are skipped
only where it is missing and CI is unset.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from ntrip_rig import STR2STR, delivered_exactly, gga, rig, wait_for

from drivers.gnss.corrections import STALE_AFTER_S, read_state
from drivers.gnss.framer import NmeaFramer
from hil.plant.rtcm import parse_all

needs_str2str = pytest.mark.skipif(STR2STR is None and not os.environ.get("CI"),
                                   reason="str2str (Debian package rtklib) not installed")
FRAMES = 40  # frames to see before a byte-exact verdict


def _frames(data: bytes) -> int:
    """Complete CRC-valid RTCM3 frames in ``data`` (a partial last one is not counted)."""
    framer = NmeaFramer()
    framer.feed(data)
    return framer.counters.rtcm_frames


def _whole(data: bytes) -> bytes:
    """``data`` up to its last complete frame, for pyrtcm (which reads whole frames only)."""
    end = pos = 0
    while pos + 3 <= len(data):
        pos += (((data[pos + 1] & 0x03) << 8) | data[pos + 2]) + 6
        if pos <= len(data):
            end = pos
    return data[:end]


@pytest.mark.parametrize("version", ["1.0", "2.0"])
def test_gnssserver_stream_reaches_the_receiver_byte_exact(tmp_path: Path, version: str) -> None:
    with rig(tmp_path, "gnssserver", version=version) as (source, _caster, receiver, client):
        wait_for("RTCM3 frames at the receiver",
                 lambda: _frames(receiver.snapshot()) >= FRAMES, log=client.log)
        got = receiver.snapshot()
        assert delivered_exactly(source, got), client.log()
        assert len(parse_all(_whole(got))) >= FRAMES  # pyrtcm reads every frame
        state = wait_for("the state file", lambda: client.state().get("rtcm_frames", 0) > 0
                         and client.state())
        assert state["state"] == "streaming" and state["ntrip_version"] == version
        assert state["last_rtcm"] is not None and state["rtcm_bad_crc"] == 0
        table = client.event("ntrip_sourcetable")
        assert table is not None and table["nmea"] is False and table["gga"] is False
        assert state["gga_sent"] == 0  # gnssserver's STR record does not ask for NMEA
        streaming = client.event("ntrip_streaming")
        assert streaming is not None and streaming["caster"].endswith("/pygnssutils")
        shown = read_state(str(client.state_file), time.monotonic())  # what mowerd shows
        assert shown["state"] == "streaming" and shown["age_s"] is not None
        assert shown["status_age_s"] < STALE_AFTER_S
    assert client.proc is not None and client.proc.returncode == 0
    assert "Traceback" not in client.err.read_text()


@needs_str2str
@pytest.mark.parametrize("client_version", ["1.0", "2.0"])
def test_str2str_asks_for_gga_and_gets_the_receivers(tmp_path: Path, client_version: str) -> None:
    sentence = gga(0.12345)
    with rig(tmp_path, "str2str", version="1.0", client_version=client_version,
             send_gga=sentence) as (source, _caster, receiver, client):
        wait_for("the receiver's GGA relayed by the caster",
                 lambda: sentence in bytes(source.upstream), log=client.log)
        wait_for("RTCM3 frames at the receiver",
                 lambda: _frames(receiver.snapshot()) >= FRAMES, log=client.log)
        assert delivered_exactly(source, receiver.snapshot()), client.log()
        table = client.event("ntrip_sourcetable")
        assert table is not None and table["nmea"] is True
        state = wait_for("GGA counted", lambda: client.state().get("gga_sent", 0) >= 1
                         and client.state())
        assert state["gga_source"] == "receiver"
        # everything upstream is whole GGA sentences, the receiver's own
        lines = [ln for ln in bytes(source.upstream).split(b"\r\n") if ln]
        assert lines and all(ln + b"\r\n" == sentence for ln in lines)


@needs_str2str
def test_fixed_position_until_the_receiver_has_one(tmp_path: Path) -> None:
    with rig(tmp_path, "str2str", version="1.0", fixed=(52.0, 5.0)) as (source, *_rest, client):
        wait_for("a GGA at the caster", lambda: b"GGA," in bytes(source.upstream), log=client.log)
        line = bytes(source.upstream).split(b"\r\n")[0].decode()
        assert line.startswith("$GPGGA,") and ",5200.0000000,N,00500.0000000,E,1," in line
        assert client.state()["gga_source"] == "fixed"


@pytest.mark.parametrize("kind", ["gnssserver", pytest.param("str2str", marks=needs_str2str)])
def test_reconnects_after_the_caster_restarts(tmp_path: Path, kind: str) -> None:
    version = "1.0"
    with rig(tmp_path, kind, version=version) as (source, caster, receiver, client):
        wait_for("frames before the restart", lambda: _frames(receiver.snapshot()) >= 10,
                 log=client.log)
        caster.stop()
        wait_for("the client sees the caster gone",
                 lambda: client.state().get("state") in ("waiting", "connecting")
                 and client.state().get("reason") in ("caster_closed", "unreachable", None)
                 and client.state().get("state") != "streaming", log=client.log)
        before = len(receiver.snapshot())
        caster.start()
        state = wait_for("streaming again", lambda: client.state().get("connects", 0) >= 2
                         and client.state().get("state") == "streaming"
                         and client.state(), log=client.log)
        wait_for("frames after the restart",
                 lambda: _frames(receiver.snapshot()[before:]) >= FRAMES, log=client.log)
        assert delivered_exactly(source, receiver.snapshot()[before:]), client.log()
        events = [e["event"] for e in client.events()]
        assert "ntrip_caster_closed" in events or "ntrip_caster_unreachable" in events
        assert events.count("ntrip_streaming") >= 2 and state["connects"] >= 2
    assert "Traceback" not in client.err.read_text() + client.out.read_text()


@needs_str2str
def test_a_silent_stream_is_reconnected(tmp_path: Path) -> None:
    with rig(tmp_path, "str2str", version="1.0") as (source, _caster, receiver, client):
        wait_for("frames", lambda: _frames(receiver.snapshot()) >= 10, log=client.log)
        source.paused.set()  # the caster stays up, its base station goes quiet
        event = wait_for("ntrip_no_data", lambda: client.event("ntrip_no_data"), log=client.log)
        assert "no data from the caster for 5 s" in event["error"]
        source.paused.clear()
        before = len(receiver.snapshot())
        wait_for("streaming again", lambda: client.state().get("connects", 0) >= 2
                 and _frames(receiver.snapshot()[before:]) >= 10, log=client.log)
        assert delivered_exactly(source, receiver.snapshot()[before:])


@pytest.mark.parametrize(("kind", "version"), [
    ("gnssserver", "1.0"), ("gnssserver", "2.0"),
    pytest.param("str2str", "1.0", marks=needs_str2str)])
def test_bad_credentials_are_a_clear_event(tmp_path: Path, kind: str, version: str) -> None:
    with rig(tmp_path, kind, version=version, caster_password="other") as (*_r, receiver, client):
        event = wait_for("ntrip_unauthorized", lambda: client.event("ntrip_unauthorized"),
                         log=client.log)
        assert event["level"] == "error" and "'mower'" in event["error"]
        assert str(client.credentials) in event["error"] and "401" in event["error"]
        assert "s3cret" not in client.out.read_text()  # never the password
        state = wait_for("waiting, unauthorized",
                         lambda: client.state().get("reason") == "unauthorized" and client.state())
        assert state["state"] == "waiting" and state["rtcm_bytes"] == 0
        assert receiver.snapshot() == b""
    assert client.proc is not None and client.proc.returncode == 0
    assert "Traceback" not in client.err.read_text() + client.out.read_text()


def test_unknown_mount_point_lists_what_the_caster_offers(tmp_path: Path) -> None:
    with rig(tmp_path, "gnssserver", version="2.0", gga="always") as (_s, caster, _r, client):
        client.stop()
        client.config.write_text(client.config.read_text().replace(
            'mountpoint = "pygnssutils"', 'mountpoint = "NOPE"'))
        client.start()
        event = wait_for("ntrip_mountpoint_unknown",
                         lambda: client.event("ntrip_mountpoint_unknown"), log=client.log)
        assert "'NOPE'" in event["error"] and "pygnssutils" in event["error"]
        assert caster.proc is not None


def test_dead_caster_is_a_clear_event_and_the_client_keeps_trying(tmp_path: Path) -> None:
    with rig(tmp_path, "gnssserver") as (_s, caster, _r, client):
        caster.stop()
        client.stop()
        client.start()
        event = wait_for("ntrip_caster_unreachable",
                         lambda: client.event("ntrip_caster_unreachable"), log=client.log)
        assert event["level"] == "warning" and "refused" in event["error"]
        assert event["retry_in_s"] > 0
        wait_for("waiting with a back-off", lambda: client.state().get("reason") == "unreachable"
                 and client.state().get("retry_in_s") is not None)
        assert client.proc is not None and client.proc.poll() is None  # still running
    assert "Traceback" not in client.err.read_text() + client.out.read_text()


def test_world_readable_credentials_are_refused(tmp_path: Path) -> None:
    with rig(tmp_path, "gnssserver", credentials_mode=0o644) as (*_r, client):
        assert client.proc is not None
        assert client.proc.wait(timeout=30) == 2
        err = client.err.read_text()
        assert "readable or writable by every user" in err and "chmod 600" in err
        assert "Traceback" not in err
        assert client.event("ntrip_credentials_refused") is not None
