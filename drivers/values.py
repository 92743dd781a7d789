"""The values the wire defines: typed records that cross the driver boundary, and the
enumerations of dbc/mowerd.dbc that the daemon speaks (drive modes, states, fault codes, fix
qualities).

The enumerations are written out here, not built from the DBC's value tables at import: mypy
and a reader see every member, and this module stays free of file I/O.  Each equals its
``VAL_`` table both ways, the same names for the same values (tests/test_can_dbc.py).

Every record is stamped with ``t_rx``: the monotonic receive time in seconds,
taken by the caller's clock (the drivers never read a clock themselves).

The records are NamedTuples (immutable, compared by value): a frozen dataclass costs ~6 M
instructions to create at import, its methods compiled from source, a NamedTuple well under
1 M, and ``mowerctl gnss parse`` imports this module.  No ``from __future__ import
annotations`` here: a NamedTuple's string annotations are compiled one by one at import.
"""

from enum import IntEnum, IntFlag
from typing import NamedTuple

# ----------------------------------------------------------------------------- GNSS


class FixQuality(IntEnum):
    """GGA fix quality (NMEA 0183); the FixQuality values of MOWERD_STATUS in dbc/mowerd.dbc."""

    NONE = 0
    SINGLE = 1
    DGPS = 2
    PPS = 3
    RTK_FIXED = 4
    RTK_FLOAT = 5
    DEAD_RECKONING = 6
    MANUAL = 7
    SIMULATION = 8


# for people: the names, and the qualities ordered from worst to best (the codes' own order
# is not the quality's: 5 RTK float is worse than 4 RTK fixed)
FIX_QUALITY_NAMES: dict[int, str] = {
    FixQuality.NONE: "none", FixQuality.SINGLE: "single", FixQuality.DGPS: "DGPS",
    FixQuality.PPS: "PPS", FixQuality.RTK_FIXED: "RTK fixed", FixQuality.RTK_FLOAT: "RTK float",
    FixQuality.DEAD_RECKONING: "DR", FixQuality.MANUAL: "manual",
    FixQuality.SIMULATION: "simulation"}
FIX_QUALITY_ORDER: tuple[int, ...] = (
    FixQuality.NONE, FixQuality.MANUAL, FixQuality.SIMULATION, FixQuality.DEAD_RECKONING,
    FixQuality.SINGLE, FixQuality.PPS, FixQuality.DGPS, FixQuality.RTK_FLOAT, FixQuality.RTK_FIXED)


class GnssFix(NamedTuple):
    """One GGA epoch."""

    t_rx: float
    utc: str | None  # "hh:mm:ss.sss" or None
    lat: float | None  # decimal degrees, None when the field is empty
    lon: float | None
    alt: float | None  # metres above mean sea level (GGA altitude)
    quality: int  # GGA fix quality: 0 none, 1 single, 2 DGPS, 4 RTK fixed, 5 RTK float, 6 DR
    sats: int | None
    hdop: float | None
    age_s: float | None  # age of differential corrections
    geoid_sep_m: float | None = None
    talker: str = "GP"

    @property
    def has_position(self) -> bool:
        return self.lat is not None and self.lon is not None and self.quality > 0


class GnssVelocity(NamedTuple):
    """Course and speed over ground (RMC or VTG)."""

    t_rx: float
    course_deg: float | None  # true course, degrees clockwise from north
    speed_mps: float | None
    valid: bool
    source: str  # "RMC" or "VTG"


class GnssHeading(NamedTuple):
    """Dual-antenna true heading (HDT or THS)."""

    t_rx: float
    heading_deg: float  # degrees clockwise from true north
    valid: bool
    source: str  # "HDT" or "THS"


class GnssAccuracy(NamedTuple):
    """GST pseudorange error statistics."""

    t_rx: float
    std_lat_m: float | None
    std_lon_m: float | None
    std_alt_m: float | None


GnssRecord = GnssFix | GnssVelocity | GnssHeading | GnssAccuracy


# ----------------------------------------------------------------------------- IMU


