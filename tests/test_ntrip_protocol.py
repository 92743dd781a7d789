"""The NTRIP protocol pieces (drivers/gnss/ntrip.py), the credentials file and the published
state: examples from real casters, and hypothesis garbage for every parser (a parser
returns a value or raises NtripProtocolError, nothing else)."""

from __future__ import annotations

import base64
import dataclasses
import json
import os
import tempfile
from datetime import UTC, datetime
from pathlib import Path

import pynmea2
import pytest
from helpers import unit_keys
from hypothesis import example, given, settings
from hypothesis import strategies as st

from daemon.credentials import CredentialsError, credentials_path, read_credentials
from daemon.ntrip.client import Backoff
from drivers.gnss import ntrip
from drivers.gnss.corrections import MAX_STATE_BYTES, CorrectionState, read_state
from drivers.gnss.ntrip import Dechunker, NtripProtocolError, parse_head, parse_sourcetable
from hil.plant.rtcm import encode, parse_all, station_stream

RTCM = b"".join(station_stream(3))

# --------------------------------------------------------------------------- requests


def test_v2_request_carries_version_host_and_gga_header() -> None:
    gga = b"$GPGGA,1*00\r\n"
    req = ntrip.request("caster.example", 2101, "MNT", version="2.0", agent="a/1",
                        user="u", password="p:w", gga=gga).decode()
    head, _, body = req.partition("\r\n\r\n")
    lines = head.split("\r\n")
    assert lines[0] == "GET /MNT HTTP/1.1"
    assert "Host: caster.example:2101" in lines and "Ntrip-Version: Ntrip/2.0" in lines
    assert f"Authorization: Basic {base64.b64encode(b'u:p:w').decode()}" in lines
    assert "Ntrip-GGA: $GPGGA,1*00" in lines and body == ""


def test_v1_request_sends_gga_after_the_head() -> None:
    req = ntrip.request("h", 2101, "MNT", version="1.0", agent="a", user="u", password="p",
                        gga=b"$GPGGA,1*00\r\n")
    head, _, body = req.partition(b"\r\n\r\n")
    assert head.startswith(b"GET /MNT HTTP/1.0\r\n") and b"Ntrip-Version" not in head
    assert body == b"$GPGGA,1*00\r\n"


@pytest.mark.parametrize("mount", ["a b", "a/b", "x\r\nEvil: 1"])
def test_request_refuses_a_mount_point_that_would_break_the_line(mount: str) -> None:
    with pytest.raises(ValueError, match="mountpoint"):
        ntrip.request("h", 1, mount, version="2.0", agent="a")


# --------------------------------------------------------------------------- heads


@pytest.mark.parametrize(("raw", "protocol", "code", "stream", "table"), [
    (b"ICY 200 OK\r\n\xd3\x00", "ICY", 200, True, False),  # RTKLIB: the stream right after
    (b"ICY 200 OK\r\n\r\n\xd3", "ICY", 200, True, False),  # pygnssutils
    (b"HTTP/1.1 200 OK\r\nNtrip-Version: Ntrip/2.0\r\nContent-Type: gnss/data\r\n"
     b"Transfer-Encoding: chunked\r\n\r\n", "HTTP/1.1", 200, True, False),
    (b"HTTP/1.1 200 OKNtrip-Version: Ntrip/2.0\r\nContent-Type: gnss/data\r\n\r\n",
     "HTTP/1.1", 200, True, False),  # pygnssutils 1.3.1 forgets a CRLF
    (b"SOURCETABLE 200 OK\r\nContent-Type: text/plain\r\n\r\nSTR;", "SOURCETABLE", 200,
     False, True),
    (b"HTTP/1.1 200 OK\r\nContent-Type: gnss/sourcetable\r\n\r\n", "HTTP/1.1", 200,
     False, True),
    (b"HTTP/1.1 401 Unauthorized\r\nWWW-Authenticate: Basic realm=\"/M\"\r\n\r\n",
     "HTTP/1.1", 401, False, False),
    (b"HTTP/1.1 200 OK\r\nContent-Type: text/html\r\n\r\n<html>", "HTTP/1.1", 200, False,
     False),
])
def test_heads_of_real_casters(raw: bytes, protocol: str, code: int, stream: bool,
                               table: bool) -> None:
    found = parse_head(raw)
    assert found is not None
    head, used = found
    assert (head.protocol, head.code, head.is_stream, head.is_sourcetable) == \
        (protocol, code, stream, table)
    assert raw[:used].endswith(b"\n") and b"\xd3" not in raw[:used]


