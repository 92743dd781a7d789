"""Bytes -> GNSS records: the framer and the parser as one step."""

from __future__ import annotations

from drivers.gnss.framer import NmeaFramer, Sentence
from drivers.gnss.parser import NmeaParser
from drivers.records import GnssRecord


class GnssDecoder:
    """``decode(data, t_rx)`` frames NMEA out of ``data`` and parses every sentence."""

    def __init__(self, max_line_bytes: int = 120):
        self.framer = NmeaFramer(max_line_bytes=max_line_bytes)
        self.parser = NmeaParser()

    def decode(self, data: bytes, t_rx: float) -> list[GnssRecord]:
        return self._parse(self.framer.feed(data), t_rx)

    def flush(self, t_rx: float) -> list[GnssRecord]:
        """End of the stream (file end, lost device): decide the pending tail."""
        return self._parse(self.framer.flush(), t_rx)

    def _parse(self, sentences: list[Sentence], t_rx: float) -> list[GnssRecord]:
        parse = self.parser.parse
        records = []
        for sentence in sentences:
            record = parse(sentence, t_rx)
            if record is not None:
                records.append(record)
        return records

    @property
    def counters(self) -> dict[str, int]:
        return self.framer.counters.as_dict() | self.parser.counters.as_dict()
