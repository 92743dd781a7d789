"""CiA 402 (CANopen drives and motion control) as values: the statusword's device states,
the controlword commands that move between them, and EMCY error codes as named faults.

Pure: numbers in, values out; the adapter (``drivers/cia402_tracks.py``) and the SIL drive
(``hil/plant/cia402_drive.py``) share it.  The state table is CiA 402-2 (statusword bits 0-3,
5, 6: ready to switch on, switched on, operation enabled, fault, quick stop, switch on
disabled); tests/test_cia402_profile.py checks it against canopen's own ``State402`` table.
EMCY frames are unpacked with canopen's ``EMCY_STRUCT``; this module only checks the length
first (canopen's consumer raises on a short frame) and names the code.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from canopen.emcy import EMCY_STRUCT, EmcyError

from drivers.values import MotorFaults


class DriveState(Enum):
    """The CiA 402 power drive system states."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"


# (mask, value) of the statusword per state (CiA 402-2, table "state coding")
STATUSWORD_CODING: dict[DriveState, tuple[int, int]] = {
    DriveState.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    DriveState.SWITCH_ON_DISABLED: (0x4F, 0x40),
    DriveState.READY_TO_SWITCH_ON: (0x6F, 0x21),
    DriveState.SWITCHED_ON: (0x6F, 0x23),
    DriveState.OPERATION_ENABLED: (0x6F, 0x27),
    DriveState.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    DriveState.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    DriveState.FAULT: (0x4F, 0x08),
}
SW_WARNING = 1 << 7
SW_REMOTE = 1 << 9
SW_TARGET_REACHED = 1 << 10

# controlword commands (CiA 402-2: bits 0-3 and 7)
CW_DISABLE_VOLTAGE = 0x0000  # -> SWITCH ON DISABLED (transitions 7, 9, 10, 12)
CW_QUICK_STOP = 0x0002  # OPERATION ENABLED -> QUICK STOP ACTIVE (11); else -> SOD
CW_SHUTDOWN = 0x0006  # -> READY TO SWITCH ON (2, 6, 8)
CW_SWITCH_ON = 0x0007  # READY TO SWITCH ON -> SWITCHED ON (3); OE -> SWITCHED ON (5)
CW_ENABLE_OPERATION = 0x000F  # SWITCHED ON -> OPERATION ENABLED (4); QSA -> OE (16)
CW_FAULT_RESET = 0x0080  # rising edge of bit 7: FAULT -> SWITCH ON DISABLED (15)

PROFILE_VELOCITY_MODE = 3  # 0x6060 modes of operation
DEVICE_PROFILE = 402  # low 16 bits of 0x1000 device type


def decode_statusword(word: int) -> DriveState | None:
    """The device state a statusword says, or None for a coding no state has (or a value
    that is not a 16-bit word)."""
    if not 0 <= word <= 0xFFFF:
        return None
    for state, (mask, value) in STATUSWORD_CODING.items():
        if word & mask == value:
            return state
    return None


def controlword_towards(state: DriveState, enable: bool) -> int:
    """The controlword that moves a drive in ``state`` one transition towards OPERATION
    ENABLED (``enable``) or towards SWITCH ON DISABLED (not ``enable``; a drive in OPERATION
    ENABLED gets a quick stop, which ends there with quick stop option code 2).

    Out of FAULT either way is the fault reset (to SWITCH ON DISABLED), a rising edge of
    bit 7: the caller sends :data:`CW_DISABLE_VOLTAGE` in between, and decides when a reset
    is wanted (``drivers.cia402_tracks``: only while mowerd asks for STOP)."""
    if state is DriveState.FAULT:
        return CW_FAULT_RESET
    if not enable:
        return CW_QUICK_STOP if state is DriveState.OPERATION_ENABLED else CW_DISABLE_VOLTAGE
    return _TOWARDS_ENABLED.get(state, CW_DISABLE_VOLTAGE)


_TOWARDS_ENABLED: dict[DriveState, int] = {
    DriveState.SWITCH_ON_DISABLED: CW_SHUTDOWN,
    DriveState.READY_TO_SWITCH_ON: CW_SWITCH_ON,
    DriveState.SWITCHED_ON: CW_ENABLE_OPERATION,
    DriveState.OPERATION_ENABLED: CW_ENABLE_OPERATION,
    DriveState.QUICK_STOP_ACTIVE: CW_DISABLE_VOLTAGE,  # out through SOD, not back to OE
}


# ----------------------------------------------------------------------------- EMCY

# CiA 301 / 402 emergency error codes (high byte: the class; a drive may refine the low byte)
EMCY_NAMES: dict[int, str] = {
    0x2300: "output current", 0x2310: "continuous over-current", 0x2320: "short circuit",
    0x3210: "DC link over-voltage", 0x3220: "DC link under-voltage",
    0x4210: "excess temperature device", 0x4310: "excess temperature drive",
    0x5000: "device hardware", 0x5530: "data storage",
    0x7121: "motor blocked", 0x7300: "sensor", 0x7305: "incremental sensor 1 fault",
    0x8110: "CAN overrun", 0x8120: "CAN error passive", 0x8130: "life guard / heartbeat error",
    0x8140: "recovered from bus off", 0x8611: "following error", 0xFF00: "device specific",
}
# EMCY code classes -> the track fault flag the core reacts to
_EMCY_CLASSES: tuple[tuple[int, int, MotorFaults], ...] = (
    (0xFF00, 0x2300, MotorFaults.OVERCURRENT),  # current, device output side
    (0xFF00, 0x3200, MotorFaults.OVERCURRENT),  # DC link voltage: the power stage is off
    (0xF000, 0x4000, MotorFaults.OVERTEMP),  # temperature
    (0xFFFF, 0x7121, MotorFaults.STALL),  # motor blocked
    (0xFFF0, 0x8610, MotorFaults.STALL),  # following error: the motor does not follow
    (0xFFFF, 0x8130, MotorFaults.CMD_TIMEOUT),  # the drive's heartbeat consumer timed out
)


@dataclass(frozen=True, slots=True)
class Emergency:
    """One EMCY frame: its code and error register, what mowerd calls it, the fault flag."""

    code: int
    register: int
    name: str
    fault: MotorFaults  # NONE for a code mowerd has no flag for (still a device fault)

    @property
    def is_reset(self) -> bool:
        """Code 0x00xx: error reset / no error (the drive cleared its errors)."""
        return self.code & 0xFF00 == 0


def decode_emcy(data: bytes) -> Emergency | None:
    """An EMCY frame's content, or None when it is not one (CiA 301: exactly 8 bytes)."""
    if len(data) != EMCY_STRUCT.size:
        return None
    code, register, _vendor = EMCY_STRUCT.unpack(bytes(data))
    return Emergency(code, register, emcy_name(code), emcy_fault(code))


def emcy_name(code: int) -> str:
    """``0x2310 continuous over-current``; canopen's description where it has one."""
    name = EMCY_NAMES.get(code) or EmcyError(code, 0, b"", 0.0).get_desc() or "unknown error"
    return f"0x{code:04X} {name}"


def emcy_fault(code: int) -> MotorFaults:
    if code & 0xFF00 == 0:
        return MotorFaults.NONE
    for mask, value, flag in _EMCY_CLASSES:
        if code & mask == value:
            return flag
    return MotorFaults.NONE
