"""The fault reaction table: every fault code, what raises it, the reaction, what resets it.

This is the one copy of the table.  :class:`daemon.safety.SafetySupervisor`
takes each active condition's action from it, :class:`daemon.statemachine.StateMachine`
words a refused reset with its reset rule, and docs/safety.md shows it:
``python -m daemon.fault_table`` rewrites the table between the markers there,
``--check`` exits 1 when the document is out of date.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from enum import Enum, IntEnum
from pathlib import Path

from daemon.faults import FaultCode
from dbc.reference import doc_main, replace_block

DOC_PATH = Path(__file__).resolve().parents[1] / "docs" / "safety.md"
BEGIN = "<!-- BEGIN fault reaction table (python -m daemon.fault_table) -->"
END = "<!-- END fault reaction table -->"


class SafetyAction(IntEnum):
    """What the loop commands; a higher value overrides a lower one."""

    NONE = 0  # full authority
    CREEP = 1  # speed capped at speed_limit_mps, curvature kept
    STOP = 2  # controlled stop ramp, then DriveMode.STOP
    ESTOP = 3  # zero at once, DriveMode.ESTOP


class ResetRule(Enum):
    """What must be true before the operator's ``reset`` is accepted (then ``start`` again)."""

    NONE = "-"
    CAUSE_GONE = "operator `reset`, once the condition has cleared"
    ACKNOWLEDGED = "operator `reset`: it acknowledges the latch"
    RUN_ENDED = "operator `reset` (checked only during a run, so it has ended with the stop)"
    ESTOP_RELEASED = "operator `reset`, once the e-stop is released"


@dataclass(frozen=True, slots=True)
class FaultRow:
    code: FaultCode
    condition: str  # what raises it (config keys in backticks)
    action: SafetyAction
    reset: ResetRule

    @property
    def reaction(self) -> str:
        return _REACTION_TEXT[self.action]


_REACTION_TEXT = {
    SafetyAction.NONE: "-",
    SafetyAction.STOP: "controlled stop, deck off, FAULT",  # latched in ARMED/FOLLOWING/PAUSED
    SafetyAction.ESTOP: "zero at once (DriveMode.ESTOP), deck off, ESTOP",  # in every state
}

_F, _A, _R = FaultCode, SafetyAction, ResetRule
_LINK_CRC = "frame with a bad CRC, length or range (latched by the link monitor)"
_LINK_COUNTER = "rolling counter jumped or repeated (latched by the link monitor)"

