"""What a sensor or receiver can produce: values beyond it never reach an estimate.

The message schema (``shared.messages``) checks types and finiteness; this
module checks physics.  A sample no sensor can produce (an accelerometer
reading of 10^9 m/s^2, a GPS speed of 10^9 m/s, a latitude of 10^9 deg) is
a fault or a forgery: every estimator's input path (live ``shared.shell``
and offline ``shared.offline``, through ``check``) rejects it with a reason
that is counted, before the schedule and the core see it.

The defaults are the seed's sensors (thesis annex B) with a margin for
their scale errors: ADXL345 up to +-16 g, ITG-3200 +-2000 deg/s, LSM303DLM
up to +-8.1 gauss; any GNSS receiver for the rest.  A board with other
sensors sets its own in the ``[limits]`` table of the profile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared import G0_M_S2


@dataclass(frozen=True)
class Limits:
    """Largest magnitudes a sample may carry (TOML table ``[limits]``, shared by every service).

    acc_max_m_s2: per axis, specific force (ADXL345 at +-16 g, plus 5 %).
    gyr_max_rad_s: per axis, body rate (ITG-3200 at +-2000 deg/s, plus 5 %).
    mag_max_uT: per axis (LSM303DLM at +-8.1 gauss, plus 5 %).
    speed_max_m_s: GNSS or odometer speed, and any navigator velocity
        (515 m/s is where receivers stop reporting; a vehicle of ours is slower).
    alt_min_m, alt_max_m: GNSS altitude above mean sea level.
    hdop_max: a larger HDOP carries no position.
    pos_max_m: a navigator position farther than this from its origin.
    """

    acc_max_m_s2: float = 16.0 * G0_M_S2 * 1.05
    gyr_max_rad_s: float = math.radians(2000.0) * 1.05
    mag_max_uT: float = 810.0 * 1.05
    speed_max_m_s: float = 515.0
    alt_min_m: float = -1000.0
    alt_max_m: float = 50000.0
    hdop_max: float = 99.0
    pos_max_m: float = 1.0e7

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if name != "alt_min_m" and not value > 0.0:
                raise ValueError(f"{name} must be > 0")
        if not self.alt_min_m < self.alt_max_m:
            raise ValueError("alt_min_m must be below alt_max_m")


GEOID_SEP_MAX_M = 200.0  # the geoid stays within about 110 m of the WGS-84 ellipsoid


def _vec_over(values, limit: float) -> bool:
    """Any component beyond +-limit (plain comparisons: this runs for every sample)."""
    for v in values:
        if v > limit or v < -limit:
            return True
    return False


def check(kind: str, msg: dict, limits: Limits) -> str | None:
    """The reason ``msg`` (a schema-valid message of ``kind``) is not physical, or None."""
    if kind == "imu":
        if _vec_over(msg["acc"], limits.acc_max_m_s2):
            return f"imu acc {max(abs(a) for a in msg['acc']):.4g} m/s^2 beyond the sensor's range"
        if _vec_over(msg["gyr"], limits.gyr_max_rad_s):
            return f"imu gyr {max(abs(w) for w in msg['gyr']):.4g} rad/s beyond the sensor's range"
        if msg["mag"] is not None and _vec_over(msg["mag"], limits.mag_max_uT):
            return f"imu mag {max(abs(m) for m in msg['mag']):.4g} uT beyond the sensor's range"
        return None
    if kind == "gps":
        return _gps(msg, limits)
    if kind == "odom":
        if abs(msg["speed"]) > limits.speed_max_m_s:
            return f"odom speed {msg['speed']:.4g} m/s beyond any vehicle's"
        return None
    if kind == "attitude":
        w, x, y, z = msg["q"]
        if abs(w * w + x * x + y * y + z * z - 1.0) > 1e-3:
            return "attitude q is not a unit quaternion"
        s0, s1, s2 = msg["std"]
        if s0 < 0.0 or s1 < 0.0 or s2 < 0.0 or _vec_over(msg["gyro_bias"], limits.gyr_max_rad_s):
            return "attitude std negative or gyro_bias beyond the sensor's range"
        if _vec_over((msg["roll"], msg["pitch"], msg["yaw"]), math.pi + 1e-9):
            return "attitude angle outside [-pi, pi]"
        return None
    if kind == "heading":
        for name in ("heading", "heading_true"):
            value = msg[name]
            if value is not None and not -1e-9 <= value < 2.0 * math.pi + 1e-9:
                return f"heading {name} outside [0, 2 pi)"
        if not 0.0 <= msg["field"] <= 3.0 * limits.mag_max_uT:
            return "heading field beyond the magnetometer's range"
        return None
    if kind == "nav":
        if _vec_over(msg["pos_ned"], limits.pos_max_m):
            return "nav pos_ned beyond pos_max_m"
        if _vec_over(msg["vel_ned"], limits.speed_max_m_s):
            return "nav vel_ned beyond speed_max_m_s"
        if msg["pos_std"] is not None and any(s < 0.0 for s in msg["pos_std"]):
            return "nav pos_std negative"
        return _geodetic(msg.get("lat"), msg.get("lon"), msg.get("alt"), limits)
    if kind == "nav_origin":
        return _geodetic(msg["lat0"], msg["lon0"], msg["alt0"], limits)
    return None


def _geodetic(lat, lon, alt, limits: Limits) -> str | None:
    if lat is not None and not -90.0 <= lat <= 90.0:
        return f"latitude {lat:.6g} deg outside [-90, 90]"
    if lon is not None and not -180.0 <= lon <= 360.0:
        return f"longitude {lon:.6g} deg outside [-180, 360]"
    if alt is not None and not limits.alt_min_m <= alt <= limits.alt_max_m:
        return f"altitude {alt:.6g} m outside [{limits.alt_min_m:g}, {limits.alt_max_m:g}]"
    return None


def _gps(msg: dict, limits: Limits) -> str | None:
    if not 0 <= msg["fix"] <= 9:
        return f"gps fix {msg['fix']} is no GGA quality"
    speed = msg["speed"]
    if speed is not None and not 0.0 <= speed <= limits.speed_max_m_s:
        return f"gps speed {speed:.4g} m/s beyond what receivers report"
    course = msg["course"]
    if course is not None and not -1e-9 <= course <= 2.0 * math.pi + 1e-9:
        return "gps course outside [0, 2 pi]"
    hdop = msg["hdop"]
    if hdop is not None and not 0.0 < hdop <= limits.hdop_max:
        return f"gps hdop {hdop:.4g} outside (0, {limits.hdop_max:g}]"
    sats = msg["sats"]
    if sats is not None and not 0 <= sats <= 255:
        return f"gps sats {sats}"
    vel = msg.get("vel_ned")
    if isinstance(vel, list) and any(not isinstance(v, (int, float)) or not math.isfinite(v)
                                     or abs(v) > limits.speed_max_m_s for v in vel):
        return "gps vel_ned beyond what receivers report"
    geoid_sep = msg["geoid_sep"]
    if geoid_sep is not None and not abs(geoid_sep) <= GEOID_SEP_MAX_M:
        return f"gps geoid_sep {geoid_sep:.4g} m beyond the geoid's"
    for name in ("h_acc_m", "v_acc_m", "speed_acc_m_s", "course_acc_rad", "pdop", "vdop"):
        value = msg.get(name)  # the receiver's own figures (optional extension fields)
        if value is not None and not value >= 0.0:
            return f"gps {name} {value!r} negative"
    return _geodetic(msg["lat"], msg["lon"], msg["alt"], limits)
