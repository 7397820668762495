"""Strapdown mechanisation of dead reckoning and its error model: pure functions.

In NED (thesis eqs. 2.18-2.20 written in the navigation frame)::

    f_n = C_nb f_b               specific force into NED
    a_n = f_n + g_n              gravity removal, g_n = [0, 0, g]
    v_n += a_n dt                velocity
    p_n += (v_prev + v_n)/2 dt   position, trapezoidal

The thesis integrates in the body frame and therefore has to remove the
rotation term ``(omega + Omega) x v_b`` (eqs. 2.20-2.22): a velocity
resolved in a rotating frame changes even at constant inertial velocity.
Here velocity is resolved in NED, which does not rotate with the body; the
body's rotation enters only through C_nb, which the attitude service
integrates, so the term is implicit and nothing is subtracted.  The earth's
rotation (7.3e-5 rad/s; Coriolis 2 Omega x v is 1.5e-3 m/s^2 at 10 m/s) and
transport rate are below the ADXL345's noise and bias and are neglected:
the project's flat-earth model (``shared.G0_M_S2``).

An IMU sample is the mean specific force over the interval ending at its
``t`` (what the simulator delivers and what a delta-v IMU gives), so it is
rotated with the attitude at the middle of that interval (``mid_quat``);
the velocity step is then exact for constant attitude, and the trapezoidal
position step is exact for constant acceleration within the interval.

The error model (``propagate``) is that of ``services.dr.kalman``'s state:
``a_n = f_n + f_n x psi + g_n`` with ``f_n = C_nb (f_b - b)`` (Groves 2013
ch. 14), the tilt error a first-order Gauss-Markov process of the
attitude's reported roll/pitch std, the yaw error as two consider states.
The filter (``services.dr.core``) and the tests call these same functions.
"""

from __future__ import annotations

import math

import numpy as np

from services.dr.kalman import BIAS, BIAS_TILT, N_STATES, POS, TILT, VEL, YAW, yaw_error_moments
from shared import G0_M_S2

G_N_M_S2 = np.array([0.0, 0.0, G0_M_S2])


def gravity_free_acc_n(C_nb: np.ndarray, f_b_m_s2: np.ndarray) -> np.ndarray:
    """Acceleration in NED (3,) m/s^2 from specific force f_b (3,) m/s^2 (thesis eq. 2.19).

    a_n = C_nb f_b + g_n: at rest f_n = -g_n and a_n = 0 (thesis eq. 2.18
    written the other way round: g_b = C_bn [0, 0, g]).
    """
    return C_nb @ f_b_m_s2 + G_N_M_S2


