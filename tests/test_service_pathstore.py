"""daemon.paths.store: atomic storage, selection, refusals, crash consistency."""

from __future__ import annotations

import base64
import dataclasses
import json
import os

import pytest
from helpers import AT_ORIGIN, ORIGIN, path_bytes

from daemon.config import Config
from daemon.paths.codec import content_id
from daemon.paths.store import (
    PathRefusedError,
    PathStore,
    atomic_write,
    commit_directly,
    origin_distance_m,
    path_validator,
    serve_path_request,
)
from drivers.values import RUN_STATES, MachineState

IDLE = MachineState.IDLE


def _active(store: PathStore, data: bytes, **kw):
    """Upload and record as active, as the service does once the loop took the path."""
    stored = store.upload(data, **kw)
    store.commit_active(stored.path_id)
    return stored


def _store(tmp_path, **kw) -> PathStore:
    args = {"max_bytes": 1_000_000, "max_origin_distance_m": 500.0} | kw
    return PathStore(tmp_path, path_validator(Config()), **args)


def test_upload_stores_and_lists_without_activating(tmp_path):
    store = _store(tmp_path)
    data = path_bytes()
    stored = store.upload(data, state=IDLE, fix_lat_lon=AT_ORIGIN)
    assert stored.path_id == content_id(data)  # the one id: status and telemetry show it too
    assert stored.points == 41 and stored.length_m == pytest.approx(20.0)
    assert (tmp_path / "paths" / f"{stored.path_id}.json").read_bytes() == data
    assert store.active_id() is None
    paths, problems = store.listing()
    assert [p.path_id for p in paths] == [stored.path_id] and problems == {}


def test_same_content_same_id_and_select_persists(tmp_path):
    store = _store(tmp_path)
    a = store.upload(path_bytes(), state=IDLE, fix_lat_lon=None)
    assert store.upload(path_bytes(), state=IDLE, fix_lat_lon=None).path_id == a.path_id
    b = _active(store, path_bytes(30.0), state=IDLE, fix_lat_lon=None)
    assert b.path_id != a.path_id and store.active_id() == b.path_id
    summary, path = store.select(a.path_id, state=MachineState.FINISHED, fix_lat_lon=AT_ORIGIN)
    assert summary.path_id == a.path_id and path.length_m == pytest.approx(20.0)
    assert store.active_id() == b.path_id  # select only checks; the loop's acceptance records
    store.commit_active(a.path_id)
    reopened = _store(tmp_path)
    assert reopened.active_id() == a.path_id
    assert reopened.load_active().length_m == pytest.approx(20.0)


@pytest.mark.parametrize("state", sorted(RUN_STATES))  # ARMED too: the run holds its path
def test_refused_while_moving_and_active_unchanged(tmp_path, state):
    store = _store(tmp_path)
    a = _active(store, path_bytes(), state=IDLE, fix_lat_lon=None)
    b = store.upload(path_bytes(30.0), state=IDLE, fix_lat_lon=None)
    with pytest.raises(PathRefusedError, match=state.name):
        store.upload(path_bytes(40.0), state=state, fix_lat_lon=None, activate=True)
    with pytest.raises(PathRefusedError, match=state.name):
        store.select(b.path_id, state=state, fix_lat_lon=None)
    assert store.active_id() == a.path_id
    assert len(store.listing()[0]) == 2


@pytest.mark.parametrize(
    ("data", "kw", "reason"),
    [
        (b"x" * 5000, {"max_bytes": 4000}, "5000 bytes, the limit is 4000"),
        (b"{not json", {}, "invalid path file: malformed JSON"),
        (path_bytes(speed=2.5), {}, "exceeds the limit"),
        (path_bytes(origin=None), {}, "no geodetic origin"),
    ],
)
def test_refusals_say_why_and_store_nothing(tmp_path, data, kw, reason):
    store = _store(tmp_path, **kw)
    active = _active(store, path_bytes(), state=IDLE, fix_lat_lon=None)
    with pytest.raises(PathRefusedError, match=reason):
        store.upload(data, state=IDLE, fix_lat_lon=None, activate=True)
    assert store.active_id() == active.path_id
    assert [p.path_id for p in store.listing()[0]] == [active.path_id]


def test_origin_distance_check(tmp_path):
    store = _store(tmp_path, max_origin_distance_m=100.0)
    near = (52.0005, 5.0)  # ~56 m north
    far = (52.002, 5.0)  # ~223 m north
    assert origin_distance_m(ORIGIN, *near) == pytest.approx(55.7, abs=0.5)
    store.upload(path_bytes(), state=IDLE, fix_lat_lon=near)
    with pytest.raises(PathRefusedError, match=r"223 m from the current fix, the limit is 100 m"):
        store.upload(path_bytes(30.0), state=IDLE, fix_lat_lon=far)