FAULT_TABLE: tuple[FaultRow, ...] = (
    FaultRow(_F.NONE, "no fault", _A.NONE, _R.NONE),
    FaultRow(_F.GNSS_TIMEOUT, "no GGA with a position for > `timeouts.gnss_s` (or none yet)",
             _A.STOP, _R.CAUSE_GONE),
    FaultRow(_F.RTK_LOST, "FOLLOWING, `rtk.policy` stop: fix below RTK fixed (policy creep: "
             "speed capped at `rtk.creep_speed_mps`, no fault)", _A.STOP, _R.RUN_ENDED),
    FaultRow(_F.CORRECTION_AGE, "FOLLOWING, `rtk.policy` stop: correction age > "
             "`rtk.max_correction_age_s` (policy creep: as float, no fault)",
             _A.STOP, _R.RUN_ENDED),
    FaultRow(_F.IMU_TIMEOUT, "IMU_ACCEL / IMU_GYRO older than `timeouts.imu_s`, or never received",
             _A.STOP, _R.CAUSE_GONE),
    FaultRow(_F.IMU_CRC, f"IMU {_LINK_CRC}", _A.STOP, _R.ACKNOWLEDGED),
    FaultRow(_F.IMU_COUNTER, f"IMU {_LINK_COUNTER}", _A.STOP, _R.ACKNOWLEDGED),
    FaultRow(_F.TRACK_FB_TIMEOUT, "TRACK_FB older than `timeouts.track_fb_s`, or never received",
             _A.STOP, _R.CAUSE_GONE),
    FaultRow(_F.TRACK_FB_CRC, f"TRACK_FB {_LINK_CRC}", _A.STOP, _R.ACKNOWLEDGED),
    FaultRow(_F.TRACK_FB_COUNTER, f"TRACK_FB {_LINK_COUNTER}", _A.STOP, _R.ACKNOWLEDGED),
    FaultRow(_F.MOTOR_OVERCURRENT, "TRACK_FB fault bit OVERCURRENT", _A.STOP, _R.CAUSE_GONE),
    FaultRow(_F.MOTOR_STALL, "TRACK_FB fault bit STALL", _A.STOP, _R.CAUSE_GONE),
    FaultRow(_F.MOTOR_OVERTEMP, "TRACK_FB fault bit OVERTEMP", _A.STOP, _R.CAUSE_GONE),
    FaultRow(_F.MOTOR_CMD_TIMEOUT, "TRACK_FB fault bit CMD_TIMEOUT (the motor controller saw "
             "no TRACK_CMD for its timeout)", _A.STOP, _R.CAUSE_GONE),
    FaultRow(_F.OFF_PATH, "FOLLOWING: \\|xte\\| > `safety.max_xte_m` (NaN counts)",
             _A.STOP, _R.RUN_ENDED),
    FaultRow(_F.LOOP_OVERRUN, "overrun streak >= `loop.overrun_streak_limit`, or one "
             "iteration starting more than `loop.max_stall_s` after the previous one (a stalled "
             "loop)", _A.STOP, _R.CAUSE_GONE),
    FaultRow(_F.ESTOP, "REMOTE_CMD EStop = 1 in any valid frame of the period (however short "
             "the pulse); or REMOTE_CMD stale / never when `timeouts.remote_s` > 0",
             _A.ESTOP, _R.ESTOP_RELEASED),
    FaultRow(_F.CAN_BUS, "bus error, error frame, bus-off or send failure (latched by the bus)",
             _A.STOP, _R.ACKNOWLEDGED),
    FaultRow(_F.REMOTE_CRC, f"REMOTE_CMD {_LINK_CRC}", _A.STOP, _R.ACKNOWLEDGED),
    FaultRow(_F.REMOTE_COUNTER, f"REMOTE_CMD {_LINK_COUNTER}", _A.STOP, _R.ACKNOWLEDGED),
    FaultRow(_F.ENCODE_ERROR, "reserved, not raised: a TRACK_CMD that cannot be encoded is not "
             "sent and is counted (`tracks.encode_errors`); the motor controller's command "
             "timeout stops the tracks", _A.STOP, _R.RUN_ENDED),
    FaultRow(_F.GNSS_JUMP, "`safety.max_gnss_jumps` consecutive GNSS fixes rejected as jumps",
             _A.STOP, _R.CAUSE_GONE),
    FaultRow(_F.INTERNAL, "FOLLOWING / PAUSED: estimator invalid; or an exception in the loop "
             "(then the tracks get an e-stop command)", _A.STOP, _R.RUN_ENDED),
    FaultRow(_F.GNSS_STALE, "GNSS content frozen: GGA UTC time repeating for > "
             "`timeouts.gnss_stale_s` while position epochs keep coming, going back (at once), or "
             "absent (`drivers/gnss/freshness.py`; stale epochs are not fused)",
             _A.STOP, _R.CAUSE_GONE),
    FaultRow(_F.NO_PROGRESS, "FOLLOWING and driving: over `safety.progress_window_s` the progress "
             "(along the path; heading on turn-on-the-spot segments) is below "
             "`safety.progress_min_ratio` x what TRACK_FB says was travelled; or TRACK_FB "
             "ActualMode not DRIVE for > `safety.motor_mode_grace_s` while DRIVE is commanded "
             "(the motor controller stopped on its own)", _A.STOP, _R.RUN_ENDED),
    FaultRow(_F.PAST_PATH_END, "FOLLOWING: beyond the path's end by more than "
             "`safety.past_end_margin_m`", _A.STOP, _R.RUN_ENDED),
)

FAULTS: dict[FaultCode, FaultRow] = {row.code: row for row in FAULT_TABLE}


def action_of(codes: tuple[FaultCode, ...]) -> SafetyAction:
    """The strongest action any of ``codes`` asks for (NONE for no code)."""
    return max((FAULTS[c].action for c in codes), default=SafetyAction.NONE)


def _cell(text: str) -> str:
    return text.replace("\n", " ")


def markdown_table() -> str:
    rows = ["| code | fault | raised when | reaction | reset |", "|---:|---|---|---|---|"]
    for r in FAULT_TABLE:
        rows.append(f"| {int(r.code)} | {r.code.name} | {_cell(r.condition)} | "
                    f"{_cell(r.reaction)} | {r.reset.value} |")
    return "\n".join(rows)


def updated_doc(text: str) -> str:
    """``text`` with the generated block replaced (appended when the markers are absent)."""
    return replace_block(text, BEGIN, END, markdown_table())


def main(argv: list[str] | None = None) -> int:
    return doc_main(argv, prog="python -m daemon.fault_table",
                    description=__doc__.splitlines()[0], doc=DOC_PATH, wanted=updated_doc,
                    empty="# Safety\n")


if __name__ == "__main__":
    sys.exit(main())
