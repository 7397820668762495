"""GNSS conditioning for the smoother: a ``gps`` message turned into a fix in NED with its noise.

Position noise: the receiver's HDOP times a user-equivalent range error
(``gps_uere_m``, halved for a differential fix), floored at
``gps_min_std_m``; vertical ``gps_vertical_factor`` times the horizontal
(VDOP is typically 1.5-2 times HDOP).  Velocity: speed along the course
over ground (RMC/VTG); below ``min_course_speed_m_s`` receivers withhold
the course, and zero is within the speed of the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from services.smoother.settings import SmootherSettings
from shared.earth import LocalFrame


@dataclass(frozen=True)
class Fix:
    """A GPS epoch in NED, waiting for its keyframe.

    pos_n_m (3,) antenna position NED m; pos_var_n_m2 (3,) variances north,
    east, down; vel_ne_m_s (2,) north, east m/s or None; vel_std_m_s its
    sigma per axis.
    """

    t: float
    src_ns: int
    pos_n_m: np.ndarray
    pos_var_n_m2: np.ndarray
    vel_ne_m_s: np.ndarray | None
    vel_std_m_s: float


def unusable(msg: dict) -> str | None:
    """Why a ``gps`` message (within ``shared.limits``) cannot be a fix, or None."""
    if msg["fix"] > 0 and (msg["lat"] is None or msg["lon"] is None or msg["alt"] is None):
        return "gps fix without lat, lon or alt"
    return None


def to_fix(msg: dict, frame: LocalFrame, s: SmootherSettings) -> Fix:
    """The fix of a ``gps`` message with a position (module docstring)."""
    hdop = msg["hdop"] if msg["hdop"] is not None else s.gps_default_hdop
    quality = s.gps_dgps_factor if msg["fix"] >= 2 else 1.0
    std_h = max(hdop * s.gps_uere_m * quality, s.gps_min_std_m)
    var = np.array([std_h ** 2, std_h ** 2, (s.gps_vertical_factor * std_h) ** 2])
    pos_n = frame.to_ned(msg["lat"], msg["lon"], msg["alt"])
    vel_ne, vel_std = None, s.gps_vel_std_m_s
    if msg["speed"] is not None:
        if msg["course"] is not None:
            # RMC / VTG: speed over ground along the course (clockwise from north)
            vel_ne = msg["speed"] * np.array([math.cos(msg["course"]), math.sin(msg["course"])])
        elif msg["speed"] < s.min_course_speed_m_s:
            # slow: receivers withhold the course; zero is within the speed of it
            vel_ne, vel_std = np.zeros(2), max(vel_std, msg["speed"])
    return Fix(msg["t"], msg["src_ns"], pos_n, var, vel_ne, vel_std)


def with_track_velocity(fix: Fix, prev: Fix | None, max_gap_s: float) -> Fix:
    """For alignment, a receiver without speed: velocity from the last two fixes."""
    if fix.vel_ne_m_s is not None or prev is None:
        return fix
    dt = fix.t - prev.t
    if not 0.0 < dt <= max_gap_s:
        return fix
    vel_ne = (fix.pos_n_m[:2] - prev.pos_n_m[:2]) / dt
    # two position errors over dt, plus the change of velocity within dt
    std = math.sqrt(fix.pos_var_n_m2[0] + prev.pos_var_n_m2[0]) / dt + 1.0
    return replace(fix, vel_ne_m_s=vel_ne, vel_std_m_s=std)
