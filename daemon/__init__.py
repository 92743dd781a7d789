"""mowerd: guidance daemon for tracked agricultural machinery."""

__version__ = "0.1.0"
