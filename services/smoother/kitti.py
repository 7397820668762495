"""GTSAM's KITTI IMU + GPS example files as interface messages (for tests and benchmarks).

The files (``KittiEquivBiasedImu.txt``, ``KittiGps_converted.txt``) are z up:
the IMU body frame is x forward, y left, z up (FLU) and the GPS positions are
local metres in an east-north-up frame.  They are converted HERE, once, to
the project's frames: body FRD ``(x, -y, -z)`` and NED ``(y, x, -z)``.  The
GPS positions are then expressed as WGS-84 geodetic coordinates about an
arbitrary origin so that they enter the smoother exactly the way a receiver's
fixes do (``shared.earth.LocalFrame`` round trip, sub-millimetre).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared import messages
from shared.earth import LocalFrame

ORIGIN_DEG_M = (49.0, 8.4, 115.0)
"""Where the NED positions are placed (near Karlsruhe, where KITTI drove)."""

SETTINGS = dict(
    # RTK fixes (GTSAM's example: variance 0.07 m^2, sigma 0.26 m, white: no slow
    # error state) and its gravity;
    # the metadata's IMU densities (0.01 m/s^2, 1.75e-4 rad/s per rt(Hz)) proved
    # over-confident for this car (the gate then rejected good fixes), so wider ones
    gps_uere_m=0.26, gps_min_std_m=0.1, gps_bias_std_m=0.0, gps_unmodelled_std_m=0.0,
    gps_vertical_factor=1.0,
    gravity_m_s2=9.8,
    acc_vrw_m_s_rt_s=0.1, gyr_arw_rad_rt_s=2e-3, acc_bias_rw_m_s2_rt_s=1e-2,
    gyr_bias_rw_rad_s_rt_s=2.91e-5, acc_bias_std_m_s2=0.1, gyr_bias_std_rad_s=5e-3)
"""``SmootherSettings`` overrides for this data set (tests and benchmark)."""


@dataclass(frozen=True)
class KittiData:
    """The KITTI example data in project frames.

    t_imu_s (N,), acc_b_m_s2 (N, 3) and gyr_b_rad_s (N, 3) FRD body frame;
    t_gps_s (M,), pos_n_m (M, 3) NED metres about ``ORIGIN_DEG_M``.
    """

    t_imu_s: np.ndarray
    acc_b_m_s2: np.ndarray
    gyr_b_rad_s: np.ndarray
    t_gps_s: np.ndarray
    pos_n_m: np.ndarray


FLU_TO_FRD = np.array([1.0, -1.0, -1.0])


def load(folder: Path) -> KittiData:
    imu = np.loadtxt(Path(folder) / "KittiEquivBiasedImu.txt", skiprows=1)
    gps = np.loadtxt(Path(folder) / "KittiGps_converted.txt", skiprows=1, delimiter=",")
    enu = gps[:, 1:4]
    return KittiData(t_imu_s=imu[:, 0], acc_b_m_s2=imu[:, 2:5] * FLU_TO_FRD,
                     gyr_b_rad_s=imu[:, 5:8] * FLU_TO_FRD, t_gps_s=gps[:, 0],
                     pos_n_m=np.column_stack([enu[:, 1], enu[:, 0], -enu[:, 2]]))


def imu_messages(data: KittiData) -> list[dict]:
    return [messages.make("imu", t=float(t), src_ns=int(t * 1e9), seq=i % 65536,
                          acc=a.tolist(), gyr=g.tolist(), mag=None)
            for i, (t, a, g) in enumerate(zip(data.t_imu_s, data.acc_b_m_s2, data.gyr_b_rad_s))]


def gps_messages(data: KittiData, index) -> list[dict]:
    """``gps`` messages of the fixes ``index`` (positions only: KITTI has no speed)."""
    frame = LocalFrame(*ORIGIN_DEG_M)
    out = []
    for i in index:
        lat, lon, alt = frame.to_geodetic(data.pos_n_m[i])
        t = float(data.t_gps_s[i])
        out.append(messages.make("gps", t=t, src_ns=int(t * 1e9), utc=None, lat=lat, lon=lon,
                                 alt=alt, geoid_sep=None, fix=1, sats=8, hdop=1.0, speed=None,
                                 course=None))
    return out
