"""systemd/: unit files, sysusers.d and tmpfiles.d pass systemd's own checks.

Skipped only where systemd-analyze is absent AND not in CI (CI installs it via
hil/vm/install-deps.sh; there the check must run).
"""

from __future__ import annotations

import configparser
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from daemon.config import CanConfig, FilesConfig

SYSTEMD_DIR = Path(__file__).resolve().parents[1] / "systemd"
needs_systemd = pytest.mark.skipif(
    shutil.which("systemd-analyze") is None and not os.environ.get("CI"),
    reason="systemd-analyze not installed (hil/vm/install-deps.sh installs it)",
)


def _mowerd_bin() -> str:
    return str(Path(sys.executable).with_name("mowerd"))


def _verify(directory: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(directory / "verify.sh")], capture_output=True, text=True, timeout=120,
        env={**os.environ, "MOWERD_BIN": _mowerd_bin()},
    )


@needs_systemd
def test_verify_script_passes():
    result = _verify(SYSTEMD_DIR)
    assert result.returncode == 0, result.stdout + result.stderr


@needs_systemd
def test_verify_script_catches_a_bad_directive(tmp_path):
    copy = tmp_path / "systemd"
    shutil.copytree(SYSTEMD_DIR, copy)
    unit = copy / "mowerd.service"
    unit.write_text(unit.read_text().replace("NoNewPrivileges=yes", "NoNewPrivilege=yes"))
    result = _verify(copy)
    assert result.returncode != 0
    assert "NoNewPrivilege" in result.stdout + result.stderr


def _unit(name: str) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # systemd keys are case-sensitive
    parser.read(SYSTEMD_DIR / name)
    return parser


def test_service_is_notify_with_watchdog_and_no_capabilities():
    service = _unit("mowerd.service")["Service"]
    assert service["Type"] == "notify" and service["NotifyAccess"] == "main"
    assert service["WatchdogSec"] and service["Restart"] == "on-failure"
    assert service["CapabilityBoundingSet"] == ""
    assert service["RestrictAddressFamilies"].split() == ["AF_UNIX", "AF_CAN"]
    assert service["ExecStart"].split()[1:] == ["--config", "/etc/mowerd/mowerd.toml"]


def test_the_install_steps_put_mowerd_where_the_unit_runs_it():
    """README and docs/service.md install into the venv whose mowerd ExecStart names."""
    binary = Path(_unit("mowerd.service")["Service"]["ExecStart"].split()[0])
    venv = binary.parent.parent
    assert binary == venv / "bin" / "mowerd"
    root = SYSTEMD_DIR.parent
    for doc in (root / "README.md", root / "docs" / "service.md"):
        text = doc.read_text()
        assert f"python3 -m venv {venv}" in text, doc
        commands = re.findall(r"^\s*(?:python3 -m venv \S+ && )?(\S*)pip install \.", text,
                              re.MULTILINE)  # shell lines, not the prose around them
        assert set(commands) == {f"{venv}/bin/"}, doc


def test_service_directories_match_the_config_defaults():
    service = _unit("mowerd.service")["Service"]
    files = FilesConfig()
    assert f"/var/lib/{service['StateDirectory']}" == files.state_dir
    assert service["ReadWritePaths"] == files.state_dir
    assert Path(files.control_socket).parent == Path("/run") / service["RuntimeDirectory"]


def test_can0_network_matches_the_config_bitrate():
    network = _unit("80-can0.network")
    assert network["Match"]["Name"] == CanConfig().channel
    bitrate = network["CAN"]["BitRate"]
    assert int(bitrate.removesuffix("K")) * 1000 == CanConfig().bitrate
    assert network["CAN"]["RestartSec"]


def test_the_web_unit_listens_on_localhost_only_and_mowerd_keeps_no_ip():
    web = _unit("mowerd-web.service")["Service"]
    args = web["ExecStart"].split()
    assert args[0] == "/opt/mowerd/bin/mowerd-web" and args[1] == "serve"
    assert args[args.index("--bind") + 1] == "127.0.0.1"
    assert web["IPAddressDeny"] == "any" and web["IPAddressAllow"] == "localhost"
    assert web["SocketBindDeny"] == "any" and web["SocketBindAllow"] == "tcp:8080"
    assert web["CapabilityBoundingSet"] == "" and web["ProtectSystem"] == "strict"
    assert web["SupplementaryGroups"] == "mowerd"  # the control socket's group, nothing more
    assert web["LoadCredential"] == "users:/etc/mowerd-web/users"
    mowerd = _unit("mowerd.service")["Service"]
    assert mowerd["IPAddressDeny"] == "any" and "AF_INET" not in mowerd["RestrictAddressFamilies"]
