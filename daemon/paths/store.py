"""Uploaded reference paths on disk, and which one is active.

Layout under ``<state_dir>/paths/``: ``<id>.json`` holds an upload byte for
byte, ``<id>`` being the first 16 hex digits of its SHA-256 (so an id names
content, and a re-upload of the same file is the same path); ``active`` holds
the id of the path the control loop follows: it is written only after the loop
accepted the path (``commit_active``), never before.  The store keeps at most
``files.max_stored_paths`` files and ``files.max_store_bytes`` bytes: an upload
that would exceed either evicts the oldest paths that are not active, and is
refused when even that cannot make room.  Every write is atomic (temporary
file, fsync, rename, fsync of the directory), so after a crash a file is either
old or new, never partial; leftover temporary files are removed when the store
opens.

Every refusal raises :class:`PathRefusedError` with the reason, and a refused upload
or selection never changes the active path.
"""

from __future__ import annotations

import contextlib
import math
import os
import pickle
import re
import tempfile
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

from daemon.atomicfile import TMP_PREFIX, atomic_write
from daemon.commands import PATH_COMMANDS, OperatorCommand, expected
from daemon.config import Config, FilesConfig
from daemon.paths.codec import ID_LENGTH, PathFileError, content_id, load_path, upload_bytes
from daemon.paths.model import PreparedPath, ReferencePath, prepare_path
from drivers.gnss.enu import GeoOrigin
from drivers.values import RUN_STATES, MachineState

_ID = re.compile(rf"[0-9a-f]{{{ID_LENGTH}}}")
_ACTIVE = "active"

Validator = Callable[[bytes], ReferencePath]
# a validated path pickled for the loop (daemon.service.control_process)
PREPARED_PREFIX = ".prepared-"


