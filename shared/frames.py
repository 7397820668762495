"""Rotations between the body frame (FRD) and NED (conventions: ``shared``).

Quaternions are ``[w, x, y, z]`` (Hamilton), ``q_nb`` rotating body vectors
into NED.  Euler angles are Z-Y-X: ``C_nb = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
All functions take and return numpy arrays (or floats); they are the
reference implementation that faster per-service code is tested against.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_pi(angle_rad):
    """Wrap to (-pi, pi]; a float gives a float (fast path), an array an array."""
    if isinstance(angle_rad, (float, int)):
        w = math.fmod(angle_rad + math.pi, TWO_PI)
        if w <= 0.0:
            w += TWO_PI
        return w - math.pi
    a = np.asarray(angle_rad, dtype=float)
    w = np.mod(a + math.pi, TWO_PI) - math.pi
    w = np.where(w == -math.pi, math.pi, w)
    return float(w) if w.ndim == 0 else w


def wrap_2pi(angle_rad):
    """Wrap to [0, 2*pi) (headings); a float gives a float, an array an array."""
    if isinstance(angle_rad, (float, int)):
        w = math.fmod(angle_rad, TWO_PI)
        if w < 0.0:
            w += TWO_PI
        return 0.0 if w >= TWO_PI else w
    w = np.mod(np.asarray(angle_rad, dtype=float), TWO_PI)
    w = np.where(w >= TWO_PI, 0.0, w)
    return float(w) if w.ndim == 0 else w


def skew(v) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == cross(a, b)``. v: (3,)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def quat_mult(p, q) -> np.ndarray:
    """Hamilton product ``p * q``; p, q: (4,) [w, x, y, z]."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ])


def quat_conj(q) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def quat_normalize(q) -> np.ndarray:
    """Unit quaternion with non-negative w (one representative of +-q)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q)
    return -q if q[0] < 0 else q


def quat_to_dcm(q) -> np.ndarray:
    """C_nb (3, 3) from q_nb (4,)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def dcm_to_quat(C) -> np.ndarray:
    """q_nb (4,) from C_nb (3, 3) (Shepperd's method, numerically safe)."""
    C = np.asarray(C, dtype=float)
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    cand = np.array([tr, C[0, 0], C[1, 1], C[2, 2]])
    i = int(np.argmax(cand))
    if i == 0:
        w = 0.5 * math.sqrt(1 + tr)
        q = [w, (C[2, 1] - C[1, 2]) / (4 * w), (C[0, 2] - C[2, 0]) / (4 * w),
             (C[1, 0] - C[0, 1]) / (4 * w)]
    elif i == 1:
        x = 0.5 * math.sqrt(1 + C[0, 0] - C[1, 1] - C[2, 2])
        q = [(C[2, 1] - C[1, 2]) / (4 * x), x, (C[0, 1] + C[1, 0]) / (4 * x),
             (C[0, 2] + C[2, 0]) / (4 * x)]
    elif i == 2:
        y = 0.5 * math.sqrt(1 - C[0, 0] + C[1, 1] - C[2, 2])
        q = [(C[0, 2] - C[2, 0]) / (4 * y), (C[0, 1] + C[1, 0]) / (4 * y), y,
             (C[1, 2] + C[2, 1]) / (4 * y)]
    else:
        z = 0.5 * math.sqrt(1 - C[0, 0] - C[1, 1] + C[2, 2])
        q = [(C[1, 0] - C[0, 1]) / (4 * z), (C[0, 2] + C[2, 0]) / (4 * z),
             (C[1, 2] + C[2, 1]) / (4 * z), z]
    return quat_normalize(q)


def euler_to_dcm(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """C_nb = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """q_nb (4,) from Z-Y-X Euler angles."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return quat_normalize([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def quat_to_euler(q) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad from q_nb; yaw in (-pi, pi]."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def rotvec_to_quat(phi) -> np.ndarray:
    """Quaternion of the rotation vector phi (3,) rad (exact, small-angle safe)."""
    phi = np.asarray(phi, dtype=float)
    angle = float(np.linalg.norm(phi))
    half = 0.5 * angle
    # sin(x)/x series below 1e-4 rad keeps full precision.
    k = 0.5 - angle * angle / 48.0 if angle < 1e-4 else math.sin(half) / angle
    return np.array([math.cos(half), k * phi[0], k * phi[1], k * phi[2]])


def quat_to_rotvec(q) -> np.ndarray:
    """Rotation vector (3,) rad of q (the shorter of +-q)."""
    q = quat_normalize(q)
    v = q[1:]
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return 2.0 * v
    return 2.0 * math.atan2(s, q[0]) / s * v


def angle_between(q_a, q_b) -> float:
    """Smallest rotation angle (rad) taking q_a to q_b."""
    d = abs(float(np.dot(quat_normalize(q_a), quat_normalize(q_b))))
    return 2.0 * math.acos(min(1.0, d))


def level_from_specific_force(f_b_m_s2) -> tuple[float, float]:
    """(roll, pitch) rad of a body at rest from its specific force f_b (3,) m/s^2.

    FRD, level at rest reads ``[0, 0, -g]``; ``f_b = -C_nb^T g_n`` gives
    ``roll = atan2(-f_y, -f_z)``, ``pitch = atan2(f_x, sqrt(f_y^2 + f_z^2))``:
    exact for any attitude but pitch +-90 deg (where roll is undefined).
    """
    fx, fy, fz = (float(v) for v in f_b_m_s2)
    return math.atan2(-fy, -fz), math.atan2(fx, math.hypot(fy, fz))