def test_every_point_must_lie_in_the_working_area(tmp_path):
    """Issue 10 item 3: only the origin was checked, so points 5 km away were accepted."""
    store = PathStore.from_config(dataclasses.replace(
        Config(), files=dataclasses.replace(Config().files, state_dir=str(tmp_path))))
    with pytest.raises(PathRefusedError, match=r"points\[9\]: 1125 m from the path origin, "
                                               r"outside the working area \(files.working_radius_m"
                                               r" = 1000 m\)"):
        store.upload(path_bytes(5000.0), state=IDLE, fix_lat_lon=AT_ORIGIN)
    store = _store(tmp_path, working_radius_m=500.0)
    with pytest.raises(PathRefusedError, match=r"path point 40 is 550 m from the current fix, "
                                               r"outside the working area \(files.working_radius_m"
                                               r" = 500 m\)"):
        store.upload(path_bytes(400.0), state=IDLE, fix_lat_lon=(52.0, 5.0 - 150 / 68_535))
    stored = store.upload(path_bytes(400.0), state=IDLE, fix_lat_lon=(52.0, 5.0 + 50 / 68_600))
    assert stored.length_m == pytest.approx(400.0)


def test_default_origin_serves_paths_without_one(tmp_path):
    store = _store(tmp_path, default_origin=ORIGIN, max_origin_distance_m=100.0)
    store.upload(path_bytes(origin=None), state=IDLE, fix_lat_lon=AT_ORIGIN)
    with pytest.raises(PathRefusedError, match="from the current fix"):
        store.upload(path_bytes(30.0, origin=None), state=IDLE, fix_lat_lon=(53.0, 5.0))


def test_select_unknown_or_malformed_id(tmp_path):
    store = _store(tmp_path)
    with pytest.raises(PathRefusedError, match="no stored path 0123456789abcdef"):
        store.select("0123456789abcdef", state=IDLE, fix_lat_lon=None)
    with pytest.raises(PathRefusedError, match="not a path id"):
        store.select("../../etc/passwd", state=IDLE, fix_lat_lon=None)


def test_leftover_temp_files_are_removed_and_ignored(tmp_path):
    store = _store(tmp_path)
    a = _active(store, path_bytes(), state=IDLE, fix_lat_lon=None)
    # A crash between mkstemp and rename leaves a partial temporary file behind.
    partial = tmp_path / "paths" / ".tmp-crashed"
    partial.write_bytes(path_bytes(30.0)[:100])
    stray = tmp_path / "paths" / "notes.json"
    stray.write_text("{}")
    reopened = _store(tmp_path)
    assert not partial.exists()
    assert [p.path_id for p in reopened.listing()[0]] == [a.path_id]
    assert reopened.active_id() == a.path_id


def test_corrupted_stored_file_is_reported_not_loaded(tmp_path):
    store = _store(tmp_path)
    a = _active(store, path_bytes(), state=IDLE, fix_lat_lon=None)
    file = tmp_path / "paths" / f"{a.path_id}.json"
    file.write_bytes(file.read_bytes().replace(b"row-1", b"row-2"))
    fresh = _store(tmp_path)
    paths, problems = fresh.listing()
    assert paths == [] and "corrupted" in problems[a.path_id]
    with pytest.raises(PathRefusedError, match="corrupted"):
        fresh.load_active()
    # Uploading the original again repairs the copy.
    fresh.upload(path_bytes(), state=IDLE, fix_lat_lon=None)
    assert fresh.load_active().length_m == pytest.approx(20.0)


def test_tightened_limits_mark_a_stored_path_invalid(tmp_path):
    a = _store(tmp_path).upload(path_bytes(speed=0.9), state=IDLE, fix_lat_lon=None)
    slow = Config(vehicle=dataclasses.replace(Config().vehicle, max_speed_mps=0.5))
    store = PathStore(tmp_path, path_validator(slow), max_bytes=10**6, max_origin_distance_m=500)
    assert "no longer valid" in store.listing()[1][a.path_id]


def test_active_file_with_garbage_means_none(tmp_path):
    store = _store(tmp_path)
    (tmp_path / "paths" / "active").write_text("garbage\n")
    assert store.active_id() is None and store.load_active() is None


def test_atomic_write_failure_keeps_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "active"
    atomic_write(target, b"old\n")

    def fail(*_args):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        atomic_write(target, b"new\n")
    assert target.read_bytes() == b"old\n"
    assert [f.name for f in tmp_path.iterdir()] == ["active"]


def test_from_config_uses_files_section(tmp_path):
    files = dataclasses.replace(Config().files, state_dir=str(tmp_path), max_upload_bytes=2048)
    store = PathStore.from_config(Config(files=files))
    with pytest.raises(PathRefusedError, match="limit is 2048"):
        store.upload(path_bytes(), state=IDLE, fix_lat_lon=None)
    assert json.loads(path_bytes())["format"] == "mowerd-path"


# --------------------------------------------------------------------------- serve_path_request


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def test_serve_upload_with_select_returns_the_path_to_follow(tmp_path):
    store = _store(tmp_path)
    reply, path = serve_path_request(store, {"cmd": "upload", "data_b64": _b64(path_bytes()),
                                             "select": True}, state=IDLE, fix_lat_lon=AT_ORIGIN,
                                     following=None, activate=commit_directly(store))
    assert reply["ok"] and reply["path"]["active"] and path.length_m == pytest.approx(20.0)
    listing, _ = serve_path_request(store, {"cmd": "paths"}, state=IDLE, fix_lat_lon=None,
                                    following=store.active_id(), activate=commit_directly(store))
    assert listing["active"] == reply["path"]["path_id"]
    assert listing["paths"][0]["origin"] == {"lat_deg": 52.0, "lon_deg": 5.0, "alt_m": 10.0}
    json.dumps(listing)  # replies must serialise


