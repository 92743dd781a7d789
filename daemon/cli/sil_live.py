"""``mowerctl sil-live``: the real mowerd service against the SIL plant, live, until Ctrl-C.

The service (``daemon.service``'s loop, control socket, path store, telemetry) and the plant
run in this process (hil/live.py) over python-can's ``virtual`` bus and NMEA through a pty,
in real time.  The scenario's path (``--scenario``), or the IA* plan of a field's route
(``--field``), is uploaded and selected; nothing moves until an operator sends ``start``
(``mowerctl start --socket ...``, or the web app).  Lines on stdin go to the plant
(``fault KIND [SECONDS]``, ``clear KIND``, ``badcrc FRAME``, ... as ``python -m hil.plant``
takes them; ``help`` lists them).  Everything lives in ``--dir`` (default:
a new directory under /tmp): ``mowerd.toml``, ``control.sock``, ``state/`` (paths,
``telemetry.sqlite``), ``truth.jsonl`` (the plant's ground truth).  The first lines printed
name them; SIGINT or SIGTERM ends it (a controlled stop, then exit).
"""

from __future__ import annotations

import argparse
import math
import queue
import sys
import tempfile
import threading
import uuid
from pathlib import Path

from daemon.config import Config, load_config
from daemon.config_docs import sil_toml
from drivers.gnss.enu import GeoOrigin


def add_parser(sub: argparse._SubParsersAction) -> None:
    from daemon.service.logs import add_log_arguments
    from hil.scenarios import SCENARIOS

    p = sub.add_parser("sil-live", help="run mowerd live against the SIL plant (Ctrl-C ends)",
                       description=__doc__)
    what = p.add_mutually_exclusive_group()
    what.add_argument("--scenario", choices=SCENARIOS,
                      help="built-in path and start pose (default orchard: IA* over the "
                           "bundled demo orchard)")
    what.add_argument("--field", type=Path, metavar="FILE",
                      help="a GeoJSON field with properties.start/goal/vias: its route is "
                           "planned with IA* and becomes the active path")
    p.add_argument("--dir", type=Path, metavar="DIR",
                   help="where config, socket, state and truth go (default: a new /tmp dir)")
    p.add_argument("--seed", type=int, default=0, help="seed of the plant's noise")
    add_log_arguments(p)
    p.set_defaults(func=run)


def _fail(msg: str) -> int:
    print(f"mowerctl sil-live: {msg}", file=sys.stderr)
    return 2


def field_file(args: argparse.Namespace) -> Path | None:
    """The field the map shows: ``--field``, the demo orchard for ``orchard``, else none."""
    from daemon.planning import demo_orchard_file

    if args.field is not None:
        return args.field
    return demo_orchard_file() if (args.scenario or "orchard") == "orchard" else None


def write_config(directory: Path, origin: GeoOrigin | None) -> Path:
    """``directory/mowerd.toml``: the SIL example on a fresh ``virtual`` channel, its ENU
    origin the field's (``origin``) where it has one, else the plant's default."""
    from hil.live import LIVE_LIMITS, sil_overrides

    config = directory / "mowerd.toml"
    gnss = {} if origin is None else {"gnss": {"origin_lat_deg": origin.lat_deg,
                                               "origin_lon_deg": origin.lon_deg}}
    config.write_text(sil_toml(sil_overrides(
        directory, interface="virtual", channel=f"sil-live-{uuid.uuid4().hex}",
        gnss_port=directory / "gnss.pty", **LIVE_LIMITS, **gnss)))
    return config


def _upload(socket_path: Path, data: bytes, service_thread: threading.Thread) -> None:
    """Upload and select the path as an operator would, once the socket is there."""
    import base64

    from daemon.service.control_socket import ControlClientError, send_request
    from hil.live import wait_for_socket, wait_for_status

    try:
        wait_for_socket(socket_path, service_thread)
        wait_for_status(socket_path)
        reply = send_request(socket_path, {"cmd": "upload", "select": True,
                                           "data_b64": base64.b64encode(data).decode()},
                             timeout_s=60.0)
    except (TimeoutError, ControlClientError) as exc:
        print(f"sil-live: the path was not uploaded: {exc}", file=sys.stderr, flush=True)
        return
    if reply.get("ok"):
        print(f"sil-live: path {reply['path']['path_id']} uploaded and selected; "
              "waiting for an operator's start", flush=True)
    else:
        print(f"sil-live: upload refused: {reply.get('error')}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from daemon.cli.sim import named_scenario
    from daemon.paths.codec import dump_path
    from daemon.planning import MapError, PlanError, plan_demo_orchard
    from daemon.planning.fields import load_field
    from daemon.service.daemon import Service
    from daemon.service.daemon import run as run_service
    from daemon.service.logs import configure_logging
    from hil import scenarios
    from hil.live import LIVE_PLANT_ARGS, start_plant
    from hil.plant.__main__ import stdin_lines

    directory = args.dir or Path(tempfile.mkdtemp(prefix="mowerd-sil-"))
    directory.mkdir(parents=True, exist_ok=True)
    field = field_file(args)
    try:
        origin = None if field is None else load_field(field).origin
    except MapError as exc:
        return _fail(str(exc))
    config_path = write_config(directory, origin)
    cfg: Config = load_config(config_path)
    try:
        if args.field is not None:
            scenario = scenarios.from_path(args.field.stem, plan_demo_orchard(
                cfg.vehicle, cfg.control.speed_mps, args.field))
        else:
            scenario = named_scenario(args.scenario or "orchard", cfg)
    except (MapError, PlanError) as exc:
        return _fail(str(exc))
    print(f"config:         {config_path}\n"
          f"control socket: {cfg.files.control_socket}\n"
          f"telemetry:      {Path(cfg.files.state_dir) / cfg.telemetry.db}\n"
          f"truth:          {directory / 'truth.jsonl'}\n"
          f"field:          {field or 'none'}\n"
          f"operator:       mowerctl status --socket {cfg.files.control_socket}",
          flush=True)
    configure_logging(args.log_level, args.log_json)
    start = f"{scenario.start_e},{scenario.start_n},{math.degrees(scenario.start_heading)}"
    commands: queue.Queue[str] = queue.Queue()
    threading.Thread(target=stdin_lines, args=(commands,), daemon=True).start()
    plant, plant_stop = start_plant(cfg.can.channel, Path(cfg.gnss.port), "--hdt",
                                    "--seed", str(args.seed), "--start", start,
                                    "--origin", f"{cfg.gnss.origin_lat_deg},"
                                    f"{cfg.gnss.origin_lon_deg}",
                                    "--truth-log", str(directory / "truth.jsonl"),
                                    *LIVE_PLANT_ARGS,
                                    commands=commands)
    service = Service(cfg, config_path=str(config_path))
    uploader = threading.Thread(target=_upload, daemon=True, args=(
        Path(cfg.files.control_socket), dump_path(scenario.path), threading.current_thread()))
    uploader.start()
    try:
        return run_service(cfg, service=service)  # SIGINT/SIGTERM: a controlled stop, then 0
    finally:
        plant_stop.set()
        plant.join(10.0)