class PathRefusedError(Exception):
    """An upload or selection the store will not accept; ``reason`` says why."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


@dataclass(frozen=True)
class StoredPath:
    path_id: str  # SHA-256 prefix of the file (daemon.paths.codec.content_id)
    size_bytes: int
    points: int
    length_m: float
    origin: GeoOrigin | None
    planner: str
    stored_at: float  # Unix time the file was stored (its mtime)


@dataclass(frozen=True)
class Upload:
    """What :meth:`PathStore.put` did: the stored summary, the path, the ids it evicted."""

    stored: StoredPath
    path: ReferencePath
    evicted: tuple[str, ...] = ()


def path_validator(config: Config) -> Validator:
    """``load_path`` with the limits of ``config``, returning the path prepared for its loop.

    The result is a :class:`~daemon.paths.model.PreparedPath` (all per-path tables for
    ``config``'s guidance, vehicle and speed), so ``GuidanceCore.set_path`` is O(1).
    The returned callable pickles (a module-level class, no closure), like its result.
    """
    return _Validator(config)


@dataclass(frozen=True)
class _Validator:
    config: Config

    def __call__(self, data: bytes) -> PreparedPath:
        cfg = self.config
        radius = cfg.vehicle.min_turn_radius_m
        path = load_path(data, max_curvature=math.inf if radius <= 0 else 1.0 / radius,
                         max_speed=cfg.vehicle.max_speed_mps,
                         max_bytes=cfg.files.max_upload_bytes,
                         max_points=cfg.files.max_path_points,
                         min_spacing_m=cfg.files.min_point_spacing_m,
                         working_radius_m=cfg.files.working_radius_m,
                         reverse=cfg.vehicle.reverse_turns, pivot=cfg.vehicle.pivot_turns,
                         max_yaw_rate=cfg.control.max_yaw_rate_rps)
        return prepare_path(path, cfg.guidance, cfg.vehicle, cfg.control.speed_mps)


def origin_distance_m(origin: GeoOrigin, fix_lat_deg: float, fix_lon_deg: float) -> float:
    """Horizontal distance in metres from a path's geodetic origin to a GNSS fix."""
    east, north, _ = pymap3d.geodetic2enu(fix_lat_deg, fix_lon_deg, origin.alt_m,
                                          origin.lat_deg, origin.lon_deg, origin.alt_m)
    return math.hypot(east, north)


def farthest_point_m(path: ReferencePath, origin: GeoOrigin, fix_lat_deg: float,
                     fix_lon_deg: float) -> tuple[int, float]:
    """(index, distance in metres) of the path point farthest from a GNSS fix.

    ``origin`` is the geodetic origin of the path's local ENU coordinates.
    """
    east, north, _ = pymap3d.geodetic2enu(fix_lat_deg, fix_lon_deg, origin.alt_m,
                                          origin.lat_deg, origin.lon_deg, origin.alt_m)
    distance = np.hypot(np.asarray(path.x) - east, np.asarray(path.y) - north)
    i = int(np.argmax(distance))
    return i, float(distance[i])


class PathStore:
    """The path directory; thread-safe (one lock around every read-modify-write)."""

    def __init__(
        self,
        state_dir: str | Path,
        validate: Validator,
        *,
        max_bytes: int,
        max_origin_distance_m: float,
        default_origin: GeoOrigin | None = None,
        working_radius_m: float = FilesConfig.working_radius_m,
        max_paths: int = 100,
        max_total_bytes: int = 400_000_000,
    ):
        """``default_origin``: the configured ENU origin for paths that carry none."""
        self.directory = Path(state_dir) / "paths"
        self._validate = validate
        self._max_bytes = max_bytes
        self._max_origin_distance_m = max_origin_distance_m
        self._working_radius_m = working_radius_m
        self._default_origin = default_origin
        self._max_paths = max_paths
        self._max_total_bytes = max_total_bytes
        self._lock = threading.RLock()
        self._summaries: dict[str, StoredPath] = {}
        # Why a stored file is unusable, per (id, mtime_ns, size): a listing never parses a
        # file twice (the id names its content; the limits are fixed for this store).
        self._problems: dict[tuple[str, int, int], str] = {}
        self.directory.mkdir(parents=True, exist_ok=True)
        for leftover in self.directory.glob(TMP_PREFIX + "*"):
            leftover.unlink(missing_ok=True)

    @classmethod
    def from_config(cls, config: Config) -> PathStore:
        g = config.gnss
        origin = None
        if math.isfinite(g.origin_lat_deg) and math.isfinite(g.origin_lon_deg):
            origin = GeoOrigin(g.origin_lat_deg, g.origin_lon_deg, g.origin_alt_m)
        f = config.files
        return cls(f.state_dir, path_validator(config), max_bytes=f.max_upload_bytes,
                   max_origin_distance_m=f.max_origin_distance_m, default_origin=origin,
                   max_paths=f.max_stored_paths, max_total_bytes=f.max_store_bytes,
                   working_radius_m=f.working_radius_m)

    # ------------------------------------------------------------------ queries

    def active_id(self) -> str | None:
        try:
            text = (self.directory / _ACTIVE).read_text().strip()
        except FileNotFoundError:
            return None
        return text if _ID.fullmatch(text) and self._file(text).exists() else None

    def listing(self) -> tuple[list[StoredPath], dict[str, str]]:
        """Stored paths (oldest first) and, per id, why a stored file is unusable now.

        Each file is parsed at most once per store (summaries and problems are cached).
        """
        paths, problems = [], {}
        for path_id, st in self._files():
            key = (path_id, st.st_mtime_ns, st.st_size)
            if key in self._problems:
                problems[path_id] = self._problems[key]
                continue
            try:
                paths.append(self._summary(path_id))
            except PathRefusedError as exc:
                self._problems[key] = problems[path_id] = exc.reason
        return paths, problems

    def _files(self) -> list[tuple[str, os.stat_result]]:
        """``(id, stat)`` of the stored files, oldest first."""
        found = []
        for file in self.directory.glob("*.json"):
            if _ID.fullmatch(file.stem):
                with contextlib.suppress(FileNotFoundError):
                    found.append((file.stem, file.stat()))
        return sorted(found, key=lambda item: item[1].st_mtime_ns)

    def load(self, path_id: str) -> ReferencePath:
        """Read and re-validate a stored path (limits may have changed since the upload)."""
        if not _ID.fullmatch(path_id):
            raise PathRefusedError(f"{path_id[:40]!r} is not a path id ({ID_LENGTH} hex digits)")
        try:
            data = self._file(path_id).read_bytes()
        except FileNotFoundError:
            raise PathRefusedError(f"no stored path {path_id}") from None
        if content_id(data) != path_id:
            raise PathRefusedError(f"stored file {path_id}.json is corrupted (checksum differs)")
        try:
            path = self._validate(data)
        except PathFileError as exc:
            reason = f"stored path {path_id} is no longer valid: {exc.reason}"
            raise PathRefusedError(reason) from exc
        self._remember(path_id, path, len(data))
        return path

    def load_active(self) -> ReferencePath | None:
        path_id = self.active_id()
        return None if path_id is None else self.load(path_id)

    # ------------------------------------------------------------------ changes

    def put(
        self,
        data: bytes,
        *,
        state: MachineState,
        fix_lat_lon: tuple[float, float] | None,
        activate: bool = False,
    ) -> Upload:
        """Validate and store ``data`` (never making it active: see :meth:`commit_active`).

        ``state`` is the machine state now, ``fix_lat_lon`` the current GNSS
        position (None without a fix: the origin check is then skipped); with
        ``activate`` the upload is meant to become active, which FOLLOWING and
        PAUSED refuse before anything is parsed.  Room is made by evicting the
        oldest paths that are not active.
        """
        if len(data) > self._max_bytes:
            raise PathRefusedError(f"path file is {len(data)} bytes, the limit is"
                                   f" {self._max_bytes} (files.max_upload_bytes)")
        if activate:
            self._check_state(state, OperatorCommand.SELECT)  # before parsing: refused anyway
        try:
            path = self._validate(data)
        except PathFileError as exc:
            raise PathRefusedError(f"invalid path file: {exc.reason}") from exc
        self._check_origin(path, fix_lat_lon)
        path_id = content_id(data)
        with self._lock:
            target = self._file(path_id)
            evicted: tuple[str, ...] = ()
            if not target.exists():
                evicted = self._make_room(len(data))
                atomic_write(target, data)
            elif content_id(target.read_bytes()) != path_id:
                atomic_write(target, data)  # repairing a corrupted copy
            return Upload(self._remember(path_id, path, len(data)), path, evicted)

    def upload(self, data: bytes, **kw: Any) -> StoredPath:
        """:meth:`put`, returning only the summary."""
        return self.put(data, **kw).stored

    def select(
        self, path_id: str, *, state: MachineState, fix_lat_lon: tuple[float, float] | None
    ) -> tuple[StoredPath, ReferencePath]:
        """Check that a stored path may become active; its summary and the path itself.

        The active record changes only by :meth:`commit_active`, once the loop took it.
        """
        self._check_state(state, OperatorCommand.SELECT)
        path = self.load(path_id)
        self._check_origin(path, fix_lat_lon)
        return self._summaries[path_id], path

    def commit_active(self, path_id: str) -> None:
        """Record ``path_id`` as the active path (the loop has accepted it)."""
        if not _ID.fullmatch(path_id):
            raise PathRefusedError(f"{path_id[:40]!r} is not a path id")
        with self._lock:
            atomic_write(self.directory / _ACTIVE, path_id.encode() + b"\n")

    def write_prepared(self, path: ReferencePath) -> str:
        """Pickle a validated path for the loop (its hand-over file); the file name."""
        fd, name = tempfile.mkstemp(prefix=PREPARED_PREFIX, dir=self.directory)
        with os.fdopen(fd, "wb") as f:
            pickle.dump(path, f, protocol=pickle.HIGHEST_PROTOCOL)
        return name

    def discard_prepared(self) -> None:
        """Remove hand-over files a previous control process left."""
        for leftover in self.directory.glob(PREPARED_PREFIX + "*"):
            leftover.unlink(missing_ok=True)

    def _make_room(self, size: int) -> tuple[str, ...]:
        """Evict the oldest non-active paths until one more file of ``size`` fits."""
        files = self._files()
        count = len(files) + 1
        total = sum(st.st_size for _, st in files) + size
        keep = self.active_id()
        evicted = []
        for path_id, st in files:
            if count <= self._max_paths and total <= self._max_total_bytes:
                break
            if path_id == keep:
                continue
            self._file(path_id).unlink(missing_ok=True)
            self._summaries.pop(path_id, None)
            evicted.append(path_id)
            count -= 1
            total -= st.st_size
        if count > self._max_paths or total > self._max_total_bytes:
            raise PathRefusedError(
                f"path store full: {count} paths / {total} bytes needed, the limits are"
                f" {self._max_paths} (files.max_stored_paths) and {self._max_total_bytes}"
                " bytes (files.max_store_bytes); only the active path is left")
        return tuple(evicted)

    # ------------------------------------------------------------------ internals

    def _file(self, path_id: str) -> Path:
        return self.directory / f"{path_id}.json"

    def _check_state(self, state: MachineState, action: str) -> None:
        if state in RUN_STATES:  # a run holds the path: nothing may replace it
            raise PathRefusedError(f"cannot {action} a path while {state.name}: stop first")

    def _check_origin(self, path: ReferencePath, fix_lat_lon: tuple[float, float] | None) -> None:
        origin = path.origin or self._default_origin
        if origin is None:
            raise PathRefusedError("path has no geodetic origin and gnss.origin_lat_deg/lon_deg"
                                   " are not configured")
        if fix_lat_lon is None:
            return
        distance = origin_distance_m(origin, *fix_lat_lon)
        if not distance <= self._max_origin_distance_m:
            raise PathRefusedError(f"path origin is {distance:.0f} m from the current fix, the"
                                   f" limit is {self._max_origin_distance_m:g} m"
                                   " (files.max_origin_distance_m)")
        i, distance = farthest_point_m(path, origin, *fix_lat_lon)
        if not distance <= self._working_radius_m:
            raise PathRefusedError(f"path point {i} is {distance:.0f} m from the current fix,"
                                   f" outside the working area (files.working_radius_m ="
                                   f" {self._working_radius_m:g} m)")

    def _summary(self, path_id: str) -> StoredPath:
        if path_id not in self._summaries:
            self.load(path_id)
        return self._summaries[path_id]

    def _remember(self, path_id: str, path: ReferencePath, size: int) -> StoredPath:
        summary = StoredPath(
            path_id=path_id, size_bytes=size, points=len(path),
            length_m=path.length_m, origin=path.origin,
            planner=str(path.planner.get("name", "")),
            stored_at=self._file(path_id).stat().st_mtime,
        )
        with self._lock:
            self._summaries[path_id] = summary
        return summary


def summary_json(path: StoredPath, active_id: str | None) -> dict[str, Any]:
    """A stored path as it appears in control-socket replies."""
    doc = asdict(path)
    doc["active"] = path.path_id == active_id
    return doc


@dataclass(frozen=True)
class Activation:
    """A validated path that becomes active only if the loop accepts it, with both replies.

    ``refused["error"]`` is the start of the refusal's error; the loop's reason follows it
    (:meth:`refusal`).
    """

    path_id: str
    path: ReferencePath
    accepted: dict[str, Any]  # the reply when the loop took the path
    refused: dict[str, Any]  # the reply when it did not

    def refusal(self, reason: str) -> dict[str, Any]:
        return refusal_reply(self.refused, reason)


def refusal_reply(refused: dict[str, Any], reason: str) -> dict[str, Any]:
    """An :class:`Activation`'s ``refused`` reply completed with the loop's ``reason``."""
    return {**refused, "error": refused["error"] + reason}


def path_request(
    store: PathStore,
    request: dict[str, Any],
    *,
    state: MachineState,
    fix_lat_lon: tuple[float, float] | None,
    following: str | None,
    expired: Callable[[], bool] = lambda: False,
) -> dict[str, Any] | Activation:
    """The store's part of a ``paths``, ``upload`` or ``select`` request.

    ``following`` is the store id of the path the loop follows (``paths`` calls
    it active).  Returns the reply, or -- for ``select`` and ``upload`` with
    ``"select": true`` -- the :class:`Activation` to hand to the loop, which must
    record the change (:meth:`PathStore.commit_active`) only when the loop accepted
    it.  ``expired()`` True: the request's deadline passed, and nothing is handed
    over.  Refusals are ``{"ok": false, "error": reason}``.
    """
    cmd = request.get("cmd")
    try:
        if cmd == OperatorCommand.PATHS:
            paths, problems = store.listing()
            return {"ok": True, "active": following, "problems": problems,
                    "paths": [summary_json(p, following) for p in paths]}
        if cmd == OperatorCommand.UPLOAD:
            return _upload(store, request, state, fix_lat_lon, following, expired)
        if cmd == OperatorCommand.SELECT:
            return _select(store, request, state, fix_lat_lon, expired)
    except PathRefusedError as exc:
        return {"ok": False, "error": exc.reason}
    except OSError as exc:  # full or read-only state directory
        return {"ok": False, "error": f"path store: {exc.strerror or exc}"}
    return {"ok": False, "error": f"not a path command: {str(cmd)[:40]!r}; "
                                  f"{expected(PATH_COMMANDS)}"}


def _upload(store: PathStore, request: dict[str, Any], state: MachineState,
            fix_lat_lon: tuple[float, float] | None, following: str | None,
            expired: Callable[[], bool]) -> dict[str, Any] | Activation:
    """Store the upload's file; with ``"select": true`` the path's :class:`Activation`."""
    try:
        data = upload_bytes(request)
    except ValueError as exc:
        raise PathRefusedError(str(exc)) from None
    select = request.get("select", False) is True
    done = store.put(data, state=state, fix_lat_lon=fix_lat_lon, activate=select)
    path_id = done.stored.path_id
    evicted = list(done.evicted)
    if not select:
        return {"ok": True, "evicted": evicted, "path": summary_json(done.stored, following)}
    activation = Activation(
        path_id, done.path,
        accepted={"ok": True, "evicted": evicted, "path": summary_json(done.stored, path_id)},
        refused={"ok": False, "evicted": evicted,
                 "error": f"path stored as {path_id} but not made active: "})
    if expired():
        return activation.refusal("deadline passed before the path could be handed to the loop")
    return activation


def _select(store: PathStore, request: dict[str, Any], state: MachineState,
            fix_lat_lon: tuple[float, float] | None,
            expired: Callable[[], bool]) -> Activation:
    """The stored path ``request["path_id"]``, checked, as an :class:`Activation`."""
    wanted = request.get("path_id")
    if not isinstance(wanted, str):
        raise PathRefusedError("select: 'path_id' must be a string")
    stored, path = store.select(wanted, state=state, fix_lat_lon=fix_lat_lon)
    if expired():
        raise PathRefusedError("deadline passed; the active path is unchanged")
    return Activation(wanted, path, accepted={"ok": True, "path": summary_json(stored, wanted)},
                      refused={"ok": False, "error": ""})
