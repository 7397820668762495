"""The smoother's alignment: the first keyframe's priors, its yaw, and the in-motion yaw turn.

Static alignment (Groves 14.2.1, 14.2.2)
    From a window of IMU samples and the fix that initialises: roll and
    pitch from the attitude service (else levelled from the mean specific
    force), the gyro bias from the window's mean when the vehicle is at
    rest (else the attitude's), the accelerometer bias along the vertical
    from ``|f| - g`` at rest, the yaw from the heading service, the GPS
    course when moving, or loose; position and velocity from the fix.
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


@dataclass(frozen=True)
class Priors:
    """Priors of a first keyframe.

    C_nb (3, 3) and pos_n_m (3,) body position NED, pose_cov (6, 6) in the
    Pose3 body tangent space [rotation, translation]; vel_n_m_s (3,) and
    vel_cov (3, 3) NED; acc_bias_b_m_s2 (3,), gyr_bias_b_rad_s (3,) and
    bias_cov (6, 6) [acc, gyro]; gps_err_n_m (3,) and gps_err_cov (3, 3):
    the receiver's slow error (unused without that state).
    yaw_aligned: the yaw prior is from a heading or a course, not loose.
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
                s: SmootherSettings) -> tuple[float, float]:
    """(yaw rad, its sigma rad) for the first keyframe: the heading service's
    (true, calibrated or not; else magnetic), the GPS course when moving, or
    a loose prior."""
    if heading is not None:
        if heading["heading_true"] is not None:
            return heading["heading_true"], (
                s.heading_std_rad if heading["calibrated"] else s.uncalibrated_heading_std_rad)
        return heading["heading"], s.magnetic_heading_std_rad
    if speed_m_s >= s.min_course_speed_m_s:
        return math.atan2(fix.vel_ne_m_s[1], fix.vel_ne_m_s[0]), s.course_heading_std_rad
    return 0.0, s.loose_yaw_std_rad


def at_rest(acc_b_m_s2: np.ndarray, gyr_b_rad_s: np.ndarray, speed_m_s: float,
            s: SmootherSettings) -> bool:
    """Whether the window (N, 3) each shows the vehicle at rest, not just quiet
    (a steady cruise looks the same to the IMU): the spread of the gyro axes
    and of the specific force's magnitude, and the GPS speed."""
    return bool(gyr_b_rad_s.std(axis=0).max() < s.stationary_gyr_std_rad_s
                and np.linalg.norm(acc_b_m_s2, axis=1).std() < s.stationary_acc_std_m_s2
                and speed_m_s < s.min_course_speed_m_s)


