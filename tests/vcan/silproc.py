"""Helpers for SIL runs of the real ``mowerd`` service: configs, path files, truth logs.

Used by ``tests/vcan/test_vcan_sil.py`` (plant and mowerd as processes on vcan0),
``tests/test_service_daemon.py`` (the service in a thread on a virtual bus) and
``benchmarks/latency_vcan.py``.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from daemon.config_reference import toml_value
from daemon.planning.pathfile import dump_path
from daemon.refpath import GeoOrigin, ReferencePath
from hil.plant.gnss import GnssParams

ROOT = Path(__file__).resolve().parents[2]
SIL_TOML = ROOT / "daemon" / "examples" / "sil.toml"
PLANT_ORIGIN = GnssParams()  # the plant's default ENU origin (the paper's orchard)


def sil_toml(overrides: dict[str, dict[str, Any]]) -> str:
    """daemon/examples/sil.toml with ``{section: {key: value}}`` replaced, as TOML text."""
    doc = tomllib.loads(SIL_TOML.read_text())
    for section, values in overrides.items():
        doc.setdefault(section, {}).update(values)
    lines: list[str] = []
    for section, values in doc.items():
        lines.append(f"[{section}]")
        lines.extend(f"{key} = {toml_value(v)}" for key, v in values.items())
        lines.append("")
    return "\n".join(lines)


def sil_overrides(tmp: Path, *, interface: str, channel: str, gnss_port: Path,
                  **sections: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The keys every SIL run changes: bus, pty, plant origin, state dir and socket in ``tmp``."""
    base: dict[str, dict[str, Any]] = {
        "can": {"interface": interface, "channel": channel},
        "gnss": {"port": str(gnss_port), "origin_lat_deg": PLANT_ORIGIN.origin_lat_deg,
                 "origin_lon_deg": PLANT_ORIGIN.origin_lon_deg,
                 "origin_alt_m": PLANT_ORIGIN.origin_alt_m},
        "files": {"state_dir": str(tmp / "state"), "control_socket": str(tmp / "control.sock")},
    }
    for section, values in sections.items():
        base.setdefault(section, {}).update(values)
    return base


def straight_path(length_m: float, *, speed: float = 0.5, heading_deg: float = 0.0,
                  name: str = "sil-row") -> bytes:
    """A path file: a straight row from the origin, at ``speed``, with the plant's origin."""
    s = np.linspace(0.0, length_m, max(2, int(length_m / 0.25) + 1))
    h = math.radians(heading_deg)
    zeros = np.zeros_like(s)
    path = ReferencePath(x=s * math.cos(h), y=s * math.sin(h), heading=np.full_like(s, h),
                         curvature=zeros, s=s.copy(), speed=np.full_like(s, speed),
                         kind=("line",) * len(s),
                         origin=GeoOrigin(PLANT_ORIGIN.origin_lat_deg,
                                          PLANT_ORIGIN.origin_lon_deg, PLANT_ORIGIN.origin_alt_m),
                         planner={"name": "sil-test"}, path_id=name)
    return dump_path(path)


def read_truth(path: Path) -> list[dict[str, float]]:
    """The plant's JSON-lines truth log (a last line still being written is skipped)."""
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            break
    return rows
