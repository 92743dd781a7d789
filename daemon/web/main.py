"""mowerd-web: the operator's web app, a process of its own beside mowerd.

``mowerd-web serve --config /etc/mowerd/mowerd.toml --users /etc/mowerd-web/users``
serves the app (uvicorn) on 127.0.0.1:8080 by default; it reads mowerd's config only for
the control socket, the upload limits, the telemetry database and the ENU origin.
``mowerd-web passwd --users FILE NAME [--role operator|viewer]`` adds or changes a user
(the password is read from the terminal, or from stdin when it is not one).
"""

from __future__ import annotations

import argparse
import getpass
import sys
from pathlib import Path

from daemon import __version__
from daemon.config import ConfigError, load_config
from daemon.web.auth import ROLES, UsersFileError, load_users, set_user

DEFAULT_CONFIG = "/etc/mowerd/mowerd.toml"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mowerd-web", description=__doc__.splitlines()[0])
    ap.add_argument("--version", action="version", version=f"mowerd-web {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    serve = sub.add_parser("serve", help="serve the web app")
    serve.add_argument("--config", default=DEFAULT_CONFIG, help="mowerd's TOML config")
    serve.add_argument("--users", type=Path, required=True,
                       help="users file (mowerd-web passwd writes it; mode 0600)")
    serve.add_argument("--field", type=Path, help="GeoJSON field drawn under the map")
    serve.add_argument("--bind", default="127.0.0.1",
                       help="address to listen on (default 127.0.0.1: put a TLS proxy in "
                            "front for other machines, docs/operator.md)")
    serve.add_argument("--port", type=int, default=8080)
    serve.add_argument("--cache-dir", type=Path, default=Path("/var/lib/mowerd-web"),
                       help="the app's own files: copies of uploads, rendered reports")
    serve.add_argument("--poll-hz", type=float, default=10.0,
                       help="status polls of mowerd per second, for all clients together "
                            "(1..50, default 10)")
    serve.add_argument("--secure-cookie", action="store_true",
                       help="session cookie only over https (behind the TLS proxy)")
    serve.add_argument("--log-level", default="info",
                       choices=("debug", "info", "warning", "error"))
    serve.set_defaults(func=_serve)
    passwd = sub.add_parser("passwd", help="add a user or change a password")
    passwd.add_argument("--users", type=Path, required=True)
    passwd.add_argument("--role", choices=ROLES, default="operator")
    passwd.add_argument("name")
    passwd.set_defaults(func=_passwd)
    return ap


def _passwd(args: argparse.Namespace) -> int:
    if sys.stdin.isatty():
        password = getpass.getpass(f"password for {args.name}: ")
        if password != getpass.getpass("again: "):
            print("mowerd-web: the passwords differ", file=sys.stderr)
            return 1
    else:
        password = sys.stdin.readline().rstrip("\n")
    if len(password) < 8:
        print("mowerd-web: a password needs at least 8 characters", file=sys.stderr)
        return 1
    try:
        set_user(args.users, args.name, args.role, password)
    except (UsersFileError, OSError) as exc:
        print(f"mowerd-web: {exc}", file=sys.stderr)
        return 2
    print(f"{args.users}: {args.name} ({args.role}) set")
    return 0


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from daemon.service.logs import configure_logging
    from daemon.web.app import WebSettings, create_app

    if not 1.0 <= args.poll_hz <= 50.0:
        print("mowerd-web: --poll-hz: 1..50", file=sys.stderr)
        return 2
    try:
        cfg = load_config(args.config)
        users = load_users(args.users)
    except ConfigError as exc:
        print(f"mowerd-web: {exc.source}: {'; '.join(exc.errors)}", file=sys.stderr)
        return 2
    except UsersFileError as exc:
        print(f"mowerd-web: {exc}", file=sys.stderr)
        return 2
    configure_logging(args.log_level)
    settings = WebSettings(cfg, users, field=args.field, cache_dir=args.cache_dir,
                           poll_hz=args.poll_hz, secure_cookie=args.secure_cookie)
    print(f"mowerd-web: http://{args.bind}:{args.port}/ (mowerd at {settings.socket})",
          flush=True)
    uvicorn.run(create_app(settings), host=args.bind, port=args.port,
                log_level=args.log_level, ws="websockets-sansio", proxy_headers=False,
                server_header=False)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
