"""``mowerctl status|paths|upload|select|start|pause|resume|stop|reset``: talk to mowerd.

Each sub-command sends one request over the control socket (see
``daemon.control_socket``) and prints the daemon's JSON reply on stdout.
Exit status: 0 done, 1 refused by the daemon (reason on stderr), 2 bad local
input (the path file fails the same validation the daemon applies), 3 the
daemon cannot be reached (socket missing, permission denied, no reply).
"""

from __future__ import annotations

import argparse
import base64
import json
import sys
from pathlib import Path
from typing import Any

from daemon.config import Config, ConfigError, load_config
from daemon.control_socket import ControlClientError, send_request
from daemon.pathfile import PathFileError
from daemon.pathstore import path_validator

EXIT_REFUSED, EXIT_LOCAL, EXIT_UNREACHABLE = 1, 2, 3

_SIMPLE = {
    "status": "show the daemon's state, faults, fix and active path",
    "paths": "list the stored paths and the active one",
    "start": "start following the active path (from IDLE/ARMED/FINISHED)",
    "pause": "controlled stop, keep the progress along the path",
    "resume": "continue a paused run",
    "stop": "controlled stop, end the run",
    "reset": "clear latched faults (the cause must be gone)",
}


def add_parser(subparsers: Any) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--socket", metavar="PATH",
                        help="control socket (default: files.control_socket of --config, "
                             "else /run/mowerd/control.sock)")
    common.add_argument("--config", metavar="TOML",
                        help="mowerd.toml for the socket path and the upload limits")
    common.add_argument("--timeout", type=float, default=30.0, metavar="S",
                        help="seconds to wait for the reply (default 30)")
    for name, help_text in _SIMPLE.items():
        p = subparsers.add_parser(name, help=help_text, parents=[common])
        p.set_defaults(func=_run_simple, ctl_command=name)
    upload = subparsers.add_parser("upload", parents=[common],
                                   help="validate a path file here, then store it on the mower")
    upload.add_argument("file", metavar="FILE", help="path file (mowerctl plan output)")
    upload.add_argument("--select", action="store_true", help="also make it the active path")
    upload.set_defaults(func=_run_upload)
    select = subparsers.add_parser("select", parents=[common],
                                   help="make a stored path (by id) the active one")
    select.add_argument("path_id", metavar="ID",
                        help="the path's id (16 hex digits) as 'mowerctl paths' and 'upload' "
                             "print it: the SHA-256 prefix of the file, sha256sum FILE | cut "
                             "-c1-16")
    select.set_defaults(func=_run_select)


def _config(args: argparse.Namespace) -> Config | None:
    if args.config is None:
        return Config()
    try:
        return load_config(args.config)
    except ConfigError as exc:
        print(f"mowerctl: {exc}", file=sys.stderr)
        return None


def _ask(args: argparse.Namespace, config: Config, request: dict[str, Any]) -> int:
    socket_path = args.socket or config.files.control_socket
    try:
        reply = send_request(socket_path, request, timeout_s=args.timeout)
    except ControlClientError as exc:
        print(f"mowerctl: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    print(json.dumps(reply, indent=2, sort_keys=True))
    if not reply["ok"]:
        print(f"mowerctl: {request['cmd']} refused: {reply.get('error', '(no reason given)')}",
              file=sys.stderr)
        return EXIT_REFUSED
    return 0


def _run_simple(args: argparse.Namespace) -> int:
    config = _config(args)
    return EXIT_LOCAL if config is None else _ask(args, config, {"cmd": args.ctl_command})


def _run_select(args: argparse.Namespace) -> int:
    config = _config(args)
    if config is None:
        return EXIT_LOCAL
    return _ask(args, config, {"cmd": "select", "path_id": args.path_id})


def _run_upload(args: argparse.Namespace) -> int:
    config = _config(args)
    if config is None:
        return EXIT_LOCAL
    try:
        data = Path(args.file).read_bytes()
    except OSError as exc:
        print(f"mowerctl: {args.file}: {exc.strerror}", file=sys.stderr)
        return EXIT_LOCAL
    limit = config.files.max_upload_bytes
    if len(data) > limit:
        print(f"mowerctl: {args.file}: {len(data)} bytes, the daemon accepts at most {limit}"
              " (files.max_upload_bytes)", file=sys.stderr)
        return EXIT_LOCAL
    try:
        path_validator(config)(data)
    except PathFileError as exc:
        print(f"mowerctl: {args.file}: not a valid path file: {exc.reason}", file=sys.stderr)
        return EXIT_LOCAL
    request = {"cmd": "upload", "data_b64": base64.b64encode(data).decode("ascii"),
               "select": args.select}
    return _ask(args, config, request)
