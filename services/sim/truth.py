"""Exact, self-consistent ground truth of a simulated trajectory.

World model (the project's): flat earth, local NED about a fixed geodetic
origin, gravity a constant ``G0_M_S2`` straight down (``g_n = [0, 0, g]``),
no earth rate, no transport rate.  The earth magnetic field is a constant
NED vector (``shared.geomag`` at the origin; the named scenarios keep the
seed's Quito field ``QUITO_FIELD_N_UT``, which is WMM2025 there, rounded).

Magnetic disturbances are part of the world too (``Truth.magnets``: magnets
standing near the path, whose dipole field falls as 1/r^3;
``Truth.mag_attached``: magnets fixed to the vehicle, a body-frame field from
some time on; ``Truth.mag_boards``: which magnetometer board, and so which
hard and soft iron, is fitted from when).  ``mag_b_uT`` stays the earth
field alone, what a perfect calibration gives.

Sample k describes the interval (t[k-1], t[k]] the way the real sensors do:
behind their digital low-pass they AVERAGE, they do not point-sample (a
point-sampled vibrating rate aliases).  The two inertial quantities are
defined so that an ideal strapdown integrator reproduces the truth exactly
(to rounding) from them:

* ``gyr_b_rad_s[k] = rotvec(q[k-1]^-1 * q[k]) / dt``: the constant body
  rate that turns q[k-1] into q[k].  Coning is inside this definition, so
  ``q[k] = q[k-1] * exp(gyr[k] dt)`` holds exactly (Groves eq. 5.73, the
  rotation-vector attitude update).
* ``f_b_m_s2[k] = C_bn(q_mid) (v[k] - v[k-1]) / dt - C_bn(q_mid) g_n`` with
  ``q_mid = q[k-1] * exp(gyr[k] dt / 2)``, the attitude half way through the
  interval.  So ``v[k] = v[k-1] + (C_nb(q_mid) f_b[k] + g_n) dt`` exactly: the
  velocity increment is that of the mean specific force rotated with the
  mid-interval attitude (Groves eq. 5.84 without earth terms; the sculling
  correction is inside the definition).

Position is the exact integral of velocity (Simpson quadrature on a 4x finer
grid of the analytic velocity, plus the analytic vibration displacement), so
the trapezoidal rule ``p[k] = p[k-1] + (v[k-1] + v[k]) dt / 2`` recovers it to
well below a millimetre over a whole scenario.

The rotation helpers below are vectorised versions of ``shared.frames`` (same
conventions: ``[w, x, y, z]``, Hamilton, ``q_nb`` body to NED, Z-Y-X Euler);
they are tested against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Callable

import numpy as np

from shared import G0_M_S2

G_N_M_S2 = np.array([0.0, 0.0, G0_M_S2])
"""Gravity in NED (flat earth, constant magnitude G0_M_S2, down)."""

QUITO_ORIGIN_DEG_M = (-0.21, -78.49, 2800.0)
"""The seed thesis's place: Quito, lat deg, lon deg, alt m above mean sea level."""


def field_n_uT(horizontal_uT: float, declination_deg: float, inclination_deg: float) -> np.ndarray:
    """Earth field (3,) uT in NED from its horizontal intensity, declination
    (east of true north positive) and inclination (down positive)."""
    d, i = math.radians(declination_deg), math.radians(inclination_deg)
    return np.array([horizontal_uT * math.cos(d), horizontal_uT * math.sin(d),
                     horizontal_uT * math.tan(i)])


QUITO_FIELD_N_UT = field_n_uT(26.5, -5.0, 19.9)
"""Earth field at Quito (the seed's origin, 2800 m), NED uT: horizontal
26.5 uT, declination -5.0 deg, inclination +19.9 deg (about [26.40, -2.31,
9.59]): the main field for March 2026, rounded (``shared.geomag`` gives
[26.41, -2.30, 9.60]; tests/test_geomag.py holds them within 0.05 uT).  The
named scenarios keep it so their outputs stay what they were; every other
place takes ``shared.geomag.earth_field``."""

MU0_OVER_4PI_T_M_A = 1e-7
"""mu_0 / (4 pi), T m / A."""


