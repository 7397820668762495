"""GNSS conditioning for the smoother: a ``gps`` message turned into a fix in NED with its noise.

The receiver's error is modelled as a slowly wandering part (a state of the
graph, ``gps_bias_std_m``) plus a white part (this fix's ``pos_var_n_m2``).

With the receiver's own accuracies (``h_acc_m``, ``v_acc_m``: 1 sigma of
its whole error per horizontal axis and vertically, u-blox NAV-PVT, MAVLink
GPS_RAW_INT) they are the noise: ``gps_acc_white_var_share`` of their
variance is white, the rest is the slow part, whose sigma then follows
them (``slow_std_n_m``: an RTK fix's centimetres, a float's decimetres, an
autonomous fix's metres).  Without them (NMEA): the white part is HDOP
times a user-equivalent range error (``gps_uere_m``, halved for a
differential fix), floored at ``gps_min_std_m``, vertical
``gps_vertical_factor`` times the horizontal (VDOP is typically 1.5-2 times
HDOP); the slow part is ``gps_bias_std_m``.

Velocity: the speed along the course over ground (RMC/VTG, NAV-PVT gSpeed
and headMot), along-track sigma the receiver's speed accuracy
(``speed_acc_m_s``), cross-track that and the speed times its course
accuracy (``course_acc_rad``), each the setting ``gps_vel_std_m_s`` when
the receiver does not say.  The receiver's NED velocity (``vel_ned``) is
not used: fused as a 3-D factor (down at the speed accuracy) it made the
simulated helicopter's fixes worse (2.84 m RMS against 2.24 m from speed
and course, raw fixes 2.43 m).  Below ``min_course_speed_m_s`` receivers withhold
the course, and zero is within the speed of the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from services.smoother.settings import SmootherSettings
from shared.earth import LocalFrame

ACCURACY_FIELDS = ("h_acc_m", "v_acc_m", "speed_acc_m_s", "course_acc_rad")
"""The ``gps`` extension fields the noise is taken from when given."""


@dataclass(frozen=True)
class Fix:
    """A GPS epoch in NED, waiting for its keyframe.

    pos_n_m (3,) antenna position NED m; pos_var_n_m2 (3,) variances of its
    white error north, east, down; slow_std_n_m (3,) sigma of the slow
    error the receiver's accuracies give, or None (the configured one);
    vel_ne_m_s (2,) north, east m/s or None, vel_cov_ne (2, 2) its
    covariance m^2/s^2.
    """

    t: float
    src_ns: int
    pos_n_m: np.ndarray
    pos_var_n_m2: np.ndarray
    slow_std_n_m: np.ndarray | None
    vel_ne_m_s: np.ndarray | None
    vel_cov_ne: np.ndarray


def unusable(msg: dict) -> str | None:
    """Why a ``gps`` message (within ``shared.limits``) cannot be a fix, or None."""
    if msg["fix"] > 0 and (msg["lat"] is None or msg["lon"] is None or msg["alt"] is None):
        return "gps fix without lat, lon or alt"
    return None


def position_noise(msg: dict, s: SmootherSettings) -> tuple[np.ndarray, np.ndarray | None]:
    """(white variances (3,) NED m^2, slow-error sigma (3,) m or None) of a fix
    (module docstring)."""
    h_acc = msg.get("h_acc_m")
    if h_acc is not None:
        v_acc = msg.get("v_acc_m")
        acc = np.array([h_acc, h_acc, s.gps_vertical_factor * h_acc if v_acc is None else v_acc])
        share = 1.0 if s.gps_bias_std_m == 0 else s.gps_acc_white_var_share
        white = np.maximum(acc * math.sqrt(share), s.gps_acc_min_std_m)
        slow = None if s.gps_bias_std_m == 0 else acc * math.sqrt(1.0 - share)
        return white ** 2, slow
    hdop = msg["hdop"] if msg["hdop"] is not None else s.gps_default_hdop
    quality = s.gps_dgps_factor if msg["fix"] >= 2 else 1.0
    std_h = max(hdop * s.gps_uere_m * quality, s.gps_min_std_m)
    return np.array([std_h ** 2, std_h ** 2, (s.gps_vertical_factor * std_h) ** 2]), None


def velocity(msg: dict, s: SmootherSettings):
    """(vel_ne (2,) or None, its covariance (2, 2)) of a fix (module docstring)."""
    speed, course = msg["speed"], msg["course"]
    speed_acc = msg.get("speed_acc_m_s")
    std = s.gps_vel_std_m_s if speed_acc is None else max(speed_acc, s.gps_acc_vel_min_std_m_s)
    if speed is None:
        return None, np.eye(2) * std ** 2
    if course is not None:
        # RMC / VTG: speed over ground along the course (clockwise from north)
        u = np.array([math.cos(course), math.sin(course)])
        course_acc = msg.get("course_acc_rad")
        if course_acc is None:
            return speed * u, np.eye(2) * std ** 2
        w = np.array([-u[1], u[0]])
        cross_var = std ** 2 + (speed * min(course_acc, math.pi)) ** 2
        return speed * u, std ** 2 * np.outer(u, u) + cross_var * np.outer(w, w)
    if speed < s.min_course_speed_m_s:
        # slow: receivers withhold the course; zero is within the speed of it
        return np.zeros(2), np.eye(2) * max(std, speed) ** 2
    return None, np.eye(2) * std ** 2


def to_fix(msg: dict, frame: LocalFrame, s: SmootherSettings) -> Fix:
    """The fix of a ``gps`` message with a position (module docstring)."""
    var, slow = position_noise(msg, s)
    vel_ne, vel_cov = velocity(msg, s)
    return Fix(msg["t"], msg["src_ns"], frame.to_ned(msg["lat"], msg["lon"], msg["alt"]), var,
               slow, vel_ne, vel_cov)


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
    return replace(fix, vel_ne_m_s=vel_ne, vel_cov_ne=np.eye(2) * std ** 2)
