"""IMPLEMENT_CMD: the cutter deck request, 10 Hz, with counter and CRC."""

from __future__ import annotations

import can
from cantools.database.can import Database

from dbc import load_database
from drivers.e2e import E2ECodec, FrameEncoder


class ImplementCommander:
    """``command(deck_on)`` -> the next IMPLEMENT_CMD frame (None on an encode error)."""

    def __init__(self, db: Database | None = None):
        self._encoder = FrameEncoder(E2ECodec(db or load_database()), "IMPLEMENT_CMD")

    def command(self, deck_on: bool) -> can.Message | None:
        return self._encoder.encode({"DeckOn": int(bool(deck_on))})

    @property
    def encode_errors(self) -> int:
        return self._encoder.encode_errors