@dataclass(frozen=True, eq=False)
class Magnet:
    """A magnetic dipole standing still: a magnet, a parked car, a steel post.

    pos_n_m : (3,) m
        Where it is, NED about the scenario's origin.
    moment_n_A_m2 : (3,) A m^2
        Its dipole moment in NED.
    """

    pos_n_m: np.ndarray
    moment_n_A_m2: np.ndarray

    def field_n_uT(self, pos_n_m: np.ndarray) -> np.ndarray:
        """Dipole field (M, 3) uT NED at positions (M, 3) m:
        B = mu0 / (4 pi) (3 r_hat (m . r_hat) - m) / |r|^3, r from the magnet."""
        r = np.asarray(pos_n_m, float) - self.pos_n_m
        dist = np.linalg.norm(r, axis=-1, keepdims=True)
        r_hat = r / dist
        m = self.moment_n_A_m2
        b_T = MU0_OVER_4PI_T_M_A * (3.0 * r_hat * (r_hat @ m)[..., None] - m) / dist ** 3
        return 1e6 * b_T


@dataclass(frozen=True)
class Segment:
    """One piece of a composed scenario, for reports: what, when, with what.

    kind : str
        e.g. "stand", "turn_in_place", "drive", "brake", "circuit",
        "gps_outage", "magnet_near" (see ``services.sim.scenarios``).
    t0_s, t1_s : float
        Truth time span (an instant for events such as a board swap).
    params : dict
        Its parameters, plain numbers and strings, units in the names.
    """

    kind: str
    t0_s: float
    t1_s: float
    params: dict = field(default_factory=dict)

    def shifted(self, dt_s: float) -> "Segment":
        return replace(self, t0_s=self.t0_s + dt_s, t1_s=self.t1_s + dt_s)

    def describe(self) -> str:
        args = ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                         for k, v in self.params.items())
        return f"{self.t0_s:7.1f}-{self.t1_s:7.1f} s  {self.kind}({args})"


# ---- vectorised rotations (conventions and reference: shared.frames) -------

