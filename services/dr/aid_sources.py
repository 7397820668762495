"""Dead reckoning's aid sources: each one a small unit returning ``(innov, H, R)``.

(pyins ``measurements.py``.)  ``innov`` is predicted minus measured; ``H``
is on the state of ``services.dr.kalman``.  The filter gates and fuses.
"""

from __future__ import annotations

import math

import numpy as np

from services.dr.kalman import N_STATES, VEL, YAW
from services.dr.mechanisation import body_vel_yaw_jacobian


def zero_velocity(vel_n_m_s: np.ndarray, std_m_s: float):
    """Zero-velocity update: z = 0, ``H = [0 I 0]``, ``R = std^2 I``: (3,), (3, 13), (3, 3)."""
    H = np.zeros((3, N_STATES))
    H[:, VEL] = np.eye(3)
    return vel_n_m_s.copy(), H, np.eye(3) * std_m_s ** 2


def receiver_velocity_std(fix: dict, speed_std_m_s: float, course_std_rad: float
                          ) -> tuple[float, float]:
    """(speed, course) 1 sigma of a fix: the receiver's own accuracies
    (``speed_acc_m_s``, ``course_acc_rad``: UBX, MAVLink) where it gives them,
    the settings' where not (NMEA)."""
    speed_acc, course_acc = fix.get("speed_acc_m_s"), fix.get("course_acc_rad")
    return (speed_acc if speed_acc else speed_std_m_s,
            course_acc if course_acc else course_std_rad)


def gps_velocity(vel_n_m_s: np.ndarray, speed_m_s: float, course_rad: float | None,
                 speed_std_m_s: float, course_std_rad: float, min_course_speed_m_s: float):
    """Horizontal velocity from GPS speed and course: (2,), (2, 13), (2, 2).

    ``vel_n_m_s`` is the filter's velocity at the fix time.  Course is the
    direction of horizontal velocity.  Below ``min_course_speed_m_s`` course
    is noise, and what the fix says is that horizontal velocity is within
    ``speed`` of zero.  ``speed_std_m_s`` and ``course_std_rad`` are the
    receiver's own accuracies when it reports them, else the settings'.
    """
    H = np.zeros((2, N_STATES))
    H[:, VEL] = np.eye(3)[:2]
    if course_rad is None or speed_m_s < min_course_speed_m_s:
        z = np.zeros(2)
        R = np.eye(2) * (speed_std_m_s ** 2 + speed_m_s ** 2)
    else:
        u = np.array([math.cos(course_rad), math.sin(course_rad)])  # along track
        w = np.array([-u[1], u[0]])  # cross track
        z = speed_m_s * u
        cross_var = speed_std_m_s ** 2 + (speed_m_s * course_std_rad) ** 2
        R = speed_std_m_s ** 2 * np.outer(u, u) + cross_var * np.outer(w, w)
    return vel_n_m_s[:2] - z, H, R


def odometer(vel_n_m_s: np.ndarray, C_nb: np.ndarray, speed_m_s: float, std_m_s: float):
    """Odometer speed along body x: (1,), (1, 13), (1, 1)."""
    H = np.zeros((1, N_STATES))
    H[0, VEL] = C_nb[:, 0]  # body x in NED: v_b,x = C_nb[:, 0] . v_n
    H[0, YAW] = body_vel_yaw_jacobian(C_nb[:, 0:1].T, vel_n_m_s)[0]
    return np.array([C_nb[:, 0] @ vel_n_m_s - speed_m_s]), H, np.array([[std_m_s ** 2]])


def non_holonomic(vel_n_m_s: np.ndarray, C_nb: np.ndarray, std_m_s: float):
    """Ground vehicle: zero lateral and vertical body velocity: (2,), (2, 13), (2, 2)."""
    C_bn_yz = C_nb.T[1:]
    H = np.zeros((2, N_STATES))
    H[:, VEL] = C_bn_yz
    H[:, YAW] = body_vel_yaw_jacobian(C_bn_yz, vel_n_m_s)
    return C_bn_yz @ vel_n_m_s, H, np.eye(2) * std_m_s ** 2
