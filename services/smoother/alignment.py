"""The smoother's alignment: the first keyframe's priors, its yaw, and the in-motion yaw turn.

Static alignment (Groves 14.2.1, 14.2.2)
    From a window of IMU samples and the fix that initialises: roll and
    pitch from the attitude service (else levelled from the mean specific
    force), the gyro bias from the latest rest segment's mean when there
    was one (rest decided by ``shared.rest``: a quiet gyro alone is not
    rest, a turn in place at a steady rate is as quiet), else the
    attitude's, loose; the accelerometer bias along the vertical from
    ``|f| - g`` at rest, the yaw from the heading service, the GPS course
    when moving, or loose; position and velocity from the fix.
In-motion yaw (Groves 14.2.3)
    A yaw that started loose is found from the first change of velocity:
    since a recent fix, the IMU's velocity change (preintegrated in that
    fix's body frame, turned into NED with the estimate of its attitude) is
    the GPS velocity change turned by the yaw error.  The smoother then
    restarts at its latest keyframe with the attitude turned by it
    (``turned_priors``).

NumPy, with GTSAM's rotations and the preintegration of the yaw references.
Covariances of a Pose3 are in its body tangent space [rotation,
translation]; everything else is NED.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import gtsam
import numpy as np

from services.smoother.gnss import Fix
from services.smoother.settings import SmootherSettings
from shared.frames import level_from_specific_force
from shared.rest import REST, RestSegment, RestWindow


@dataclass(frozen=True)
class Priors:
    """Priors of a first keyframe.

    C_nb (3, 3) and pos_n_m (3,) body position NED, pose_cov (6, 6) in the
    Pose3 body tangent space [rotation, translation]; vel_n_m_s (3,) and
    vel_cov (3, 3) NED; acc_bias_b_m_s2 (3,), gyr_bias_b_rad_s (3,) and
    bias_cov (6, 6) [acc, gyro]; gps_err_n_m (3,) and gps_err_cov (3, 3):
    the receiver's slow error (unused without that state).
    yaw_aligned: the yaw prior is from a calibrated compass or a course
        (else the in-motion alignment finds it).
    """

    C_nb: np.ndarray
    pos_n_m: np.ndarray
    pose_cov: np.ndarray
    vel_n_m_s: np.ndarray
    vel_cov: np.ndarray
    acc_bias_b_m_s2: np.ndarray
    gyr_bias_b_rad_s: np.ndarray
    bias_cov: np.ndarray
    gps_err_n_m: np.ndarray
    gps_err_cov: np.ndarray
    yaw_aligned: bool


def pose_cov(C_nb: np.ndarray, rot_cov_n: np.ndarray, pos_cov_n: np.ndarray) -> np.ndarray:
    """(6, 6) Pose3 covariance in the body tangent space from NED-frame rotation and
    position covariances (3, 3) each (Sigma_b = C_bn Sigma_n C_nb)."""
    out = np.zeros((6, 6))
    out[:3, :3] = C_nb.T @ rot_cov_n @ C_nb
    out[3:, 3:] = C_nb.T @ pos_cov_n @ C_nb
    return out


def initial_yaw(heading: dict | None, fix: Fix, speed_m_s: float,
                s: SmootherSettings) -> tuple[float, float, bool]:
    """(yaw rad, its sigma rad, aligned) for the first keyframe: the heading
    service's (true, calibrated or not; else magnetic), the GPS course when
    moving, or a loose prior.  Aligned: from a calibrated compass or the
    course; an uncalibrated or magnetic-only heading is a first guess only,
    which the in-motion alignment corrects (a compass not calibrated yet is
    tens of degrees off, more in a turn in place, where hard iron swings it
    and nothing else tells the yaw)."""
    if heading is not None:
        if heading["heading_true"] is not None:
            if heading["calibrated"]:
                return heading["heading_true"], s.heading_std_rad, True
            return heading["heading_true"], s.uncalibrated_heading_std_rad, False
        return heading["heading"], s.magnetic_heading_std_rad, False
    if speed_m_s >= s.min_course_speed_m_s:
        return math.atan2(fix.vel_ne_m_s[1], fix.vel_ne_m_s[0]), s.course_heading_std_rad, True
    return 0.0, s.loose_yaw_std_rad, False


@dataclass(frozen=True)
class RestBias:
    """The gyro bias the rest test found before the start: gyr_bias_b_rad_s (3,)
    the mean gyro over the latest rest segment, std_rad_s its 1-sigma then
    (the gyro's white noise over the segment and the slowest turn it could
    miss), t_end_s when that segment ended (so far)."""

    gyr_bias_b_rad_s: np.ndarray
    std_rad_s: float
    t_end_s: float

    def std_at(self, t_s: float, s: SmootherSettings) -> float:
        """Its sigma at ``t_s``, the bias's random walk since added."""
        return math.hypot(self.std_rad_s,
                          s.gyr_bias_rw_rad_s_rt_s * math.sqrt(max(t_s - self.t_end_s, 0.0)))


