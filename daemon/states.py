"""Daemon states; the numbers are the State values of MOWERD_STATUS in dbc/mowerd.dbc."""

from enum import IntEnum


class MachineState(IntEnum):
    IDLE = 0
    ARMED = 1
    FOLLOWING = 2
    PAUSED = 3
    FINISHED = 4
    FAULT = 5
    ESTOP = 6