def mid_quat(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Attitude half-way between two nearby unit quaternions (normalised mean)."""
    q_b = q_b if float(np.dot(q_a, q_b)) >= 0.0 else -q_b
    q = q_a + q_b
    return q / np.linalg.norm(q)


def tilt_acc_n(x: np.ndarray, f_n: np.ndarray) -> np.ndarray:
    """Acceleration (3,) m/s^2 the tilt-error estimate ``x[TILT]`` adds: ``f_n x psi``."""
    psi_n, psi_e = x[TILT]
    return np.array([-f_n[2] * psi_e, f_n[2] * psi_n, f_n[0] * psi_e - f_n[1] * psi_n])


def offset_jacobian(x: np.ndarray, C_nb: np.ndarray, f_n: np.ndarray = -G_N_M_S2) -> np.ndarray:
    """d a_n / d [bias (3), tilt (2)]: (3, 5); ``[-(I - [psi x]) C_nb, [f_n x][:, :2]]``."""
    psi_n, psi_e = x[TILT]
    psi_x = np.array([[0.0, 0.0, psi_e], [0.0, 0.0, -psi_n], [-psi_e, psi_n, 0.0]])
    return np.hstack([-(C_nb - psi_x @ C_nb), np.array([[0.0, -f_n[2]], [f_n[2], 0.0],
                                                         [-f_n[1], f_n[0]]])])


def yaw_jacobian(a_n: np.ndarray) -> np.ndarray:
    """d (Rz(dpsi) a_n) / d [c, s]: (3, 2); ``Rz a = a + c [a_n, a_e, 0] + s [-a_e, a_n, 0]``."""
    return np.array([[a_n[0], -a_n[1]], [a_n[1], a_n[0]], [0.0, 0.0]])


def body_vel_yaw_jacobian(C_bn_rows: np.ndarray, vel_n_m_s: np.ndarray) -> np.ndarray:
    """d (rows of C_bn applied to v_n) / d [c, s]: (k, 2).

    With ``C_nb = Rz(dpsi) C_in``: ``C_bn v = C_in^T Rz(-dpsi) v``, and
    ``Rz(-dpsi) v = v + c [v_n, v_e, 0] + s [v_e, -v_n, 0]``.
    """
    v = vel_n_m_s
    return C_bn_rows @ np.array([[v[0], v[1]], [v[1], -v[0]], [0.0, 0.0]])


def propagate(x: np.ndarray, P: np.ndarray, dt: float, C_nb: np.ndarray, f_b: np.ndarray,
              att_std_rad, settings) -> np.ndarray:
    """One mechanisation step of state x (13,) and covariance P (13, 13), in place.

    C_nb (3, 3) mid-interval attitude, f_b (3,) m/s^2 mean specific force,
    att_std_rad (3,) the attitude's reported roll, pitch, yaw 1 sigma;
    settings: ``DrSettings``.  F and Q as in the module docstring.

    Returns the gravity-free acceleration a_n (3,) m/s^2 of the step.
    """
    s = settings
    v0 = x[VEL].copy()
    f_n = C_nb @ (f_b - x[BIAS])
    a_n = f_n + tilt_acc_n(x, f_n) + G_N_M_S2
    x[VEL] = v0 + a_n * dt
    x[POS] += 0.5 * (v0 + x[VEL]) * dt
    F = np.eye(N_STATES)
    F[POS, VEL] = np.eye(3) * dt
    J = offset_jacobian(x, C_nb, f_n)  # d a_n / d [bias, tilt]
    F[POS, BIAS_TILT] = 0.5 * dt * dt * J
    F[VEL, BIAS_TILT] = dt * J
    # The yaw error turns the horizontal specific force: Rz(dpsi) f_n.
    turn = yaw_jacobian(f_n)
    F[POS, YAW] = 0.5 * dt * dt * turn
    F[VEL, YAW] = dt * turn
    phi = math.exp(-dt / s.tilt_corr_time_s)
    F[TILT, TILT] = np.eye(2) * phi
    dv_var = np.full(3, (s.acc_noise_std_m_s2 * dt) ** 2)
    G = np.vstack([0.5 * dt * np.eye(3), np.eye(3)])  # (6, 3): dv into pos and vel
    Q = np.zeros((N_STATES, N_STATES))
    Q[0:6, 0:6] = G @ np.diag(dv_var) @ G.T
    Q[BIAS, BIAS] = np.eye(3) * s.acc_bias_rw_m_s2_rt_s ** 2 * dt
    Q[TILT, TILT] = np.diag(np.square(att_std_rad[:2])) * (1.0 - phi * phi)
    P[:] = F @ P @ F.T + Q
    follow_attitude_yaw_std(P, att_std_rad[2])
    return a_n


def follow_attitude_yaw_std(P: np.ndarray, yaw_std_rad: float):
    """Give the yaw consider states of P (in place) the moments of the attitude's yaw std.

    Each row and column is scaled by one factor (a congruence, so P stays
    positive semi-definite): the correlations the yaw error has built with
    velocity and position are kept, its size is the attitude's.  From zero
    variance (the start) each simply takes its moment.
    """
    for i, target in zip(range(YAW.start, YAW.stop), yaw_error_moments(yaw_std_rad)):
        var = P[i, i]
        if var <= 1e-300:
            P[i, :] = P[:, i] = 0.0
            P[i, i] = target
            continue
        k = math.sqrt(target / var)
        P[i, :] *= k
        P[:, i] *= k
