"""Helpers for SIL runs of the real ``mowerd`` service: configs, path files, truth logs.

Used by ``tests/vcan/test_vcan_sil.py`` (plant and mowerd as processes on vcan0),
``tests/service_rig.py`` (the service in a thread on a virtual bus) and
``benchmarks/latency_vcan.py``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import tempfile
import threading
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np

from daemon.config_docs import toml_value
from daemon.paths.codec import dump_path
from daemon.paths.model import ReferencePath
from drivers.e2e import E2ECodec, FrameError
from drivers.gnss.enu import GeoOrigin
from hil.plant.gnss import GnssParams

ROOT = Path(__file__).resolve().parents[2]
SIL_TOML = ROOT / "daemon" / "examples" / "sil.toml"
PLANT_ORIGIN = GnssParams()  # the plant's default ENU origin (the paper's orchard)
PLANT_GEO_ORIGIN = GeoOrigin(PLANT_ORIGIN.origin_lat_deg, PLANT_ORIGIN.origin_lon_deg,
                             PLANT_ORIGIN.origin_alt_m)


def socket_capable_dir(prefix: str) -> Path:
    """A new temporary directory where Unix sockets can be bound.

    In the vcan0 VM ``TMPDIR`` is a 9p share, where ``bind`` fails with ENXIO; the
    guest's own tmpfs directories work.
    """
    for base in (os.environ.get("XDG_RUNTIME_DIR"), "/run", "/dev/shm", tempfile.gettempdir()):
        if not base or not os.access(base, os.W_OK):
            continue
        path = Path(tempfile.mkdtemp(prefix=prefix, dir=base))
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.bind(str(path / "probe.sock"))
        except OSError:
            path.rmdir()
            continue
        finally:
            probe.close()
        with contextlib.suppress(FileNotFoundError):
            (path / "probe.sock").unlink()
        return path
    raise OSError("no directory found in which a Unix socket can be bound")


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


def straight_path(length_m: float, *, speed: float = 0.5, start: tuple[float, float] = (0, 0),
                  heading_rad: float = 0.0, name: str = "sil-row",
                  origin: GeoOrigin | None = None, spacing_m: float = 0.25) -> bytes:
    """A path file: a straight row from ``start`` (ENU m) at ``heading_rad``, points about
    ``spacing_m`` apart, with the plant's geodetic origin."""
    s = np.linspace(0.0, length_m, max(2, int(length_m / spacing_m) + 1))
    h = heading_rad
    zeros = np.zeros_like(s)
    path = ReferencePath(x=start[0] + s * math.cos(h), y=start[1] + s * math.sin(h),
                         heading=np.full_like(s, h),
                         curvature=zeros, s=s.copy(), speed=np.full_like(s, speed),
                         kind=("line",) * len(s),
                         origin=origin or PLANT_GEO_ORIGIN,
                         planner={"name": "sil-test"}, path_id=name)
    return dump_path(path)


class TruthTail:
    """Follows the plant's growing JSON-lines truth log, parsing only the new lines."""

    def __init__(self, path: Path):
        self.path = path
        self.rows: list[dict[str, float]] = []
        self._offset = 0

    def update(self) -> list[dict[str, float]]:
        try:
            with self.path.open("rb") as fh:
                fh.seek(self._offset)
                data = fh.read()
        except FileNotFoundError:
            return self.rows
        end = data.rfind(b"\n") + 1  # a last line still being written waits for next time
        for line in data[:end].splitlines():
            self.rows.append(json.loads(line))
        self._offset += end
        return self.rows

    @property
    def last(self) -> dict[str, float] | None:
        rows = self.update()
        return rows[-1] if rows else None


class BusListener:
    """Records (kernel receive timestamp, id, data) of the given frame ids on a socketcan bus."""

    def __init__(self, channel: str, frame_ids: Sequence[int]):
        self.bus = can.Bus(interface="socketcan", channel=channel,
                           can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in frame_ids])
        self.frames: list[tuple[float, int, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.1)
            if msg is not None:
                self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()

    def stamps(self, frame_id: int) -> list[float]:
        return [t for t, fid, _ in self.frames if fid == frame_id]

    def decoded(self, codec: E2ECodec, frame_id: int) -> list[tuple[float, dict[str, Any]]]:
        """(timestamp, signals) of the frames of ``frame_id`` that decode (CRC included)."""
        out = []
        for t, fid, data in self.frames:
            if fid == frame_id:
                try:
                    out.append((t, codec.decode(fid, data).signals))
                except FrameError:
                    continue
        return out
