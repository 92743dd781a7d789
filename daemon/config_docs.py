"""The generated docs: the config reference (docs/config.md), the shipped examples, and the
fault reaction table in docs/safety.md.

``python -m daemon.config_docs`` rewrites the generated parts: the table between
the markers in docs/config.md, every file in daemon/examples/ listed in
:data:`EXAMPLES`, and the fault reaction table between the markers in
docs/safety.md.  ``--check`` only reports (exit 1) when one is out of date.
The config parts come from :func:`daemon.config.describe`, so a new setting shows
up in the docs and in both examples (with its doc as the comment) after one run;
the fault table from :data:`daemon.core.safety.FAULT_TABLE`, its one copy.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from daemon.config import Config, describe
from daemon.core.safety import FAULT_TABLE
from daemon.mqtt.config import MqttConfig
from daemon.ntrip.config import NtripConfig
from dbc.reference import replace_block

ROOT = Path(__file__).resolve().parents[1]
DOC_PATH = ROOT / "docs" / "config.md"
EXAMPLES_DIR = Path(__file__).resolve().parent / "examples"
SIL_TOML = EXAMPLES_DIR / "sil.toml"
BEGIN = "<!-- BEGIN config reference (python -m daemon.config_docs) -->"
END = "<!-- END config reference -->"
SAFETY_DOC_PATH = ROOT / "docs" / "safety.md"
NTRIP_DOC_PATH = ROOT / "docs" / "ntrip.md"  # mowerd-ntrip's settings, the same way
MQTT_DOC_PATH = ROOT / "docs" / "mqtt.md"  # mowerd-mqtt's
SAFETY_BEGIN = "<!-- BEGIN fault reaction table (python -m daemon.config_docs) -->"
SAFETY_END = "<!-- END fault reaction table -->"


@dataclass(frozen=True)
class Example:
    """An example file: a header and the settings that differ from the defaults.

    ``values`` maps a dotted key to (value, why); every other key is written
    with its default so the file lists every setting.
    """

    header: str
    values: dict[str, tuple[Any, str]] = field(default_factory=dict)
    config: type = Config  # the settings tree it is an example of
    check: str = "mowerd --check-config FILE"  # the command that validates it


EXAMPLES: dict[str, Example] = {
    "field-g33.toml": Example(
        header=(
            "The paper's field machine: the Kalman G33 tracked orchard mower\n"
            "(Liu et al. 2024, Table 4: size 1.07 x 0.98 x 0.44 m, track length L1 = 0.60 m,\n"
            "gauge L2 = 0.75 m, R = 2 m, V1 = V2 = 1.5 m/s, omega = 0.2 rad/s).\n"
            "RTK receiver on USB, track motor controller and IMU on can0."
        ),
        values={
            "vehicle.track_gauge_m": (0.75, "Table 4: L2"),
            "vehicle.track_length_m": (0.60, "Table 4: L1"),
            "vehicle.track_width_m": (0.23, "overall width 0.98 m minus the 0.75 m gauge"),
            "vehicle.max_track_speed_mps": (1.5, "Table 4: V1 = V2 = 1.5 m/s"),
            "vehicle.max_speed_mps": (1.5, "Table 4: V1"),
            "vehicle.min_turn_radius_m": (2.0, "Table 4: R"),
            "control.max_yaw_rate_rps": (0.2, "Table 4: omega"),
            "control.speed_mps": (1.0, "mowing speed; leaves track-speed headroom for steering"),
            "loop.realtime_priority": (20, "the unit's LimitRTPRIO=20 grants it"),
            "loop.gil_switch_interval_s": (0.001, "the loop waits at most ~1 ms for the GIL"),
            "gnss.port": ("/dev/ttyACM0", "u-blox style USB CDC receiver"),
            "can.interface": ("socketcan", "the mower's SocketCAN interface"),
            "can.channel": ("can0", "brought up by systemd-networkd at 500 kbit/s"),
        },
    ),
    "sil.toml": Example(
        header=(
            "Process-level software-in-the-loop: mowerd against the plant (hil/) on SocketCAN\n"
            "vcan0, NMEA through a pty.  State and socket under /tmp; faster re-open back-off\n"
            "because the plant restarts in milliseconds.  The safety timeouts stay as on the\n"
            "mower so SIL tests the limits that ship."
        ),
        values={
            "gnss.port": ("/tmp/mowerd-sil/gnss.pty",
                          "placeholder: the SIL harness links its pty here"),
            "gnss.reopen_backoff_s": (0.1, "the plant re-creates the pty at once"),
            "gnss.reopen_backoff_max_s": (1.0, "SIL: retry at least every second"),
            "can.interface": ("socketcan", "SocketCAN, same code path as the mower"),
            "can.channel": ("vcan0", "virtual CAN: modprobe vcan; ip link add vcan0 type vcan"),
            "can.reopen_backoff_s": (0.05, "SIL: vcan0 comes back at once"),
            "can.reopen_backoff_max_s": (1.0, "SIL: retry at least every second"),
            "files.state_dir": ("/tmp/mowerd-sil/state", "throwaway state per SIL run"),
            "files.control_socket": ("/tmp/mowerd-sil/control.sock", "no /run in SIL"),
            "gnss.origin_lat_deg": (math.nan, "nan: the uploaded path's origin"),
            "tracks.drivetrain.gear_ratio": (20.0, "the SIL plant's track drives (hil/plant)"),
            "tracks.drivetrain.sprocket_radius_m": (0.1, "the SIL plant's track drives (the "
                                                    "EDS's rpm defaults are for this)"),
        },
    ),
    "ntrip.toml": Example(
        header=(
            "mowerd-ntrip, the RTK correction client (/etc/mowerd/ntrip.toml; docs/ntrip.md).\n"
            "No secret here: the user:password line lives in /etc/mowerd/ntrip-credentials\n"
            "(mode 600), which the unit hands over with LoadCredential=ntrip:..."
        ),
        values={
            "caster.host": ("caster.example.net", "your caster"),
            "caster.mountpoint": ("NEAR01", "the mount point of your base or network"),
            "receiver.port": ("/dev/ttyUSB1", "the F9P's UART2 through a USB serial adapter"),
        },
        config=NtripConfig, check="mowerd-ntrip --check-config FILE"),
    "mqtt.toml": Example(
        header=(
            "mowerd-mqtt, the MQTT bridge (/etc/mowerd/mqtt.toml; docs/mqtt.md).\n"
            "No secret here: the broker's user:password line lives in\n"
            "/etc/mowerd/mqtt-credentials (mode 600), which the unit hands over with\n"
            "LoadCredential=mqtt:..."
        ),
        values={
            "broker.host": ("broker.example.net", "your broker"),
            "broker.port": (8883, "MQTT over TLS"),
            "broker.login": (True, "user:password from the unit's LoadCredential=mqtt:..."),
            "tls.enabled": (True, "the login and the commands cross the network"),
            "machine.id": ("g33-north", "unique per machine on the broker (the fleet)"),
        },
        config=MqttConfig, check="mowerd-mqtt --check-config FILE"),
}


def toml_value(value: Any) -> str:
    """A TOML literal for a setting value (bool, int, float incl. nan, str)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string of printable text is a TOML basic string
    raise TypeError(f"no TOML form for {value!r}")


