"""Float rotation helpers of the attitude filter's hot path.

Plain Python floats on 3-vectors and quaternions are several times faster
than numpy at this size; ``shared.frames`` is the numpy reference they are
tested against (``tests/test_attitude_eskf.py``).  Conventions as in
``shared``: ``q_nb = [w, x, y, z]`` rotating body vectors into NED, Euler
Z-Y-X.
"""

from __future__ import annotations

import math

_PI = math.pi


def quat_to_dcm(qw: float, qx: float, qy: float, qz: float) -> tuple:
    """C_nb as a row-major 9-tuple from a unit q_nb."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))


def rotvec_quat(rx: float, ry: float, rz: float) -> tuple:
    """Quaternion of the rotation vector (rad), exact (series below 1e-4 rad)."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-4:
        k = 0.5 - angle * angle / 48.0
        return (1.0 - angle * angle / 8.0, k * rx, k * ry, k * rz)
    k = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), k * rx, k * ry, k * rz)


def unit_product(p: tuple, q: tuple) -> tuple:
    """Hamilton product p * q of [w, x, y, z] tuples, renormalised."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    nw = pw * qw - px * qx - py * qy - pz * qz
    nx = pw * qx + px * qw + py * qz - pz * qy
    ny = pw * qy - px * qz + py * qw + pz * qx
    nz = pw * qz + px * qy - py * qx + pz * qw
    k = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return (nw * k, nx * k, ny * k, nz * k)


def quat_euler(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad of a unit q_nb; yaw in (-pi, pi]."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    sp = 2.0 * (qw * qy - qz * qx)
    pitch = math.asin(1.0 if sp > 1.0 else -1.0 if sp < -1.0 else sp)
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def euler_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """q_nb [w, x, y, z] (w >= 0) from Z-Y-X Euler angles (rad)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
         cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def euler_std(P: list, pitch: float, yaw: float, e: int = 0) -> tuple[float, float, float]:
    """1 sigma of (roll, pitch, yaw) from the NED attitude-error block ``P[e:e+3, e:e+3]``.

    With ``e' = Rz(yaw)^T eps``: ``d roll = e'_x / cos(pitch)``,
    ``d pitch = e'_y``, ``d yaw = e'_z + tan(pitch) e'_x`` (perturbing
    ``C_nb = Rz Ry Rx``).  Roll and yaw lose their meaning at pitch +-90 deg:
    their sigma is capped at pi there.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    P0, P1, P2 = P[e], P[e + 1], P[e + 2]
    pxx, pxy, pxz = P0[e], P0[e + 1], P0[e + 2]
    pyy, pyz, pzz = P1[e + 1], P1[e + 2], P2[e + 2]
    exx = c * c * pxx + 2.0 * c * s * pxy + s * s * pyy
    eyy = s * s * pxx - 2.0 * c * s * pxy + c * c * pyy
    exz = c * pxz + s * pyz
    cp = math.cos(pitch)
    cp2 = max(cp * cp, 1e-12)
    tp = math.sin(pitch) / math.sqrt(cp2)
    roll_var = exx / cp2
    yaw_var = pzz + 2.0 * tp * exz + tp * tp * exx
    return (min(math.sqrt(max(roll_var, 0.0)), _PI), math.sqrt(max(eyy, 0.0)),
            min(math.sqrt(max(yaw_var, 0.0)), _PI))
