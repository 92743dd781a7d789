"""``mowerctl status|paths|upload|select|start|pause|resume|stop|reset|align``: talk to mowerd.

Each sub-command sends one request over the control socket (see
``daemon.service.control_socket``) and prints the daemon's JSON reply on stdout;
``status`` prints a short summary instead unless ``--json`` asks for the reply.
Exit status: 0 done, 1 refused by the daemon (reason on stderr), 2 bad local
input (the path file fails the same validation the daemon applies), 3 the
daemon cannot be reached (socket missing, permission denied, no reply).
"""

from __future__ import annotations

import argparse
import base64
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from daemon.commands import OperatorCommand
from daemon.config import Config, ConfigError, load_config
from daemon.paths.codec import PathFileError
from daemon.paths.store import path_validator
from daemon.service.control_socket import ControlClientError, send_request
from drivers.values import FIX_QUALITY_NAMES

EXIT_REFUSED, EXIT_LOCAL, EXIT_UNREACHABLE = 1, 2, 3

Op = OperatorCommand
_SIMPLE = {  # the commands without arguments; upload and select have parsers of their own
    Op.STATUS: "show the daemon's state, faults, fix and active path",
    Op.PATHS: "list the stored paths and the active one",
    Op.START: "start following the active path (from IDLE/ARMED/FINISHED)",
    Op.PAUSE: "controlled stop, keep the progress along the path",
    Op.RESUME: "continue a paused run",
    Op.STOP: "controlled stop, end the run",
    Op.RESET: "clear latched faults (the cause must be gone)",
    Op.ALIGN: "start with the alignment creep: a single antenna finds the heading by creeping "
              "straight ahead along the path's first line (the same as start --align)",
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
    for command, help_text in _SIMPLE.items():
        p = subparsers.add_parser(command.value, help=help_text, parents=[common])
        p.set_defaults(func=_run_simple, ctl_command=command)
    subparsers.choices[Op.START].add_argument(
        "--align", action="store_true",
        help="no heading yet (single antenna): creep alignment.distance_m straight ahead at "
             "alignment.speed_mps first; only within safety.engage_max_distance_m of the "
             "path's start, its first line straight for longer than the creep")
    status = subparsers.choices[Op.STATUS]
    status.add_argument("--json", action="store_true",
                        help="print the daemon's whole reply as JSON instead of the summary")
    upload = subparsers.add_parser(Op.UPLOAD.value, parents=[common],
                                   help="validate a path file here, then store it on the mower")
    upload.add_argument("file", metavar="FILE", help="path file (mowerctl plan output)")
    upload.add_argument("--select", action="store_true", help="also make it the active path")
    upload.set_defaults(func=_run_upload)
    select = subparsers.add_parser(Op.SELECT.value, parents=[common],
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


def _ask(args: argparse.Namespace, config: Config, request: dict[str, Any],
         render: Callable[[dict[str, Any]], str] | None = None) -> int:
    """Send ``request``; print the reply (``render``-ed when it is ok), the refusal on stderr."""
    socket_path = args.socket or config.files.control_socket
    try:
        reply = send_request(socket_path, request, timeout_s=args.timeout)
    except ControlClientError as exc:
        print(f"mowerctl: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    if reply["ok"] and render is not None:
        print(render(reply))
    else:
        print(json.dumps(reply, indent=2, sort_keys=True))
    if not reply["ok"]:
        print(f"mowerctl: {refusal(request['cmd'], reply)}", file=sys.stderr)
        return EXIT_REFUSED
    return 0


def refusal(cmd: str, reply: dict[str, Any]) -> str:
    """``<cmd> refused: <reason>``, once (the state machine's reasons already say it)."""
    prefix = f"{cmd} refused: "
    return prefix + str(reply.get("error") or "(no reason given)").removeprefix(prefix)


def format_status(reply: dict[str, Any]) -> str:
    """The short summary of a ``status`` reply: state, fault, fix, pose, path, speeds, deck,
    live coverage, loop.

    Only what the reply holds is shown (a daemon of another version may lack a part).
    """
    rows: list[tuple[str, str]] = []
    fault = reply.get("fault")
    rows.append(("state", str(reply.get("state", "?"))
                 + (f", fault {fault}" if fault not in (None, "NONE") else "")))
    if reply.get("reasons"):
        rows.append(("reasons", "; ".join(map(str, reply["reasons"]))))
    if reply.get("active_conditions"):
        rows.append(("conditions", ", ".join(map(str, reply["active_conditions"]))))
    if "fix_quality" in reply:
        quality = reply["fix_quality"]
        fix = f"{FIX_QUALITY_NAMES.get(quality, 'unknown')} ({quality})"
        if reply.get("correction_age_s") is not None:
            fix += f", corrections {reply['correction_age_s']:.1f} s old"
        if reply.get("fix_lat_lon"):
            fix += ", {:.7f} {:.7f}".format(*reply["fix_lat_lon"])
        rows.append(("fix", fix))
    if reply.get("corrections"):
        rows.append(("corrections", format_corrections(reply["corrections"])))
    pose = reply.get("pose")
    if "pose" in reply:
        rows.append(("pose", "none (not valid)" if pose is None else
                     f"e {pose['e_m']:.2f} m, n {pose['n_m']:.2f} m, heading "
                     f"{pose['heading_deg']:.1f} deg, +-{pose['std_pos_m']:.2f} m"))
    heading = reply.get("heading")
    if heading is not None:
        std = heading.get("std_deg")
        rows.append(("heading", ("unknown" if std is None else f"+-{std:.1f} deg (1 sigma)")
                     + (", gyro calibrated" if heading.get("gyro_bias_calibrated")
                        else ", gyro not calibrated (stand still)")))
    if "active_path_id" in reply:
        path = reply["active_path_id"] or "none"
        if reply.get("progress") is not None:
            path += f", progress {100 * reply['progress']:.1f} %"
        if reply.get("xte_m") is not None:
            path += f", cross-track {reply['xte_m']:+.3f} m"
        rows.append(("path", path))
    command = reply.get("command")
    if command is not None:
        speeds = (f"tracks commanded L {command['left_mps']:+.2f} R {command['right_mps']:+.2f}"
                  f" m/s ({command['mode']})")
        if pose is not None:
            speeds = f"{pose['speed_mps']:.2f} m/s, " + speeds
        rows.append(("speeds", speeds))
    if "deck_on" in reply:
        rows.append(("deck", "on" if reply["deck_on"] else "off"))
    if (reply.get("coverage") or {}).get("state", "none") != "none":
        rows.append(("coverage", format_coverage(reply["coverage"])))
    loop = reply.get("loop")
    if loop:
        rows.append(("loop", f"{loop['rate_hz']:g} Hz, iteration p99 "
                     f"{1000 * loop['iteration_p99_s']:.2f} ms (max "
                     f"{1000 * loop['iteration_max_s']:.2f}), jitter p99 "
                     f"{1000 * loop['jitter_p99_s']:.2f} ms, {loop['overruns']} overruns"))
    telemetry = reply.get("telemetry")
    if telemetry:
        rows.append(("telemetry", "off" if not telemetry.get("enabled") else
                     "ok" if telemetry.get("healthy") else
                     f"degraded: {telemetry.get('degraded_reason')}"))
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {text}" for name, text in rows)


def format_coverage(c: dict[str, Any]) -> str:
    """The live coverage of the run in one line (``status.coverage``,
    daemon.service.coverage_process)."""
    if c.get("state") == "unavailable":
        return f"not measured: {c.get('error')}"
    age = c.get("age_s")
    return (f"{c.get('coverage_pct', 0.0):.2f} % of {c.get('mowable_m2', 0.0):.0f} m² mowable, "
            f"{c.get('mown_m2', 0.0):.1f} m² mown, overlap {c.get('overlap_pct', 0.0):.1f} %, "
            + ("no sample yet" if age is None else f"as of {age:.1f} s ago")
            + (" (run ended)" if c.get("state") == "ended" else ""))


def format_corrections(c: dict[str, Any]) -> str:
    """mowerd-ntrip's state in one line (``status.corrections``, drivers.gnss.corrections)."""
    state = c.get("state")
    if state == "absent":
        return f"no NTRIP client state ({c.get('file')}: is mowerd-ntrip running?)"
    if state == "unreadable":
        return f"NTRIP client state unreadable: {c.get('error')}"
    if state == "stale":
        return (f"NTRIP client silent for {c.get('status_age_s', 0):.0f} s (is mowerd-ntrip "
                f"running?), last RTCM {_age(c.get('age_s'))}")
    text = f"{state} {c.get('caster')}"
    if state == "waiting":
        text += f" ({c.get('reason')}, retry in {c.get('retry_in_s') or 0:.0f} s)"
    return text + f", last RTCM {_age(c.get('age_s'))}"


def _age(age_s: float | None) -> str:
    return "never" if age_s is None else f"{age_s:.1f} s ago"


def _run_simple(args: argparse.Namespace) -> int:
    config = _config(args)
    if config is None:
        return EXIT_LOCAL
    summary = args.ctl_command is Op.STATUS and not args.json
    command = Op.ALIGN if getattr(args, "align", False) else args.ctl_command
    return _ask(args, config, {"cmd": command}, format_status if summary else None)


def _run_select(args: argparse.Namespace) -> int:
    config = _config(args)
    if config is None:
        return EXIT_LOCAL
    return _ask(args, config, {"cmd": Op.SELECT, "path_id": args.path_id})


def upload_problem(config: Config, data: bytes) -> str | None:
    """Why the daemon would refuse ``data`` as a path file (the validation it applies, with
    ``config``'s limits), None if it would take it; mowerctl upload and mowerd-web check here."""
    limit = config.files.max_upload_bytes
    if len(data) > limit:
        return f"{len(data)} bytes, the daemon accepts at most {limit} (files.max_upload_bytes)"
    try:
        path_validator(config)(data)
    except PathFileError as exc:
        return f"not a valid path file: {exc.reason}"
    return None


def _run_upload(args: argparse.Namespace) -> int:
    config = _config(args)
    if config is None:
        return EXIT_LOCAL
    try:
        data = Path(args.file).read_bytes()
    except OSError as exc:
        print(f"mowerctl: {args.file}: {exc.strerror}", file=sys.stderr)
        return EXIT_LOCAL
    problem = upload_problem(config, data)
    if problem is not None:
        print(f"mowerctl: {args.file}: {problem}", file=sys.stderr)
        return EXIT_LOCAL
    request = {"cmd": Op.UPLOAD, "data_b64": base64.b64encode(data).decode("ascii"),
               "select": args.select}
    return _ask(args, config, request)
