"""Hardware I/O of mowerd: GNSS serial + NMEA, CAN bus access, IMU, tracks."""
