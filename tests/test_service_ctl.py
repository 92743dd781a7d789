"""mowerctl status|paths|upload|select|... against a real control socket server."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import commit_directly, serve_path_request

from daemon.cli import main
from daemon.config import Config
from daemon.paths.codec import content_id, dump_path
from daemon.paths.model import ReferencePath
from daemon.paths.store import PathStore, path_validator
from daemon.service.control_socket import ControlServer, request_limit
from drivers.gnss.enu import GeoOrigin
from drivers.values import MachineState


def _path_file(tmp_path, name="row.json", speed=0.5) -> str:
    x = np.linspace(0.0, 10.0, 21)
    zeros = np.zeros_like(x)
    path = ReferencePath(x=x, y=zeros, heading=zeros, curvature=zeros, s=x.copy(),
                         speed=np.full_like(x, speed), kind=("line",) * len(x),
                         origin=GeoOrigin(52.0, 5.0, 0.0), planner={"name": "test"},
                         path_id="row")
    file = tmp_path / name
    file.write_bytes(dump_path(path))
    return str(file)


class Daemon:
    """A stand-in for mowerd's handler: the real path store plus a tiny state machine."""

    def __init__(self, state_dir):
        self.state = MachineState.IDLE
        self.followed: ReferencePath | None = None
        self.store = PathStore(state_dir, path_validator(Config()), max_bytes=1_000_000,
                               max_origin_distance_m=500.0)

    def handle(self, request, ctx):
        peer = ctx.peer
        cmd = request["cmd"]
        if cmd in ("paths", "upload", "select"):
            reply, path = serve_path_request(self.store, request, state=self.state,
                                             fix_lat_lon=(52.0, 5.0),
                                             following=self.store.active_id(),
                                             activate=commit_directly(self.store))
            self.followed = path or self.followed
            return reply
        if cmd == "status":
            return {"ok": True, "state": self.state.name, "peer_uid": peer.uid}
        if cmd == "start":
            if self.followed is None:  # worded as the state machine words it
                return {"ok": False, "error": "start refused: no active path"}
            self.state = MachineState.FOLLOWING
            return {"ok": True, "state": self.state.name}
        return {"ok": False, "error": f"{cmd} not possible in {self.state.name}"}


@pytest.fixture
def daemon(tmp_path):
    d = Daemon(tmp_path / "state")
    with ControlServer(tmp_path / "control.sock", d.handle,
                       max_request_bytes=request_limit(1_000_000)) as srv:
        d.socket = str(srv.path)
        yield d


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, (json.loads(out) if out else None), err


def test_status(daemon, capsys):
    code, reply, _ = _run(capsys, "status", "--json", "--socket", daemon.socket)
    assert code == 0 and reply == {"ok": True, "state": "IDLE", "peer_uid": os.getuid()}
    assert main(["status", "--socket", daemon.socket]) == 0  # the summary, not the JSON
    assert capsys.readouterr().out == "state  IDLE\n"


def test_upload_select_start_then_refused_while_following(daemon, tmp_path, capsys):
    file = _path_file(tmp_path)
    code, reply, _ = _run(capsys, "upload", file, "--socket", daemon.socket)
    assert code == 0 and reply["ok"] and reply["path"]["active"] is False
    path_id = reply["path"]["path_id"]
    code, reply, _ = _run(capsys, "paths", "--socket", daemon.socket)
    assert [p["path_id"] for p in reply["paths"]] == [path_id] and reply["active"] is None
    code, reply, _ = _run(capsys, "select", path_id, "--socket", daemon.socket)
    assert code == 0 and reply["path"]["active"] and daemon.followed.length_m == 10.0
    assert _run(capsys, "start", "--socket", daemon.socket)[0] == 0
    code, reply, err = _run(capsys, "upload", _path_file(tmp_path, "b.json", 0.4), "--select",
                            "--socket", daemon.socket)
    assert code == 1 and "while FOLLOWING" in err
    assert daemon.store.active_id() == path_id