class RestTest:
    """The rest test (``shared.rest``, the attitude service's) on every window of
    IMU samples (and the GPS speeds heard meanwhile).

    After each window judged: ``verdict``, ``reason`` (REST, MOTION or
    AMBIGUOUS; None before the first window) and ``bias``: the latest rest segment's
    ``RestBias`` (the gyro's mean summed over its consecutive windows at
    rest), or None before any window at rest.
    """

    def __init__(self, s: SmootherSettings):
        self.settings = s
        self.window = RestWindow(s.rest)
        self.segment = RestSegment(s.rest)
        self.verdict: str | None = None
        self.reason = "no window judged yet"
        self.bias: RestBias | None = None
        self._end_segment()

    def _end_segment(self):
        self.segment.clear()
        self._gyr_sum = np.zeros(3)
        self._n = 0
        self._t0 = 0.0

    def add_speed(self, speed_m_s: float):
        self.window.add_speed(speed_m_s)

    def add(self, t: float, acc_b_m_s2, gyr_b_rad_s, mag_b_uT) -> bool:
        """One IMU sample (with its ``mag``, or None); True when it ended a window
        (then judged)."""
        w = self.window
        w.add(t, acc_b_m_s2, gyr_b_rad_s, mag_b_uT)
        if not w.full(t):
            return False
        self.verdict, self.reason = w.verdict()
        if self.verdict != REST:
            self._end_segment()
        else:
            u_before = self.segment.u
            unseen_rate_std = self.segment.extend(w)
            if self.segment.u is not u_before:  # a new segment starts with this window
                self._gyr_sum, self._n, self._t0 = np.zeros(3), 0, w.t0
            arw = self.settings.gyr_arw_rad_rt_s
            self._gyr_sum += np.asarray(w.gyr)
            self._n += w.n
            std = math.sqrt(arw ** 2 / max(t - self._t0, 1e-3) + unseen_rate_std ** 2)
            self.bias = RestBias(self._gyr_sum / self._n, std, t)
        w.clear()
        return True


