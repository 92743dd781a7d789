"""GNSS receiver driver: NMEA framing amid UBX/RTCM3, pynmea2 parsing, serial reader.

Import the modules themselves (``drivers.gnss.framer``, ``.parser``, ``.decoder``,
``.reader``, ``.enu``): a user of the framer pays neither for pyserial nor for pymap3d.
"""
