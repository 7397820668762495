"""UBX frames of one GPS epoch, as a u-blox receiver sends them (NAV-DOP, NAV-PVT).

``ubx_frames(gps_msg)`` encodes an interface ``gps`` message with the
simulated receiver's own figures (``sensors.simulate_gps``) with pyubx2's
generator, in u-blox's output order (by message id: NAV-DOP 0x04, then
NAV-PVT 0x07).  The time of week ``iTOW`` is GPS time: UTC plus the
``GPS_LEAP_S`` leap seconds of the simulated date.  On the wire: lengths in
mm, speeds in mm/s, angles in 1e-5 deg (heading) or 1e-7 deg (position),
DOPs in 0.01.  Without a fix: fix type 0, ``gnssFixOK`` clear, zero
position and the receiver's "unknown" accuracies (u-blox's largest values).
VDOP is taken as 1.5 HDOP as in the NMEA output (``nmea``).
"""

from __future__ import annotations

import math
from datetime import datetime, timedelta, timezone

from pyubx2 import GET, UBXMessage

GPS_EPOCH = datetime(1980, 1, 6, tzinfo=timezone.utc)
GPS_LEAP_S = 18  # GPS - UTC since 2017
WEEK_MS = 7 * 86_400_000
_UNKNOWN_ACC_MM = 0xFFFFFFFF
_UNKNOWN_HEAD_ACC_DEG = 180.0


def _wire(value: float, resolution: float) -> float:
    """``value`` such that pyubx2's ``int(value / resolution)`` (a truncation)
    gives the nearest count, not the one below it."""
    n = round(value / resolution)
    return (n + math.copysign(0.5, n)) * resolution if n else 0.0


def itow_ms(utc: datetime) -> int:
    """GPS time of week, ms, of a UTC instant."""
    gps = utc + timedelta(seconds=GPS_LEAP_S) - GPS_EPOCH
    return round(gps / timedelta(milliseconds=1)) % WEEK_MS


def ubx_frames(gps_msg: dict) -> list[bytes]:
    """NAV-DOP and NAV-PVT of one ``gps`` message (module docstring)."""
    utc = datetime.fromisoformat(gps_msg["utc"])
    itow = itow_ms(utc)
    fixed = gps_msg["fix"] > 0 and gps_msg["lat"] is not None
    hdop = gps_msg["hdop"] if fixed else 99.99
    vdop = min(99.99, 1.5 * hdop)
    pdop = min(99.99, math.hypot(hdop, vdop))
    dop = UBXMessage("NAV", "NAV-DOP", GET, iTOW=itow, gDOP=_wire(pdop * 1.1, 0.01),
                     pDOP=_wire(pdop, 0.01), tDOP=_wire(pdop * 0.5, 0.01),
                     vDOP=_wire(vdop, 0.01), hDOP=_wire(hdop, 0.01),
                     nDOP=_wire(hdop / math.sqrt(2.0), 0.01),
                     eDOP=_wire(hdop / math.sqrt(2.0), 0.01))
    common = dict(iTOW=itow, year=utc.year, month=utc.month, day=utc.day, hour=utc.hour,
                  min=utc.minute, second=utc.second, validDate=1, validTime=1,
                  fullyResolved=1, tAcc=20, nano=utc.microsecond * 1000,
                  numSV=int(gps_msg["sats"] or 0), pDOP=_wire(pdop, 0.01))
    if not fixed:
        pvt = UBXMessage("NAV", "NAV-PVT", GET, **common, fixType=0, gnssFixOk=0,
                         hAcc=_UNKNOWN_ACC_MM, vAcc=_UNKNOWN_ACC_MM, sAcc=_UNKNOWN_ACC_MM,
                         headAcc=_UNKNOWN_HEAD_ACC_DEG)
        return [dop.serialize(), pvt.serialize()]
    vel_n, vel_e, vel_d = gps_msg["vel_ned"]
    course = gps_msg["course"]
    head_acc_deg = (_UNKNOWN_HEAD_ACC_DEG if course is None
                    else min(_UNKNOWN_HEAD_ACC_DEG, math.degrees(gps_msg["course_acc_rad"])))
    alt_m = gps_msg["alt"]
    pvt = UBXMessage(
        "NAV", "NAV-PVT", GET, **common, fixType=3, gnssFixOk=1,
        lat=_wire(gps_msg["lat"], 1e-7), lon=_wire(gps_msg["lon"], 1e-7),
        height=round((alt_m + gps_msg["geoid_sep"]) * 1000), hMSL=round(alt_m * 1000),
        hAcc=round(gps_msg["h_acc_m"] * 1000), vAcc=round(gps_msg["v_acc_m"] * 1000),
        velN=round(vel_n * 1000), velE=round(vel_e * 1000), velD=round(vel_d * 1000),
        gSpeed=round(gps_msg["speed"] * 1000),
        headMot=_wire(0.0 if course is None else math.degrees(course), 1e-5),
        sAcc=round(gps_msg["speed_acc_m_s"] * 1000), headAcc=_wire(head_acc_deg, 1e-5))
    return [dop.serialize(), pvt.serialize()]
