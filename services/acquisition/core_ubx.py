"""u-blox UBX core: decoded frames in, one receiver ``Fix`` per navigation epoch out.

Pure code.  ``core_split`` cuts the byte stream into frames (``frame_at``
below: sync, header, checksum); pyubx2 decodes them (``decode``).

Epochs.  The navigation messages of one epoch carry the same ``iTOW`` (GPS
time of week, ms).  NAV-PVT is the fix: fix type, position, height, NED
velocity, UTC and the receiver's accuracy estimates.  NAV-DOP (before it in
u-blox's output order) adds HDOP and VDOP.  On a link that also carries
NMEA (``gps_protocol = "auto"``), the HDOP of a GGA of the same UTC time
stands in for a missing NAV-DOP.  NAV-SAT adds nothing a ``gps`` field
holds (NAV-PVT's ``numSV`` is the count of satellites used) and is ignored,
as are all other messages.

Which messages make an epoch is learned from the stream: an epoch is handed
on as soon as it holds its NAV-PVT and every kind (NAV-DOP, GGA) that the
epoch before it held; at its NAV-EOE (u-blox's end-of-epoch marker) if
that comes first; else when a message of a later epoch arrives.  So a
receiver that sends NAV-PVT alone costs nothing, and one whose NAV-DOP or
GGA stops costs one epoch of latency, once.

Fields (NAV-PVT; lengths in mm, speeds in mm/s, angles in degrees on the
wire).  ``fix`` follows GGA's quality codes, as u-blox's own NMEA output
maps them:

=====================================================  =====
NAV-PVT                                                ``fix``
=====================================================  =====
``gnssFixOK`` clear, fixType 0 (none), 1 (dead           0
reckoning only), 5 (time only), or ``invalidLlh`` set
fixType 2 (2D), 3 (3D), 4 (GNSS + dead reckoning)        1
... with ``diffSoln`` (corrections applied)              2
... with ``carrSoln`` 1 (RTK float)                      5
... with ``carrSoln`` 2 (RTK fixed)                      4
=====================================================  =====

``alt`` is ``hMSL``, ``geoid_sep`` is ``height - hMSL``, ``sats`` is
``numSV``, ``speed`` is ``gSpeed``, ``course`` is ``headMot`` in ``[0, 2pi)``
(nil when ``headAcc`` is 180 deg, u-blox's "unknown"), ``vel_ned`` is
``velN, velE, velD``, ``h_acc_m``, ``v_acc_m``, ``speed_acc_m_s``,
``course_acc_rad`` are ``hAcc``, ``vAcc``, ``sAcc``, ``headAcc``; ``pdop``
is NAV-DOP's, else NAV-PVT's ``pDOP``; ``utc`` is NAV-PVT's date and time
(rounded to the ms) when ``validDate`` and ``validTime`` are set.  Without a
fix every position, velocity, DOP and accuracy field is nil.  The fix's
time is ``iTOW`` (``time_us``, wrapping weekly), which has no leap seconds.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field

import numpy as np
from pyubx2 import UBX_CLASSES, UBXReader
from pyubx2.exceptions import UBXMessageError, UBXParseError, UBXTypeError

from services.acquisition.core_fix import EXTENSION_FIELDS, WEEK_US, Fix

SYNC = b"\xb5\x62"
HEADER_LEN = 6  # sync, class, id, uint16 length
MAX_PAYLOAD = 8192  # RXM-RAWX with its most measurements is about 8 kB
_CLASSES = frozenset(c[0] for c in UBX_CLASSES)
# (class, id) of what makes a fix: NAV-DOP, NAV-PVT, NAV-EOE; nothing else is decoded
FIX_MESSAGES = frozenset({(0x01, 0x04), (0x01, 0x07), (0x01, 0x61)})

# frame_at() verdicts besides a frame length
INCOMPLETE = 0
BAD_HEADER = "bad header"
BAD_LENGTH = "bad length"
BAD_CHECKSUM = "bad checksum"
UNDECODABLE = "undecodable frame"
TRUNCATED = "truncated frame"  # at the end of a recording

_UNKNOWN_HEAD_ACC_DEG = 180.0


def frame_at(buf, i: int) -> int | str:
    """The UBX frame starting at ``buf[i]`` (which holds the sync): its total
    length, ``INCOMPLETE`` while more bytes are needed, or why it is none."""
    if len(buf) - i < HEADER_LEN:
        return INCOMPLETE
    if buf[i + 2] not in _CLASSES:
        return BAD_HEADER
    n = buf[i + 4] | buf[i + 5] << 8
    if n > MAX_PAYLOAD:
        return BAD_LENGTH
    total = HEADER_LEN + n + 2
    if len(buf) - i < total:
        return INCOMPLETE
    if checksum(buf[i + 2:i + total - 2]) != bytes(buf[i + total - 2:i + total]):
        return BAD_CHECKSUM
    return total


def checksum(body) -> bytes:
    """UBX's 8-bit Fletcher checksum (CK_A, CK_B) over class, id, length and
    payload: CK_A sums the bytes, CK_B the running CK_A, i.e. each byte
    weighted by how many remain from it on (vectorised: a 2 kB RXM-RAWX
    costs microseconds instead of pyubx2's per-byte loop's milliseconds)."""
    b = np.frombuffer(bytes(body), dtype=np.uint8).astype(np.int64)
    weights = np.arange(len(b), 0, -1)
    return bytes((int(b.sum()) & 0xFF, int(b @ weights) & 0xFF))


def makes_fix(frame: bytes) -> bool:
    """Whether a frame is one of ``FIX_MESSAGES`` (the others are not decoded)."""
    return (frame[2], frame[3]) in FIX_MESSAGES


def decode(frame: bytes):
    """pyubx2's message of a checked frame (it checks the checksum again), or
    None when it does not decode."""
    try:
        return UBXReader.parse(frame)
    except (UBXParseError, UBXMessageError, UBXTypeError, ValueError, KeyError, IndexError):
        return None


@dataclass
class _Epoch:
    itow_ms: int
    sent_s: float
    src_ns: int
    pvt: object | None = None
    dop: object | None = None
    gga_hdop: float | None = None
    kinds: set = field(default_factory=set)  # "dop", "gga": what this epoch held
    handed_on: bool = False


@dataclass
class UbxCounts:
    """Totals of ``UbxMerger``."""

    used: int = 0  # NAV-PVT, NAV-DOP, NAV-EOE
    ignored: int = 0  # other messages


def _utc_tod_ms(pvt) -> int:
    """NAV-PVT's UTC time of day to the nearest 10 ms (NMEA's resolution)."""
    ms = ((pvt.hour * 60 + pvt.min) * 60 + pvt.second) * 1000 + round(pvt.nano * 1e-6)
    return round(ms / 10) * 10 % 86_400_000


class UbxMerger:
    """Merges NAV-PVT, NAV-DOP (and a GGA's HDOP) of each epoch into one ``Fix``."""

    def __init__(self):
        self.counts = UbxCounts()
        self._epoch: _Epoch | None = None
        self._expected: set = set()  # what the epoch before held
        self._last_gga: tuple[int, float | None] | None = None  # (tod ms, hdop)

    def feed(self, msg, sent_s: float, arrival_ns: int) -> list[Fix]:
        """Take one decoded message.

        sent_s: host monotonic estimate, s, of when its first byte arrived.
        arrival_ns: host ``monotonic_ns()`` of the read that completed it.
        """
        kind = msg.identity
        if kind not in ("NAV-PVT", "NAV-DOP", "NAV-EOE"):
            self.counts.ignored += 1
            return []
        self.counts.used += 1
        out = []
        ep = self._epoch
        if ep is None or msg.iTOW != ep.itow_ms:
            out = self._close()
            ep = self._epoch = _Epoch(msg.iTOW, sent_s, arrival_ns)
        if kind == "NAV-EOE":
            return out + self._hand_on(ep)
        if kind == "NAV-DOP":
            ep.dop = ep.dop or msg
            ep.kinds.add("dop")
        elif ep.pvt is None:
            ep.pvt = msg
            if self._last_gga is not None and self._last_gga[0] == _utc_tod_ms(msg):
                self._take_gga(ep, self._last_gga[1])
        return out + self._hand_on_if_complete(ep)

    def nmea_gga(self, gga: dict) -> list[Fix]:
        """A valid GGA on the same link (its fields from ``core_gps``)."""
        if gga["tod_ms"] is None:
            return []
        self._last_gga = (round(gga["tod_ms"] / 10) * 10 % 86_400_000, gga["hdop"])
        ep = self._epoch
        if ep is None or ep.pvt is None or _utc_tod_ms(ep.pvt) != self._last_gga[0]:
            return []
        self._take_gga(ep, gga["hdop"])
        return self._hand_on_if_complete(ep)

    def flush(self) -> list[Fix]:
        """Hand on the epoch in progress if it was not (end of a recording)."""
        return self._close()

    @staticmethod
    def _take_gga(ep: _Epoch, hdop: float | None):
        ep.kinds.add("gga")
        if ep.gga_hdop is None:
            ep.gga_hdop = hdop

    def _complete(self, ep: _Epoch) -> bool:
        if ep.pvt is None:
            return False
        has_dop = ep.dop is not None
        return ((has_dop or "dop" not in self._expected)
                and (has_dop or "gga" in ep.kinds or "gga" not in self._expected))

    def _hand_on_if_complete(self, ep: _Epoch) -> list[Fix]:
        return self._hand_on(ep) if self._complete(ep) else []

    def _hand_on(self, ep: _Epoch) -> list[Fix]:
        if ep.handed_on or ep.pvt is None:
            return []
        ep.handed_on = True
        return [_fix(ep)]

    def _close(self) -> list[Fix]:
        ep = self._epoch
        self._epoch = None
        if ep is None:
            return []
        self._expected = set(ep.kinds)
        return self._hand_on(ep)


def fix_quality(pvt) -> int:
    """GGA's fix quality code of a NAV-PVT (module docstring table)."""
    if (not pvt.gnssFixOk or pvt.fixType not in (2, 3, 4)
            or getattr(pvt, "invalidLlh", 0)):
        return 0
    if pvt.carrSoln == 2:
        return 4
    if pvt.carrSoln == 1:
        return 5
    return 2 if pvt.diffSoln else 1


def _utc_iso(pvt) -> str | None:
    if not (pvt.validDate and pvt.validTime):
        return None
    try:
        stamp = dt.datetime(pvt.year, pvt.month, pvt.day, pvt.hour, pvt.min, pvt.second)
    except ValueError:  # a leap second (second 60) or a date the receiver got wrong
        return None
    stamp += dt.timedelta(milliseconds=round(pvt.nano * 1e-6))
    return stamp.isoformat(timespec="milliseconds") + "Z"


def _fix(ep: _Epoch) -> Fix:
    pvt, dop = ep.pvt, ep.dop
    quality = fix_quality(pvt)
    fields = {"utc": _utc_iso(pvt), "fix": quality, "sats": pvt.numSV, "lat": None,
              "lon": None, "alt": None, "geoid_sep": None, "hdop": None, "speed": None,
              "course": None, "protocol": "ubx", **dict.fromkeys(EXTENSION_FIELDS)}
    if quality > 0:
        head_acc_deg = float(pvt.headAcc)
        fields.update(
            lat=float(pvt.lat), lon=float(pvt.lon), alt=pvt.hMSL * 1e-3,
            geoid_sep=(pvt.height - pvt.hMSL) * 1e-3, speed=pvt.gSpeed * 1e-3,
            course=(None if head_acc_deg >= _UNKNOWN_HEAD_ACC_DEG
                    else math.radians(float(pvt.headMot) % 360.0)),
            vel_ned=[pvt.velN * 1e-3, pvt.velE * 1e-3, pvt.velD * 1e-3],
            h_acc_m=pvt.hAcc * 1e-3, v_acc_m=pvt.vAcc * 1e-3, speed_acc_m_s=pvt.sAcc * 1e-3,
            course_acc_rad=math.radians(head_acc_deg),
            hdop=float(dop.hDOP) if dop is not None else ep.gga_hdop,
            vdop=float(dop.vDOP) if dop is not None else None,
            pdop=float(dop.pDOP) if dop is not None else float(pvt.pDOP))
    return Fix(fields, ep.itow_ms * 1000, WEEK_US, ep.sent_s, ep.src_ns)