def test_head_decided_only_when_complete() -> None:
    raw = b"HTTP/1.1 200 OK\r\nContent-Type: gnss/data\r\n\r\n"
    for cut in range(len(raw)):
        assert parse_head(raw[:cut]) is None
    assert parse_head(b"ICY 200 OK\r\n") is None  # the byte after decides
    found = parse_head(b"ICY 200 OK\r\n", final=True)
    assert found is not None and found[1] == 12


def test_refusal_status_line_alone_at_close_is_a_head() -> None:
    found = parse_head(b"HTTP/1.0 401 Unauthorized\r\n", final=True)  # RTKLIB
    assert found is not None and found[0].code == 401


@pytest.mark.parametrize("raw", [b"\xd3\x00\x13\r\n", b"GARBAGE 200 OK\r\n",
                                 b"HTTP/1.1 2000 OK\r\n", b"HTTP/1.1 200 OK\r\nno colon\r\n",
                                 b"X" * (ntrip.MAX_HEAD_BYTES + 1)])
def test_not_ntrip_is_a_protocol_error(raw: bytes) -> None:
    with pytest.raises(NtripProtocolError):
        parse_head(raw)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.booleans())
def test_head_parser_on_garbage(data: bytes, final: bool) -> None:
    try:
        found = parse_head(data, final=final)
    except NtripProtocolError:
        return
    if found is not None:
        assert 0 < found[1] <= len(data)


_HEAD_BYTES = st.sampled_from([b"ICY 200 OK", b"HTTP/1.1 200 OK", b"SOURCETABLE 200 OK",
                               b"\r\n", b"\n", b"Content-Type: gnss/data", b":", b" ", b"\xd3",
                               b"HTTP/1.0 401 x", b"Transfer-Encoding: chunked"])


@settings(max_examples=300, deadline=None)
@given(st.lists(_HEAD_BYTES, max_size=12), st.booleans())
def test_head_parser_on_near_heads(parts: list[bytes], final: bool) -> None:
    data = b"".join(parts)
    try:
        found = parse_head(data, final=final)
    except NtripProtocolError:
        return
    if found is not None and not final:  # decided: the same with more bytes after it
        again = parse_head(data + b"\xd3\x00", final=final)
        assert again is not None and again[0] == found[0]


# --------------------------------------------------------------------------- chunked


def _chunked(payload: bytes, sizes: list[int]) -> bytes:
    out, pos = b"", 0
    for n in sizes:
        piece = payload[pos:pos + n]
        pos += len(piece)
        if piece:
            out += b"%x\r\n" % len(piece) + piece + b"\r\n"
    if pos < len(payload):
        out += b"%X;ext=1\r\n" % (len(payload) - pos) + payload[pos:] + b"\r\n"
    return out + b"0\r\n\r\n"


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=3000), st.lists(st.integers(1, 700), max_size=8),
       st.lists(st.integers(1, 300), max_size=20))
def test_dechunker_restores_the_payload_whatever_the_split(payload: bytes, sizes: list[int],
                                                           cuts: list[int]) -> None:
    wire = _chunked(payload, sizes)
    d, out, pos = Dechunker(), b"", 0
    for n in [*cuts, len(wire)]:
        out += d.feed(wire[pos:pos + n])
        pos += n
    assert out == payload and d.done


def test_dechunker_keeps_rtcm_byte_exact() -> None:
    d = Dechunker()
    assert b"".join(d.feed(bytes([b])) for b in _chunked(RTCM, [100, 1, 333])) == RTCM


@pytest.mark.parametrize("wire", [b"zz\r\n", b"5\r\nabcdeXY", b"1\r\na\r\n0\r\n\r\nextra",
                                  b"1" * 300, b"123456789\r\n"])
def test_dechunker_refuses_broken_coding(wire: bytes) -> None:
    with pytest.raises(NtripProtocolError):
        Dechunker().feed(wire)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=64) | st.sampled_from([b"\r\n", b"0\r\n", b"a\r\n", b";"]),
                max_size=12))