def test_refusal_exit_code_and_reason(daemon, capsys):
    code, reply, err = _run(capsys, "pause", "--socket", daemon.socket)
    assert code == 1 and reply["ok"] is False
    assert "pause refused: pause not possible in IDLE" in err
    code, _, err = _run(capsys, "select", "0123456789abcdef", "--socket", daemon.socket)
    assert code == 1 and "no stored path 0123456789abcdef" in err
    code, _, err = _run(capsys, "start", "--socket", daemon.socket)
    assert code == 1 and err == "mowerctl: start refused: no active path\n"  # said once


def test_the_path_has_one_id(daemon, tmp_path, capsys):
    """``upload``, ``paths`` and ``select`` use the file's content id and nothing else."""
    file = _path_file(tmp_path)
    code, reply, _ = _run(capsys, "upload", file, "--socket", daemon.socket)
    path_id = content_id(Path(file).read_bytes())
    assert code == 0 and reply["path"]["path_id"] == path_id
    _, listing, _ = _run(capsys, "paths", "--socket", daemon.socket)
    (summary,) = listing["paths"]
    ids = {k: v for k, v in summary.items() if isinstance(v, str) and len(v) >= 16}
    assert ids == {"path_id": path_id}, summary  # no second id next to it
    assert _run(capsys, "select", path_id, "--socket", daemon.socket)[0] == 0
    assert daemon.followed is not None and daemon.followed.path_id == path_id


def test_upload_validates_locally_before_sending(daemon, tmp_path, capsys):
    too_fast = _path_file(tmp_path, speed=2.0)
    code, reply, err = _run(capsys, "upload", too_fast, "--socket", daemon.socket)
    assert code == 2 and reply is None and "exceeds the limit" in err
    assert daemon.store.listing() == ([], {})
    code, _, err = _run(capsys, "upload", str(tmp_path / "missing.json"),
                        "--socket", daemon.socket)
    assert code == 2 and "No such file" in err


def test_upload_limits_come_from_config(daemon, tmp_path, capsys):
    config = tmp_path / "mowerd.toml"
    config.write_text(f'[files]\ncontrol_socket = "{daemon.socket}"\nmax_upload_bytes = 1024\n')
    code, _, err = _run(capsys, "upload", _path_file(tmp_path), "--config", str(config))
    assert code == 2 and "at most 1024" in err
    code, reply, _ = _run(capsys, "status", "--json", "--config", str(config))
    assert code == 0 and reply["state"] == "IDLE"
    bad = tmp_path / "bad.toml"
    bad.write_text("[files]\nmax_upload_bytes = 1\n")
    code, _, err = _run(capsys, "status", "--config", str(bad))
    assert code == 2 and "files.max_upload_bytes" in err


def test_missing_socket(tmp_path, capsys):
    code, _, err = _run(capsys, "status", "--socket", str(tmp_path / "none.sock"))
    assert code == 3 and "is mowerd running" in err


# Parse first: after the switch the interpreter's own files (under /root) are unreadable.
AS_NOBODY = ("import os, sys\n"
             "from daemon.cli import build_parser\n"
             "args = build_parser().parse_args(sys.argv[1:])\n"
             "os.setgroups([]); os.setgid(65534); os.setuid(65534)\n"
             "sys.exit(args.func(args))\n")


@pytest.mark.skipif(os.getuid() != 0, reason="needs root to act as a user outside the group")
def test_permission_denied_names_the_group(daemon):
    """mowerctl as nobody, who is neither the socket's owner nor in its group."""
    result = subprocess.run([sys.executable, "-c", AS_NOBODY, "status", "--socket",
                             daemon.socket], capture_output=True, text=True, timeout=60)
    assert result.returncode == 3, result.stderr
    assert "permission denied (join group mowerd" in result.stderr


def test_timeout_is_sent_as_the_request_deadline(tmp_path, capsys):
    """``mowerctl --timeout 3``: the daemon must not act on the request after 2.7 s."""
    seen = []

    def handler(request, ctx):
        seen.append((request.get("timeout_s"), ctx.deadline - ctx.arrival))
        return {"ok": True}

    with ControlServer(tmp_path / "c.sock", handler, max_request_bytes=4096) as srv:
        assert _run(capsys, "start", "--socket", str(srv.path), "--timeout", "3")[0] == 0
    assert seen == [(2.7, pytest.approx(2.7))]
