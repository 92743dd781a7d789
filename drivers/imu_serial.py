"""The serial IMU: a WitMotion sensor on a UART / USB serial port.

:class:`drivers.serialport.SerialReader` in front of a :class:`~drivers.witmotion.WitDecoder`:
``poll(now)`` returns the period's :class:`~drivers.witmotion.ImuEvent` (samples, attitude,
verdicts), which :meth:`drivers.can_inputs.CanInputs.feed_serial_imu` gives the same IMU
monitors the CAN frames have, so staleness, damaged packets, frozen data and values out of
range end in the same named faults (IMU_TIMEOUT, IMU_CRC, IMU_COUNTER).
"""

from __future__ import annotations

from typing import Protocol

from drivers.serialport import PortSettings, SerialReader
from drivers.witmotion import ImuEvent, WitDecoder


class SerialImuSettings(PortSettings, Protocol):
    """What :meth:`SerialImuReader.from_config` reads (the daemon's ``[imu]`` section)."""

    @property
    def frozen_samples(self) -> int: ...


class SerialImuReader(SerialReader[ImuEvent]):
    def __init__(self, port: str, baud: int = 115200, *, frozen_samples: int = 10,
                 backoff_s: float = 0.5, backoff_max_s: float = 5.0, read_cap: int = 1024):
        # a backlog above one read is old data: dropped (counted), the decoder flushed
        super().__init__(port, baud, WitDecoder(frozen_samples), backoff_s=backoff_s,
                         backoff_max_s=backoff_max_s, read_cap=read_cap, max_backlog=read_cap)

    @classmethod
    def from_config(cls, cfg: SerialImuSettings) -> SerialImuReader:
        return cls(cfg.port, cfg.baud, frozen_samples=cfg.frozen_samples,
                   backoff_s=cfg.reopen_backoff_s, backoff_max_s=cfg.reopen_backoff_max_s,
                   read_cap=cfg.max_read_bytes)
