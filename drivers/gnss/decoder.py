"""Bytes -> GNSS records: the framer and the parser as one step."""

from __future__ import annotations

from drivers.gnss.framer import NmeaFramer, Sentence
from drivers.gnss.parser import NmeaParser
from drivers.values import GnssRecord


class GnssDecoder:
    """``decode(data, t_rx)`` frames NMEA out of ``data`` and parses the sentences.

    ``max_records``: at most this many sentences of the kinds that make records
    (``NmeaParser.DECODED``) are parsed per call, the newest; older ones are counted
    in ``sentences_dropped``.  None: all (offline tools).
    """

    def __init__(self, max_line_bytes: int = 120, max_records: int | None = None):
        if max_records is not None and max_records < 1:
            raise ValueError(f"max_records {max_records} < 1")
        self.framer = NmeaFramer(max_line_bytes=max_line_bytes)
        self.parser = NmeaParser()
        self.max_records = max_records
        self.sentences_dropped = 0

    def decode(self, data: bytes, t_rx: float) -> list[GnssRecord]:
        return self._parse(self.framer.feed(data), t_rx)

    def flush(self, t_rx: float) -> list[GnssRecord]:
        """End of the stream (file end, lost device): decide the pending tail."""
        return self._parse(self.framer.flush(), t_rx)

    def _parse(self, sentences: list[Sentence], t_rx: float) -> list[GnssRecord]:
        cap = self.max_records
        if cap is not None and len(sentences) > cap:
            decoded = NmeaParser.DECODED
            wanted = [i for i, s in enumerate(sentences) if s.kind in decoded]
            if len(wanted) > cap:
                drop = set(wanted[:-cap])
                self.sentences_dropped += len(drop)
                sentences = [s for i, s in enumerate(sentences) if i not in drop]
        parse = self.parser.parse
        records = []
        for sentence in sentences:
            record = parse(sentence, t_rx)
            if record is not None:
                records.append(record)
        return records

    @property
    def counters(self) -> dict[str, int]:
        return (self.framer.counters.as_dict() | self.parser.counters.as_dict()
                | {"sentences_dropped": self.sentences_dropped})