def static_priors(acc_b_m_s2: np.ndarray, rest: RestTest, t0_s: float, fix: Fix,
                  attitude: dict | None, heading: dict | None, s: SmootherSettings,
                  lever_b_m: np.ndarray, gps_err_var_n_m2: np.ndarray) -> Priors:
    """The first keyframe's priors at ``t0_s`` (module docstring).

    acc_b_m_s2: (N, 3) the window of specific force samples up to ``t0_s``.
    rest: the rest test so far (``RestTest``): at rest (its latest window,
        and a GPS speed below ``min_course_speed_m_s``) the vertical velocity
        is zero and the vertical accelerometer bias is ``|f| - g``; the gyro
        bias is the latest rest segment's, else the attitude service's (or
        zero), loose.
    fix: the fix that initialises (with a velocity).
    attitude, heading: the latest such messages, or None.
    gps_err_var_n_m2: (3,) prior variance of the receiver's slow error (0: none).
    """
    acc_mean = acc_b_m_s2.mean(axis=0)
    speed = float(np.hypot(*fix.vel_ne_m_s))
    at_rest = rest.verdict == REST and speed < s.min_course_speed_m_s
    if attitude is not None:
        roll, pitch = attitude["roll"], attitude["pitch"]
    else:
        roll, pitch = level_from_specific_force(acc_mean)
    if rest.bias is not None:
        gyr_bias, gyr_bias_std = rest.bias.gyr_bias_b_rad_s, rest.bias.std_at(t0_s, s)
    elif attitude is not None:
        gyr_bias, gyr_bias_std = np.asarray(attitude["gyro_bias"]), s.gyr_bias_std_rad_s
    else:
        gyr_bias, gyr_bias_std = np.zeros(3), s.gyr_bias_std_rad_s
    yaw, yaw_std, yaw_aligned = initial_yaw(heading, fix, speed, s)
    C_nb = gtsam.Rot3.Ypr(yaw, pitch, roll).matrix()
    vel_n = np.array([*fix.vel_ne_m_s, 0.0])
    vel_cov = np.zeros((3, 3))
    vel_cov[:2, :2] = fix.vel_cov_ne
    # speed and course say nothing about the vertical velocity, except that it
    # is zero at rest
    vel_cov[2, 2] = fix.vel_cov_ne[0, 0] if at_rest else s.vel_std_m_s ** 2
    pos_n = fix.pos_n_m + vel_n * (t0_s - fix.t) - C_nb @ lever_b_m
    rot_cov_n = np.diag([s.attitude_std_rad ** 2] * 2 + [yaw_std ** 2])
    # the fix is position + slow error + white: the position's prior has both
    # (the slow error starts as its own prior, uncorrelated: a little lost)
    pos_cov_n = np.diag(fix.pos_var_n_m2 + gps_err_var_n_m2)
    # At rest |f| is g: the accelerometer bias along the measured vertical
    # is |f_mean| - g (the components across it are tilt, not observable yet).
    acc_bias = np.zeros(3)
    acc_bias_cov = np.eye(3) * s.acc_bias_std_m_s2 ** 2
    if at_rest:
        u_b = acc_mean / np.linalg.norm(acc_mean)
        acc_bias = (np.linalg.norm(acc_mean) - s.gravity_m_s2) * u_b
        acc_bias_cov += (s.acc_bias_rest_std_m_s2 ** 2 - s.acc_bias_std_m_s2 ** 2) \
            * np.outer(u_b, u_b)
    bias_cov = np.zeros((6, 6))
    bias_cov[:3, :3] = acc_bias_cov
    bias_cov[3:, 3:] = np.eye(3) * gyr_bias_std ** 2
    return Priors(C_nb, pos_n, pose_cov(C_nb, rot_cov_n, pos_cov_n), vel_n,
                  vel_cov, acc_bias, np.asarray(gyr_bias, float), bias_cov,
                  np.zeros(3), np.diag(gps_err_var_n_m2), yaw_aligned)


def yaw_turn_rad(d_imu_ne: np.ndarray, d_gps_ne: np.ndarray) -> float:
    """The rotation about down (rad) that takes the IMU's horizontal velocity
    change (2,) onto the GPS's (2,)."""
    return math.atan2(d_imu_ne[0] * d_gps_ne[1] - d_imu_ne[1] * d_gps_ne[0], d_imu_ne @ d_gps_ne)


class InMotionYaw:
    """References for the in-motion yaw alignment (module docstring): recent
    fixes with their velocity and the IMU preintegrated since each.

    ``integrate`` every IMU sample; ``offer`` each fix with a velocity: the
    turn (rad) once the GPS velocity has changed by ``yaw_align_dv_m_s``
    since a reference within ``yaw_align_window_s``, else None (the fix
    becomes a reference).
    """

    def __init__(self, imu_params, s: SmootherSettings):
        self._params = imu_params
        self._settings = s
        self._refs: deque = deque()  # (t, vel_ne_m_s, preintegration since)

    def clear(self):
        self._refs = deque()

    def integrate(self, acc_b_m_s2: np.ndarray, gyr_b_rad_s: np.ndarray, dt_s: float):
        for _, _, pim in self._refs:
            pim.integrateMeasurement(acc_b_m_s2, gyr_b_rad_s, dt_s)

    def offer(self, fix: Fix, oldest_t_s: float, bias, C_nb_at) -> float | None:
        """fix: with ``vel_ne_m_s``; oldest_t_s: references before it have lost
        their keyframe; bias: the current ``gtsam.imuBias.ConstantBias``;
        C_nb_at(t): the estimated attitude (3, 3) at a reference's time."""
        s, refs = self._settings, self._refs
        while refs and refs[0][0] < max(fix.t - s.yaw_align_window_s, oldest_t_s):
            refs.popleft()
        for t_ref, vel_ref_ne, pim in refs:
            d_gps = fix.vel_ne_m_s - vel_ref_ne
            if np.hypot(*d_gps) < s.yaw_align_dv_m_s:
                continue
            d_imu = (C_nb_at(t_ref) @ pim.deltaVij())[:2]
            self.clear()
            return yaw_turn_rad(d_imu, d_gps)
        refs.append((fix.t, fix.vel_ne_m_s,
                     gtsam.PreintegratedCombinedMeasurements(self._params, bias)))
        return None


