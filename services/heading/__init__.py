"""Heading service: tilt-compensated compass with automatic hard/soft-iron
calibration and a GPS-course fallback (see ``core`` and ``calib``)."""