class ImuSample(NamedTuple):
    """Body frame x forward, y left, z up."""

    t_rx: float
    accel: tuple[float, float, float]  # m/s^2
    gyro: tuple[float, float, float]  # rad/s


class ImuAttitude(NamedTuple):
    t_rx: float
    heading_deg: float  # clockwise from true north
    roll_deg: float
    pitch_deg: float
    valid: bool


# ----------------------------------------------------------------------------- tracks


class DriveMode(IntEnum):
    """The DriveMode of TRACK_CMD and the ActualMode of TRACK_FB in dbc/mowerd.dbc."""

    STOP = 0
    DRIVE = 1
    ESTOP = 2


class MotorFaults(IntFlag):
    """The Fault* flags of TRACK_FB (drivers/tracks.py maps each signal to its bit)."""

    NONE = 0
    OVERCURRENT = 1
    STALL = 2
    OVERTEMP = 4
    CMD_TIMEOUT = 8


class TrackCommand(NamedTuple):
    """Left/right track speed request, m/s, positive forward."""

    left_mps: float
    right_mps: float
    mode: DriveMode


class TrackFeedback(NamedTuple):
    t_rx: float
    left_mps: float
    right_mps: float
    faults: MotorFaults
    mode: DriveMode


# ----------------------------------------------------------------------------- others


class RemoteCommand(NamedTuple):
    t_rx: float
    estop: bool
    pause: bool
    resume: bool


class FuelSample(NamedTuple):
    t_rx: float
    level_mm: float
    engine_running: bool


# ----------------------------------------------------------------------------- MOWERD_STATUS


class MachineState(IntEnum):
    """Daemon states; the numbers are the State values of MOWERD_STATUS in dbc/mowerd.dbc."""

    IDLE = 0
    ARMED = 1
    FOLLOWING = 2
    PAUSED = 3
    FINISHED = 4
    FAULT = 5
    ESTOP = 6
    ALIGNING = 7  # single antenna: the alignment creep that finds the heading


RUN_STATES = frozenset({MachineState.ARMED, MachineState.FOLLOWING, MachineState.PAUSED,
                        MachineState.ALIGNING})
"""States with an active run: faults detected here latch (elsewhere they are warnings), and
the path cannot change."""
STOP_STATES = RUN_STATES | {MachineState.FINISHED}
"""States an operator ``stop`` applies to (it ends in IDLE)."""


class FaultCode(IntEnum):
    """Named faults; the numbers are the FaultCode values of MOWERD_STATUS in dbc/mowerd.dbc."""

    NONE = 0
    GNSS_TIMEOUT = 1
    RTK_LOST = 2
    CORRECTION_AGE = 3
    IMU_TIMEOUT = 4
    IMU_CRC = 5
    IMU_COUNTER = 6
    TRACK_FB_TIMEOUT = 7
    TRACK_FB_CRC = 8
    TRACK_FB_COUNTER = 9
    MOTOR_OVERCURRENT = 10
    MOTOR_STALL = 11
    MOTOR_OVERTEMP = 12
    MOTOR_CMD_TIMEOUT = 13
    OFF_PATH = 14
    LOOP_OVERRUN = 15
    ESTOP = 16
    CAN_BUS = 17
    REMOTE_CRC = 18
    REMOTE_COUNTER = 19
    ENCODE_ERROR = 20
    GNSS_JUMP = 21
    INTERNAL = 22
    GNSS_STALE = 23  # GNSS content frozen: UTC time not advancing, repeated epochs
    NO_PROGRESS = 24  # commanded motion, but no progress along the path (or heading)
    PAST_PATH_END = 25  # beyond the path's end by more than the margin
    TRACK_PROTOCOL = 26  # the track drive answers in another protocol (or garbled)
    TRACK_UNKNOWN_NODE = 27  # a track drive answers from a node / controller id not configured
    TRACK_SCALE = 28  # measured track speed disagrees with GNSS ground speed beyond the ratio
    TRACK_ENABLE_REFUSED = 29  # a track drive does not enable (CiA 402: OPERATION ENABLED)
    ALIGNMENT = 30  # the alignment creep found no heading, or one that disagrees with the path
