"""The MQTT topic contract, version 1 (docs/mqtt.md): topic names and payloads, built from
mowerd's ``status`` reply; Home Assistant's discovery configs.

Pure: values and the wall time in, topic strings and JSON-ready dicts out.  A payload gains
keys within v1; a key that changes meaning or goes away is a new version (``v2``) published
beside this one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from daemon.commands import LOOP_COMMANDS, OperatorCommand
from drivers.values import FIX_QUALITY_NAMES

CONTRACT_VERSION = 1
COMMANDS: tuple[str, ...] = tuple(c.value for c in OperatorCommand if c in LOOP_COMMANDS)
ONLINE, OFFLINE = "online", "offline"
UNREACHABLE = "UNREACHABLE"  # ``state`` while mowerd's control socket does not answer


@dataclass(frozen=True)
class Topics:
    """The topics of one machine: ``<prefix>/v1/<machine_id>/...``."""

    base: str

    @classmethod
    def of(cls, prefix: str, machine_id: str) -> Topics:
        return cls(f"{prefix}/v{CONTRACT_VERSION}/{machine_id}")

    @property
    def availability(self) -> str:
        return f"{self.base}/availability"

    @property
    def state(self) -> str:
        return f"{self.base}/state"

    @property
    def status(self) -> str:
        return f"{self.base}/status"

    @property
    def pose(self) -> str:
        return f"{self.base}/pose"

    @property
    def fault(self) -> str:
        return f"{self.base}/fault"

    @property
    def run(self) -> str:
        return f"{self.base}/run"

    @property
    def result(self) -> str:
        return f"{self.base}/result"

    @property
    def commands(self) -> str:
        """The subscription that receives every command."""
        return f"{self.base}/cmd/+"

    def command(self, name: str) -> str:
        return f"{self.base}/cmd/{name}"

    def command_name(self, topic: str) -> str | None:
        """``name`` of a ``<base>/cmd/<name>`` topic, None for any other topic."""
        head, _, name = topic.rpartition("/")
        return name if head == f"{self.base}/cmd" and name else None


def encode(payload: dict[str, Any]) -> bytes:
    return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()


def _finite(value: Any) -> Any:
    """JSON has no NaN: a non-finite number is null."""
    if isinstance(value, float) and not (value == value and abs(value) != float("inf")):
        return None
    return value


# --------------------------------------------------------------------------- payloads


def state_payload(status: dict[str, Any] | None, error: str | None, now_wall: float
                  ) -> dict[str, Any]:
    """``state`` (retained): the state machine, its fault and reasons; UNREACHABLE with the
    reason while the control socket does not answer (``status`` None)."""
    if status is None:
        return {"ts": round(now_wall, 3), "state": UNREACHABLE, "fault": None, "reasons": [],
                "conditions": [], "reachable": False, "error": error}
    return {"ts": round(now_wall, 3), "state": status.get("state"),
            "fault": status.get("fault"), "reasons": list(status.get("reasons") or []),
            "conditions": list(status.get("active_conditions") or []), "reachable": True,
            "error": None}


def state_key(payload: dict[str, Any]) -> tuple[Any, ...]:
    """What makes a new ``state`` message (everything but its time)."""
    return tuple(v if not isinstance(v, list) else tuple(v)
                 for k, v in sorted(payload.items()) if k != "ts")


def status_payload(status: dict[str, Any], now_wall: float) -> dict[str, Any]:
    """``status`` (retained): fix, corrections, path, progress, xte, speeds, deck, live
    coverage, fuel, loop."""
    quality = status.get("fix_quality") or 0
    lat_lon = status.get("fix_lat_lon") or [None, None]
    pose = status.get("pose") or {}
    command = status.get("command") or {}
    fuel = status.get("fuel") or {}
    loop = status.get("loop") or {}
    telemetry = status.get("telemetry") or {}
    corrections = status.get("corrections") or {}
    coverage = status.get("coverage") or {}
    return {
        "ts": round(now_wall, 3),
        "state": status.get("state"),
        "fault": status.get("fault"),
        "fix_quality": quality,
        "fix": FIX_QUALITY_NAMES.get(quality, "unknown"),
        "correction_age_s": _finite(status.get("correction_age_s")),
        "corrections": corrections.get("state"),
        "lat": lat_lon[0], "lon": lat_lon[1],
        "active_path_id": status.get("active_path_id"),
        "progress": _finite(status.get("progress")),
        "xte_m": _finite(status.get("xte_m")),
        "speed_mps": _finite(pose.get("speed_mps")),
        "left_mps": command.get("left_mps"), "right_mps": command.get("right_mps"),
        "drive_mode": command.get("mode"),
        "deck_on": status.get("deck_on"),
        "coverage_pct": coverage.get("coverage_pct"),  # live, of the mission's mowable area
        "mown_m2": coverage.get("mown_m2"),
        "overlap_pct": coverage.get("overlap_pct"),
        "coverage_age_s": coverage.get("age_s"),
        "fuel_level_mm": fuel.get("level_mm"),
        "engine_running": fuel.get("engine_running"),
        "loop_rate_hz": loop.get("rate_hz"),
        "loop_iteration_p99_s": _finite(loop.get("iteration_p99_s")),
        "loop_overruns": loop.get("overruns"),
        "telemetry_healthy": telemetry.get("healthy") if telemetry.get("enabled") else None,
        "status_age_s": status.get("status_age_s"),
    }


def pose_payload(status: dict[str, Any], now_wall: float) -> dict[str, Any] | None:
    """``pose`` (not retained): the estimate in the local ENU frame and the fix's WGS-84
    position, with xte and progress; None while the pose is not valid."""
    pose = status.get("pose")
    if not pose:
        return None
    lat_lon = status.get("fix_lat_lon") or [None, None]
    return {"ts": round(now_wall, 3), "e_m": pose.get("e_m"), "n_m": pose.get("n_m"),
            "heading_deg": pose.get("heading_deg"), "speed_mps": pose.get("speed_mps"),
            "std_pos_m": pose.get("std_pos_m"), "lat": lat_lon[0], "lon": lat_lon[1],
            "xte_m": _finite(status.get("xte_m")), "progress": _finite(status.get("progress")),
            "state": status.get("state")}


def fault_event(before: dict[str, Any] | None, after: dict[str, Any]) -> dict[str, Any] | None:
    """The ``fault`` event (not retained) between two ``state`` payloads: ``raised`` when a
    fault appears or changes, ``cleared`` when it goes; None otherwise (also for the first
    state seen, and while unreachable: the state says that)."""
    if before is None or not before["reachable"] or not after["reachable"]:
        return None
    old, new = before.get("fault") or "NONE", after.get("fault") or "NONE"
    if old == new:
        return None
    if new == "NONE":
        return {"ts": after["ts"], "event": "cleared", "fault": old, "state": after["state"],
                "reasons": after["reasons"]}
    return {"ts": after["ts"], "event": "raised", "fault": new, "previous": old,
            "state": after["state"], "reasons": after["reasons"]}


RUN_KEYS = ("id", "path_id", "controller", "outcome", "wall_start", "duration_s",
            "distance_m", "time_fixed_s", "time_float_s", "time_single_s", "time_nofix_s",
            "max_correction_age_s", "stops_by_cause", "fuel_g_percent", "fuel_litres",
            "mean_vibration_hz")


def run_payload(run: dict[str, Any]) -> dict[str, Any]:
    """``run`` (retained): the last finished run's summary from telemetry (the keys of
    :data:`RUN_KEYS` it has)."""
    return {k: _finite(run[k]) for k in RUN_KEYS if k in run}


def result_payload(cmd: str, command_id: str | None, *, ok: bool, error: str | None,
                   by: str, late: bool, reply: dict[str, Any] | None, now_wall: float
                   ) -> dict[str, Any]:
    """``result`` (not retained): the answer to one command.  ``by`` says who decided:
    ``bridge`` (refused before mowerd saw it) or ``mowerd`` (its reply is ``reply``)."""
    return {"ts": round(now_wall, 3), "id": command_id, "cmd": cmd, "ok": ok, "error": error,
            "by": by, "late": late, "state": None if reply is None else reply.get("state"),
            "reply": reply}


# --------------------------------------------------------------------------- discovery

# Home Assistant entities: (component, object id, name, topic, config keys)
_SENSORS: tuple[tuple[str, str, str, str, dict[str, Any]], ...] = (
    ("sensor", "state", "State", "state", {"value_template": "{{ value_json.state }}",
                                            "icon": "mdi:robot-mower"}),
    ("sensor", "fault", "Fault", "state", {"value_template": "{{ value_json.fault }}",
                                            "icon": "mdi:alert-octagon"}),
    ("sensor", "fix", "GNSS fix", "status", {"value_template": "{{ value_json.fix }}",
                                              "icon": "mdi:crosshairs-gps"}),
    ("sensor", "correction_age", "Correction age", "status", {
        "value_template": "{{ value_json.correction_age_s }}", "unit_of_measurement": "s",
        "device_class": "duration", "state_class": "measurement"}),
    ("sensor", "xte", "Cross-track error", "status", {
        "value_template": "{{ value_json.xte_m }}", "unit_of_measurement": "m",
        "device_class": "distance", "state_class": "measurement",
        "icon": "mdi:arrow-split-vertical"}),
    ("sensor", "progress", "Progress", "status", {
        "value_template": "{{ (value_json.progress * 100) | round(1) "
                          "if value_json.progress is not none else none }}",
        "unit_of_measurement": "%", "state_class": "measurement"}),
    ("sensor", "coverage", "Coverage", "status", {
        "value_template": "{{ value_json.coverage_pct }}", "unit_of_measurement": "%",
        "state_class": "measurement", "icon": "mdi:grass"}),
    ("sensor", "fuel_level", "Fuel level", "status", {
        "value_template": "{{ value_json.fuel_level_mm }}", "unit_of_measurement": "mm",
        "device_class": "distance", "state_class": "measurement", "icon": "mdi:fuel"}),
)


def discovery_configs(topics: Topics, machine_id: str, name: str, prefix: str, version: str
                      ) -> list[tuple[str, dict[str, Any]]]:
    """(topic, config) of every Home Assistant entity of this machine: the sensors of
    :data:`_SENSORS` and a stop button, all of one device, unavailable while the bridge is
    (its last will)."""
    node = f"mowerd_{machine_id}"
    device = {"identifiers": [node], "name": name, "manufacturer": "mowerd",
              "model": "tracked orchard mower", "sw_version": version}
    common = {"availability_topic": topics.availability, "payload_available": ONLINE,
              "payload_not_available": OFFLINE, "device": device,
              "origin": {"name": "mowerd-mqtt", "sw_version": version}}
    out = []
    for component, obj, label, topic, keys in _SENSORS:
        config = {"name": label, "unique_id": f"{node}_{obj}", "object_id": f"{node}_{obj}",
                  "state_topic": getattr(topics, topic), **keys, **common}
        out.append((f"{prefix}/{component}/{node}/{obj}/config", config))
    button = {"name": "Stop", "unique_id": f"{node}_stop", "object_id": f"{node}_stop",
              "command_topic": topics.command("stop"),
              "payload_press": '{"source":"homeassistant"}', "qos": 1, "retain": False,
              "icon": "mdi:stop-circle", **common}
    out.append((f"{prefix}/button/{node}/stop/config", button))
    return out
