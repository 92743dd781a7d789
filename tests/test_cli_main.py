"""``mowerctl`` as a whole: --version, help text without reST, negative values, no tracebacks."""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import pytest

from daemon import __version__
from daemon.cli import COMMANDS, build_parser, main, plain
from daemon.cli import report as report_cli
from daemon.service.main import build_parser as mowerd_parser

ROOT = Path(__file__).resolve().parents[1]


def _help(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def test_version_is_the_distribution_version(capsys: pytest.CaptureFixture[str]) -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert __version__ == project["version"]
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out == f"mowerctl {__version__}\n"
    with pytest.raises(SystemExit) as exc:
        mowerd_parser().parse_args(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out == f"mowerd {__version__}\n"


@pytest.mark.parametrize("command", [*COMMANDS, "gnss parse"])
def test_help_has_no_rest_markup(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    out = _help(capsys, *command.split())
    assert "`" not in out and ":class:" not in out and ":func:" not in out, out


def test_every_option_has_help_text(capsys: pytest.CaptureFixture[str]) -> None:
    """Every option of plan and sim says what it is (--start, --goal and --seed did not)."""
    for command in ("plan", "sim"):
        sub = next(a for a in build_parser([command])._actions
                   if isinstance(a, argparse._SubParsersAction))
        for action in sub.choices[command]._actions:
            assert action.help, f"{command} {action.option_strings} has no help text"


def test_plain_drops_literals_and_roles() -> None:
    assert plain("``mowerctl sim``: the :class:`~daemon.core.loop.GuidanceCore` and "
                 ":func:`daemon.service.daemon.run`, `x`") == \
        "mowerctl sim: the GuidanceCore and run, x"
    assert plain(None) is None


def test_negative_origin_is_a_value(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capture = tmp_path / "empty.nmea"
    capture.write_bytes(b"")
    assert main(["gnss", "parse", str(capture), "--origin", "-33.9,-70.6"]) == 0
    capsys.readouterr()


def test_an_unexpected_error_is_one_line_and_exit_70(monkeypatch: pytest.MonkeyPatch,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    def broken(args: argparse.Namespace) -> int:
        raise RuntimeError("something nobody expected")

    monkeypatch.setattr(report_cli, "run", broken)
    argv = ["report", "--db", "x.sqlite", "--run", "1", "-o", "out"]
    assert main(argv) == 70
    out, err = capsys.readouterr()
    assert out == ""
    assert err == ("mowerctl report: internal error: RuntimeError: something nobody expected "
                   "(MOWERCTL_TRACEBACK=1 shows where)\n")
    monkeypatch.setenv("MOWERCTL_TRACEBACK", "1")
    with pytest.raises(RuntimeError):
        main(argv)


def test_an_os_error_names_the_file_and_exits_2(monkeypatch: pytest.MonkeyPatch,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    def disk_full(args: argparse.Namespace) -> int:
        raise OSError(28, "No space left on device", "out/track.png")

    monkeypatch.setattr(report_cli, "run", disk_full)
    assert main(["report", "--db", "x.sqlite", "--run", "1", "-o", "out"]) == 2
    assert capsys.readouterr().err == \
        "mowerctl report: out/track.png: No space left on device\n"
