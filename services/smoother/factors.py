"""The smoother's own factors (GTSAM ``CustomFactor``), with their analytic Jacobians.

Residual = predicted - measured.  Pose3 tangents are GTSAM's [dtheta, dp]
in the body frame.  ``tests/test_smoother_core.py`` checks every Jacobian
against central differences.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from shared.frames import skew, wrap_pi


def gauss_markov_factor(key_a: int, key_b: int, a, std_m) -> gtsam.CustomFactor:
    """``g_b = a g_a + w``, ``w ~ N(0, diag(std_m^2))``: one step of a first-order
    Gauss-Markov process between two (3,) vector states; ``a`` a float or (3,)
    per axis."""
    a = np.broadcast_to(np.asarray(a, float), (3,))
    jac_a = -np.diag(a)

    def error(this, values, H):
        if H is not None:
            H[0] = jac_a
            H[1] = np.eye(3)
        return values.atVector(key_b) - a * values.atVector(key_a)
    return gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(np.asarray(std_m, float)),
                              [key_a, key_b], error)


def gps_bias_factor(key_x: int, key_g: int, pos_n_m, lever_b_m, noise) -> gtsam.CustomFactor:
    """A fix ``pos_n_m`` (3,) NED m of the antenna at ``p + C_nb l`` (pose ``key_x``,
    lever arm ``lever_b_m`` (3,) body m) plus the receiver's slow error ``key_g``
    (3,) NED m; residual = predicted - measured.  Jacobian wrt the Pose3 tangent
    [dtheta, dp] (body) is [-C_nb [l]x, C_nb], wrt the error the identity."""
    pos_n_m = np.asarray(pos_n_m, float)
    lever_b_m = np.asarray(lever_b_m, float)

    def error(this, values, H):
        pose = values.atPose3(key_x)
        C_nb = pose.rotation().matrix()
        if H is not None:
            H[0] = np.hstack([-C_nb @ skew(lever_b_m), C_nb])
            H[1] = np.eye(3)
        return pose.translation() + C_nb @ lever_b_m + values.atVector(key_g) - pos_n_m
    return gtsam.CustomFactor(noise, [key_x, key_g], error)


def yaw_of(C_nb: np.ndarray) -> float:
    """Yaw (rad, the heading of body x) of a body-to-NED DCM."""
    return math.atan2(C_nb[1, 0], C_nb[0, 0])


def yaw_jacobian(C_nb: np.ndarray) -> np.ndarray:
    """(1, 6) Jacobian of ``yaw_of`` wrt the Pose3 tangent [dtheta, dp] (body):
    C_nb Exp(dtheta) moves the first column of C_nb by C_nb [0, dtheta_z, -dtheta_y]."""
    c00, c10 = C_nb[0, 0], C_nb[1, 0]
    n = c00 * c00 + c10 * c10
    return np.array([[0.0, (c10 * C_nb[0, 2] - c00 * C_nb[1, 2]) / n,
                      (c00 * C_nb[1, 1] - c10 * C_nb[0, 1]) / n, 0.0, 0.0, 0.0]])


def heading_factor(key_x: int, yaw_rad: float, noise) -> gtsam.CustomFactor:
    """The yaw of pose ``key_x`` measured (a compass heading, true north, rad);
    residual = predicted - measured, wrapped to [-pi, pi)."""
    def error(this, values, H):
        C_nb = values.atPose3(key_x).rotation().matrix()
        if H is not None:
            H[0] = yaw_jacobian(C_nb)
        return np.array([wrap_pi(yaw_of(C_nb) - yaw_rad)])
    return gtsam.CustomFactor(noise, [key_x], error)
