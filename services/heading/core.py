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

import numpy as np

from services.heading.calib import (
    Calibration,
    CalibrationError,
    Planar,
    Quality,
    fit_ellipsoid,
    fit_planar,
    heading_coverage,
    level_field,
    planar_calibration,
    sphere_coverage,
)
from services.heading.settings import HeadingSettings
from shared import messages
from shared.core import Core, Result
from shared.frames import level_from_specific_force, wrap_2pi, wrap_pi
from shared.schedule import Inputs

PLANAR_FIELDS = ("planar_a_uT", "planar_b_uT", "planar_h_uT", "planar_k_uT", "planar_angle")
QUALITY_FIELDS = ("coverage", "heading_coverage", "residual_rms_uT", "cond", "n_samples")


class SampleDropped(ValueError):
    """An input sample rejected (out of order, stale); the shell counts it."""


# ---- tilt -------------------------------------------------------------------

def down_b(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Unit down direction (3,) in the body frame: third row of C_nb."""
    return np.array([-math.sin(pitch_rad), math.sin(roll_rad) * math.cos(pitch_rad),
                     math.cos(roll_rad) * math.cos(pitch_rad)])


def tilt_compensated_heading(mag_b_uT, roll_rad: float, pitch_rad: float) -> float:
    """Magnetic heading in [0, 2 pi) of body field mag_b_uT (3,) (module docstring)."""
    mx, my, mz = mag_b_uT
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    m_hx = mx * cp + (my * sr + mz * cr) * sp
    m_hy = my * cr - mz * sr
    return wrap_2pi(math.atan2(-m_hy, m_hx))


def yaw_rate_rad_s(gyr_b_rad_s, roll_rad: float, pitch_rad: float) -> float:
    """Euler yaw rate (thesis eq. 2.14); cos(pitch) floored at 0.05 near +-90 deg."""
    _, q, r = gyr_b_rad_s
    return (q * math.sin(roll_rad) + r * math.cos(roll_rad)) / max(math.cos(pitch_rad), 0.05)


# ---- calibration <-> message ------------------------------------------------

def calib_message(cal: Calibration | None, t: float, src_ns: int) -> dict:
    """The ``calib_mag`` message of ``cal`` (method "none" when None)."""
    if cal is None:
        fields = dict(method="none", source="none", hard_iron_uT=[0.0] * 3,
                      soft_iron=np.eye(3).ravel().tolist(), field_uT=None, inclination=None)
        fields |= {k: None for k in PLANAR_FIELDS + QUALITY_FIELDS}
        return messages.make("calib_mag", t=t, src_ns=src_ns, **fields)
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
        residual_rms_uT=q.residual_rms_uT, cond=q.cond, n_samples=q.n_samples)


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
    """x = [heading rad, vertical gyro bias rad/s]; P (2, 2)."""

    x: np.ndarray = field(default_factory=lambda: np.zeros(2))
    P: np.ndarray = field(default_factory=lambda: np.eye(2))
    initialised: bool = False


@dataclass
class HeadingState:
    filt: FilterState = field(default_factory=FilterState)
    t_imu: float | None = None
    attitude: dict | None = None
    gps_t: float | None = None
    last_mag_fused_t: float = -math.inf
    last_gps_fused_t: float = -math.inf
    mag_rejected_since_t: float | None = None
    gps_rejected_since_t: float | None = None
    reset_pending: str | None = None
    field_uT: float = 0.0
    disturbed_count: int = 0
    last_kept_t: float = -math.inf
    last_kept_dir: np.ndarray | None = None
    last_fit_t: float = -math.inf
    samples: deque = field(default_factory=deque)  # (mag_raw (3,), down (3,), heading)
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
        self.state = HeadingState(samples=deque(maxlen=settings.calib_max_samples))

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
        """Apply a (partial) ``calib_mag`` map; raises CalibrationError."""
        cal = calibration_from_fields(update, self.calibration, source,
                                      self.settings.expected_field_uT)
        self.set_calibration(cal)
        return cal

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
        st.mag_rejected_since_t = st.gps_rejected_since_t = None
        if st.filt.initialised:
            st.filt.P[0, 0] += self.settings.uncal_heading_std_rad ** 2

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
        speed, course = msg["speed"], msg["course"]
        if (st.t_imu is None or msg["fix"] < 1 or speed is None or course is None
                or speed < s.gps_min_speed_m_s or st.t_imu - msg["t"] > s.gps_max_age_s):
            return []
        if self.calibration is not None and st.t_imu - st.last_mag_fused_t <= s.mag_timeout_s:
            return []  # the compass is in charge
        # The course is of the fix's time; the vehicle has turned since (22 deg/s
        # in the heli's turns, and a fix is 0.1-0.5 s old when it arrives).
        z = wrap_2pi(course - (s.declination_rad or 0.0) + self._turned_since(msg["t"]))
        std = math.hypot(s.gps_course_std_m_s / speed, s.gps_course_min_std_rad)
        return [self._correct(msg, "gps_course", z, std * std)]

    def _imu(self, msg: dict) -> list:
        st = self.state
        t = msg["t"]
        if st.t_imu is not None and t <= st.t_imu:
            raise SampleDropped("imu t not increasing")
        roll, pitch, gyro_bias = self._tilt(msg)
        gyr = np.subtract(msg["gyr"], gyro_bias)
        gyr_norm = float(np.linalg.norm(gyr))
        self._predict(t, yaw_rate_rad_s(gyr, roll, pitch), gyr_norm, pitch)
        out = []
        if msg["mag"] is not None:
            out += self._on_mag(msg, np.array(msg["mag"]), roll, pitch, gyr_norm)
        if st.filt.initialised:
            out.append(("heading", self._heading_message(msg)))
        return out

    # ---- steps ------------------------------------------------------------
    def _tilt(self, imu: dict) -> tuple[float, float, list]:
        att = self.state.attitude
        if att is not None and abs(imu["t"] - att["t"]) <= self.settings.attitude_max_age_s:
            return att["roll"], att["pitch"], att["gyro_bias"]
        roll, pitch = level_from_specific_force(imu["acc"])
        return roll, pitch, [0.0, 0.0, 0.0]

    def _turned_since(self, t: float) -> float:
        """Heading turned by the gyro from time t to the latest IMU sample (rad)."""
        hist = self.state.turned_hist
        then = next((turned for ti, turned in reversed(hist) if ti <= t),
                    hist[0][1] if hist else self.state.turned_rad)
        return self.state.turned_rad - then

    def _predict(self, t: float, rate_rad_s: float, gyr_norm_rad_s: float, pitch_rad: float):
        """Propagate with the Euler yaw rate.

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
            f.P[0, 0] += s.uncal_heading_std_rad ** 2
            return
        st.turned_rad += (rate_rad_s - f.x[1]) * dt
        st.turned_hist.append((t, st.turned_rad))
        while t - st.turned_hist[0][0] > s.gps_max_age_s:
            st.turned_hist.popleft()
        F = np.array([[1.0, -dt], [0.0, 1.0]])
        sec = 1.0 / max(abs(math.cos(pitch_rad)), 0.05)
        tilt_rate_err = gyr_norm_rad_s * s.tilt_std_rad * sec
        Q = np.diag([(s.gyr_arw_rad_rt_s * sec) ** 2 * dt + (tilt_rate_err * dt) ** 2,
                     s.gyr_bias_rw_rad_s_rt_s ** 2 * dt])
        f.x[0] = wrap_2pi(f.x[0] + (rate_rad_s - f.x[1]) * dt)
        f.P = F @ f.P @ F.T + Q

    def _on_mag(self, imu: dict, mag_raw: np.ndarray, roll: float, pitch: float,
                gyr_norm_rad_s: float) -> list:
        s, st, cal = self.settings, self.state, self.calibration
        d = down_b(roll, pitch)
        m = mag_raw if cal is None else cal.apply(mag_raw)
        st.field_uT = float(np.linalg.norm(m))
        z = tilt_compensated_heading(m, roll, pitch)
        disturbed = None if cal is None else self._disturbance(cal, m, d)
        out = []
        std = math.hypot(s.mag_heading_std_rad if cal is not None else s.uncal_heading_std_rad,
                         self._tilt_heading_std_rad(m, d, gyr_norm_rad_s))
        if disturbed is None:
            self._collect(mag_raw, d)
            if (cal is None and st.last_gps_fused_t > -math.inf
                    and st.filt.P[0, 0] < std * std):
                # An uncalibrated compass is off by tens of degrees, and by
                # the same amount sample after sample: fused at the IMU rate
                # as if its errors were independent it would drag a heading
                # from GPS course (held on the gyro since) to its own error.
                # Once GPS course has been had, it serves only while the
                # heading is known worse than it; before, it is all there is.
                out.append(("diag", self._diag(imu, "mag", self._innov(z),
                                               st.filt.P[0, 0] + std * std, False,
                                               "uncalibrated: heading known better")))
            else:
                out.append(self._correct(imu, "mag", z, std * std))
        else:
            st.disturbed_count += 1
            out.append(("diag", self._diag(imu, "mag", self._innov(z),
                                           st.filt.P[0, 0] + std * std, False, disturbed)))
        fitted = self._maybe_fit(imu["t"])
        if fitted is not None:
            out.append(("calib_mag", calib_message(fitted, imu["t"], imu["src_ns"])))
        return out

    def _tilt_heading_std_rad(self, m: np.ndarray, d: np.ndarray, gyr_norm_rad_s: float) -> float:
        """Compass heading error from roll/pitch errors.

        A tilt error e turns the vertical field into the horizontal plane
        and moves the heading by up to ``e tan(dip)`` (2.7 e at a dip of 70
        deg, 0.3 e at 17 deg).  e is the attitude's tilt error plus the
        rotation within the timing skew between the field sample and the
        attitude it is compensated with (``|w| mag_timing_std_s``).
        """
        s = self.settings
        h = level_field(m[None, :], d[None, :])[0]
        tan_dip = abs(h[2]) / max(math.hypot(h[0], h[1]), 1e-6)
        e = math.hypot(s.tilt_std_rad, gyr_norm_rad_s * s.mag_timing_std_s)
        return e * min(tan_dip, 10.0)

    def _disturbance(self, cal: Calibration, m_cal: np.ndarray, d: np.ndarray) -> str | None:
        """Reason the calibrated sample m_cal (3,) is disturbed, or None."""
        s = self.settings
        h = level_field(m_cal[None, :], d[None, :])[0]
        strength = math.hypot(h[0], h[1]) if cal.method == "planar" else float(np.linalg.norm(h))
        if abs(strength - cal.field_uT) > s.field_gate_frac * cal.field_uT:
            return f"disturbed: field {strength:.1f} uT, expected {cal.field_uT:.1f}"
        if cal.inclination_rad is not None:
            dip = math.atan2(h[2], math.hypot(h[0], h[1]))
            if abs(dip - cal.inclination_rad) > s.dip_gate_rad:
                return (f"disturbed: dip {math.degrees(dip):.1f} deg, expected "
                        f"{math.degrees(cal.inclination_rad):.1f}")
        return None

    def _innov(self, z: float) -> float:
        return wrap_pi(self.state.filt.x[0] - z) if self.state.filt.initialised else 0.0

    def _correct(self, msg: dict, source: str, z: float, R: float) -> tuple:
        """One scalar heading correction (or initialisation, or reset)."""
        s, st, f = self.settings, self.state, self.state.filt
        t = msg["t"]
        reset_s = s.mag_reset_s if source == "mag" else s.gps_reset_s
        since_attr = "mag_rejected_since_t" if source == "mag" else "gps_rejected_since_t"
        if not f.initialised or (source == "mag" and st.reset_pending):
            reason = "init" if not f.initialised else f"reset: {st.reset_pending}"
            innov = self._innov(z)
            f.x = np.array([z, f.x[1] if f.initialised else 0.0])
            f.P = np.diag([R, f.P[1, 1] if f.initialised else s.gyr_bias_init_std_rad_s ** 2])
            f.initialised = True
            st.reset_pending = None
            setattr(st, since_attr, None)
            self._fused(source, t)
            return ("diag", self._diag(msg, source, innov, R, True, reason))
        innov = wrap_pi(f.x[0] - z)
        S = f.P[0, 0] + R
        ratio = innov * innov / (s.gate_sigma ** 2 * S)
        if ratio > 1.0:
            since = getattr(st, since_attr)
            if since is None:
                setattr(st, since_attr, t)
            elif t - since >= reset_s:
                f.x[0] = z
                f.P[0, :] = f.P[:, 0] = 0.0
                f.P[0, 0] = R
                setattr(st, since_attr, None)
                self._fused(source, t)
                return ("diag", self._diag(msg, source, innov, S, True,
                                           f"reset: rejected for {reset_s:g} s", ratio))
            return ("diag", self._diag(msg, source, innov, S, False, "gate", ratio))
        setattr(st, since_attr, None)
        K = f.P[:, 0] / S  # H = [1, 0]
        f.x = f.x - K * innov  # innov is predicted - measured
        f.x[0] = wrap_2pi(f.x[0])
        f.P = f.P - np.outer(K, f.P[0, :])
        f.P = 0.5 * (f.P + f.P.T)
        self._fused(source, t)
        return ("diag", self._diag(msg, source, innov, S, True, None, ratio))

    def _fused(self, source: str, t: float):
        if source == "mag":
            self.state.last_mag_fused_t = t
        else:
            self.state.last_gps_fused_t = t

    # ---- auto-calibration -------------------------------------------------
    def _collect(self, mag_raw: np.ndarray, d: np.ndarray):
        s, st = self.settings, self.state
        if not s.auto_calibrate or not st.filt.initialised or st.t_imu is None:
            return
        u = mag_raw / np.linalg.norm(mag_raw)
        if st.t_imu - st.last_kept_t < s.calib_sample_period_s:
            return
        if st.last_kept_dir is not None and (
                float(u @ st.last_kept_dir) > math.cos(s.calib_min_step_rad)):
            return
        st.samples.append((mag_raw, d, float(st.filt.x[0])))
        st.last_kept_t, st.last_kept_dir = st.t_imu, u

    def _maybe_fit(self, t: float) -> Calibration | None:
        s, st = self.settings, self.state
        if (not s.auto_calibrate or len(st.samples) < s.calib_min_samples
                or t - st.last_fit_t < s.calib_fit_period_s):
            return None
        st.last_fit_t = t
        mag = np.array([x[0] for x in st.samples])
        if heading_coverage(np.array([x[2] for x in st.samples])) < s.calib_min_heading_coverage:
            return None
        current = self.calibration
        refine = False
        if current is not None and current.residual_rms_uT(mag) <= s.calib_replace_residual_uT:
            refine = self._better_covered(current, mag)
            if not refine:
                return None  # the calibration in force still fits these samples
        try:
            if s.calib_method == "planar":
                cal = fit_planar(mag)
            else:
                cal = fit_ellipsoid(mag, np.array([x[1] for x in st.samples]),
                                    s.expected_field_uT)
        except (CalibrationError, np.linalg.LinAlgError):
            return None
        norm = np.linalg.norm(mag, axis=1)
        raw_rms_uT = float(np.sqrt(np.mean((norm - np.median(norm)) ** 2)))
        if not self._acceptable(cal, raw_rms_uT):
            return None
        self.set_calibration(cal, keep_samples=refine)
        return cal

    def _better_covered(self, current: Calibration, mag_raw: np.ndarray) -> bool:
        """Do the samples cover more directions than the automatic fit in force did?"""
        covered = current.quality.coverage if current.quality is not None else None
        if current.source != "auto" or covered is None:
            return False
        gain = self.settings.calib_refine_coverage_gain
        return sphere_coverage(current.apply(mag_raw)) >= covered + gain

    def _acceptable(self, cal: Calibration, raw_rms_uT: float) -> bool:
        """Quality gates; raw_rms_uT: spread of the raw magnitudes (a fit must
        beat leaving the sensor as it is, or it only adds its own errors)."""
        s, q = self.settings, cal.quality
        sv = np.linalg.svd(cal.soft_iron, compute_uv=False)
        return (q.heading_coverage >= s.calib_min_heading_coverage
                and q.residual_rms_uT <= s.calib_max_residual_uT
                and q.residual_rms_uT <= s.calib_min_gain * raw_rms_uT
                and float(np.linalg.norm(cal.hard_iron_b_uT)) <= s.calib_max_hard_iron_uT
                and sv[0] / sv[-1] <= s.calib_max_soft_iron_ratio)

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
        s, f = self.settings, self.state.filt
        heading = float(f.x[0])
        true = None if s.declination_rad is None else wrap_2pi(heading + s.declination_rad)
        return messages.make(
            "heading", t=imu["t"], src_ns=imu["src_ns"], heading=heading, heading_true=true,
            calibrated=self.calibration is not None, field=self.state.field_uT,
            heading_source=self.heading_source(imu["t"]),
            heading_std=math.sqrt(max(f.P[0, 0], 0.0)))

    def _diag(self, msg: dict, source: str, innov: float, innov_var: float, fused: bool,
              reason: str | None, test_ratio: float = 0.0) -> dict:
        return messages.make(
            "diag", t=msg["t"], src_ns=msg["src_ns"], source=source, innov=[float(innov)],
            innov_var=[float(innov_var)], test_ratio=float(test_ratio), fused=fused, reason=reason,
            disturbed=self.state.disturbed_count)

