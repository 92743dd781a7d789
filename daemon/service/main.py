"""mowerd: the onboard daemon's command line.

``mowerd --check-config FILE`` validates a config file: exit 0, or every error on
its own line (naming the key and the allowed range) on stderr and exit 2.
``mowerd --config FILE`` validates the same way and then runs the daemon
(:func:`daemon.service.daemon.run`).
"""

from __future__ import annotations

import argparse
import sys

from daemon import __version__
from daemon.config import Config, ConfigError, load_config
from daemon.service.logs import add_log_arguments, configure_logging

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_CONFIG = 2  # also argparse's exit code for bad arguments


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mowerd", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"mowerd {__version__}")
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--config", metavar="FILE", help="run the daemon with this TOML config")
    what.add_argument("--check-config", metavar="FILE",
                      help="validate this TOML config and exit (0 ok, 2 errors)")
    add_log_arguments(parser)
    return parser


def _load(path: str) -> Config | None:
    try:
        return load_config(path)
    except ConfigError as exc:
        for error in exc.errors:
            print(f"{exc.source}: {error}", file=sys.stderr)
        return None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    cfg = _load(args.check_config or args.config)
    if cfg is None:
        return EXIT_CONFIG
    if args.check_config:
        print(f"{args.check_config}: ok")
        return EXIT_OK
    configure_logging(args.log_level, args.log_json)
    from daemon.service.daemon import run  # the composition root; imported only to run

    return int(run(cfg, config_path=args.config,
                           log_options=(args.log_level, args.log_json)))


if __name__ == "__main__":
    sys.exit(main())
