"""What a GPS protocol core hands on: one receiver fix, still on the receiver's clock.

Pure code.  ``Fix`` holds the fields of one ``gps`` message (interface
section 4 plus the project's extension fields, README "Project extensions")
and the fix's own time on the receiver's clock; ``core_port`` maps that
time onto the host timeline and builds the message.
"""

from __future__ import annotations

from dataclasses import dataclass

DAY_US = 86_400_000_000
WEEK_US = 7 * DAY_US

# Extension fields of ``gps`` (shared.messages.OPTIONAL_FIELDS), nil when unknown.
EXTENSION_FIELDS = ("vel_ned", "h_acc_m", "v_acc_m", "speed_acc_m_s", "course_acc_rad",
                    "pdop", "vdop")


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
