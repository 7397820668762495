"""What a GPS protocol core hands on: one receiver fix, still on the receiver's clock.

Pure code.  ``Fix`` holds the fields of one ``gps`` message (interface
section 4 plus the project's extension fields, README "Project extensions")
and the fix's own time on the receiver's clock; ``core_port`` maps that
time onto the host timeline and builds the message.  ``implausible`` names
a value that no receiver can report, so that such a fix is counted and never
published.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

DAY_US = 86_400_000_000
WEEK_US = 7 * DAY_US

# Extension fields of ``gps`` (shared.messages.OPTIONAL_FIELDS), nil when unknown.
EXTENSION_FIELDS = ("vel_ned", "h_acc_m", "v_acc_m", "speed_acc_m_s", "course_acc_rad",
                    "pdop", "vdop")

# What no receiver reports (u-blox's own operational limits are 50 km and
# 500 m/s; the geoid stays within about +-110 m of the ellipsoid).
MAX_SPEED_M_S = 600.0
ALT_RANGE_M = (-1000.0, 100_000.0)
MAX_GEOID_SEP_M = 200.0
_RANGES = {"lat": (-90.0, 90.0), "lon": (-180.0, 180.0), "alt": ALT_RANGE_M,
           "geoid_sep": (-MAX_GEOID_SEP_M, MAX_GEOID_SEP_M), "speed": (0.0, MAX_SPEED_M_S),
           "course": (0.0, 2.0 * math.pi), "hdop": (0.0, math.inf), "pdop": (0.0, math.inf),
           "vdop": (0.0, math.inf), "h_acc_m": (0.0, math.inf), "v_acc_m": (0.0, math.inf),
           "speed_acc_m_s": (0.0, math.inf), "course_acc_rad": (0.0, math.inf)}


@dataclass(frozen=True)
class Fix:
    """One receiver fix before its time is mapped.

    fields: the ``gps`` message fields except ``t`` and ``src_ns``.
    time_us: the fix's time on the receiver's clock, microseconds (NMEA: UTC
        time of day; UBX: GPS time of week), None when the receiver gave none.
    wrap_us: where that clock wraps (``DAY_US``, ``WEEK_US``).
    sent_s: host monotonic estimate, s, of when the first byte of the fix's
        first message arrived (never earlier than it did).
    src_ns: host ``monotonic_ns()`` of the read that completed that message.
    """

    fields: dict
    time_us: int | None
    wrap_us: int
    sent_s: float
    src_ns: int


def implausible(fields: dict) -> str | None:
    """Why no receiver could have reported these fields, or None when one could."""
    for name, (lo, hi) in _RANGES.items():
        value = fields.get(name)
        if value is not None and not lo <= value <= hi:
            return f"implausible {name} {value!r}"
    vel = fields.get("vel_ned")
    if vel is not None and not all(abs(v) <= MAX_SPEED_M_S for v in vel):
        return f"implausible vel_ned {vel!r}"
    return None