def quat_mult(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) arrays [w, x, y, z]."""
    pw, px, py, pz = np.moveaxis(p, -1, 0)
    qw, qx, qy, qz = np.moveaxis(q, -1, 0)
    return np.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotvec_to_quat(phi: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) of rotation vectors phi (..., 3) rad (exact)."""
    angle = np.linalg.norm(phi, axis=-1)
    small = angle < 1e-4
    safe = np.where(small, 1.0, angle)
    # sin(x)/x series below 1e-4 rad keeps full precision.
    k = np.where(small, 0.5 - angle * angle / 48.0, np.sin(0.5 * safe) / safe)
    return np.concatenate([np.cos(0.5 * angle)[..., None], k[..., None] * phi], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) rad of unit quaternions (..., 4), the shorter of +-q."""
    q = np.where(q[..., :1] < 0.0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    small = s < 1e-12
    k = np.where(small, 2.0, 2.0 * np.arctan2(s, q[..., 0]) / np.where(small, 1.0, s))
    return k[..., None] * v


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """C_nb (..., 3, 3) from q_nb (..., 4)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def euler_to_quat(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """q_nb (..., 4) from Z-Y-X Euler angle arrays (not sign-normalised, so a
    continuous yaw gives a continuous quaternion)."""
    cr, sr = np.cos(0.5 * roll_rad), np.sin(0.5 * roll_rad)
    cp, sp = np.cos(0.5 * pitch_rad), np.sin(0.5 * pitch_rad)
    cy, sy = np.cos(0.5 * yaw_rad), np.sin(0.5 * yaw_rad)
    return np.stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ], axis=-1)


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """(..., 3) [roll, pitch, yaw] rad from q_nb (..., 4); yaw in (-pi, pi]."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
        np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0)),
        np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
    ], axis=-1)


def rotate(C: np.ndarray, v: np.ndarray) -> np.ndarray:
    """C @ v for stacks: C (..., 3, 3), v (..., 3)."""
    return np.einsum("...ij,...j->...i", C, v)


# ---- the truth record ------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Truth:
    """Ground truth of one scenario, sampled at the IMU rate.

    Attributes
    ----------
    imu_rate_hz : float
        Sample rate; ``dt = 1 / imu_rate_hz``.
    t_s : (N,) s
        Sample times, ``t_s[k] = t_s[0] + k dt``.
    pos_n_m, vel_n_m_s : (N, 3) m, m/s
        Position and velocity in NED at ``t_s``.
    q_nb : (N, 4)
        Attitude at ``t_s``, [w, x, y, z], body to NED, sign continuous.
    gyr_b_rad_s : (N, 3) rad/s
        Body rate over (t[k-1], t[k]]: see the module docstring.
    f_b_m_s2 : (N, 3) m/s^2
        Specific force over (t[k-1], t[k]]: see the module docstring.
    mag_n_uT : (3,) uT
        Earth field in NED.
    mag_b_uT : (N, 3) uT
        Earth field in body at ``t_s`` (no iron effects).
    origin_deg_m : (lat0_deg, lon0_deg, alt0_m)
        Geodetic origin of NED; alt0 in metres above mean sea level.
    stationary : (N,) bool
        True when the body did not move at all over (t[k-1], t[k]]: zero
        velocity at both ends and zero rotation.
    gps_outages : list of (t0_s, t1_s)
        The receiver has no fix for t0 <= t < t1.
    gps_glitches : list of (t0_s, t1_s, offset_n_m)
        Reported positions are off by ``offset_n_m`` (3,) m for t0 <= t < t1.
    scenario : str
        Name of the scenario that made it.
    magnets : list of Magnet
        Magnets standing near the path (their field: ``mag_near_b_uT``).
    mag_attached : list of (t0_s, field_b_uT)
        A magnet fixed to the vehicle from t0 on: its field (3,) uT in body
        adds to what the magnetometer reads, as hard iron does (cumulative).
    mag_boards : list of (t0_s, board)
        From t0 on the magnetometer is that of board ``board`` (int; 0, the
        default before any entry, is the seed's own board): its hard and
        soft iron are drawn for that board (``services.sim.sensors``).
    segments : list of Segment
        What the scenario does when (composed scenarios; empty otherwise).
    vehicle : str
        "ground", "air" or "" (the named scenarios say it by their name).
    """

    imu_rate_hz: float
    t_s: np.ndarray
    pos_n_m: np.ndarray
    vel_n_m_s: np.ndarray
    q_nb: np.ndarray
    gyr_b_rad_s: np.ndarray
    f_b_m_s2: np.ndarray
    mag_n_uT: np.ndarray
    mag_b_uT: np.ndarray
    origin_deg_m: tuple[float, float, float]
    stationary: np.ndarray
    gps_outages: list = field(default_factory=list)
    gps_glitches: list = field(default_factory=list)
    scenario: str = ""
    magnets: list = field(default_factory=list)
    mag_attached: list = field(default_factory=list)
    mag_boards: list = field(default_factory=list)
    segments: list = field(default_factory=list)
    vehicle: str = ""

    @property
    def dt_s(self) -> float:
        return 1.0 / self.imu_rate_hz

    @property
    def mag_declination_rad(self) -> float:
        """True declination of the earth field, east of true north positive."""
        return math.atan2(self.mag_n_uT[1], self.mag_n_uT[0])

    @property
    def mag_inclination_rad(self) -> float:
        """True inclination (dip) of the earth field, down positive."""
        return math.atan2(self.mag_n_uT[2], math.hypot(self.mag_n_uT[0], self.mag_n_uT[1]))

    @property
    def mag_total_uT(self) -> float:
        return float(np.linalg.norm(self.mag_n_uT))

    @cached_property
    def mag_near_n_uT(self) -> np.ndarray:
        """(N, 3) uT NED: the field of ``magnets`` at the vehicle (earth field excluded)."""
        out = np.zeros((len(self), 3))
        for magnet in self.magnets:
            out += magnet.field_n_uT(self.pos_n_m)
        return out

    @cached_property
    def mag_near_b_uT(self) -> np.ndarray:
        """(N, 3) uT: ``mag_near_n_uT`` in body axes."""
        if not self.magnets:
            return np.zeros((len(self), 3))
        return rotate(np.swapaxes(quat_to_dcm(self.q_nb), -1, -2), self.mag_near_n_uT)

    @cached_property
    def mag_attached_b_uT(self) -> np.ndarray:
        """(N, 3) uT body: the field of the magnets attached so far."""
        out = np.zeros((len(self), 3))
        for t0, field_b in self.mag_attached:
            out[self.t_s >= t0] += field_b
        return out

    @cached_property
    def mag_board(self) -> np.ndarray:
        """(N,) int: the magnetometer board fitted at each sample (see ``mag_boards``)."""
        out = np.zeros(len(self), dtype=np.int64)
        for t0, board in sorted(self.mag_boards, key=lambda e: e[0]):
            out[self.t_s >= t0] = board
        return out

    @property
    def euler_rad(self) -> np.ndarray:
        """(N, 3) [roll, pitch, yaw] rad."""
        return quat_to_euler(self.q_nb)

    def __len__(self) -> int:
        return len(self.t_s)


Motion = Callable[[np.ndarray], np.ndarray]


def build_truth(scenario: str, imu_rate_hz: float, n_samples: int, *,
                vel_smooth: Motion, q_nb: Motion,
                vibration: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                mag_n_uT, origin_deg_m, gps_outages=(), gps_glitches=(),
                substeps: int = 4, **events) -> Truth:
    """Sample analytic motion into a ``Truth`` (see the module docstring).

    Parameters
    ----------
    vel_smooth : t (M,) s -> (M, 3) m/s
        Smooth NED velocity whose integral is the position (starting at 0).
    q_nb : t (M,) s -> (M, 4)
        Attitude, continuous in sign.
    vibration : t (M,) s -> ((M, 3) m, (M, 3) m/s)
        Analytic displacement and velocity added on top.
    substeps : int
        Even number of Simpson sub-intervals per sample interval.
    events
        ``magnets``, ``mag_attached``, ``mag_boards``, ``segments``,
        ``vehicle``: passed on to the ``Truth`` (see there).
    """
    dt = 1.0 / imu_rate_hz
    # Sample -1 (one interval before the start) defines the first interval.
    k = np.arange(-1, n_samples)
    t_ext = k * dt
    q_ext = q_nb(t_ext)
    d_pos, d_vel = vibration(t_ext)
    vel_ext = vel_smooth(t_ext) + d_vel

    # Position: Simpson's rule on each interval of the smooth velocity.
    h = dt / substeps
    t_fine = np.arange(-substeps, (n_samples - 1) * substeps + 1) * h
    v_fine = vel_smooth(t_fine)
    w = np.ones(substeps)
    w[1::2], w[2::2] = 4.0, 2.0
    seg = v_fine[:-1].reshape(n_samples, substeps, 3)
    incr = (h / 3.0) * (np.einsum("j,kjd->kd", w, seg) + v_fine[substeps::substeps])
    pos = np.concatenate([np.zeros((1, 3)), np.cumsum(incr, axis=0)])
    pos -= pos[1]  # the scenario starts at the origin
    pos_ext = pos + d_pos

    dq = quat_mult(quat_conj(q_ext[:-1]), q_ext[1:])
    gyr = quat_to_rotvec(dq) / dt
    q_mid = quat_mult(q_ext[:-1], rotvec_to_quat(0.5 * dt * gyr))
    C_bn_mid = np.swapaxes(quat_to_dcm(q_mid), -1, -2)
    f_b = rotate(C_bn_mid, np.diff(vel_ext, axis=0) / dt - G_N_M_S2)

    q = q_ext[1:]
    mag_n = np.asarray(mag_n_uT, dtype=float)
    mag_b = rotate(np.swapaxes(quat_to_dcm(q), -1, -2), mag_n)
    still = ((np.abs(vel_ext[:-1]).max(axis=1) == 0.0) & (np.abs(vel_ext[1:]).max(axis=1) == 0.0)
             & (np.abs(gyr).max(axis=1) == 0.0))
    return Truth(
        imu_rate_hz=float(imu_rate_hz), t_s=t_ext[1:], pos_n_m=pos_ext[1:], vel_n_m_s=vel_ext[1:],
        q_nb=q, gyr_b_rad_s=gyr, f_b_m_s2=f_b, mag_n_uT=mag_n, mag_b_uT=mag_b,
        origin_deg_m=tuple(float(x) for x in origin_deg_m), stationary=still,
        gps_outages=[tuple(map(float, o)) for o in gps_outages],
        gps_glitches=[(float(a), float(b), np.asarray(off, float)) for a, b, off in gps_glitches],
        scenario=scenario, **{k: list(v) if k != "vehicle" else v for k, v in events.items()})


def continued(truth: Truth, after: Truth) -> Truth:
    """``truth`` run again starting where ``after`` ended (the board's loop).

    Scenarios start and end at rest and level, so rotating the whole run
    about the vertical by the yaw change and translating it to the end
    position joins the two without a jump: body-frame rates and specific
    force are unchanged, NED quantities are rotated, the body field is
    recomputed, times continue one sample interval after ``after``.
    """
    yaw_turn = float(after.euler_rad[-1, 2] - truth.euler_rad[0, 2])
    q_turn = np.array([math.cos(0.5 * yaw_turn), 0.0, 0.0, math.sin(0.5 * yaw_turn)])
    C_turn = quat_to_dcm(q_turn)
    q = quat_mult(q_turn, truth.q_nb)
    if float(np.dot(q[0], after.q_nb[-1])) < 0.0:
        q = -q
    pos = rotate(C_turn, truth.pos_n_m - truth.pos_n_m[0]) + after.pos_n_m[-1]
    t0 = after.t_s[-1] + after.dt_s - truth.t_s[0]
    # Magnets standing near the path turn and move with it (so their field in
    # body is unchanged); events keep their place in the run.
    magnets = [Magnet(rotate(C_turn, m.pos_n_m - truth.pos_n_m[0]) + after.pos_n_m[-1],
                      rotate(C_turn, m.moment_n_A_m2)) for m in truth.magnets]
    return replace(
        truth, t_s=truth.t_s + t0, pos_n_m=pos, vel_n_m_s=rotate(C_turn, truth.vel_n_m_s),
        q_nb=q, mag_b_uT=rotate(np.swapaxes(quat_to_dcm(q), -1, -2), truth.mag_n_uT),
        gps_outages=[(a + t0, b + t0) for a, b in truth.gps_outages],
        gps_glitches=[(a + t0, b + t0, off) for a, b, off in truth.gps_glitches],
        magnets=magnets, mag_attached=[(a + t0, f) for a, f in truth.mag_attached],
        mag_boards=[(a + t0, b) for a, b in truth.mag_boards],
        segments=[seg.shifted(t0) for seg in truth.segments])


def at_rest(after: Truth, duration_s: float) -> Truth:
    """The final state of ``after`` held still for ``duration_s``, continuing
    its times (what the board sends once a scenario ends without looping):
    the magnets near it stay, as do those attached and the board fitted."""
    q_end = after.q_nb[-1]
    zero3 = lambda t: np.zeros((len(t), 3))  # noqa: E731
    p_end = after.pos_n_m[-1]
    attached = after.mag_attached_b_uT[-1]
    rest = build_truth(
        after.scenario, after.imu_rate_hz, max(1, int(round(duration_s * after.imu_rate_hz))),
        vel_smooth=zero3, q_nb=lambda t: np.broadcast_to(q_end, (len(t), 4)).copy(),
        vibration=lambda t: (zero3(t), zero3(t)), mag_n_uT=after.mag_n_uT,
        origin_deg_m=after.origin_deg_m, vehicle=after.vehicle,
        magnets=[Magnet(m.pos_n_m - p_end, m.moment_n_A_m2) for m in after.magnets],
        mag_attached=[(0.0, attached)] if np.any(attached) else [],
        mag_boards=[(0.0, int(after.mag_board[-1]))] if after.mag_board[-1] else [])
    return continued(rest, after)
