"""``mowerctl field from-track RECORDING [-o FIELD]``: a field file from a recorded boundary lap.

RECORDING: a GNSS recording mowerd writes (``gnss-<session>-NNNN.bin``, or the directory
holding them; ``[recording]`` in the config) or a raw NMEA capture.  Fixes of at least
``--min-quality`` (default RTK fixed) are used; the boundary is closed, simplified and
checked (:mod:`daemon.planning.fieldtrack`) and written as a plain WGS-84 GeoJSON field
(geojson.io and QGIS open it; add keep-outs and trees there).  Exit 0, 2 on a recording
that cannot be read or gives no valid lap.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from daemon.atomicfile import atomic_write
from daemon.cli import finite_number as _metres
from daemon.planning.fields import FieldError, dump_boundary
from daemon.planning.fieldtrack import boundary_from_track
from drivers.gnss.decoder import GnssDecoder
from drivers.gnss.enu import LocalFrame, ellipsoidal_height, origin_amid
from drivers.recording import MAGIC, RecordingError, gnss_files, iter_gnss_bytes
from drivers.values import FIX_QUALITY_NAMES, GnssFix

QUALITIES = {"fixed": (4,), "float": (4, 5), "dgps": (2, 4, 5), "single": (1, 2, 4, 5)}
CHUNK = 1 << 20


def add_parser(subparsers: Any) -> None:
    field = subparsers.add_parser("field", help="field files: from a recorded boundary lap")
    sub = field.add_subparsers(dest="field_command", required=True, metavar="ACTION")
    p = sub.add_parser("from-track", help="a field file from a GNSS recording of a lap",
                       description=__doc__.split("\n\n", 1)[1])
    p.add_argument("recording", metavar="RECORDING",
                   help="gnss-*.bin recording (or its directory) or an NMEA capture")
    p.add_argument("-o", "--output", metavar="FIELD", help="write here (default: stdout)")
    p.add_argument("--min-quality", choices=tuple(QUALITIES), default="fixed",
                   help="fixes used: fixed (RTK fixed, default), float (+ RTK float), dgps, "
                        "single (any position)")
    p.add_argument("--simplify", type=_metres, default=0.1, metavar="M",
                   help="simplification tolerance (default 0.1 m)")
    p.add_argument("--close-within", type=_metres, default=5.0, metavar="M",
                   help="the lap must end this close to its start (default 5 m)")
    p.add_argument("--offset", type=_metres, default=0.0, metavar="M",
                   help="grow (+) or shrink (-) the boundary from the track (default 0)")
    p.add_argument("--name", default="", help="the field's name in the file")
    p.set_defaults(func=run_from_track)


def _fail(message: str) -> int:
    print(f"mowerctl field from-track: {message}", file=sys.stderr)
    return 2


def _chunks(path: Path) -> Any:
    """(t, bytes) of a mowerd GNSS recording, or of a raw capture (t = 0)."""
    raw = path.is_file() and path.read_bytes()[:len(MAGIC)] != MAGIC
    if raw:
        with open(path, "rb") as src:
            while chunk := src.read(CHUNK):
                yield 0.0, chunk
        return
    gnss_files(path)  # raises RecordingError for a path that is neither
    yield from iter_gnss_bytes(path)


def read_fixes(path: Path) -> list[GnssFix]:
    decoder = GnssDecoder()
    fixes: list[GnssFix] = []
    t = 0.0
    for t, data in _chunks(path):
        fixes += [r for r in decoder.decode(data, t) if isinstance(r, GnssFix)]
    fixes += [r for r in decoder.flush(t) if isinstance(r, GnssFix)]
    return fixes


def run_from_track(args: argparse.Namespace) -> int:
    path = Path(args.recording)
    try:
        fixes = read_fixes(path)
    except (OSError, RecordingError) as exc:
        return _fail(f"{path}: {exc.strerror if isinstance(exc, OSError) else exc}")
    wanted = QUALITIES[args.min_quality]
    used = [f for f in fixes if f.has_position and f.quality in wanted]
    if not used:
        seen: dict[str, int] = {}
        for f in fixes:
            name = FIX_QUALITY_NAMES.get(f.quality, str(f.quality))
            seen[name] = seen.get(name, 0) + 1
        return _fail(f"{path}: no GGA fix of quality {args.min_quality} among {len(fixes)} "
                     f"fixes ({json.dumps(seen) if seen else 'none'}); see --min-quality")
    lat = np.array([f.lat for f in used], dtype=float)
    lon = np.array([f.lon for f in used], dtype=float)
    h = np.array([ellipsoidal_height(f.alt or 0.0, f.geoid_sep_m) for f in used])
    origin = origin_amid(lat, lon)
    e, n, _ = LocalFrame(origin).to_enu(lat, lon, h)
    try:
        lap = boundary_from_track(np.asarray(e), np.asarray(n), simplify_m=args.simplify,
                                  close_within_m=args.close_within, offset_m=args.offset,
                                  source=str(path))
    except FieldError as exc:
        return _fail(str(exc))
    doc = dump_boundary(lap.boundary, origin, args.name or path.stem,
                        {"source": f"mowerctl field from-track {path.name}"})
    print(f"field: {lap.boundary.area:.1f} m², perimeter {lap.boundary.length:.1f} m, "
          f"{lap.vertices} vertices, from {lap.points_used} of {len(fixes)} fixes "
          f"(lap closed over {lap.closing_gap_m:.2f} m)", file=sys.stderr)
    if args.output:
        try:
            atomic_write(Path(args.output), doc)
        except OSError as exc:
            return _fail(f"{args.output}: cannot write: {exc.strerror or exc}")
    else:
        sys.stdout.write(doc.decode("ascii"))
    return 0
