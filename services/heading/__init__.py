"""Heading service: tilt-compensated compass with automatic hard/soft-iron
calibration and a GPS-course fallback (see ``core`` and ``calib``)."""

from __future__ import annotations

from .settings import HeadingSettings

NAME = "heading"
SETTINGS = HeadingSettings


def make_core(settings: HeadingSettings):
    from .core import HeadingCore
    return HeadingCore(settings)
