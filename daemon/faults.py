"""Named faults; the numbers are the FaultCode values of MOWERD_STATUS in dbc/mowerd.dbc."""

from enum import IntEnum


class FaultCode(IntEnum):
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
