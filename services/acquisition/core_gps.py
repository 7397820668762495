"""NMEA 0183 core: sentences in, one receiver ``Fix`` per epoch out.

Pure code: sentences and their arrival times in, fixes out; no I/O, no clock.
The byte stream is cut into sentences by ``core_split``; ``core_port`` maps
each fix's time onto the host timeline and publishes it.

Parsing.  pynmea2 checks the checksum (which we require) and the talker and
type; we convert the fields ourselves, strictly, so that a malformed field
is counted (``BAD_FIELDS``) and drops its sentence instead of turning into a
silent None.  Any talker is accepted (GP, GN, GL, GA, GB, BD, ...).
Sentence types other than GGA, RMC, VTG, GSA, ZDA are checked and ignored.

Epochs.  Sentences with the same UTC time of day belong to one epoch; GGA
and RMC carry the time, VTG and GSA (no time) join the epoch in progress,
ZDA only supplies the date.  An epoch is handed on

* as soon as it holds a GGA and a velocity (RMC or VTG): everything the
  message needs is then in, whatever the receiver sends after it; or
* when a sentence of another epoch arrives, if it holds a GGA or an RMC but
  never became complete (a receiver that sends no velocity sentence costs
  one epoch of latency).

A GGA or RMC without a time (some receivers before their first fix) starts a
new epoch when the one in progress already has that sentence type.

Fix.  Its time is the epoch's UTC time of day (``time_us``, wrapping daily;
None without a time), plus a second for each leap second seen (an epoch
stamped 23:59:60), so that it runs on without a step; ``sent_s`` is the
arrival of the epoch's first timed sentence.  ``utc`` is ISO 8601
with the date of the epoch's RMC, else the last RMC or ZDA date (advanced at
midnight), else None.  ``fix`` is the GGA quality (0 none, 1 GPS, 2 DGPS,
...), or 1/0 from the RMC status when there is no GGA; a GGA quality
above 0 with zero satellites in use (Hemisphere and Haicom receivers hold
their last position that way) is taken as no fix, as gpsd does.  Without a fix, lat,
lon, alt, geoid_sep, hdop, speed and course are None.  Of the extension
fields NMEA gives ``pdop`` and ``vdop`` (GSA); the others are None, and
``protocol`` is "nmea".
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field

import pynmea2

from services.acquisition.core_fix import DAY_US, EXTENSION_FIELDS, Fix

KNOT_M_S = 1852.0 / 3600.0
_DAY_MS = 86_400_000

BAD_CHECKSUM = "bad checksum"
BAD_SENTENCE = "bad sentence"
BAD_FIELDS = "bad fields"


class FieldError(ValueError):
    """An NMEA field that does not hold what its sentence defines."""


# ---- field conversions ------------------------------------------------------

def _opt_float(s: str) -> float | None:
    if s == "":
        return None
    try:
        v = float(s)
    except ValueError:
        raise FieldError(f"not a number: {s!r}") from None
    if not math.isfinite(v):
        raise FieldError(f"not a finite number: {s!r}")
    return v


def _opt_int(s: str) -> int | None:
    if s == "":
        return None
    if not s.isdigit():
        raise FieldError(f"not an integer: {s!r}")
    return int(s)


def _time_of_day_ms(s: str) -> int | None:
    """``hhmmss[.sss]`` -> milliseconds since midnight, or None when empty."""
    if s == "":
        return None
    if len(s) < 6 or not s[:6].isdigit():
        raise FieldError(f"bad time {s!r}")
    h, m, sec = int(s[0:2]), int(s[2:4]), _opt_float(s[4:])
    if h > 23 or m > 59 or not 0 <= sec < 61:
        raise FieldError(f"bad time {s!r}")
    return (h * 3600 + m * 60) * 1000 + round(sec * 1000)


def _angle_deg(value: str, hemi: str, max_deg: int, hemis: str) -> float | None:
    """NMEA ``(d)ddmm.mmmm`` plus hemisphere letter -> signed degrees."""
    if value == "" and hemi == "":
        return None
    v = _opt_float(value)
    if v is None or hemi not in hemis or v < 0:
        raise FieldError(f"bad coordinate {value!r},{hemi!r}")
    deg = math.floor(v / 100.0)
    minutes = v - 100.0 * deg
    out = deg + minutes / 60.0
    if minutes >= 60.0 or out > max_deg:
        raise FieldError(f"bad coordinate {value!r},{hemi!r}")
    return -out if hemi == hemis[1] else out


def _date(day: str, month: str, year: str) -> dt.date:
    try:
        return dt.date(int(year), int(month), int(day))
    except ValueError:
        raise FieldError(f"bad date {day}/{month}/{year}") from None


def _rmc_date(s: str) -> dt.date | None:
    if s == "":
        return None
    if len(s) != 6 or not s.isdigit():
        raise FieldError(f"bad date {s!r}")
    yy = int(s[4:6])
    # NMEA's two-digit year: 80..99 are 19xx (GPS started in 1980).
    return _date(s[0:2], s[2:4], str(1900 + yy if yy >= 80 else 2000 + yy))


def _fields(sentence, n: int) -> list[str]:
    data = sentence.data
    if len(data) < n:
        raise FieldError(f"{sentence.sentence_type}: {len(data)} fields, need {n}")
    return data


@dataclass
class _Epoch:
    """The sentences of one UTC time of day, merged as they arrive."""

    tod_ms: int | None
    sent_s: float
    src_ns: int
    gga: dict | None = None
    rmc: dict | None = None
    vtg: dict | None = None
    gsa: dict | None = None
    published: bool = False

    def has_position(self) -> bool:
        return self.gga is not None or self.rmc is not None

    def complete(self) -> bool:
        return self.gga is not None and (self.rmc is not None or self.vtg is not None)


@dataclass
class GpsCounts:
    """Totals of ``GpsMerger``: reason -> sentences dropped, and the used ones."""

    used: int = 0
    ignored: int = 0
    dropped: dict[str, int] = field(
        default_factory=lambda: {BAD_CHECKSUM: 0, BAD_SENTENCE: 0, BAD_FIELDS: 0})


@dataclass(frozen=True)
class NmeaResult:
    """What one sentence gave: the fixes now due, why it was dropped (or
    None), and its GGA fields when it was a valid GGA (``core_ubx`` takes
    the HDOP of a UBX epoch from it when the receiver sends no NAV-DOP)."""

    fixes: list[Fix]
    reason: str | None = None
    gga: dict | None = None


class GpsMerger:
    """Merges the sentences of each epoch into one ``Fix`` (module docstring)."""

    def __init__(self):
        self.counts = GpsCounts()
        self._epoch: _Epoch | None = None
        self._date: dt.date | None = None  # last known date ...
        self._date_tod_ms = 0  # ... and the time of day it was seen at
        self._leap_ms = 0  # leap seconds seen (23:59:60), to keep the fix time continuous
        self._last_tod_ms: int | None = None

    def feed(self, sentence: str, sent_s: float, arrival_ns: int) -> NmeaResult:
        """Take one sentence (without its line ending).

        sent_s: host monotonic estimate, s, of when its first byte arrived.
        arrival_ns: host ``monotonic_ns()`` of the read that completed it.
        """
        try:
            s = pynmea2.parse(sentence, check=True)
        except pynmea2.ChecksumError:
            return self._drop(BAD_CHECKSUM)
        except pynmea2.SentenceTypeError:
            self.counts.ignored += 1
            return NmeaResult([])
        except pynmea2.ParseError:
            return self._drop(BAD_SENTENCE)
        kind = getattr(s, "sentence_type", "")
        try:
            if kind == "GGA":
                gga = self._gga(s)
                return NmeaResult(self._timed(gga, "gga", sent_s, arrival_ns), gga=gga)
            if kind == "RMC":
                return NmeaResult(self._timed(self._rmc(s), "rmc", sent_s, arrival_ns))
            if kind == "VTG":
                return NmeaResult(self._untimed("vtg", self._vtg(s)))
            if kind == "GSA":
                return NmeaResult(self._untimed("gsa", self._gsa(s)))
            if kind == "ZDA":
                self._zda(s)
                self.counts.used += 1
                return NmeaResult([])
        except FieldError:
            return self._drop(BAD_FIELDS)
        self.counts.ignored += 1
        return NmeaResult([])

    def flush(self) -> list[Fix]:
        """Hand on the epoch in progress if it was not (end of a recording)."""
        return self._close()

    def _drop(self, reason: str) -> NmeaResult:
        self.counts.dropped[reason] += 1
        return NmeaResult([], reason)

    # ---- sentences ----------------------------------------------------------
    @staticmethod
    def _gga(s) -> dict:
        f = _fields(s, 11)
        quality = _opt_int(f[5])
        if quality is None:
            raise FieldError("GGA without a fix quality")
        lat = _angle_deg(f[1], f[2], 90, "NS")
        lon = _angle_deg(f[3], f[4], 180, "EW")
        if quality > 0 and (lat is None or lon is None):
            raise FieldError("GGA with a fix but no position")
        alt = _opt_float(f[8])
        if alt is not None and f[9] not in ("M", ""):
            raise FieldError(f"GGA altitude in {f[9]!r}, not metres")
        return {"tod_ms": _time_of_day_ms(f[0]), "fix": quality, "lat": lat, "lon": lon,
                "sats": _opt_int(f[6]), "hdop": _opt_float(f[7]), "alt": alt,
                "geoid_sep": _opt_float(f[10]) if len(f) > 10 else None}

    @staticmethod
    def _rmc(s) -> dict:
        f = _fields(s, 9)
        if f[1] not in ("A", "V"):
            raise FieldError(f"RMC status {f[1]!r}")
        lat = _angle_deg(f[2], f[3], 90, "NS")
        lon = _angle_deg(f[4], f[5], 180, "EW")
        valid = f[1] == "A"
        if valid and (lat is None or lon is None):
            raise FieldError("RMC valid but no position")
        speed_kn = _opt_float(f[6])
        course_deg = _opt_float(f[7])
        return {"tod_ms": _time_of_day_ms(f[0]), "valid": valid, "lat": lat, "lon": lon,
                "speed": None if speed_kn is None else speed_kn * KNOT_M_S,
                "course": None if course_deg is None else math.radians(course_deg % 360.0),
                "date": _rmc_date(f[8])}

    @staticmethod
    def _vtg(s) -> dict:
        f = _fields(s, 7)
        course_deg = _opt_float(f[0])
        speed_kmh = _opt_float(f[6])
        speed_kn = _opt_float(f[4])
        speed = (speed_kmh / 3.6 if speed_kmh is not None
                 else None if speed_kn is None else speed_kn * KNOT_M_S)
        return {"speed": speed,
                "course": None if course_deg is None else math.radians(course_deg % 360.0)}

    @staticmethod
    def _gsa(s) -> dict:
        f = _fields(s, 17)
        return {"pdop": _opt_float(f[14]), "hdop": _opt_float(f[15]), "vdop": _opt_float(f[16])}

    def _zda(self, s):
        f = _fields(s, 4)
        tod_ms = _time_of_day_ms(f[0])
        if tod_ms is not None and f[1] and f[2] and f[3]:
            self._date, self._date_tod_ms = _date(f[1], f[2], f[3]), tod_ms

    # ---- epochs -------------------------------------------------------------
    def _timed(self, parsed: dict, slot: str, sent_s: float, arrival_ns: int) -> list[Fix]:
        self.counts.used += 1
        tod_ms = parsed["tod_ms"]
        out = []
        ep = self._epoch
        if ep is None or tod_ms != ep.tod_ms or (tod_ms is None and getattr(ep, slot)):
            out = self._close()
            ep = self._epoch = _Epoch(tod_ms, sent_s, arrival_ns)
            if tod_ms is not None:
                if (self._last_tod_ms is not None and self._last_tod_ms >= _DAY_MS
                        and tod_ms < _DAY_MS):
                    self._leap_ms += 1000  # past 23:59:60: UTC repeats a second
                self._last_tod_ms = tod_ms
        if getattr(ep, slot) is None:
            setattr(ep, slot, parsed)
        if slot == "rmc" and parsed["date"] is not None and tod_ms is not None:
            self._date, self._date_tod_ms = parsed["date"], tod_ms
        return out + self._publish_if_complete()

    def _untimed(self, slot: str, value) -> list[Fix]:
        self.counts.used += 1
        ep = self._epoch
        if ep is not None and not ep.published and getattr(ep, slot) is None:
            setattr(ep, slot, value)
        return self._publish_if_complete()

    def _publish_if_complete(self) -> list[Fix]:
        ep = self._epoch
        if ep is None or ep.published or not ep.complete():
            return []
        ep.published = True
        return [self._fix(ep)]

    def _close(self) -> list[Fix]:
        ep = self._epoch
        self._epoch = None
        if ep is None or ep.published or not ep.has_position():
            return []
        ep.published = True
        return [self._fix(ep)]

    def _utc(self, ep: _Epoch) -> str | None:
        if ep.tod_ms is None:
            return None
        if ep.rmc is not None and ep.rmc["date"] is not None:
            date = ep.rmc["date"]
        elif self._date is not None:
            date = self._date
            if ep.tod_ms < self._date_tod_ms:  # past midnight since the date was seen
                date = date + dt.timedelta(days=1)
        else:
            return None
        stamp = dt.datetime.combine(date, dt.time()) + dt.timedelta(milliseconds=ep.tod_ms)
        return stamp.isoformat(timespec="milliseconds") + "Z"

    def _fix(self, ep: _Epoch) -> Fix:
        gga, rmc, vtg, gsa = ep.gga, ep.rmc, ep.vtg, ep.gsa
        fix = gga["fix"] if gga is not None else int(rmc["valid"])
        if gga is not None and gga["sats"] == 0:
            fix = 0  # a "fix" from no satellites is a held position (gpsd agrees)
        fields = {"utc": self._utc(ep), "fix": fix,
                  "sats": gga["sats"] if gga is not None else None,
                  "lat": None, "lon": None, "alt": None, "geoid_sep": None, "hdop": None,
                  "speed": None, "course": None, "protocol": "nmea",
                  **dict.fromkeys(EXTENSION_FIELDS)}
        if fix > 0:
            pos = gga if gga is not None else rmc
            vel = rmc if rmc is not None and rmc["valid"] else vtg
            fields.update(lat=pos["lat"], lon=pos["lon"])
            if gga is not None:
                fields.update(alt=gga["alt"], geoid_sep=gga["geoid_sep"], hdop=gga["hdop"])
            if gsa is not None:
                fields.update(pdop=gsa["pdop"], vdop=gsa["vdop"])
                if fields["hdop"] is None:
                    fields["hdop"] = gsa["hdop"]
            if vel is not None:
                fields.update(speed=vel["speed"], course=vel["course"])
        time_us = None if ep.tod_ms is None else (ep.tod_ms + self._leap_ms) * 1000
        return Fix(fields, time_us, DAY_US, ep.sent_s, ep.src_ns)
