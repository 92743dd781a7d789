"""Non-blocking serial reader for the RTK receiver: :class:`drivers.serialport.SerialReader`
in front of a :class:`~drivers.gnss.decoder.GnssDecoder`.

The work of one poll is bounded whatever the receiver sends (see
:mod:`drivers.serialport`): at most ``read_cap`` bytes framed (the framer's cost is
linear in them, see ``drivers.gnss.framer``), a backlog above ``max_backlog`` dropped,
and at most ``max_records`` sentences parsed into records (the newest; the older ones
are counted in ``sentences_dropped``).
"""

from __future__ import annotations

from typing import Protocol

from drivers.gnss.decoder import GnssDecoder
from drivers.serialport import PortSettings, SerialReader
from drivers.values import GnssRecord


class GnssSettings(PortSettings, Protocol):
    """What :meth:`GnssReader.from_config` reads (the daemon's ``[gnss]`` section has it)."""

    @property
    def max_line_bytes(self) -> int: ...
    @property
    def max_backlog_bytes(self) -> int: ...
    @property
    def max_records_per_poll(self) -> int: ...


class GnssReader(SerialReader[GnssRecord]):
    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        max_line_bytes: int = 120,
        backoff_s: float = 0.5,
        backoff_max_s: float = 5.0,
        read_cap: int = 2048,
        max_backlog: int = 2048,
        max_records: int = 32,
    ):
        decoder = GnssDecoder(max_line_bytes=max_line_bytes, max_records=max_records)
        super().__init__(port, baud, decoder, backoff_s=backoff_s, backoff_max_s=backoff_max_s,
                         read_cap=read_cap, max_backlog=max_backlog)

    @classmethod
    def from_config(cls, cfg: GnssSettings) -> GnssReader:
        return cls(cfg.port, cfg.baud, max_line_bytes=cfg.max_line_bytes,
                   backoff_s=cfg.reopen_backoff_s, backoff_max_s=cfg.reopen_backoff_max_s,
                   read_cap=cfg.max_read_bytes, max_backlog=cfg.max_backlog_bytes,
                   max_records=cfg.max_records_per_poll)

