"""GPS link core: NMEA 0183 sentences in, one ``gps`` message per epoch out.

Pure code: bytes and their arrival times in, messages out; no I/O, no clock.

Splitting.  A sentence runs from ``$`` to the next CR, LF or ``$`` (NMEA
reserves ``$`` as the start delimiter, so a sentence whose line ending was
lost still ends where the next begins).  A piece with non-printable bytes or
longer than ``MAX_SENTENCE_LEN`` is counted as garbled and dropped; bytes
outside any piece are line noise and are skipped.

Parsing.  pynmea2 checks the checksum (which we require) and the talker and
type; we convert the fields ourselves, strictly, so that a malformed field
is counted (``BAD_FIELDS``) and drops its sentence instead of turning into a
silent None.  Any talker is accepted (GP, GN, GL, GA, GB, BD, ...).
Sentence types other than GGA, RMC, VTG, GSA, ZDA are checked and ignored.

Epochs.  Sentences with the same UTC time of day belong to one epoch; GGA
and RMC carry the time, VTG and GSA (no time) join the epoch in progress,
ZDA only supplies the date.  An epoch is published

* as soon as it holds a GGA and a velocity (RMC or VTG): everything the
  message needs is then in, whatever the receiver sends after it; or
* when a sentence of another epoch arrives, if it holds a GGA or an RMC but
  never became complete (a receiver that sends no velocity sentence costs
  one epoch of latency).

A GGA or RMC without a time (some receivers before their first fix) starts a
new epoch when the one in progress already has that sentence type.

Message.  ``t`` (and ``src_ns``) is the host arrival time of the epoch's
first sentence: at 4800 baud and 70-odd characters per sentence that is tens
of ms after the fix, which consumers must allow for.  ``utc`` is ISO 8601
with the date of the epoch's RMC, else the last RMC or ZDA date (advanced at
midnight), else None.  ``fix`` is the GGA quality (0 none, 1 GPS, 2 DGPS,
...), or 1/0 from the RMC status when there is no GGA; a GGA quality
above 0 with zero satellites in use (Hemisphere and Haicom receivers hold
their last position that way) is taken as no fix, as gpsd does.  Without a fix, lat,
lon, alt, geoid_sep, hdop, speed and course are None.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from dataclasses import dataclass, field

import pynmea2

from shared import messages

MAX_SENTENCE_LEN = 120  # NMEA allows 82 characters; some receivers exceed it
KNOT_M_S = 1852.0 / 3600.0
_PIECE = re.compile(rb"\$[^\r\n$]*(?=[\r\n$])")
_PRINTABLE = re.compile(r"[\x20-\x7e]*\Z")
_MIN_STEP_S = 1e-6

GARBLED = "garbled sentence"
BAD_CHECKSUM = "bad checksum"
BAD_SENTENCE = "bad sentence"
BAD_FIELDS = "bad fields"


class FieldError(ValueError):
    """An NMEA field that does not hold what its sentence defines."""


class NmeaSplitter:
    """Cuts a byte stream into candidate sentences (module docstring).

    Totals: ``garbled`` pieces dropped.
    """

    def __init__(self):
        self._buf = bytearray()
        self.garbled = 0

    def reset_stream(self):
        """Forget a partial sentence (the link was reopened)."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[str]:
        buf = self._buf
        buf += data
        out = []
        end = 0
        for m in _PIECE.finditer(buf):
            end = m.end()
            text = m.group().decode("latin-1")
            if len(text) > MAX_SENTENCE_LEN or not _PRINTABLE.match(text):
                self.garbled += 1
            else:
                out.append(text)
        start = buf.find(b"$", end)
        if start < 0:
            buf.clear()
        else:
            del buf[:start]
            if len(buf) > MAX_SENTENCE_LEN:
                self.garbled += 1
                buf.clear()
        return out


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
    t: float
    src_ns: int
    gga: dict | None = None
    rmc: dict | None = None
    vtg: dict | None = None
    gsa_hdop: float | None = None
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


