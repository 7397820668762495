"""One GPS link: bytes in, ``gps`` messages out, each at the time of its fix.

Pure code: bytes and the host time of their arrival in, messages out.  The
pieces are cut by ``core_split``, merged into fixes by ``core_gps`` (NMEA)
and ``core_ubx`` (UBX), put on the host timeline, built into ``gps``
messages and checked against what a receiver can report
(``shared.limits``, the same check every estimator applies to its input) here:
a fix beyond it is counted and never published.

Protocols (``gps_protocol``)

* ``nmea``: NMEA 0183 only (interface section 6); a UBX sync is line noise.
* ``ubx``: UBX only; NMEA sentences on the link are skipped.
* ``auto``: both on one link, as u-blox receivers mix them.  NMEA epochs are
  published until the first NAV-PVT; from then on the UBX epochs are (a
  NAV-PVT of the epoch whose NMEA message was already published, same UTC
  time, is not published again), and the NMEA sentences only lend a GGA's
  HDOP to a UBX epoch without NAV-DOP.

Time.  ``t`` is when the fix was valid, on the host monotonic timeline.
The fix's own time on the receiver's clock (NMEA: UTC time of day; UBX:
GPS time of week) is mapped with ``shared.clock.ClockMapper``, one per
protocol, from the host time its first byte arrived.  That is the read that
completed the message, less the bytes since its first one at ``baud`` (10
bits each) when the link is a UART (``uart``; a receiver on native USB or a
network link is not paced by a baud rate), less ``latency_s``, the
receiver's own output latency from its fix to its first byte, which no
arrival time can show (datasheet, or measure it against PPS).  What the
mapper then fits as its lower envelope is the transport delay alone; a fix
arrives after its time, never before, so the mapped time is never later
than the estimate of its first byte.  A jump of the receiver's clock
(reset, cold start, a UTC leap second NMEA did not announce with 23:59:60)
restarts the fit once, counted; a day or week rollover is unwrapped and
costs nothing.  A fix without a time (some
receivers before their first fix) gets the arrival estimate.  ``t`` is
strictly increasing.

``src_ns`` is the read that completed the fix's first message.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.acquisition import core_ubx
from services.acquisition.core_fix import Fix
from services.acquisition.core_gps import GpsMerger
from services.acquisition.core_split import GpsSplitter
from services.acquisition.core_ubx import UbxMerger
from shared import messages
from shared.clock import ClockMapper, ClockSettings, GpsClockSettings
from shared.limits import Limits, check

PROTOCOLS = ("nmea", "ubx", "auto")
BITS_PER_BYTE = 10  # 8N1: start, 8 data, stop
_MIN_STEP_S = 1e-6
CLOCK_JUMP = "gps clock jumped (receiver reset or leap second): time fit restarted"


@dataclass(frozen=True)
class PortResult:
    """What one chunk of bytes gave: messages to publish, one reason per
    thing rejected (counted as errors), valid sentences and frames used."""

    messages: list[dict]
    errors: list[str]
    used: int


@dataclass
class PortCounts:
    """Totals of ``GpsPort``."""

    published: int = 0
    superseded: int = 0  # NMEA epochs not published because UBX speaks (auto)
    rejected: dict[str, int] = field(default_factory=dict)  # implausible fixes by reason
    clock_jumps: int = 0


class GpsPort:
    """The GPS link core (module docstring).

    protocol: "nmea", "ubx" or "auto".
    baud: the link's rate, 8N1.
    uart: bytes arrive no faster than ``baud`` (a UART, a USB-serial adapter).
    latency_s: the receiver's output latency, from its fix to its first byte.
    clock: the fix-time mapping (default: ``shared.clock.GpsClockSettings()``).
    limits: what a receiver can report (default: ``shared.limits.Limits()``).
    """

    def __init__(self, protocol: str = "nmea", baud: int = 4800, uart: bool = True,
                 latency_s: float = 0.0, clock: ClockSettings | None = None,
                 limits: Limits | None = None):
        if protocol not in PROTOCOLS:
            raise ValueError(f"gps protocol must be one of {PROTOCOLS}, not {protocol!r}")
        if baud <= 0 or latency_s < 0:
            raise ValueError("baud must be > 0 and latency_s >= 0")
        self.protocol = protocol
        self.latency_s = latency_s
        self.limits = limits if limits is not None else Limits()
        self.byte_s = BITS_PER_BYTE / baud if uart else 0.0
        self.splitter = GpsSplitter(ubx=protocol != "nmea")
        self.nmea = GpsMerger()
        self.ubx = UbxMerger()
        self._clock_settings = clock if clock is not None else GpsClockSettings()
        self._clocks: dict[str, ClockMapper] = {}  # by protocol: each has its own clock
        self.counts = PortCounts()
        self._ubx_speaks = False
        self._last_nmea_utc: str | None = None
        self._last_t = -math.inf

    def reset_stream(self):
        """Forget partial pieces (the link was reopened)."""
        self.splitter.reset_stream()

    def feed(self, data: bytes, arrival_ns: int, final: bool = False) -> PortResult:
        """Take bytes read at host ``monotonic_ns()`` ``arrival_ns``.

        final: no more bytes will come (end of a recording): the epochs in
            progress are handed on too.
        """
        arrival_s = arrival_ns * 1e-9
        pieces, errors = self.splitter.feed(data, final)
        out: list[dict] = []
        used = 0
        for piece in pieces:
            sent_s = arrival_s - piece.since_start * self.byte_s
            if piece.kind == "ubx":
                if not core_ubx.makes_fix(piece.data):
                    used += 1
                    self.ubx.counts.ignored += 1
                    continue
                msg = core_ubx.decode(piece.data)
                if msg is None:
                    errors.append(core_ubx.UNDECODABLE)
                    continue
                used += 1
                fixes = self.ubx.feed(msg, sent_s, arrival_ns)
            elif self.protocol == "ubx":
                continue
            else:
                result = self.nmea.feed(piece.data, sent_s, arrival_ns)
                if result.reason is not None:
                    errors.append(result.reason)
                    continue
                used += 1
                fixes = result.fixes
                if result.gga is not None and self.protocol == "auto":
                    fixes = fixes + self.ubx.nmea_gga(result.gga)
            self._publish(fixes, out, errors)
        if final:
            self._publish(self.nmea.flush() + self.ubx.flush(), out, errors)
        return PortResult(out, errors, used)

    def _publish(self, fixes: list[Fix], out: list[dict], errors: list[str]):
        for fix in fixes:
            protocol = fix.fields["protocol"]
            if protocol == "ubx":
                first = not self._ubx_speaks
                self._ubx_speaks = True
                if first and fix.fields["utc"] is not None \
                        and fix.fields["utc"] == self._last_nmea_utc:
                    continue  # its NMEA twin is out already
            elif self._ubx_speaks:
                self.counts.superseded += 1
                continue
            try:
                msg = messages.make("gps", t=0.0, src_ns=fix.src_ns, **fix.fields)
                reason = check("gps", msg, self.limits)
            except messages.MessageError as exc:
                reason = str(exc)
            if reason is not None:
                self.counts.rejected[reason] = self.counts.rejected.get(reason, 0) + 1
                errors.append(f"fix rejected: {reason}")
                continue
            msg["t"] = self._fix_time(fix, errors)
            out.append(msg)
            self.counts.published += 1
            if protocol == "nmea":
                self._last_nmea_utc = fix.fields["utc"]

    def _fix_time(self, fix: Fix, errors: list[str]) -> float:
        sent_s = fix.sent_s - self.latency_s
        if fix.time_us is None:
            t = sent_s
        else:
            protocol = fix.fields["protocol"]
            clock = self._clocks.get(protocol)
            if clock is None:
                clock = self._clocks[protocol] = ClockMapper(self._clock_settings, fix.wrap_us)
            jumps = clock.reanchors
            t = clock.map(fix.time_us, sent_s)
            if clock.reanchors > jumps:
                self.counts.clock_jumps += 1
                errors.append(CLOCK_JUMP)
        t = max(t, self._last_t + _MIN_STEP_S)
        self._last_t = t
        return t
