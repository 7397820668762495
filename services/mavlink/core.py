"""MAVLink core: a flight controller's decoded messages in, ``imu`` and ``gps`` out.

Pure code: packets (pymavlink's decoded fields and header) and their host
arrival times in, messages out; no I/O, no clock, no pymavlink.

IMU (interface ``imu``: FRD body frame, SI units).  ArduPilot and PX4 both
report their IMU in the vehicle's FRD body frame, board orientation
applied, as specific force (level at rest ``z`` reads -1 g), so only units
change:

============  ==================  ===================  ======================
message       acc                 gyr                  mag
============  ==================  ===================  ======================
HIGHRES_IMU   m/s^2               rad/s                gauss (x 100 -> uT)
SCALED_IMU    mG (x g0 / 1000)    mrad/s (/ 1000)      mgauss (/ 10 -> uT)
RAW_IMU       ``raw_*`` scales (ArduPilot: as SCALED_IMU)
============  ==================  ===================  ======================

HIGHRES_IMU's ``fields_updated`` says what is new: a sample whose
accelerometer and gyroscope are both stale is a repeat and is skipped, a
stale magnetometer is nil.  SCALED_IMU and RAW_IMU say nothing: their
magnetometer is nil when it equals the one before.  ``imu_message = "auto"``
takes the best the controller sends (HIGHRES_IMU over SCALED_IMU over
RAW_IMU) and ignores the others.  ``seq`` counts the samples published.

Time.  ``t`` is the sample's own time (HIGHRES_IMU and RAW_IMU
``time_usec``, SCALED_IMU ``time_boot_ms``: the controller's boot clock)
mapped onto the host timeline with ``shared.clock.ClockMapper``, as
acquisition maps its board's counter; ``src_ns`` is the packet's arrival.
A GPS message's ``time_usec`` is on the same boot clock (ArduPilot: the
fix's, PX4: its driver's) and is mapped with the IMU's fit; one in UNIX
time (MAVLink allows both) gets a fit of its own.  A GPS message repeating
the time of the one before (ArduPilot streams GPS_RAW_INT at its own rate)
is skipped.

GPS (interface ``gps`` and the project's extension fields):
``fix_type`` 0, 1 -> 0; 2, 3 (2D, 3D), 7 (static) -> 1; 4 (DGPS), 8 (PPP)
-> 2; 5 (RTK float) -> 5; 6 (RTK fixed) -> 4 (GGA's codes).  ``lat``,
``lon`` from degE7, ``alt`` (MSL) from mm, ``geoid_sep`` = ``alt_ellipsoid
- alt``, ``hdop``/``vdop`` from ``eph``/``epv`` (x 100), ``speed`` from
``vel`` (cm/s), ``course`` from ``cog`` (cdeg), ``sats`` from
``satellites_visible``, ``h_acc_m``, ``v_acc_m``, ``speed_acc_m_s``,
``course_acc_rad`` from ``h_acc``, ``v_acc`` (mm), ``vel_acc`` (mm/s),
``hdg_acc`` (degE5); UINT16_MAX / 255 ("unknown") and an absent extension
field (0 on the wire) are nil.  ``vel_ned`` is nil (not in these messages),
``protocol`` "mavlink".  ``utc`` comes from SYSTEM_TIME, when the
controller sends it, else nil.

Every message is checked against ``shared.limits`` before it is published.
Counted: packets that failed their CRC and runs of line noise (errors),
packets lost to gaps of the controller's sequence numbers (dropped),
repeats and other systems' or unused messages (``counts``).
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field

from services.mavlink.settings import IMU_MESSAGES, MavlinkSettings
from shared import G0_M_S2, messages
from shared.clock import ClockMapper, GpsClockSettings
from shared.limits import Limits, check

UINT16_MAX = 0xFFFF
GAUSS_UT = 100.0
UNIX_TIME_US = 10**15  # a stamp beyond ~31.7 years is UNIX time, not time since boot
_WRAP_U64 = 1 << 64
_WRAP_BOOT_MS_US = (1 << 32) * 1000
_RANK = {name: len(IMU_MESSAGES) - i for i, name in enumerate(IMU_MESSAGES)}
_FIX = {0: 0, 1: 0, 2: 1, 3: 1, 4: 2, 5: 5, 6: 4, 7: 1, 8: 2}
_MIN_STEP_S = 1e-6
HIGHRES_ACC, HIGHRES_GYR, HIGHRES_MAG = 0x007, 0x038, 0x1C0  # fields_updated bits

BAD_CRC = "bad CRC"
NOISE = "line noise"


@dataclass(frozen=True)
class Packet:
    """One MAVLink packet as pymavlink decoded it.

    kind: the message name (``get_type()``), "BAD_DATA" for what did not decode.
    fields: its fields (``to_dict()``; for BAD_DATA the ``reason``).
    sysid, compid, seq: its header.
    arrival_ns: host ``monotonic_ns()`` when it was read.
    """

    kind: str
    fields: dict
    sysid: int
    compid: int
    seq: int
    arrival_ns: int


@dataclass
class MavlinkCounts:
    imu: int = 0
    gps: int = 0
    repeats: int = 0  # stale IMU samples and GPS messages of a time already published
    ignored: int = 0  # other systems', other IMUs', unused messages
    rejected: dict[str, int] = field(default_factory=dict)  # beyond shared.limits


@dataclass(frozen=True)
class Result:
    """What one packet gave: (kind, message) to publish, errors, packets lost."""

    messages: list[tuple[str, dict]]
    errors: list[str]
    lost: int = 0


class MavlinkCore:
    """A flight controller's stream onto ``imu`` and ``gps`` (module docstring)."""

    def __init__(self, settings: MavlinkSettings, limits: Limits | None = None):
        self.settings = settings
        self.limits = limits if limits is not None else Limits()
        self.counts = MavlinkCounts()
        self.system_id = settings.system_id or None
        self.imu_message = None if settings.imu_message == "auto" else settings.imu_message
        self._imu_clocks: dict[str, ClockMapper] = {}
        self._gps_clock = ClockMapper(GpsClockSettings(), _WRAP_U64)  # UNIX-time GPS stamps
        self._seq: dict[tuple[int, int], int] = {}
        self._imu_seq = 0
        self._imu_t = -math.inf
        self._gps_t = -math.inf
        self._gps_time_us: int | None = None
        self._last_mag: dict[str, tuple] = {}
        self._unix_minus_boot_us: int | None = None
        self._in_noise = False

    def feed(self, p: Packet) -> Result:
        if p.kind == "BAD_DATA":
            return self._bad(p)
        self._in_noise = False
        lost = self._gap(p)
        errors: list[str] = []
        if p.kind in _RANK:
            return Result(self._imu(p, errors), errors, lost)
        if self.system_id is None or p.sysid != self.system_id:
            self.counts.ignored += 1
            return Result([], [], lost)
        if p.kind == self.settings.gps_message:
            return Result(self._gps(p, errors), errors, lost)
        if p.kind == "SYSTEM_TIME" and p.fields["time_unix_usec"]:
            self._unix_minus_boot_us = (p.fields["time_unix_usec"]
                                        - p.fields["time_boot_ms"] * 1000)
        self.counts.ignored += 1
        return Result([], [], lost)

    # ---- packets ------------------------------------------------------------
    def _bad(self, p: Packet) -> Result:
        reason = str(p.fields.get("reason", ""))
        if "CRC" in reason or "crc" in reason:
            return Result([], [f"{BAD_CRC}: {reason}"])
        if self._in_noise:  # the bytes of one run of noise come one by one
            return Result([], [])
        self._in_noise = True
        return Result([], [f"{NOISE}: {reason}" if reason else NOISE])

    def _gap(self, p: Packet) -> int:
        """Packets lost from this system and component since its last one."""
        key = (p.sysid, p.compid)
        last = self._seq.get(key)
        self._seq[key] = p.seq
        if last is None or self.system_id is None or p.sysid != self.system_id:
            return 0
        return (p.seq - last - 1) % 256 if p.seq != last else 0  # equal: a duplicate

    def _imu(self, p: Packet, errors: list[str]) -> list[tuple[str, dict]]:
        s, f = self.settings, p.fields
        if self.system_id is None:
            self.system_id = p.sysid
        if (p.sysid != self.system_id or f.get("id", 0) != s.imu_id
                or (self.imu_message is not None and _RANK[p.kind] < _RANK[self.imu_message])
                or (s.imu_message != "auto" and p.kind != s.imu_message)):
            self.counts.ignored += 1
            return []
        self.imu_message = p.kind
        if p.kind == "HIGHRES_IMU":
            updated = f["fields_updated"]
            if updated and not updated & (HIGHRES_ACC | HIGHRES_GYR):
                self.counts.repeats += 1
                return []
            acc = [f["xacc"], f["yacc"], f["zacc"]]
            gyr = [f["xgyro"], f["ygyro"], f["zgyro"]]
            mag = None if updated and not updated & HIGHRES_MAG else \
                [GAUSS_UT * f["xmag"], GAUSS_UT * f["ymag"], GAUSS_UT * f["zmag"]]
            t_us, wrap_us = f["time_usec"], _WRAP_U64
        else:
            if p.kind == "SCALED_IMU":
                acc_k, gyr_k, mag_k = G0_M_S2 * 1e-3, 1e-3, 0.1
                t_us, wrap_us = f["time_boot_ms"] * 1000, _WRAP_BOOT_MS_US
            else:
                acc_k, gyr_k, mag_k = (s.raw_acc_m_s2_per_count, s.raw_gyr_rad_s_per_count,
                                       s.raw_mag_uT_per_count)
                t_us, wrap_us = f["time_usec"], _WRAP_U64
            acc = [acc_k * f["xacc"], acc_k * f["yacc"], acc_k * f["zacc"]]
            gyr = [gyr_k * f["xgyro"], gyr_k * f["ygyro"], gyr_k * f["zgyro"]]
            raw_mag = (f["xmag"], f["ymag"], f["zmag"])
            mag = None if self._last_mag.get(p.kind) == raw_mag else [mag_k * m for m in raw_mag]
            self._last_mag[p.kind] = raw_mag
        clock = self._imu_clocks.get(p.kind)
        if clock is None:
            clock = self._imu_clocks[p.kind] = ClockMapper(s.clock, wrap_us)
        t = max(clock.map(t_us, p.arrival_ns * 1e-9), self._imu_t + _MIN_STEP_S)
        msg = messages.make("imu", t=t, src_ns=p.arrival_ns, seq=self._imu_seq, acc=acc,
                            gyr=gyr, mag=mag)
        if not self._accept("imu", msg, errors):
            return []
        self._imu_t = t
        self._imu_seq += 1
        self.counts.imu += 1
        return [("imu", msg)]

    def _gps(self, p: Packet, errors: list[str]) -> list[tuple[str, dict]]:
        f = p.fields
        time_us = f["time_usec"]
        if time_us and self._gps_time_us is not None and time_us == self._gps_time_us:
            self.counts.repeats += 1
            return []
        t = self._gps_fix_time(time_us, p.arrival_ns * 1e-9)
        fix = _FIX.get(f["fix_type"], 0)
        fields = {"utc": self._utc(time_us), "fix": fix, "lat": None, "lon": None, "alt": None,
                  "geoid_sep": None, "sats": None if f["satellites_visible"] == 255
                  else f["satellites_visible"], "hdop": None, "speed": None, "course": None,
                  "vel_ned": None, "h_acc_m": None, "v_acc_m": None, "speed_acc_m_s": None,
                  "course_acc_rad": None, "pdop": None, "vdop": None, "protocol": "mavlink"}
        if fix > 0:
            alt_ellipsoid = f.get("alt_ellipsoid", 0)
            fields.update(
                lat=f["lat"] * 1e-7, lon=f["lon"] * 1e-7, alt=f["alt"] * 1e-3,
                geoid_sep=(alt_ellipsoid - f["alt"]) * 1e-3 if alt_ellipsoid else None,
                hdop=_known(f["eph"], 0.01), vdop=_known(f["epv"], 0.01),
                speed=_known(f["vel"], 0.01),
                course=None if f["cog"] == UINT16_MAX else math.radians(f["cog"] * 0.01 % 360.0),
                h_acc_m=_given(f.get("h_acc", 0), 1e-3), v_acc_m=_given(f.get("v_acc", 0), 1e-3),
                speed_acc_m_s=_given(f.get("vel_acc", 0), 1e-3),
                course_acc_rad=_given(f.get("hdg_acc", 0), math.radians(1e-5)))
        t = max(t, self._gps_t + _MIN_STEP_S)
        msg = messages.make("gps", t=t, src_ns=p.arrival_ns, **fields)
        if not self._accept("gps", msg, errors):
            return []
        self._gps_t = t
        self._gps_time_us = time_us
        self.counts.gps += 1
        return [("gps", msg)]

    # ---- helpers ------------------------------------------------------------
    def _gps_fix_time(self, time_us: int, arrival_s: float) -> float:
        """The GPS message's time on the host timeline (module docstring)."""
        if not time_us:
            return arrival_s
        clock = self._imu_clocks.get(self.imu_message) if self.imu_message else None
        if time_us < UNIX_TIME_US and clock is not None:
            if self.imu_message == "SCALED_IMU":  # that clock counts in ms, wrapping
                time_us %= _WRAP_BOOT_MS_US
            t = clock.peek(time_us)
            if t is not None:
                return min(t, arrival_s)
        return self._gps_clock.map(time_us, arrival_s)

    def _utc(self, time_us: int) -> str | None:
        if not time_us or self._unix_minus_boot_us is None:
            return None
        unix_us = time_us if time_us >= UNIX_TIME_US else time_us + self._unix_minus_boot_us
        stamp = dt.datetime(1970, 1, 1) + dt.timedelta(microseconds=unix_us)
        return stamp.isoformat(timespec="milliseconds") + "Z"

    def _accept(self, kind: str, msg: dict, errors: list[str]) -> bool:
        reason = check(kind, msg, self.limits)
        if reason is None:
            return True
        self.counts.rejected[reason] = self.counts.rejected.get(reason, 0) + 1
        errors.append(f"{kind} rejected: {reason}")
        return False


def _known(value: int, scale: float) -> float | None:
    """A uint16 field, nil when UINT16_MAX ("unknown")."""
    return None if value == UINT16_MAX else value * scale


def _given(value: int, scale: float) -> float | None:
    """An extension field, nil when 0 (absent on the wire: a receiver never reports 0)."""
    return value * scale if value else None

