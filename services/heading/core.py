"""Heading core: tilt-compensated compass, auto-calibration, GPS-course fallback.

Pure: validated messages in, messages out; no I/O, no clock (time is ``t``).

Tilt compensation (thesis eqs. 2.15-2.17, corrected for FRD/NED)
    Rotate the body field into the level frame with roll and pitch,
    ``m_h = Ry(pitch) Rx(roll) m_b`` (ZYX Euler: ``C_nb = Rz(yaw) m_h``),
    then ``heading = atan2(-m_hy, m_hx)``, clockwise from magnetic north::

        m_hx = mx cos(pitch) + (my sin(roll) + mz cos(roll)) sin(pitch)
        m_hy = my cos(roll) - mz sin(roll)

    The thesis's 2.16 (``Mxc = Mx cos(pitch) + Mz sin(pitch)``) drops the
    roll terms of ``m_hx`` and its 2.17 carries an ``Mx`` term that belongs
    to neither axis; both agree with the above only at zero roll or pitch.
    The thesis's ``atan(My/Mx)`` (2.15) also needs the minus sign in FRD:
    a field to the right of the nose (+y) means the nose points west of
    north.

Filter (two states, ``x = [heading, vertical gyro bias]``)
    Predicted with the yaw rate of the Euler kinematics (thesis eq. 2.14),
    ``yaw_rate = (q sin(roll) + r cos(roll)) / cos(pitch)``, from the gyro
    minus the attitude service's bias estimate, minus the residual bias
    state.  Corrected by the compass heading or, when the compass is absent,
    disturbed or uncalibrated and the vehicle moves, by the GPS course over
    ground (less declination).  Each correction attempt yields a diag
    record: innovation ``predicted - measured`` wrapped to (-pi, pi], its
    variance, ``test_ratio = innov^2 / (gate^2 S)``, fused, reason.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime

import numpy as np

from services.heading.calib import (
    Calibration,
    CalibrationError,
    Planar,
    Quality,
    dip_of,
    fit_ellipsoid,
    fit_planar,
    heading_coverage,
    identity_calibration,
    planar_calibration,
)
from services.heading.settings import HeadingSettings
from shared import geomag, messages
from shared.aiding import RejectionTimer, diag_record
from shared.core import Core, Result
from shared.frames import level_from_specific_force, wrap_2pi, wrap_pi
from shared.schedule import Inputs

PLANAR_FIELDS = ("planar_a_uT", "planar_b_uT", "planar_h_uT", "planar_k_uT", "planar_angle")
QUALITY_FIELDS = ("coverage", "heading_coverage", "residual_rms_uT", "cond", "n_samples")


class SampleDropped(ValueError):
    """An input sample rejected (out of order, stale); the shell counts it."""


# ---- tilt -------------------------------------------------------------------

def down_b(roll_rad: float, pitch_rad: float) -> tuple[float, float, float]:
    """Unit down direction (3,) in the body frame: third row of C_nb."""
    cp = math.cos(pitch_rad)
    return (-math.sin(pitch_rad), math.sin(roll_rad) * cp, math.cos(roll_rad) * cp)


def level_field_of(m_b_uT, roll_rad: float, pitch_rad: float) -> tuple[float, float, float]:
    """The field (3,) in the level frame ``Ry(pitch) Rx(roll)`` (yaw-free ZYX: x
    north-ish, y east-ish, z down), for one sample; ``calib.level_field`` is the
    array form."""
    mx, my, mz = m_b_uT
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    v = my * sr + mz * cr
    return mx * cp + v * sp, my * cr - mz * sr, -mx * sp + v * cp


def tilt_compensated_heading(mag_b_uT, roll_rad: float, pitch_rad: float) -> float:
    """Magnetic heading in [0, 2 pi) of body field mag_b_uT (3,) (module docstring)."""
    m_hx, m_hy, _ = level_field_of(mag_b_uT, roll_rad, pitch_rad)
    return wrap_2pi(math.atan2(-m_hy, m_hx))


def yaw_rate_rad_s(gyr_b_rad_s, roll_rad: float, pitch_rad: float) -> float:
    """Euler yaw rate (thesis eq. 2.14); cos(pitch) floored at 0.05 near +-90 deg."""
    _, q, r = gyr_b_rad_s
    return (q * math.sin(roll_rad) + r * math.cos(roll_rad)) / max(math.cos(pitch_rad), 0.05)


# ---- calibration <-> message ------------------------------------------------

def calib_message(cal: Calibration | None, t: float, src_ns: int, note: str | None = None,
                  sensor_id: str | None = None) -> dict:
    """The ``calib_mag`` message of ``cal`` (method "none" when None); ``note``
    says what happened to it (a calibration set aside), ``sensor_id`` which
    magnetometer it is for."""
    extra = {"note": note, "sensor_id": sensor_id}
    if cal is None:
        fields = dict(method="none", source="none", hard_iron_uT=[0.0] * 3,
                      soft_iron=np.eye(3).ravel().tolist(), field_uT=None, inclination=None)
        fields |= {k: None for k in PLANAR_FIELDS + QUALITY_FIELDS}
        return messages.make("calib_mag", t=t, src_ns=src_ns, **fields, **extra)
    p = cal.planar
    planar = (dict.fromkeys(PLANAR_FIELDS) if p is None else dict(
        planar_a_uT=p.a_uT, planar_b_uT=p.b_uT, planar_h_uT=p.h_uT, planar_k_uT=p.k_uT,
        planar_angle=p.angle_rad))
    q = cal.quality
    return messages.make(
        "calib_mag", t=t, src_ns=src_ns, method=cal.method, source=cal.source,
        hard_iron_uT=cal.hard_iron_b_uT.tolist(), soft_iron=cal.soft_iron.ravel().tolist(),
        field_uT=cal.field_uT, inclination=cal.inclination_rad, **planar,
        coverage=q.coverage, heading_coverage=q.heading_coverage,
        residual_rms_uT=q.residual_rms_uT, cond=q.cond, n_samples=q.n_samples, **extra)


def calibration_from_fields(update: dict, current: Calibration | None, source: str,
                            default_field_uT: float | None) -> Calibration:
    """The calibration that ``update`` (a partial ``calib_mag`` map) sets.

    Fields it omits keep their value in ``current``.  Any non-nil ``planar_*``
    field makes it a planar calibration (the thesis's A, B, h, k; angle defaults
    to 0) whose 3D form is derived from those four.  Otherwise the hard and
    soft iron (and ``field_uT``, ``inclination``) define it; ``method`` is
    taken from the update, else "manual".  Raises CalibrationError.
    """
    if not isinstance(update, dict):
        raise CalibrationError("a calibration update must be a map")
    schema = messages.SCHEMAS["calib_mag"]
    unknown = sorted(set(update) - set(schema) - set(messages.COMMON))
    if unknown:
        raise CalibrationError(f"unknown calibration field(s) {', '.join(unknown)}")
    base = calib_message(current, 0.0, 0)
    try:
        merged = messages.validate("calib_mag", base | {k: v for k, v in update.items()
                                                        if k in schema})
    except messages.MessageError as exc:
        raise CalibrationError(str(exc)) from None
    quality = Quality(**{k: merged[k] for k in QUALITY_FIELDS if k in update})
    if any(update.get(k) is not None for k in PLANAR_FIELDS):
        missing = [k for k in PLANAR_FIELDS[:4] if merged[k] is None]
        if missing:
            raise CalibrationError(f"a planar calibration needs {', '.join(missing)}")
        planar = Planar(merged["planar_a_uT"], merged["planar_b_uT"], merged["planar_h_uT"],
                        merged["planar_k_uT"], merged["planar_angle"] or 0.0)
        return planar_calibration(planar, source, quality)
    field_uT = merged["field_uT"] if merged["field_uT"] is not None else default_field_uT
    if field_uT is None:
        raise CalibrationError("field_uT is needed (no expected_field_uT is configured)")
    method = update.get("method", "manual")
    if method == "planar":
        raise CalibrationError("method planar needs the planar_* fields")
    return Calibration(np.array(merged["hard_iron_uT"]), np.array(merged["soft_iron"]),
                       field_uT, method, source, inclination_rad=merged["inclination"],
                       quality=quality)


# ---- state ------------------------------------------------------------------

@dataclass
class FilterState:
    """x = [heading rad, vertical gyro bias rad/s] as (h, b); P (2, 2) as p00, p01, p11.

    Plain floats: this runs for every IMU sample (hundreds a second), where
    numpy's per-call cost on 2-vectors is most of the time spent.
    """

    h: float = 0.0
    b: float = 0.0
    p00: float = 1.0
    p01: float = 0.0
    p11: float = 1.0
    initialised: bool = False


@dataclass
class HeadingState:
    filt: FilterState = field(default_factory=FilterState)
    t_imu: float | None = None
    attitude: dict | None = None
    gps_t: float | None = None
    last_mag_fused_t: float = -math.inf
    last_gps_fused_t: float = -math.inf
    mag_timer: RejectionTimer = field(default_factory=lambda: RejectionTimer(math.inf))
    gps_timer: RejectionTimer = field(default_factory=lambda: RejectionTimer(math.inf))
    reset_pending: str | None = None
    field_uT: float = 0.0
    disturbed_count: int = 0
    last_kept_t: float = -math.inf
    last_kept_dir: tuple | None = None
    last_fit_t: float = -math.inf
    samples: deque = field(default_factory=deque)  # (mag_raw (3,), down (3,), turned rad)
    reference: object = None  # shared.geomag.EarthField at the GPS position, or None
    reference_at: tuple | None = None  # (lat deg, lon deg, year) it was computed for
    pending: Calibration | None = None  # loaded, not yet verified against the live field
    verify: list = field(default_factory=list)  # (t, |m_cal| uT, dip rad or None) while pending
    set_aside_reason: str | None = None
    disturbed_since_t: float | None = None
    disturbed_turn_rad: float = 0.0  # turned_rad when the disturbance began
    gyro_bias_prev: tuple | None = None  # the attitude's gyro bias at the last sample
    turned_rad: float = 0.0  # heading turned by the gyro since the start (unwrapped)
    turned_hist: deque = field(default_factory=deque)  # (t, turned_rad) of recent steps


# ---- the core ---------------------------------------------------------------

class HeadingCore(Core):
    """Heading from magnetometer, attitude and GPS messages (module docstring).

    Inputs: ``imu`` drives, each sample with its ``attitude`` (paired by
    seq); ``gps`` course aids.  Outputs: ``heading``, ``diag``, and
    ``calib_mag`` when an automatic fit was accepted (the shell then
    persists it).
    """

    inputs = Inputs(drive="imu", paired="attitude", aiding=("gps",))
    outputs = ("heading", "diag", "calib_mag")

    def __init__(self, settings: HeadingSettings, calibration: Calibration | None = None):
        self.settings = settings
        self.calibration = calibration
        self.state = HeadingState(samples=deque(maxlen=settings.calib_max_samples),
                                  mag_timer=RejectionTimer(settings.mag_reset_s),
                                  gps_timer=RejectionTimer(settings.gps_reset_s))

    # ---- calibration ------------------------------------------------------
    def set_calibration(self, cal: Calibration | None, keep_samples: bool = False):
        """Put ``cal`` in force now; the heading snaps to the compass next.

        The samples collected for automatic fits are dropped (a new
        calibration says the sensor or its surroundings changed) unless
        ``keep_samples``: a refinement of a fit from the same samples and more.
        """
        self.calibration = cal
        if not keep_samples:
            self.state.samples.clear()
        self.state.reset_pending = "calibration changed"

    def update_calibration(self, update: dict, source: str = "manual") -> Calibration:
        """Apply a (partial) ``calib_mag`` map; raises CalibrationError.

        A calibration loaded from its file (``source`` "file") is not put in
        force at once: it waits until the live field has been checked
        against it (``_verify``).
        """
        cal = calibration_from_fields(update, self.calibration, source,
                                      self.expected_field_uT())
        if source == "file":
            self.state.pending = cal
            self.state.verify.clear()
        else:
            self.state.pending = None
            self.set_calibration(cal)
        return cal

    def expected_field_uT(self) -> float | None:
        """The earth field's strength to expect here: the setting's, the world
        magnetic model's at the GPS position, or None (unknown)."""
        if self.settings.expected_field_uT is not None:
            return self.settings.expected_field_uT
        ref = self.state.reference
        return None if ref is None else ref.total_uT

    def declination_rad(self) -> float | None:
        """The setting's, else the world magnetic model's at the GPS position, else None."""
        if self.settings.declination_rad is not None:
            return self.settings.declination_rad
        ref = self.state.reference
        return None if ref is None else ref.declination_rad

    def _update_reference(self, msg: dict):
        """The world magnetic model at a fix's position and date (recomputed only when
        the vehicle has moved a tenth of a degree or the date by a tenth of a year)."""
        if msg["fix"] < 1 or None in (msg["lat"], msg["lon"], msg["alt"]) or not msg["utc"]:
            return
        try:
            year = geomag.decimal_year(datetime.fromisoformat(msg["utc"]))
        except ValueError:
            return
        at = self.state.reference_at
        if at is not None and abs(at[0] - msg["lat"]) < 0.1 and abs(at[1] - msg["lon"]) < 0.1 \
                and abs(at[2] - year) < 0.1:
            return
        try:
            self.state.reference = geomag.earth_field(msg["lat"], msg["lon"], msg["alt"], year)
        except ValueError:  # outside the model's dates
            return
        self.state.reference_at = (msg["lat"], msg["lon"], year)

    # ---- inputs -----------------------------------------------------------
    def on_attitude(self, msg: dict, res: Result):
        self.state.attitude = msg

    def on_gps(self, msg: dict, res: Result):
        self._fill(res, self._gps, msg)

    def on_imu(self, msg: dict, res: Result):
        self._fill(res, self._imu, msg)

    def on_time_reset(self, msg: dict, res: Result):
        """The IMU clock jumped: no prediction across it, and the time-stamped history goes."""
        st = self.state
        st.t_imu = st.gps_t = None
        st.attitude = None
        st.turned_hist.clear()
        st.last_mag_fused_t = st.last_gps_fused_t = st.last_kept_t = st.last_fit_t = -math.inf
        st.mag_timer.clear()
        st.gps_timer.clear()
        if st.filt.initialised:
            st.filt.p00 += self.settings.uncal_heading_std_rad ** 2

    @staticmethod
    def _fill(res: Result, step, msg: dict):
        try:
            for kind, out in step(msg):
                res.emit(kind, out)
        except SampleDropped as exc:
            res.drop(str(exc))

    def _gps(self, msg: dict) -> list:
        s, st = self.settings, self.state
        if st.gps_t is not None and msg["t"] <= st.gps_t:
            raise SampleDropped("gps t not increasing")
        st.gps_t = msg["t"]
        self._update_reference(msg)
        speed, course = msg["speed"], msg["course"]
        if (st.t_imu is None or msg["fix"] < 1 or speed is None or course is None
                or speed < s.gps_min_speed_m_s or st.t_imu - msg["t"] > s.gps_max_age_s):
            return []
        if self.calibration is not None and st.t_imu - st.last_mag_fused_t <= s.mag_timeout_s:
            return []  # the compass is in charge
        # The course is of the fix's time; the vehicle has turned since (22 deg/s
        # in the heli's turns, and a fix is 0.1-0.5 s old when it arrives).
        z = wrap_2pi(course - (self.declination_rad() or 0.0) + self._turned_since(msg["t"]))
        course_acc = msg.get("course_acc_rad")  # the receiver's own (UBX, MAVLink)
        std = math.hypot(course_acc if course_acc else s.gps_course_std_m_s / speed,
                         s.gps_course_min_std_rad)
        return [self._correct(msg, "gps_course", z, std * std)]

    def _imu(self, msg: dict) -> list:
        st = self.state
        t = msg["t"]
        if st.t_imu is not None and t <= st.t_imu:
            raise SampleDropped("imu t not increasing")
        roll, pitch, gyro_bias = self._tilt(msg)
        gx, gy, gz = msg["gyr"]
        bx, by, bz = gyro_bias
        prev = st.gyro_bias_prev
        if prev is not None and st.filt.initialised:
            # The attitude service's bias estimate moves (its yaw is aided by
            # this heading): the residual state is relative to it, so it moves
            # the other way and the total the heading integrates is kept; else
            # both filters would correct one bias error twice.
            st.filt.b -= yaw_rate_rad_s((0.0, by - prev[1], bz - prev[2]), roll, pitch)
        st.gyro_bias_prev = (bx, by, bz)
        gx, gy, gz = gx - bx, gy - by, gz - bz
        gyr_norm = math.sqrt(gx * gx + gy * gy + gz * gz)
        self._predict(t, yaw_rate_rad_s((gx, gy, gz), roll, pitch), gyr_norm, pitch)
        out = []
        if msg["mag"] is not None:
            out += self._on_mag(msg, msg["mag"], roll, pitch, gyr_norm)
        if st.filt.initialised:
            out.append(("heading", self._heading_message(msg)))
        return out

    # ---- steps ------------------------------------------------------------
    def _tilt(self, imu: dict) -> tuple[float, float, list]:
        att = self.state.attitude
        if att is not None and abs(imu["t"] - att["t"]) <= self.settings.attitude_max_age_s:
            return att["roll"], att["pitch"], att["gyro_bias"]
        roll, pitch = level_from_specific_force(imu["acc"])
        return roll, pitch, (0.0, 0.0, 0.0)

    def _turned_since(self, t: float) -> float:
        """Heading turned by the gyro from time t to the latest IMU sample (rad)."""
        hist = self.state.turned_hist
        then = next((turned for ti, turned in reversed(hist) if ti <= t),
                    hist[0][1] if hist else self.state.turned_rad)
        return self.state.turned_rad - then

    def _predict(self, t: float, rate_rad_s: float, gyr_norm_rad_s: float, pitch_rad: float):
        """Propagate with the Euler yaw rate: ``F = [[1, -dt], [0, 1]]``.

        Its error grows as 1/cos(pitch) (thesis eq. 2.14 is singular at +-90
        deg): gyro noise, and roll/pitch errors times the body rate, both
        scaled so, are the heading's process noise.  Near the singularity
        the compass takes over.
        """
        s, st, f = self.settings, self.state, self.state.filt
        dt = None if st.t_imu is None else t - st.t_imu
        st.t_imu = t
        if not f.initialised or dt is None:
            return
        if dt > s.dt_max_s:  # a gap: no prediction across it, trust the heading less
            f.p00 += s.uncal_heading_std_rad ** 2
            return
        rate = rate_rad_s - f.b
        st.turned_rad += rate * dt
        hist = st.turned_hist
        hist.append((t, st.turned_rad))
        while t - hist[0][0] > s.gps_max_age_s:
            hist.popleft()
        sec = 1.0 / max(abs(math.cos(pitch_rad)), 0.05)
        tilt_rate_err = gyr_norm_rad_s * s.tilt_std_rad * sec
        q0 = (s.gyr_arw_rad_rt_s * sec) ** 2 * dt + (tilt_rate_err * dt) ** 2
        q1 = s.gyr_bias_rw_rad_s_rt_s ** 2 * dt
        f.h = wrap_2pi(f.h + rate * dt)
        p00, p01, p11 = f.p00, f.p01, f.p11
        f.p00 = p00 - 2.0 * dt * p01 + dt * dt * p11 + q0
        f.p01 = p01 - dt * p11
        f.p11 = p11 + q1

    def _verify(self, imu: dict, mag_raw, roll: float, pitch: float) -> list:
        """Check a loaded calibration against the live field (settings); put it in
        force, or set it aside saying why."""
        s, st, cal = self.settings, self.state, self.state.pending
        hx, hy, hz = level_field_of(cal.apply_one(mag_raw), roll, pitch)
        horiz = math.hypot(hx, hy)
        st.verify.append((imu["t"], math.hypot(horiz, hz), math.atan2(hz, horiz)))
        if len(st.verify) < s.calib_verify_samples or \
                st.verify[-1][0] - st.verify[0][0] < s.calib_verify_s:
            return []
        field = np.median([v[1] for v in st.verify])
        dip = float(np.median([v[2] for v in st.verify]))
        expected = self.expected_field_uT() or cal.field_uT
        reason = None
        if cal.method != "planar" and abs(field - expected) > s.field_gate_frac * expected:
            reason = f"field {field:.1f} uT under it, expected {expected:.1f}"
        ref = st.reference
        dip_expected = ref.inclination_rad if ref is not None else cal.inclination_rad
        if reason is None and cal.method != "planar" and dip_expected is not None \
                and abs(dip - dip_expected) > s.dip_gate_rad:
            reason = (f"dip {math.degrees(dip):.1f} deg under it, expected "
                      f"{math.degrees(dip_expected):.1f}")
        if reason is not None:
            return self.set_aside(f"the saved calibration does not fit this sensor: {reason}",
                                  imu["t"], imu["src_ns"])
        st.pending = None
        self.set_calibration(cal)
        return [("calib_mag", calib_message(cal, imu["t"], imu["src_ns"],
                                            note="saved calibration verified"))]

    def _on_mag(self, imu: dict, mag_raw, roll: float, pitch: float,
                gyr_norm_rad_s: float) -> list:
        if self.state.pending is not None:
            out = self._verify(imu, mag_raw, roll, pitch)
            if self.state.pending is not None:
                return out
        else:
            out = []
        return out + self._on_mag_in_force(imu, mag_raw, roll, pitch, gyr_norm_rad_s)

    def _on_mag_in_force(self, imu: dict, mag_raw, roll: float, pitch: float,
                         gyr_norm_rad_s: float) -> list:
        s, st, cal = self.settings, self.state, self.calibration
        m = mag_raw if cal is None else cal.apply_one(mag_raw)
        hx, hy, hz = level_field_of(m, roll, pitch)
        horiz = math.hypot(hx, hy)
        st.field_uT = math.sqrt(horiz * horiz + hz * hz)
        z = wrap_2pi(math.atan2(-hy, hx))
        disturbed = None if cal is None else self._disturbance(cal, horiz, hz)
        out = []
        std = math.hypot(s.mag_heading_std_rad if cal is not None else s.uncal_heading_std_rad,
                         self._tilt_heading_std_rad(horiz, hz, gyr_norm_rad_s))
        if disturbed is None:
            self._collect(mag_raw, roll, pitch)
            if (cal is None and st.last_gps_fused_t > -math.inf
                    and st.filt.p00 < std * std):
                # An uncalibrated compass is off by tens of degrees, and by
                # the same amount sample after sample: fused at the IMU rate
                # as if its errors were independent it would drag a heading
                # from GPS course (held on the gyro since) to its own error.
                # Once GPS course has been had, it serves only while the
                # heading is known worse than it; before, it is all there is.
                out.append(("diag", self._diag(imu, "mag", self._innov(z),
                                               st.filt.p00 + std * std, False,
                                               "uncalibrated: heading known better")))
            else:
                out.append(self._correct(imu, "mag", z, std * std))
        else:
            st.disturbed_count += 1
            out.append(("diag", self._diag(imu, "mag", self._innov(z), st.filt.p00 + std * std,
                                           False, disturbed)))
            # Disturbed without a break while the vehicle turned: not a magnet
            # passing by but one that came to stay (or a new mounting).
            t = imu["t"]
            if st.disturbed_since_t is None:
                st.disturbed_since_t, st.disturbed_turn_rad = t, st.turned_rad
            elif (t - st.disturbed_since_t >= s.calib_disturbed_reset_s
                  and abs(st.turned_rad - st.disturbed_turn_rad) >= math.pi / 2):
                return out + self.set_aside(f"every sample disturbed for "
                                            f"{t - st.disturbed_since_t:.0f} s of turning "
                                            f"({disturbed})", t, imu["src_ns"])
        if disturbed is None:
            st.disturbed_since_t = None
        fitted = self._maybe_fit(imu["t"])
        if fitted is not None:
            out.append(("calib_mag", calib_message(fitted, imu["t"], imu["src_ns"])))
        return out

    def _tilt_heading_std_rad(self, horiz_uT: float, down_uT: float,
                              gyr_norm_rad_s: float) -> float:
        """Compass heading error from roll/pitch errors.

        A tilt error e turns the vertical field into the horizontal plane
        and moves the heading by up to ``e tan(dip)`` (2.7 e at a dip of 70
        deg, 0.3 e at 17 deg).  e is the attitude's tilt error plus the
        rotation within the timing skew between the field sample and the
        attitude it is compensated with (``|w| mag_timing_std_s``).
        """
        s = self.settings
        tan_dip = abs(down_uT) / max(horiz_uT, 1e-6)
        e = math.hypot(s.tilt_std_rad, gyr_norm_rad_s * s.mag_timing_std_s)
        return e * min(tan_dip, 10.0)

    def _disturbance(self, cal: Calibration, horiz_uT: float, down_uT: float) -> str | None:
        """Reason the calibrated sample (its level-frame horizontal and down
        components, uT) is disturbed, or None."""
        s = self.settings
        strength = horiz_uT if cal.method == "planar" else math.hypot(horiz_uT, down_uT)
        if abs(strength - cal.field_uT) > s.field_gate_frac * cal.field_uT:
            return f"disturbed: field {strength:.1f} uT, expected {cal.field_uT:.1f}"
        if cal.inclination_rad is not None:
            dip = math.atan2(down_uT, horiz_uT)
            if abs(dip - cal.inclination_rad) > s.dip_gate_rad:
                return (f"disturbed: dip {math.degrees(dip):.1f} deg, expected "
                        f"{math.degrees(cal.inclination_rad):.1f}")
        return None

    def _innov(self, z: float) -> float:
        return wrap_pi(self.state.filt.h - z) if self.state.filt.initialised else 0.0

    def _correct(self, msg: dict, source: str, z: float, R: float) -> tuple:
        """One scalar heading correction (or initialisation, or reset); H = [1, 0]."""
        s, st, f = self.settings, self.state, self.state.filt
        t = msg["t"]
        timer = st.mag_timer if source == "mag" else st.gps_timer
        if not f.initialised or (source == "mag" and st.reset_pending):
            reason = "init" if not f.initialised else f"reset: {st.reset_pending}"
            innov = self._innov(z)
            if not f.initialised:
                f.b, f.p11 = 0.0, s.gyr_bias_init_std_rad_s ** 2
            f.h, f.p00, f.p01 = z, R, 0.0
            f.initialised = True
            st.reset_pending = None
            timer.clear()
            self._fused(source, t)
            return ("diag", self._diag(msg, source, innov, R, True, reason, attempt=False))
        innov = wrap_pi(f.h - z)
        S = f.p00 + R
        ratio = innov * innov / (s.gate_sigma ** 2 * S)
        if not 0.0 <= ratio <= 1.0:
            if timer.rejected(t):
                f.h, f.p00, f.p01 = z, R, 0.0
                self._fused(source, t)
                return ("diag", self._diag(msg, source, innov, S, True,
                                           f"reset: rejected for {timer.timeout_s:g} s", ratio))
            return ("diag", self._diag(msg, source, innov, S, False, "gate", ratio))
        timer.fused(t)
        k0, k1 = f.p00 / S, f.p01 / S
        if source == "mag" and self.calibration is None:
            # An uncalibrated compass errs by an amount that changes with the
            # heading itself (hard iron): in a turn that looks like a rate,
            # and it must not teach the gyro bias.  A Schmidt update: the bias
            # is a consider state here (its gain zero; Joseph form below).
            k1 = 0.0
        f.h = wrap_2pi(f.h - k0 * innov)  # innov is predicted - measured
        f.b -= k1 * innov
        p00, p01, p11 = f.p00, f.p01, f.p11
        # (I - K H) P (I - K H)^T + K R K^T with K = [k0, k1], H = [1, 0]
        f.p00 = (1.0 - k0) ** 2 * p00 + k0 * k0 * R
        f.p01 = (1.0 - k0) * (p01 - k1 * p00) + k0 * k1 * R
        f.p11 = p11 - 2.0 * k1 * p01 + k1 * k1 * p00 + k1 * k1 * R
        self._fused(source, t)
        return ("diag", self._diag(msg, source, innov, S, True, None, ratio))

    def _fused(self, source: str, t: float):
        if source == "mag":
            self.state.last_mag_fused_t = t
        else:
            self.state.last_gps_fused_t = t

    # ---- auto-calibration -------------------------------------------------
    def _collect(self, mag_raw, roll: float, pitch: float):
        s, st = self.settings, self.state
        if not s.auto_calibrate or not st.filt.initialised or st.t_imu is None:
            return
        if st.t_imu - st.last_kept_t < s.calib_sample_period_s:
            return
        mx, my, mz = mag_raw
        n = math.sqrt(mx * mx + my * my + mz * mz)
        u = (mx / n, my / n, mz / n)
        last = st.last_kept_dir
        if last is not None and (
                u[0] * last[0] + u[1] * last[1] + u[2] * last[2] > math.cos(s.calib_min_step_rad)):
            return
        # the heading coverage is judged on the gyro's turn, which no magnetometer error bends
        st.samples.append((tuple(mag_raw), down_b(roll, pitch), st.turned_rad))
        st.last_kept_t, st.last_kept_dir = st.t_imu, u

    def _maybe_fit(self, t: float) -> Calibration | None:
        """Every ``calib_fit_period_s``: the best plausible calibration of the kept
        samples, if it is better on them than the one in force (settings)."""
        s, st = self.settings, self.state
        if (not s.auto_calibrate or len(st.samples) < s.calib_min_samples
                or t - st.last_fit_t < s.calib_fit_period_s):
            return None
        st.last_fit_t = t
        if heading_coverage(np.array([x[2] for x in st.samples])) < s.calib_min_heading_coverage:
            return None
        mag = np.array([x[0] for x in st.samples])
        down = np.array([x[1] for x in st.samples])
        field_uT = self.expected_field_uT()
        candidates = [identity_calibration(mag, down)]
        try:
            if s.calib_method == "planar":
                candidates.append(fit_planar(mag))
            else:
                candidates.append(fit_ellipsoid(mag, down, field_uT))
        except (CalibrationError, np.linalg.LinAlgError):
            pass
        plausible = [c for c in candidates if self._plausible(c, mag, down) is None]
        if not plausible:
            return None
        best = plausible[0]  # the sensor as it is, unless a fit is clearly better
        for cal in plausible[1:]:
            if cal.quality.residual_rms_uT <= s.calib_min_gain * best.quality.residual_rms_uT:
                best = cal
        current = self.calibration
        if current is not None and (not self._better(best, current, mag) or (
                best.method == current.method == "identity")):
            return None  # (the sensor as it is, again, would change nothing)
        self.set_calibration(best, keep_samples=True)
        return best

    def _plausible(self, cal: Calibration, mag: np.ndarray, down: np.ndarray) -> str | None:
        """Why ``cal`` cannot be right for these samples (N, 3) raw, (N, 3) down, or None."""
        s, q = self.settings, cal.quality
        if q.heading_coverage is not None and q.heading_coverage < s.calib_min_heading_coverage:
            return "too few headings"
        if q.residual_rms_uT > s.calib_max_residual_uT:
            return f"residual {q.residual_rms_uT:.2f} uT"
        if q.cond is not None and q.cond > s.calib_max_cond:
            return f"condition number {q.cond:.3g}: the priors, not the data, decide it"
        if float(np.linalg.norm(cal.hard_iron_b_uT)) > s.calib_max_hard_iron_uT:
            return "hard iron beyond the sensor's range"
        sv = np.linalg.svd(cal.soft_iron, compute_uv=False)
        if sv[0] / sv[-1] > s.calib_max_soft_iron_ratio:
            return "soft iron stretches beyond what boards show"
        ref = self.state.reference
        if ref is not None and cal.method != "planar":
            if abs(cal.field_uT - ref.total_uT) > s.field_model_tol_frac * ref.total_uT:
                return (f"field {cal.field_uT:.1f} uT where the world magnetic model says "
                        f"{ref.total_uT:.1f}")
            dip = dip_of(cal, mag, down)
            if abs(dip - ref.inclination_rad) > s.dip_model_tol_rad:
                return (f"dip {math.degrees(dip):.1f} deg where the world magnetic model says "
                        f"{math.degrees(ref.inclination_rad):.1f}")
        return None

    def _better(self, new: Calibration, current: Calibration, mag: np.ndarray) -> bool:
        """Is ``new`` better than ``current`` on the same samples (N, 3) raw?

        Not worse on any count and better on one: its rms on these samples
        at most the current's (within 2 %), the coverage of the data it was
        made from and its conditioning no worse, and the rms lower by the
        margin, or the coverage up by 3 % of the sphere, or the condition
        number halved.
        """
        s = self.settings
        m = current.apply(mag)
        planar = current.method == "planar"
        r = np.linalg.norm(m[:, :2] if planar else m, axis=1) - current.field_uT
        cur_rms = float(np.sqrt(np.mean(r * r)))
        q, cq = new.quality, current.quality
        cur_cov = cq.coverage if cq.coverage is not None else 0.0
        cov = q.coverage if q.coverage is not None else 0.0
        cur_cond = cq.cond if cq.cond is not None else math.inf
        cond = q.cond if q.cond is not None else math.inf
        if q.residual_rms_uT > 1.02 * cur_rms or cov < cur_cov or cond > cur_cond * 1.000001:
            return False
        return (q.residual_rms_uT < s.calib_replace_margin * cur_rms or cov >= cur_cov + 0.03
                or cond < 0.5 * cur_cond)

    def set_aside(self, reason: str, t: float, src_ns: int) -> list:
        """The calibration in force (or waiting to be verified) no longer fits: drop it,
        say why, start collecting afresh."""
        st = self.state
        st.set_aside_reason = reason
        st.pending = None
        self.calibration = None
        st.samples.clear()
        st.last_kept_dir = None
        st.disturbed_since_t = None
        st.reset_pending = "calibration set aside"
        return [("calib_mag", calib_message(None, t, src_ns, note=f"set aside: {reason}"))]

    # ---- outputs ----------------------------------------------------------
    def heading_source(self, t: float) -> str:
        s, st = self.settings, self.state
        if t - st.last_mag_fused_t <= s.mag_timeout_s and (
                self.calibration is not None or t - st.last_gps_fused_t > s.gps_max_age_s):
            return "mag"
        if t - st.last_gps_fused_t <= s.gps_max_age_s:
            return "gps_course"
        return "gyro"

    def _heading_message(self, imu: dict) -> dict:
        f = self.state.filt
        declination = self.declination_rad()
        true = None if declination is None else wrap_2pi(f.h + declination)
        # A plain dict on the hot path: the shell's publisher validates on encode.
        return {"v": messages.VERSION, "t": imu["t"], "src_ns": imu["src_ns"], "heading": f.h,
                "heading_true": true, "calibrated": self.calibration is not None,
                "field": self.state.field_uT, "heading_source": self.heading_source(imu["t"]),
                "heading_std": math.sqrt(max(f.p00, 0.0))}

    def _diag(self, msg: dict, source: str, innov: float, innov_var: float, fused: bool,
              reason: str | None, test_ratio: float = 0.0, attempt: bool = True) -> dict:
        return diag_record(msg["t"], msg["src_ns"], source, (innov,), (innov_var,), test_ratio,
                           fused, reason, attempt=attempt, disturbed=self.state.disturbed_count)