def test_dechunker_on_garbage(parts: list[bytes]) -> None:
    d = Dechunker()
    try:
        total = sum(len(d.feed(p)) for p in parts)
    except NtripProtocolError:
        return
    assert total <= sum(map(len, parts))


# --------------------------------------------------------------------------- sourcetable

TABLE = """CAS;caster.example;2101;Example;Org;0;NLD;52.0;5.0;0.0.0.0;0;http://x\r
NET;EX;Org;B;N;http://x;none;x@example;none\r
STR;VRS32;Utrecht;RTCM 3.2;1005(10),1074(1);2;GPS+GAL;EX;NLD;52.09;5.12;1;1;Trimble;none;B;N;2400;\r
STR;BASE1;Base;RTCM 3.3;1005(5);2;GPS;EX;NLD;52.00;5.00;0;0;sim;none;N;N;2400\r
STR;BROKEN;only;four\r
ENDSOURCETABLE\r
"""


def test_sourcetable_records() -> None:
    t = parse_sourcetable(TABLE)
    assert [m.name for m in t.mountpoints] == ["VRS32", "BASE1"]
    vrs = t.find("VRS32")
    assert vrs is not None and vrs.nmea and vrs.network_solution and vrs.lat_deg == 52.09
    base = t.find("BASE1")
    assert base is not None and not base.nmea and base.authentication == "N"
    assert (t.casters, t.networks, t.bad_lines, t.complete) == (1, 1, 1, True)
    assert t.find("NOPE") is None


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=600) | st.lists(
    st.sampled_from(["STR", ";", "1", "0", "nan", "inf", "1e999", "\r\n", "ENDSOURCETABLE",
                     "CAS", "NET", "x", "-91", "\u00e9"]), max_size=60).map("".join))
def test_sourcetable_on_garbage(text: str) -> None:
    t = parse_sourcetable(text)  # never raises
    for m in t.mountpoints:
        assert m.name and (m.lat_deg is None or abs(m.lat_deg) <= 90)


# --------------------------------------------------------------------------- GGA upstream


def test_nmea_line_restores_the_checksum() -> None:
    text = "$GNGGA,101500.00,5200.00000,N,00500.00000,E,4,12,0.7,45.0,M,47.0,M,1.0,0000"
    wire = ntrip.nmea_line(text)
    sentence = pynmea2.parse(wire.decode().strip(), check=True)
    assert wire == f"{text}*{pynmea2.NMEASentence.checksum(text[1:]):02X}\r\n".encode()
    assert sentence.gps_qual == 4


def test_fixed_gga_parses_back() -> None:
    line = ntrip.fixed_gga(-33.5, -70.25, 520.0, datetime(2026, 5, 1, 12, 30, 5, tzinfo=UTC))
    msg = pynmea2.parse(line.decode().strip(), check=True)
    assert abs(msg.latitude + 33.5) < 1e-9 and abs(msg.longitude + 70.25) < 1e-9
    assert msg.timestamp.hour == 12 and msg.gps_qual == 1 and line.endswith(b"\r\n")


# --------------------------------------------------------------------------- back-off


def test_backoff_doubles_to_its_limit_and_starts_over() -> None:
    b = Backoff(0.5, 3.0)
    assert [b.failed() for _ in range(5)] == [0.5, 1.0, 2.0, 3.0, 3.0]
    b.reset()
    assert b.failed() == 0.5


# --------------------------------------------------------------------------- credentials


def _cred(tmp_path: Path, text: str, mode: int) -> Path:
    p = tmp_path / "cred"
    p.write_text(text)
    p.chmod(mode)
    return p


def test_credentials_with_a_colon_in_the_password(tmp_path: Path) -> None:
    c = read_credentials(_cred(tmp_path, "\nuser:pa:ss\n", 0o600))
    assert (c.user, c.password) == ("user", "pa:ss") and "pa:ss" not in repr(c)


@pytest.mark.parametrize(("mode", "message"), [(0o644, "every user"), (0o606, "every user"),
                                               (0o604, "every user")])
