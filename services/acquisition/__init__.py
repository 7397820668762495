"""Acquisition: the sensor board's serial frames and the GPS's NMEA onto the bus.

``core_imu`` (frame parser, counts to SI), ``core_clock`` (MCU clock onto
the host timeline) and ``core_gps`` (NMEA splitting and epoch merging) are
pure; ``link`` owns the serial ports; ``__main__`` is the shell.
"""