def sil_toml(overrides: dict[str, dict[str, Any]]) -> str:
    """daemon/examples/sil.toml with ``{section: {key: value}}`` replaced, as TOML text (the
    config of a SIL run: ``mowerctl sil-live``, the tests)."""
    doc = tomllib.loads(SIL_TOML.read_text())
    for section, values in overrides.items():
        doc.setdefault(section, {}).update(values)
    lines: list[str] = []

    def table(name: str, values: dict[str, Any]) -> None:  # sub-tables ([tracks.odrive]) after
        lines.append(f"[{name}]")
        lines.extend(f"{key} = {toml_value(v)}" for key, v in values.items()
                     if not isinstance(v, dict))
        lines.append("")
        for key, v in values.items():
            if isinstance(v, dict):
                table(f"{name}.{key}", v)

    for section, values in doc.items():
        table(section, values)
    return "\n".join(lines)


def _allowed_text(allowed: str) -> str:
    return f"; allowed {allowed}" if allowed else ""


def render_example(example: Example) -> str:
    """The whole TOML example: every setting, its doc and range as a comment."""
    settings = describe(example.config)
    unknown = set(example.values) - {key for key, *_ in settings}
    if unknown:
        raise KeyError(f"example sets unknown keys: {sorted(unknown)}")
    lines = [f"# {line}".rstrip() for line in example.header.splitlines()]
    lines += ["#", f"# Every setting is listed; validate with: {example.check}",
              "# (generated by python -m daemon.config_docs)"]
    section = None
    for key, default, allowed, doc in settings:
        head, name = key.rsplit(".", 1)
        if head != section:
            section = head
            lines += ["", f"[{section}]"]
        value, why = example.values.get(key, (default, ""))
        note = f" -- {why}" if why else ""
        lines.append(f"# {doc}{_allowed_text(allowed)}{note}")
        lines.append(f"{name} = {toml_value(value)}")
    return "\n".join(lines) + "\n"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def reference_table(config: type = Config) -> str:
    """Markdown table of every setting: key, default, allowed, doc."""
    rows = ["| key | default | allowed | doc |", "|---|---|---|---|"]
    for key, default, allowed, doc in describe(config):
        rows.append(f"| `{key}` | `{toml_value(default)}` | {_cell(allowed)} | {_cell(doc)} |")
    return "\n".join(rows)