def test_world_readable_credentials_refused(tmp_path: Path, mode: int, message: str) -> None:
    with pytest.raises(CredentialsError, match=message):
        read_credentials(_cred(tmp_path, "u:p", mode))


def test_group_readable_by_own_group_is_accepted(tmp_path: Path) -> None:
    p = _cred(tmp_path, "u:p", 0o640)
    os.chown(p, -1, os.getgid())
    assert read_credentials(p).user == "u"


@pytest.mark.parametrize("text", ["", "nocolon", ":password"])
def test_malformed_credentials_refused(tmp_path: Path, text: str) -> None:
    with pytest.raises(CredentialsError, match="user:password"):
        read_credentials(_cred(tmp_path, text, 0o600))


def test_credentials_path_uses_the_systemd_credentials_directory(tmp_path: Path) -> None:
    key = "caster.credentials_file"
    assert credentials_path("ntrip", key, {"CREDENTIALS_DIRECTORY": "/run/c"}) \
        == Path("/run/c/ntrip")
    assert credentials_path("/etc/x", key, {}) == Path("/etc/x")
    with pytest.raises(CredentialsError, match=f"{key}.*CREDENTIALS_DIRECTORY"):
        credentials_path("ntrip", key, {})
    with pytest.raises(CredentialsError, match="cannot read"):
        read_credentials(tmp_path / "missing")


# --------------------------------------------------------------------------- published state


def _state(**changes: object) -> CorrectionState:
    base = dict(state="streaming", reason=None, detail=None, caster="h:2101/M",
                ntrip_version="2.0", since=10.0, published=20.0, last_rtcm=19.5,
                rtcm_frames=5, rtcm_bytes=700, rtcm_bad_crc=0, connects=1, gga_sent=2,
                gga_source="receiver", receiver_port="/dev/ttyUSB1", receiver_connected=True,
                receiver_write_timeouts=0, retry_in_s=None, pid=1)
    return CorrectionState(**{**base, **changes})  # type: ignore[arg-type]


def test_state_round_trip_and_status(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    path.write_bytes(_state().to_json())
    shown = read_state(str(path), 21.0)
    assert shown["state"] == "streaming" and shown["age_s"] == 1.5
    assert shown["status_age_s"] == 1.0
    assert read_state(str(path), 30.0)["state"] == "stale"  # the client stopped publishing
    assert read_state(str(tmp_path / "none"), 1.0)["state"] == "absent"


@pytest.mark.parametrize("data", [b"", b"{", b"[]", b'{"format": "x"}',
                                  _state().to_json().replace(b'"pid":1', b'"pid":"1"'),
                                  _state().to_json().replace(b'"streaming"', b'"dancing"'),
                                  _state().to_json().replace(b'"rtcm_frames":5',
                                                             b'"rtcm_frames":true'),
                                  b" " * (MAX_STATE_BYTES + 1)])
def test_unreadable_state_is_shown_not_raised(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "state.json"
    path.write_bytes(data)
    shown = read_state(str(path), 21.0)
    assert shown["state"] == "unreadable" and shown["error"]


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_state_reader_on_garbage(data: bytes) -> None:
    with tempfile.NamedTemporaryFile() as f:
        f.write(data)
        f.flush()
        assert read_state(f.name, 0.0)["state"] in ("unreadable", "streaming", "waiting",
                                                    "connecting", "stopped", "stale")


STATE_KEYS = ["format", "version", *(f.name for f in dataclasses.fields(CorrectionState))]
STATE_VALUES = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e400", "1" * 400, "-1",
                                "0", "1.5", "true", "null", '"x"', "[]", "{}", '"streaming"'])


@settings(max_examples=300, deadline=None)
@example([("published", "1" * 400)])  # OverflowError: the reading thread died
@example([("published", "NaN")])  # the status reply could not be encoded
@given(st.lists(st.tuples(st.sampled_from(STATE_KEYS), STATE_VALUES), min_size=1, max_size=3))
def test_a_near_valid_state_is_shown_or_unreadable_never_raised(
        members: list[tuple[str, str]]) -> None:
    """mowerd-ntrip's state file with members replaced (by JSON literals, NaN, numbers beyond
    a float): what status shows is always a JSON reply."""
    doc = json.loads(_state().to_json())
    for key, _ in members:
        doc[key] = f"__{key}__"
    text = json.dumps(doc)
    for key, literal in members:
        text = text.replace(f'"__{key}__"', literal)
    with tempfile.NamedTemporaryFile() as f:
        f.write(text.encode())
        f.flush()
        shown = read_state(f.name, 30.0)
    assert shown["state"] in ("unreadable", "streaming", "stale")
    json.dumps(shown, allow_nan=False)


