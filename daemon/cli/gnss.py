"""``mowerctl gnss parse FILE [--origin LAT,LON[,H]]``: GGA fixes of a receiver capture as JSON.

stdout: one JSON object per checksum-valid GGA that parses, in input order.
stderr, last line: ``{"sentences", "gga", "bad_checksum", "unparsed", "bytes_skipped"}``.
Exit 0 for any content, 2 when FILE cannot be read or --origin is bad.
A GGA with a valid checksum that cannot be parsed counts as unparsed and prints nothing;
only GGA sentences are decoded, so ``unparsed`` counts GGA sentences.
"""

from __future__ import annotations

import argparse
import atexit
import gc
import json
import math
import sys
from typing import TYPE_CHECKING, Any

from drivers.gnss.framer import NmeaFramer
from drivers.gnss.parser import NmeaParser
from drivers.values import GnssFix

if TYPE_CHECKING:
    from drivers.gnss.enu import LocalFrame

CHUNK_BYTES = 1 << 20


def _origin(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} is not LAT,LON[,H] in degrees (and metres)")
    lat, lon = values[0], values[1]
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise argparse.ArgumentTypeError(f"{text!r}: latitude must be in [-90, 90], "
                                         "longitude in [-180, 180]")
    return lat, lon, values[2] if len(values) == 3 else 0.0


def _line_limit(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 11 <= value <= 4096:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number in [11, 4096]")
    return value


def add_parser(subparsers: Any) -> None:
    gnss = subparsers.add_parser("gnss", help="GNSS receiver tools")
    sub = gnss.add_subparsers(dest="gnss_command", required=True, metavar="ACTION")
    parse = sub.add_parser("parse", help="print the GGA fixes of a capture file as JSON lines",
                           description=__doc__.split("\n\n", 1)[1])
    parse.add_argument("file", metavar="FILE", help="NMEA capture (may hold UBX/RTCM3 binary)")
    parse.add_argument("--origin", type=_origin, metavar="LAT,LON[,H]",
                       help="add e_m, n_m (local ENU metres) around this WGS-84 origin "
                            "(H: ellipsoidal height, default 0)")
    parse.add_argument("--max-line-bytes", type=_line_limit, default=120, metavar="N",
                       help="longest sentence accepted, '$' to checksum (default 120)")
    parse.set_defaults(func=run_parse)


def _fix_json(fix: GnssFix) -> dict[str, Any]:
    return {"time": fix.utc, "lat": fix.lat, "lon": fix.lon, "alt": fix.alt,
            "quality": fix.quality, "sats": fix.sats, "hdop": fix.hdop, "age_s": fix.age_s}


class _Output:
    """Formats a batch of fixes; with an origin converts the batch in one pymap3d call."""

    def __init__(self, origin: tuple[float, float, float] | None):
        self.frame: LocalFrame | None = None
        if origin is not None:
            from drivers.gnss.enu import (
                GeoOrigin,
                LocalFrame,  # pymap3d only when asked for
            )

            self.frame = LocalFrame(GeoOrigin(*origin))

    def lines(self, fixes: list[GnssFix]) -> list[str]:
        rows = [_fix_json(f) for f in fixes]
        if self.frame is not None and fixes:
            self._add_enu(self.frame, fixes, rows)
        dumps = json.dumps
        return [dumps(r) + "\n" for r in rows]

    @staticmethod
    def _add_enu(frame: LocalFrame, fixes: list[GnssFix], rows: list[dict[str, Any]]) -> None:
        import numpy as np

        from drivers.gnss.enu import ellipsoidal_height

        placed = [i for i, f in enumerate(fixes) if f.lat is not None]
        for r in rows:
            r["e_m"] = r["n_m"] = None
        if not placed:
            return
        lat = np.array([fixes[i].lat for i in placed])
        lon = np.array([fixes[i].lon for i in placed])
        h = np.array([ellipsoidal_height(fixes[i].alt or 0.0, fixes[i].geoid_sep_m)
                      for i in placed])
        e, n, _ = frame.to_enu(lat, lon, h)
        for k, i in enumerate(placed):
            rows[i]["e_m"] = round(float(e[k]), 4)
            rows[i]["n_m"] = round(float(n[k]), 4)


def run_parse(args: argparse.Namespace) -> int:
    # The interpreter's exit collects garbage over every object still alive (~8 ms of a
    # run with these modules); frozen at exit, they are left to the process's end instead.
    atexit.register(gc.freeze)
    try:
        stream = open(args.file, "rb")  # noqa: SIM115 - closed below, read in chunks
    except OSError as exc:
        print(f"mowerctl gnss parse: cannot read {args.file}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    framer = NmeaFramer(max_line_bytes=args.max_line_bytes)
    parser = NmeaParser()
    output = _Output(args.origin)
    write = sys.stdout.write
    gga = 0
    with stream:
        while True:
            try:
                chunk = stream.read(CHUNK_BYTES)
            except OSError as exc:
                print(f"mowerctl gnss parse: cannot read {args.file}: {exc.strerror or exc}",
                      file=sys.stderr)
                return 2
            sentences = framer.feed(chunk) if chunk else framer.flush()
            fixes: list[GnssFix] = []
            for s in sentences:
                if s.kind == "GGA":
                    gga += 1
                    fix = parser.parse(s, 0.0)
                    if isinstance(fix, GnssFix):  # a GGA parses to a fix or to None
                        fixes.append(fix)
            if fixes:
                write("".join(output.lines(fixes)))
            if not chunk:
                break
    sys.stdout.flush()
    c = framer.counters
    print(json.dumps({"sentences": c.sentences, "gga": gga, "bad_checksum": c.bad_checksum,
                      "unparsed": parser.counters.unparsed, "bytes_skipped": c.bytes_skipped}),
          file=sys.stderr)
    return 0