def static_priors(acc_b_m_s2: np.ndarray, gyr_b_rad_s: np.ndarray, t0_s: float, fix: Fix,
                  attitude: dict | None, heading: dict | None, s: SmootherSettings,
                  lever_b_m: np.ndarray, gps_err_var_n_m2: np.ndarray) -> Priors:
    """The first keyframe's priors at ``t0_s`` (module docstring).

    acc_b_m_s2, gyr_b_rad_s: (N, 3) the window of IMU samples up to ``t0_s``.
    fix: the fix that initialises (with a velocity).
    attitude, heading: the latest such messages, or None.
    gps_err_var_n_m2: (3,) prior variance of the receiver's slow error (0: none).
    """
    acc_mean = acc_b_m_s2.mean(axis=0)
    speed = float(np.hypot(*fix.vel_ne_m_s))
    rest = at_rest(acc_b_m_s2, gyr_b_rad_s, speed, s)
    if attitude is not None:
        roll, pitch = attitude["roll"], attitude["pitch"]
    else:
        roll, pitch = level_from_specific_force(acc_mean)
    if rest:
        gyr_bias, gyr_bias_std = gyr_b_rad_s.mean(axis=0), s.gyr_bias_rest_std_rad_s
    elif attitude is not None:
        gyr_bias, gyr_bias_std = np.asarray(attitude["gyro_bias"]), s.gyr_bias_std_rad_s
    else:
        gyr_bias, gyr_bias_std = np.zeros(3), s.gyr_bias_std_rad_s
    yaw, yaw_std = initial_yaw(heading, fix, speed, s)
    C_nb = gtsam.Rot3.Ypr(yaw, pitch, roll).matrix()
    vel_n = np.array([*fix.vel_ne_m_s, 0.0 if fix.vel_d_m_s is None else fix.vel_d_m_s])
    vel_cov = np.zeros((3, 3))
    vel_cov[:2, :2] = fix.vel_cov_ne
    if fix.vel_d_m_s is not None:
        vel_cov[2, 2] = fix.vel_d_std_m_s ** 2
    else:
        # speed and course say nothing about the vertical velocity, except that
        # it is zero at rest
        vel_cov[2, 2] = fix.vel_cov_ne[0, 0] if rest else s.vel_std_m_s ** 2
    pos_n = fix.pos_n_m + vel_n * (t0_s - fix.t) - C_nb @ lever_b_m
    rot_cov_n = np.diag([s.attitude_std_rad ** 2] * 2 + [yaw_std ** 2])
    # the fix is position + slow error + white: the position's prior has both
    # (the slow error starts as its own prior, uncorrelated: a little lost)
    pos_cov_n = np.diag(fix.pos_var_n_m2 + gps_err_var_n_m2)
    # At rest |f| is g: the accelerometer bias along the measured vertical
    # is |f_mean| - g (the components across it are tilt, not observable yet).
    acc_bias = np.zeros(3)
    acc_bias_cov = np.eye(3) * s.acc_bias_std_m_s2 ** 2
    if rest:
        u_b = acc_mean / np.linalg.norm(acc_mean)
        acc_bias = (np.linalg.norm(acc_mean) - s.gravity_m_s2) * u_b
        acc_bias_cov += (s.acc_bias_rest_std_m_s2 ** 2 - s.acc_bias_std_m_s2 ** 2) \
            * np.outer(u_b, u_b)
    bias_cov = np.zeros((6, 6))
    bias_cov[:3, :3] = acc_bias_cov
    bias_cov[3:, 3:] = np.eye(3) * gyr_bias_std ** 2
    return Priors(C_nb, pos_n, pose_cov(C_nb, rot_cov_n, pos_cov_n), vel_n,
                  vel_cov, acc_bias, np.asarray(gyr_bias, float), bias_cov,
                  np.zeros(3), np.diag(gps_err_var_n_m2), yaw_std < s.loose_yaw_std_rad)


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
                  first: Priors, s: SmootherSettings, lever_b_m: np.ndarray) -> Priors:
    """Priors to restart the smoother at its latest keyframe (``t_kf_s``) with
    the attitude ``C_old`` turned by ``turn_rad`` about down.

    Vertical velocity (unless the fix has it), the vertical accelerometer
    bias and the receiver's slow error carry over with their marginal
    covariances (vel_cov (3, 3), bias_cov (6, 6), gps_err_cov (3, 3)); the
    horizontal velocity is the fix's, and so is the position: the old one
    was carried with the wrong yaw since the vehicle began to move.  Roll,
    pitch, the horizontal accelerometer bias and the gyro bias start again
    from the alignment's priors (``first``, the first keyframe's): at rest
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
    new_bias_cov = first.bias_cov.copy()
    new_bias_cov[:3, :] = new_bias_cov[:, :3] = 0.0
    new_bias_cov[:3, :3] = C_old.T @ acc_cov_n @ C_old
    new_vel_cov = np.zeros((3, 3))
    new_vel_cov[:2, :2] = fix.vel_cov_ne
    if fix.vel_d_m_s is None:
        new_vel_cov[2, 2] = vel_cov[2, 2]
    else:
        vel_d_m_s, new_vel_cov[2, 2] = fix.vel_d_m_s, fix.vel_d_std_m_s ** 2
    vel_n = np.array([*fix.vel_ne_m_s, vel_d_m_s])
    pos_n = fix.pos_n_m - gps_err_n_m - C_nb @ lever_b_m - vel_n * (fix.t - t_kf_s)
    pos_cov_n = np.diag(fix.pos_var_n_m2) + gps_err_cov
    return Priors(C_nb, pos_n, pose_cov(C_nb, rot_cov_n, pos_cov_n), vel_n, new_vel_cov,
                  acc_bias_b_m_s2, first.gyr_bias_b_rad_s, new_bias_cov, gps_err_n_m,
                  gps_err_cov, True)