@pytest.mark.parametrize(
    ("request_", "error"),
    [
        ({"cmd": "upload"}, "'data_b64' must be the path file in base64"),
        ({"cmd": "upload", "data_b64": "!!"}, "not valid base64"),
        ({"cmd": "select", "path_id": 7}, "'path_id' must be a string"),
        ({"cmd": "start"}, "not a path command: 'start'"),
    ],
)
def test_serve_refusals(tmp_path, request_, error):
    store = _store(tmp_path)
    reply, path = serve_path_request(store, request_, state=IDLE, fix_lat_lon=None,
                                     following=None, activate=commit_directly(store))
    assert reply == {"ok": False, "error": reply["error"]} and error in reply["error"]
    assert path is None


def test_serve_reports_a_read_only_state_dir(tmp_path, monkeypatch):
    store = _store(tmp_path)

    def read_only(*_args):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr("daemon.paths.store.atomic_write", read_only)
    reply, _ = serve_path_request(store, {"cmd": "upload", "data_b64": _b64(path_bytes())},
                                  state=IDLE, fix_lat_lon=None, following=None,
                                  activate=commit_directly(store))
    assert reply == {"ok": False, "error": "path store: Read-only file system"}


# --------------------------------------------------------------------------- limits, cache


def test_the_store_keeps_at_most_max_paths_evicting_the_oldest_non_active(tmp_path):
    store = _store(tmp_path, max_paths=3)
    ids = [store.upload(path_bytes(10.0 + i), state=IDLE, fix_lat_lon=None).path_id
           for i in range(3)]
    store.commit_active(ids[0])  # the oldest is the active one: it stays
    done = store.put(path_bytes(20.0), state=IDLE, fix_lat_lon=None)
    assert done.evicted == (ids[1],)
    kept = [p.path_id for p in store.listing()[0]]
    assert kept == [ids[0], ids[2], done.stored.path_id]
    reply, _ = serve_path_request(store, {"cmd": "upload", "data_b64": _b64(path_bytes(21.0))},
                                  state=IDLE, fix_lat_lon=None, following=ids[0],
                                  activate=commit_directly(store))
    assert reply["ok"] and reply["evicted"] == [ids[2]]


def test_the_store_refuses_when_only_the_active_path_is_left(tmp_path):
    big = path_bytes(10.0)
    store = _store(tmp_path, max_total_bytes=len(big) + 100)
    a = _active(store, big, state=IDLE, fix_lat_lon=None)
    with pytest.raises(PathRefusedError, match=r"path store full: .*files.max_store_bytes"):
        store.upload(path_bytes(11.0), state=IDLE, fix_lat_lon=None)
    assert [p.path_id for p in store.listing()[0]] == [a.path_id]


def test_listing_parses_each_stored_file_once(tmp_path):
    _store(tmp_path).upload(path_bytes(), state=IDLE, fix_lat_lon=None)
    (tmp_path / "paths" / ("0" * 16 + ".json")).write_bytes(b"{garbage")
    calls = []
    validate = path_validator(Config())
    store = PathStore(tmp_path, lambda data: calls.append(1) or validate(data),
                      max_bytes=10**6, max_origin_distance_m=500.0)
    for _ in range(5):
        paths, problems = store.listing()
        assert len(paths) == 1 and "corrupted" in problems["0" * 16]
    assert len(calls) == 1  # the valid one parsed once; the corrupted one never re-read


def test_prepared_hand_over_files_round_trip_and_are_cleaned(tmp_path):
    from daemon.service.control_process import load_prepared

    store = _store(tmp_path)
    path = path_validator(Config())(path_bytes())
    name = store.write_prepared(path)
    assert load_prepared(name).length_m == pytest.approx(20.0)
    assert not os.path.exists(name)
    leftover = store.write_prepared(path)
    store.discard_prepared()
    assert not os.path.exists(leftover)


def test_select_and_upload_never_record_active_themselves(tmp_path):
    store = _store(tmp_path)
    a = _active(store, path_bytes(), state=IDLE, fix_lat_lon=None)
    b = store.upload(path_bytes(30.0), state=IDLE, fix_lat_lon=None)
    refused = []

    def loop_refuses(path_id, _path):
        refused.append(path_id)
        return "path change refused: state ARMED"

    for request in ({"cmd": "select", "path_id": b.path_id},
                    {"cmd": "upload", "data_b64": _b64(path_bytes(40.0)), "select": True}):
        reply, path = serve_path_request(store, request, state=IDLE, fix_lat_lon=None,
                                         following=a.path_id, activate=loop_refuses)
        assert reply["ok"] is False and "state ARMED" in reply["error"] and path is None
        assert store.active_id() == a.path_id
    assert len(refused) == 2