class GpsMerger:
    """Merges the sentences of each epoch into one ``gps`` message (module docstring)."""

    def __init__(self):
        self.counts = GpsCounts()
        self._epoch: _Epoch | None = None
        self._date: dt.date | None = None  # last known date ...
        self._date_tod_ms = 0  # ... and the time of day it was seen at
        self._last_t = -math.inf

    def feed(self, sentence: str, arrival_s: float, arrival_ns: int
             ) -> tuple[list[dict], str | None]:
        """Take one sentence; return (gps messages now due, drop reason or None).

        arrival_s, arrival_ns: host monotonic time the sentence was received.
        """
        try:
            s = pynmea2.parse(sentence, check=True)
        except pynmea2.ChecksumError:
            return self._drop(BAD_CHECKSUM)
        except pynmea2.SentenceTypeError:
            self.counts.ignored += 1
            return [], None
        except pynmea2.ParseError:
            return self._drop(BAD_SENTENCE)
        kind = getattr(s, "sentence_type", "")
        try:
            if kind == "GGA":
                return self._timed(self._gga(s), "gga", arrival_s, arrival_ns), None
            if kind == "RMC":
                return self._timed(self._rmc(s), "rmc", arrival_s, arrival_ns), None
            if kind == "VTG":
                return self._untimed("vtg", self._vtg(s)), None
            if kind == "GSA":
                return self._untimed("gsa_hdop", _opt_float(_fields(s, 17)[15])), None
            if kind == "ZDA":
                self._zda(s)
                self.counts.used += 1
                return [], None
        except FieldError:
            return self._drop(BAD_FIELDS)
        self.counts.ignored += 1
        return [], None

    def flush(self) -> list[dict]:
        """Publish the epoch in progress if it was not (end of a recording)."""
        return self._close()

    def _drop(self, reason: str):
        self.counts.dropped[reason] += 1
        return [], reason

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

    def _zda(self, s):
        f = _fields(s, 4)
        tod_ms = _time_of_day_ms(f[0])
        if tod_ms is not None and f[1] and f[2] and f[3]:
            self._date, self._date_tod_ms = _date(f[1], f[2], f[3]), tod_ms

    # ---- epochs -------------------------------------------------------------
    def _timed(self, parsed: dict, slot: str, arrival_s: float, arrival_ns: int) -> list[dict]:
        self.counts.used += 1
        tod_ms = parsed["tod_ms"]
        out = []
        ep = self._epoch
        if ep is None or tod_ms != ep.tod_ms or (tod_ms is None and getattr(ep, slot)):
            out = self._close()
            t = max(arrival_s, self._last_t + _MIN_STEP_S)
            self._last_t = t
            ep = self._epoch = _Epoch(tod_ms, t, arrival_ns)
        if getattr(ep, slot) is None:
            setattr(ep, slot, parsed)
        if slot == "rmc" and parsed["date"] is not None and tod_ms is not None:
            self._date, self._date_tod_ms = parsed["date"], tod_ms
        return out + self._publish_if_complete()

    def _untimed(self, slot: str, value) -> list[dict]:
        self.counts.used += 1
        ep = self._epoch
        if ep is not None and not ep.published and getattr(ep, slot) is None:
            setattr(ep, slot, value)
        return self._publish_if_complete()

    def _publish_if_complete(self) -> list[dict]:
        ep = self._epoch
        if ep is None or ep.published or not ep.complete():
            return []
        ep.published = True
        return [self._message(ep)]

    def _close(self) -> list[dict]:
        ep = self._epoch
        self._epoch = None
        if ep is None or ep.published or not ep.has_position():
            return []
        ep.published = True
        return [self._message(ep)]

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

    def _message(self, ep: _Epoch) -> dict:
        gga, rmc, vtg = ep.gga, ep.rmc, ep.vtg
        fix = gga["fix"] if gga is not None else int(rmc["valid"])
        if gga is not None and gga["sats"] == 0:
            fix = 0  # a "fix" from no satellites is a held position (gpsd agrees)
        fields = {"utc": self._utc(ep), "fix": fix,
                  "sats": gga["sats"] if gga is not None else None,
                  "lat": None, "lon": None, "alt": None, "geoid_sep": None, "hdop": None,
                  "speed": None, "course": None}
        if fix > 0:
            pos = gga if gga is not None else rmc
            vel = rmc if rmc is not None and rmc["valid"] else vtg
            fields.update(lat=pos["lat"], lon=pos["lon"])
            if gga is not None:
                fields.update(alt=gga["alt"], geoid_sep=gga["geoid_sep"], hdop=gga["hdop"])
            if fields["hdop"] is None:
                fields["hdop"] = ep.gsa_hdop
            if vel is not None:
                fields.update(speed=vel["speed"], course=vel["course"])
        return messages.make("gps", t=ep.t, src_ns=ep.src_ns, **fields)