# --------------------------------------------------------------------------- the RTCM3 encoder


def test_station_stream_parses_back_with_pyrtcm() -> None:
    numbers = parse_all(b"".join(station_stream(11)))
    assert numbers.count(1074) == numbers.count(1094) == 11
    assert numbers.count(1005) == numbers.count(1230) == 3 and numbers.count(1033) == 2


def test_encoded_fields_read_back() -> None:
    import io

    from pyrtcm import RTCMReader

    frame = encode(1005, {"DF003": 77, "DF025": -12345678, "DF026": 1, "DF027": 2})
    (_, msg), = list(RTCMReader(io.BytesIO(frame), quitonerror=2))
    assert msg.DF003 == 77 and abs(msg.DF025 + 1234.5678) < 1e-9
    with pytest.raises(ValueError, match="does not fit"):
        encode(1005, {"DF003": 1 << 12})


# --------------------------------------------------------------------------- the unit


def test_the_unit_agrees_with_the_configs_and_allows_only_what_it_needs() -> None:
    from daemon.config import GnssConfig
    from daemon.ntrip.config import NtripConfig
    from daemon.ntrip.main import EXIT_CONFIG

    unit = unit_keys("mowerd-ntrip.service")
    cfg = NtripConfig()
    name, _, source = unit["LoadCredential"][0].partition(":")
    assert name == cfg.caster.credentials_file and source == "/etc/mowerd/ntrip-credentials"
    state_dir = Path(cfg.status.state_file).parent
    assert state_dir == Path("/run") / unit["RuntimeDirectory"][0]
    assert GnssConfig().corrections_state_file == cfg.status.state_file
    assert unit["RuntimeDirectoryMode"] == ["0755"] and unit["UMask"] == ["0022"]
    assert unit["RestartPreventExitStatus"] == [str(EXIT_CONFIG)]
    assert unit["RestrictAddressFamilies"][0].split() == ["AF_INET", "AF_INET6", "AF_UNIX"]
    assert unit["SocketBindDeny"] == ["any"] and unit["CapabilityBoundingSet"] == [""]
    assert unit["DynamicUser"] == ["yes"] and unit["NoNewPrivileges"] == ["yes"]
    assert unit["ExecStart"][0].split() == ["/opt/mowerd/bin/mowerd-ntrip", "--config",
                                            "/etc/mowerd/ntrip.toml"]
    mowerd = unit_keys("mowerd.service")  # and mowerd's own unit still has no IP
    assert mowerd["IPAddressDeny"] == ["any"]
    assert "AF_INET" not in mowerd["RestrictAddressFamilies"][0]


def test_the_shipped_example_config_is_valid(capsys: pytest.CaptureFixture[str]) -> None:
    from daemon.config import describe
    from daemon.ntrip.config import NtripConfig
    from daemon.ntrip.main import main

    example = Path(__file__).resolve().parents[1] / "daemon" / "examples" / "ntrip.toml"
    assert main(["--check-config", str(example)]) == 0
    lines = example.read_text().splitlines()
    keys = [ln.split(" = ")[0] for ln in lines if " = " in ln and not ln.startswith("#")]
    assert len(keys) == len(describe(NtripConfig))  # every key, each under its comment
    assert all(lines[i - 1].startswith("# ") for i, ln in enumerate(lines)
               if " = " in ln and not ln.startswith("#"))


def test_config_errors_name_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from daemon.ntrip.main import main

    bad = tmp_path / "ntrip.toml"
    bad.write_text('[caster]\nversion = "3.0"\nport = 0\n[gga]\nfixed_lat_deg = 52.0\n')
    assert main(["--check-config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "caster.version" in err and "caster.port" in err
    bad.write_text('[gga]\nfixed_lat_deg = 52.0\n')
    assert main(["--check-config", str(bad)]) == 2
    assert "give both or neither" in capsys.readouterr().err
