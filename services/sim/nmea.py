"""NMEA 0183 sentences of one GPS epoch, formatted like the LS20031 (MediaTek).

``nmea_sentences(gps_msg)`` gives GGA, RMC, VTG and GSA (talker ``GP``) for
an interface ``gps`` message, without line endings (the link adds CRLF).
Formats, as that receiver prints them::

    $GPGGA,150001.000,0012.6000,S,07829.4000,W,1,08,0.91,2800.0,M,26.0,M,,*hh
    $GPRMC,150001.000,A,0012.6000,S,07829.4000,W,0.17,123.45,200326,,,A*hh
    $GPVTG,123.45,T,,M,0.17,N,0.31,K,A*hh
    $GPGSA,A,3,02,05,06,09,12,13,17,19,,,,,1.64,0.91,1.37*hh

Latitude ``ddmm.mmmm`` and longitude ``dddmm.mmmm`` (1e-4 arc minute, about
0.19 m), altitude and geoid separation 0.1 m, HDOP 0.01, speed 0.01 knot,
course 0.01 deg.  Without a fix: status V, empty position fields, fix 0.
VDOP is taken as 1.5 HDOP and PDOP from both (the simulated receiver has no
satellite geometry); the PRNs are a fixed list, as many as ``sats``.
"""

from __future__ import annotations

import math
from datetime import datetime

KNOT_M_S = 1852.0 / 3600.0
GPS_PRNS = (2, 5, 6, 9, 12, 13, 17, 19, 20, 24, 25, 29)


def checksum(body: str) -> str:
    """XOR of the characters between ``$`` and ``*``, two hex digits."""
    x = 0
    for ch in body.encode("ascii"):
        x ^= ch
    return f"{x:02X}"


def sentence(body: str) -> str:
    """``$body*hh``."""
    return f"${body}*{checksum(body)}"


def _angle(value_deg: float, deg_digits: int, hemispheres: str) -> tuple[str, str]:
    hemi = hemispheres[0] if value_deg >= 0 else hemispheres[1]
    minutes_e4 = round(abs(value_deg) * 60.0 * 1e4)  # 1e-4 arc minute, carried into degrees
    deg, rest = divmod(minutes_e4, 60 * 10 ** 4)
    return f"{deg:0{deg_digits}d}{rest // 10 ** 4:02d}.{rest % 10 ** 4:04d}", hemi


def nmea_sentences(gps_msg: dict) -> list[str]:
    """GGA, RMC, VTG and GSA of one ``gps`` message (see the module docstring)."""
    utc = datetime.fromisoformat(gps_msg["utc"]) if gps_msg.get("utc") else None
    hms = f"{utc:%H%M%S}.{utc.microsecond // 1000:03d}" if utc else ""
    date = f"{utc:%d%m%y}" if utc else ""
    fixed = gps_msg["fix"] > 0 and gps_msg["lat"] is not None
    if not fixed:
        return [
            sentence(f"GPGGA,{hms},,,,,0,00,,,M,,M,,"),
            sentence(f"GPRMC,{hms},V,,,,,,,{date},,,N"),
            sentence("GPVTG,,T,,M,,N,,K,N"),
            sentence("GPGSA,A,1" + "," * 12 + ",,,"),
        ]
    lat, ns = _angle(gps_msg["lat"], 2, "NS")
    lon, ew = _angle(gps_msg["lon"], 3, "EW")
    sats = int(gps_msg["sats"] or 0)
    hdop = gps_msg["hdop"]
    geoid = gps_msg["geoid_sep"]
    knots = gps_msg["speed"] / KNOT_M_S
    kmh = gps_msg["speed"] * 3.6
    course = "" if gps_msg["course"] is None else f"{math.degrees(gps_msg['course']):.2f}"
    geoid_s = "" if geoid is None else f"{geoid:.1f}"
    prns = [f"{p:02d}" for p in GPS_PRNS[:min(sats, 12)]]
    prns += [""] * (12 - len(prns))
    vdop = 1.5 * hdop
    pdop = math.hypot(hdop, vdop)
    return [
        sentence(f"GPGGA,{hms},{lat},{ns},{lon},{ew},{gps_msg['fix']},{sats:02d},{hdop:.2f},"
                 f"{gps_msg['alt']:.1f},M,{geoid_s},M,,"),
        sentence(f"GPRMC,{hms},A,{lat},{ns},{lon},{ew},{knots:.2f},{course},{date},,,A"),
        sentence(f"GPVTG,{course},T,,M,{knots:.2f},N,{kmh:.2f},K,A"),
        sentence(f"GPGSA,A,3,{','.join(prns)},{pdop:.2f},{hdop:.2f},{vdop:.2f}"),
    ]
