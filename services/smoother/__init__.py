"""GPS-aided smoother navigator (source "smoother"): GTSAM iSAM2 fixed-lag smoothing of
IMU preintegration with GPS (``core``; its factors, GNSS conditioning and fixed-lag
wrapper in modules of their own)."""

from __future__ import annotations

from services import require

from .settings import SmootherSettings

require("smoother")  # gtsam: the 'smoother' extra, named when it is missing

NAME = "smoother"
SETTINGS = SmootherSettings


def make_core(settings: SmootherSettings):
    from .core import SmootherCore
    return SmootherCore(settings)
