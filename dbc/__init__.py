"""The CAN database shipped with mowerd (``dbc/mowerd.dbc``), and the object dictionary of
the simulated CiA 402 track drive (``dbc/cia402_drive.eds``)."""

from functools import cache
from importlib import resources
from pathlib import Path

import cantools
from cantools.database.can import Database

DBC_PATH: Path = Path(str(resources.files(__package__).joinpath("mowerd.dbc")))
CIA402_EDS_PATH: Path = Path(str(resources.files(__package__).joinpath("cia402_drive.eds")))


@cache
def load_database(path: Path | None = None) -> Database:
    """Load the mowerd CAN database with cantools, strictly (overlaps and ranges checked)."""
    db = cantools.database.load_file(str(path or DBC_PATH), strict=True)
    assert isinstance(db, Database)
    return db
