"""``mowerctl gnss parse`` contract: stdout JSON lines, stderr counts, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import nmea

from daemon.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "daemon" / "examples" / "capture-mixed.nmea"
COUNT_KEYS = {"sentences", "gga", "bad_checksum", "unparsed", "bytes_skipped"}
GGA = "GNGGA,101500.25,5200.0600,N,00500.0000,E,4,22,0.54,1.529,M,47.200,M,1.0,0402"


def run(capsys, *argv: str):
    code = main(["gnss", "parse", *argv])
    out, err = capsys.readouterr()
    return code, [json.loads(line) for line in out.splitlines()], err


def counts(err: str) -> dict:
    last = json.loads(err.strip().splitlines()[-1])
    assert set(last) == COUNT_KEYS
    return last


def test_fields_and_counts(tmp_path, capsys):
    f = tmp_path / "c.nmea"
    f.write_bytes(b"# comment\n" + nmea(GGA) + nmea("GPGGA,,,,,,0,,,,,,,,", b"\n")
                  + nmea("GNRMC,101500.25,A,5200.0600,N,00500.0000,E,1.5,0.0,120526,,,R,S"))
    code, rows, err = run(capsys, str(f))
    assert code == 0
    assert rows[0] == {"time": "10:15:00.250", "lat": 52.001, "lon": 5.0, "alt": 1.529,
                       "quality": 4, "sats": 22, "hdop": 0.54, "age_s": 1.0}
    assert rows[1] == {"time": None, "lat": None, "lon": None, "alt": None, "quality": 0,
                       "sats": None, "hdop": None, "age_s": None}
    assert counts(err) == {"sentences": 3, "gga": 2, "bad_checksum": 0, "unparsed": 0,
                           "bytes_skipped": len(b"# comment\n")}


def test_origin_adds_enu(tmp_path, capsys):
    f = tmp_path / "c.nmea"
    f.write_bytes(nmea(GGA) + nmea("GPGGA,,,,,,0,,,,,,,,"))
    code, rows, _ = run(capsys, str(f), "--origin", "52.0,5.0")
    assert code == 0
    assert rows[0]["e_m"] == pytest.approx(0.0, abs=1e-3)
    assert rows[0]["n_m"] == pytest.approx(111.27, abs=0.01)  # 0.001 deg of latitude at 52 N
    assert rows[1]["e_m"] is None and rows[1]["n_m"] is None


def test_broken_content_exits_zero_and_is_counted(tmp_path, capsys):
    bad = nmea(GGA).replace(b"5200.06", b"5200.07")
    unparsable = nmea(GGA.replace("5200.0600", "52OO.0600"))
    f = tmp_path / "c.nmea"
    f.write_bytes(b"\xb5\x62\x01garbage\x00\xff" + bad + unparsable + nmea(GGA))
    code, rows, err = run(capsys, str(f))
    assert code == 0 and len(rows) == 1
    c = counts(err)
    assert c["bad_checksum"] == 1 and c["unparsed"] == 1 and c["gga"] == 2
    assert c["sentences"] == 2 and c["bytes_skipped"] == 12 + len(bad)


def test_empty_file(tmp_path, capsys):
    f = tmp_path / "empty.nmea"
    f.write_bytes(b"")
    code, rows, err = run(capsys, str(f))
    assert code == 0 and rows == [] and set(counts(err).values()) == {0}


def test_unreadable_file_exits_2_naming_it(tmp_path, capsys):
    missing = tmp_path / "nope.nmea"
    code, rows, err = run(capsys, str(missing))
    assert code == 2 and rows == [] and str(missing) in err
    code, _, err = run(capsys, str(tmp_path))  # a directory
    assert code == 2 and str(tmp_path) in err


@pytest.mark.parametrize("origin", ["52.0", "x,5", "91,5", "52,181", "nan,5", "52,5,1,2"])
def test_bad_origin_exits_2(tmp_path, capsys, origin):
    f = tmp_path / "c.nmea"
    f.write_bytes(nmea(GGA))
    with pytest.raises(SystemExit) as exc:
        main(["gnss", "parse", str(f), f"--origin={origin}"])
    assert exc.value.code == 2
    assert "--origin" in capsys.readouterr().err


@pytest.mark.parametrize("limit", ["5", "x", "5000"])
def test_bad_line_limit_exits_2(tmp_path, capsys, limit):
    f = tmp_path / "c.nmea"
    f.write_bytes(nmea(GGA))
    with pytest.raises(SystemExit) as exc:
        main(["gnss", "parse", str(f), f"--max-line-bytes={limit}"])
    assert exc.value.code == 2 and "--max-line-bytes" in capsys.readouterr().err


def test_line_limit_option(tmp_path, capsys):
    f = tmp_path / "c.nmea"
    f.write_bytes(nmea(GGA))
    code, rows, err = run(capsys, str(f), "--max-line-bytes", "60")
    assert code == 0 and rows == [] and counts(err)["bytes_skipped"] == len(nmea(GGA))


def test_chunk_boundaries_do_not_matter(tmp_path, capsys, monkeypatch):
    data = EXAMPLE.read_bytes()
    f = tmp_path / "c.nmea"
    f.write_bytes(data)
    code, whole, err_whole = run(capsys, str(f))
    monkeypatch.setattr("daemon.cli.gnss.CHUNK_BYTES", 333)
    code2, split, err_split = run(capsys, str(f))
    assert code == code2 == 0 and whole == split and counts(err_whole) == counts(err_split)


def test_bundled_capture_as_a_process():
    proc = subprocess.run([str(Path(sys.executable).parent / "mowerctl"), "gnss", "parse",
                           str(EXAMPLE), "--origin", "52.0,5.0"],
                          capture_output=True, text=True, check=False, timeout=60)
    assert proc.returncode == 0
    rows = [json.loads(line) for line in proc.stdout.splitlines()]
    c = counts(proc.stderr)
    assert len(rows) == c["gga"] - c["unparsed"] and len(rows) > 50
    assert {r["quality"] for r in rows} == {1, 4, 5}
    assert c["bad_checksum"] > 0 and c["unparsed"] > 0 and c["bytes_skipped"] > 0
    # the rows lie in the orchard a few tens of metres from the origin
    assert all(0 < r["e_m"] < 200 and 0 < r["n_m"] < 200 for r in rows if r["quality"] == 4)


# What `gnss parse` imports of the project: the command, the framer, the parser and their
# records; a module beyond these comes with imports of its own.
PARSE_MODULES = {"daemon", "daemon.cli", "daemon.cli.gnss", "daemon.commands", "drivers",
                 "drivers.gnss", "drivers.gnss._binscan", "drivers.gnss.framer",
                 "drivers.gnss.headers", "drivers.gnss.parser", "drivers.values"}
# Heavy for a start-up: numpy alone took ~60-140 ms here (its BLAS threads competing on a
# loaded machine); dataclasses brings inspect and ast (~40 M instructions, plus ~4-6 M to
# create each dataclass); the others are the daemon's.
NOT_FOR_PARSE = {"numpy", "serial", "pymap3d", "dataclasses", "inspect", "ast", "structlog",
                 "cantools", "can", "numba", "matplotlib", "shapely", "canopen", "sqlite3"}
PARSE_IMPORTS = """
import json, sys, typing
from daemon.cli import main
main(['gnss', 'parse', sys.argv[1]])
heavy = set(json.loads(sys.argv[2])) & set(sys.modules)
project = {m for m in sys.modules if m.split('.')[0] in ('daemon', 'drivers')}
# a NamedTuple's string annotations (from __future__ import annotations) are compiled one
# by one at import, the first compile() also building the AST types (~9 M instructions)
forward = sorted(f'{m}.{name}' for m in project for name, obj in vars(sys.modules[m]).items()
                 if isinstance(obj, type) and issubclass(obj, tuple)
                 and any(isinstance(a, typing.ForwardRef)
                         for a in getattr(obj, '__annotations__', {}).values()))
print(json.dumps({'project': sorted(project), 'heavy': sorted(heavy),
                  'forward': forward}), file=sys.stderr)
"""


def test_parse_imports_only_what_it_needs(tmp_path):
    """Start-up counts for the whole process (benchmarks/gnss_parse.py): `gnss parse` loads
    only its own modules, none of the heavy ones, and no NamedTuple with string annotations
    (deterministic: what is imported, not how long it takes)."""
    f = tmp_path / "c.nmea"
    f.write_bytes(EXAMPLE.read_bytes())  # NMEA, UBX and RTCM3 frames
    proc = subprocess.run([sys.executable, "-c", PARSE_IMPORTS, str(f),
                           json.dumps(sorted(NOT_FOR_PARSE))],
                          capture_output=True, text=True, check=True, timeout=60)
    got = json.loads(proc.stderr.splitlines()[-1])
    assert got == {"project": sorted(PARSE_MODULES), "heavy": [], "forward": []}