def updated_doc(text: str) -> str:
    """``text`` with the table between the markers replaced (markers appended if absent)."""
    block = f"{BEGIN}\n{reference_table()}\n{END}"
    if BEGIN in text and END in text:
        before, rest = text.split(BEGIN, 1)
        return before + block + rest.split(END, 1)[1]
    return text.rstrip("\n") + "\n\n" + block + "\n"


def fault_table() -> str:
    """Markdown table of the fault reaction table: code, fault, raised when, reaction, reset."""
    rows = ["| code | fault | raised when | reaction | reset |", "|---:|---|---|---|---|"]
    for r in FAULT_TABLE:
        rows.append(f"| {int(r.code)} | {r.code.name} | {_line(r.condition)} | "
                    f"{_line(r.reaction)} | {r.reset.value} |")
    return "\n".join(rows)


def _line(text: str) -> str:
    return text.replace("\n", " ")


def updated_safety_doc(text: str) -> str:
    """``text`` with the fault table between the markers replaced (appended when absent)."""
    return replace_block(text, SAFETY_BEGIN, SAFETY_END, fault_table())


def generated_files() -> dict[Path, str]:
    """Every generated file with the content it should have."""
    doc = DOC_PATH.read_text() if DOC_PATH.exists() else "# Configuration\n"
    safety = SAFETY_DOC_PATH.read_text() if SAFETY_DOC_PATH.exists() else "# Safety\n"
    ntrip = NTRIP_DOC_PATH.read_text() if NTRIP_DOC_PATH.exists() else "# NTRIP\n"
    mqtt = MQTT_DOC_PATH.read_text() if MQTT_DOC_PATH.exists() else "# MQTT\n"
    out = {DOC_PATH: updated_doc(doc), SAFETY_DOC_PATH: updated_safety_doc(safety),
           NTRIP_DOC_PATH: replace_block(ntrip, BEGIN, END, reference_table(NtripConfig)),
           MQTT_DOC_PATH: replace_block(mqtt, BEGIN, END, reference_table(MqttConfig))}
    for name, example in EXAMPLES.items():
        out[EXAMPLES_DIR / name] = render_example(example)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m daemon.config_docs",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report stale files")
    args = parser.parse_args(argv)
    stale = [p for p, text in generated_files().items()
             if not p.exists() or p.read_text() != text]
    if args.check:
        for p in stale:
            print(f"{p}: out of date (run python -m daemon.config_docs)", file=sys.stderr)
        return 1 if stale else 0
    for p in stale:
        p.write_text(generated_files()[p])
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
