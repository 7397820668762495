"""State layout of the DR filter and its gated update (on ``shared.kalman``).

State x (13,): position NED (m), velocity NED (m/s), accelerometer bias in
the body frame (m/s^2), the north and east components of the incoming
attitude's tilt error (rad): the true attitude is ``C_nb = (I - [psi x])
C_in`` with ``psi = [psi_n, psi_e, 0]`` (a small-angle attitude error,
Groves 2013 ch. 14), and its yaw error ``dpsi`` as two Schmidt "consider"
states ``c = cos(dpsi) - 1`` and ``s = sin(dpsi)`` (true ``C_nb = Rz(dpsi)
C_in``): a rotation of the horizontal by any angle, so that a yaw not yet
referenced to north (the attitude's yaw std about pi) makes the direction
of every horizontal acceleration unknown, not just slightly off.  They are
never corrected (their estimates stay 0); their variances are the second
moments of c and s for the attitude's reported yaw std at every step; what
they carry is the velocity and position uncertainty an uncertain yaw
causes, so that the gates of the velocity observations know about it and
GPS velocity rules the horizontal velocity while the yaw is unknown.
At rest a tilt error and a bias look
the same (``f_n x psi`` is ``g [-psi_e, psi_n, 0]``), so a zero-velocity
update learns their sum exactly; they separate when the heading changes
between stops, and a tilt error that grew during a leg shows as a velocity
error at its end that the zero-velocity update attributes to both.
"""

from __future__ import annotations

import math

import numpy as np

from shared.kalman import gain, innovation_covariance, joseph_update, test_ratio

POS = slice(0, 3)
VEL = slice(3, 6)
BIAS = slice(6, 9)
TILT = slice(9, 11)
BIAS_TILT = slice(6, 11)  # both together: the acceleration offset's states
YAW = slice(11, 13)  # the consider states [cos(dpsi) - 1, sin(dpsi)]
N_STATES = 13


def gated_update(x: np.ndarray, P: np.ndarray, innov: np.ndarray, H: np.ndarray, R: np.ndarray,
                 gate_chi2: float, consider=None) -> tuple:
    """Kalman update unless the innovation fails the chi-square gate.

    Parameters
    ----------
    x : (n,) state.  P : (n, n) covariance.
    innov : (m,) innovation, predicted - measured.
    H : (m, n) observation matrix.  R : (m, m) observation covariance.
    gate_chi2 : chi-square quantile for m degrees of freedom.
    consider : indices (or a slice) of states left uncorrected (their gain rows zeroed: a Schmidt
        "consider" update; the Joseph form keeps P right for that gain).

    Returns
    -------
    x, P : updated (unchanged when rejected; Joseph form, symmetrised).
    innov_var : (m,) diagonal of S = H P H^T + R.
    test_ratio : innov^T S^-1 innov / gate_chi2; below 1 fuses.
    fused : bool.
    """
    S = innovation_covariance(P, H, R)
    ratio = test_ratio(innov, S, gate_chi2)
    if not 0.0 <= ratio < 1.0:  # NaN, overflow and a non-positive S fail the gate too
        return x, P, np.diag(S).copy(), ratio, False
    K = gain(P, H, S)
    if consider is not None:
        K[consider] = 0.0
    return x - K @ innov, joseph_update(P, K, H, R), np.diag(S).copy(), ratio, True


def yaw_error_moments(yaw_std_rad: float) -> tuple[float, float]:
    """``(E[c^2], E[s^2])`` of ``c = cos(dpsi) - 1``, ``s = sin(dpsi)`` for dpsi ~ N(0, std^2).

    ``E[cos] = exp(-std^2/2)``, ``E[cos^2] = (1 + exp(-2 std^2))/2``: small std
    gives ``(3/4 std^4, std^2)``, a yaw unknown (std pi) about ``(1.49, 0.5)``.
    """
    v = yaw_std_rad * yaw_std_rad
    e2 = math.exp(-2.0 * v)
    return 0.5 * (1.0 + e2) - 2.0 * math.exp(-0.5 * v) + 1.0, 0.5 * (1.0 - e2)