def turned_priors(turn_rad: float, fix: Fix, t_kf_s: float, C_old: np.ndarray,
                  vel_d_m_s: float, vel_cov: np.ndarray, acc_bias_b_m_s2: np.ndarray,
                  bias_cov: np.ndarray, gps_err_n_m: np.ndarray, gps_err_cov: np.ndarray,
                  gyr_bias_b_rad_s: np.ndarray, gyr_bias_std_rad_s: float,
                  acc_ne_m_s2: np.ndarray, s: SmootherSettings,
                  lever_b_m: np.ndarray) -> Priors:
    """Priors to restart the smoother at its latest keyframe (``t_kf_s``) with
    the attitude ``C_old`` turned by ``turn_rad`` about down.

    Vertical velocity, the vertical accelerometer
    bias and the receiver's slow error carry over with their marginal
    covariances (vel_cov (3, 3), bias_cov (6, 6), gps_err_cov (3, 3)); the
    horizontal velocity is the fix's, and so is the position: the old one
    was carried with the wrong yaw since the vehicle began to move.  The fix
    is moved to the keyframe's time (it arrives a few tenths of a second
    late) with the GPS acceleration ``acc_ne_m_s2`` (2,), its velocity's
    sigma widened by that move (the alignment comes when the vehicle
    accelerates: a fix velocity held still for 0.3 s at 2 m/s^2, sigma
    0.1 m/s, had the graph bend tilt and bias for it, and reject fixes
    for the gate timeout, 29 m off).  Roll,
    pitch and the horizontal accelerometer bias start again from the
    alignment's priors, the gyro bias from ``gyr_bias_b_rad_s`` (3,) with
    ``gyr_bias_std_rad_s`` (the latest rest's, or the first keyframe's
    prior): at rest
    only the sum of tilt and accelerometer bias is seen, and linearised
    about a yaw of unknown sign their marginals had shrunk to centimetres
    per second squared when the bias could be half a metre per second
    squared off (the turns that tell them apart then looked like velocity
    glitches); started in motion, the gyro bias had been bent to the wrong
    yaw's accelerations the same way (the rtklib walk started 10 s in: 0.6
    deg/s off, and 54 m off after 15 s without GPS).
    """
    C_nb = gtsam.Rot3.Yaw(turn_rad).matrix() @ C_old
    rot_cov_n = np.diag([s.attitude_std_rad ** 2] * 2 + [s.yaw_align_std_rad ** 2])
    # accelerometer bias: the vertical (NED) part keeps its marginal
    acc_cov_n = C_old @ bias_cov[:3, :3] @ C_old.T
    acc_cov_n = np.diag([s.acc_bias_std_m_s2 ** 2] * 2 + [acc_cov_n[2, 2]])
    new_bias_cov = np.zeros((6, 6))
    new_bias_cov[:3, :3] = C_old.T @ acc_cov_n @ C_old
    new_bias_cov[3:, 3:] = np.eye(3) * gyr_bias_std_rad_s ** 2
    dt_s = t_kf_s - fix.t
    new_vel_cov = np.zeros((3, 3))
    new_vel_cov[:2, :2] = fix.vel_cov_ne + np.eye(2) * float(acc_ne_m_s2 @ acc_ne_m_s2) * dt_s ** 2
    new_vel_cov[2, 2] = vel_cov[2, 2]
    vel_fix_n = np.array([*fix.vel_ne_m_s, vel_d_m_s])
    acc_n = np.array([*acc_ne_m_s2, 0.0])
    vel_n = vel_fix_n + acc_n * dt_s
    pos_n = (fix.pos_n_m - gps_err_n_m - C_nb @ lever_b_m + vel_fix_n * dt_s
             + 0.5 * acc_n * dt_s ** 2)
    pos_cov_n = np.diag(fix.pos_var_n_m2) + gps_err_cov
    return Priors(C_nb, pos_n, pose_cov(C_nb, rot_cov_n, pos_cov_n), vel_n, new_vel_cov,
                  acc_bias_b_m_s2, np.asarray(gyr_bias_b_rad_s, float), new_bias_cov, gps_err_n_m,
                  gps_err_cov, True)
