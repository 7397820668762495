"""Magnetometer calibration: the model, the fits, their quality figures.

Pure numpy; no I/O.  Frames and units follow ``shared``: body FRD, uT.

Model (hard and soft iron)
    The sensor reads ``m_raw = W @ m_b + b`` with ``m_b`` the earth field in
    the body frame, ``b`` the hard-iron offset (uT) and ``W`` the soft-iron
    distortion (scale factors, non-orthogonality, induced fields).  The
    calibration is its inverse, ``m_cal = A @ (m_raw - b)`` with ``A``
    symmetric (``A = W^-1`` up to a rotation: a rotation of the whole
    sensor is indistinguishable from a misalignment, and the symmetric choice
    is the one that changes the sensor axes least).

Fits
    ``fit_ellipsoid``: find ``b``, symmetric ``A``, field strength ``F`` so
        that ``|A (m - b)| = F`` for every sample (the raw samples lie on an
        ellipsoid).  Given the down direction ``d_b`` of each sample (from
        roll and pitch), it also fits the constant vertical component
        ``V = d_b . A (m - b)`` (the inclination of the earth field does
        not change while the vehicle turns).  Level turns alone trace only a
        ring on the ellipsoid and leave the 3D fit under-determined; the
        vertical-component rows and weak priors (``A`` near identity, ``b``
        near zero) make it converge, with the z axis pinned by the expected
        field strength.  Solved by Levenberg-Marquardt.
    ``fit_planar``: the thesis's planar calibration (seed notes 5.1.3,
        annex A): the x-y field traced while turning flat is an offset,
        stretched, rotated ellipse; its centre ``(h, k)``, semi-axes ``A``,
        ``B`` (uT) and axis angle map it back onto a circle.  The z axis is
        left as measured.
    ``fit_sphere`` (plain least-squares sphere: hard iron only) and
        ``fit_minmax`` (hard iron from the per-axis min/max) are what a user
        would pick otherwise; the benchmark compares against them.

Quality figures (``Quality``)
    ``coverage``: fraction of ``N_SPHERE_BINS`` equal-area direction bins on
    the sphere hit by the calibrated field directions (1 = every direction
    seen).  ``heading_coverage``: fraction of ``N_HEADING_BINS`` 10-degree
    heading sectors hit (what a compass needs).  ``residual_rms_uT``: rms of
    ``|m_cal| - F`` (planar: of the horizontal radius).  ``cond``: condition
    number of the data Jacobian with each parameter scaled by its prior
    spread (large: the data alone leave some parameter undetermined and the
    prior decides it, as for the z axis in level turns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

METHODS = ("ellipsoid", "planar", "sphere", "minmax", "manual", "identity")
SOURCES = ("auto", "manual", "file")
N_SPHERE_BINS = 100
N_HEADING_BINS = 36
COND_MAX = 1e12  # reported condition numbers are capped: messages carry no inf


class CalibrationError(ValueError):
    """A calibration that cannot be used (singular, non-finite, incomplete)."""


@dataclass(frozen=True)
class Quality:
    """Figures of merit of a fit (see module docstring); None when unknown."""

    coverage: float | None = None
    heading_coverage: float | None = None
    residual_rms_uT: float | None = None
    cond: float | None = None
    n_samples: int | None = None


@dataclass(frozen=True)
class Planar:
    """The thesis's planar ellipse (seed notes 5.1.3).

    a_uT, b_uT: semi-axes of the raw x-y ellipse; h_uT, k_uT: its centre
    (x, y); angle_rad: direction of the ``a`` axis from body x towards body
    y (the thesis's HMI has no rotation: 0).
    """

    a_uT: float
    b_uT: float
    h_uT: float
    k_uT: float
    angle_rad: float = 0.0


@dataclass(frozen=True)
class Calibration:
    """``m_cal = soft_iron @ (m_raw - hard_iron_b_uT)``.

    hard_iron_b_uT: (3,) uT, body frame.  soft_iron: (3, 3).  field_uT:
    expected magnitude of the calibrated field (planar: of its horizontal
    part).  inclination_rad: expected dip of the calibrated field below the
    horizontal (positive down), None when not fitted.  planar: the planar
    parameters when ``method == "planar"``.
    """

    hard_iron_b_uT: np.ndarray
    soft_iron: np.ndarray
    field_uT: float
    method: str
    source: str
    inclination_rad: float | None = None
    planar: Planar | None = None
    quality: Quality = field(default_factory=Quality)

    def __post_init__(self):
        b = np.asarray(self.hard_iron_b_uT, dtype=float).reshape(3)
        A = np.asarray(self.soft_iron, dtype=float).reshape(3, 3)
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(A))):
            raise CalibrationError("non-finite hard or soft iron")
        if abs(np.linalg.det(A)) < 1e-6 or np.linalg.cond(A) > 1e3:
            raise CalibrationError("soft-iron matrix is singular")
        if not (math.isfinite(self.field_uT) and self.field_uT > 0):
            raise CalibrationError(f"field_uT must be > 0, got {self.field_uT!r}")
        if self.method not in METHODS:
            raise CalibrationError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.source not in SOURCES:
            raise CalibrationError(f"source must be one of {SOURCES}, got {self.source!r}")
        object.__setattr__(self, "hard_iron_b_uT", b)
        object.__setattr__(self, "soft_iron", A)
        # plain floats for apply_one, the per-sample path
        object.__setattr__(self, "_b", tuple(float(v) for v in b))
        object.__setattr__(self, "_A", tuple(float(v) for v in A.ravel()))

    def apply_one(self, mag_raw_uT) -> tuple[float, float, float]:
        """``apply`` for one sample (3,), in plain floats (the per-sample path)."""
        b0, b1, b2 = self._b
        a = self._A
        x, y, z = mag_raw_uT[0] - b0, mag_raw_uT[1] - b1, mag_raw_uT[2] - b2
        return (a[0] * x + a[1] * y + a[2] * z, a[3] * x + a[4] * y + a[5] * z,
                a[6] * x + a[7] * y + a[8] * z)

    def apply(self, mag_raw_uT: np.ndarray) -> np.ndarray:
        """Calibrated field; mag_raw_uT (3,) or (N, 3) uT body -> same shape."""
        return (np.asarray(mag_raw_uT, dtype=float) - self.hard_iron_b_uT) @ self.soft_iron.T

    def residual_rms_uT(self, mag_raw_uT: np.ndarray) -> float:
        """rms of the calibrated magnitude (planar: horizontal) minus field_uT."""
        m = self.apply(mag_raw_uT)
        r = np.linalg.norm(m[:, :2] if self.method == "planar" else m, axis=1) - self.field_uT
        return float(np.sqrt(np.mean(r * r)))


def planar_calibration(p: Planar, source: str, quality: Quality = Quality()) -> Calibration:
    """The 3D calibration equivalent to planar parameters ``p``.

    x-y: ``r0 R diag(1/a, 1/b) R^T ([x, y] - [h, k])`` with ``R`` the rotation
    by ``angle_rad`` and ``r0 = sqrt(a b)`` (the circle keeps the ellipse's
    area, so the calibrated field stays in uT); z is left as measured.
    """
    if not (p.a_uT > 0 and p.b_uT > 0):
        raise CalibrationError("planar semi-axes A and B must be > 0")
    c, s = math.cos(p.angle_rad), math.sin(p.angle_rad)
    R = np.array([[c, -s], [s, c]])
    r0 = math.sqrt(p.a_uT * p.b_uT)
    A = np.eye(3)
    A[:2, :2] = r0 * R @ np.diag([1.0 / p.a_uT, 1.0 / p.b_uT]) @ R.T
    return Calibration(np.array([p.h_uT, p.k_uT, 0.0]), A, r0, "planar", source,
                       planar=p, quality=quality)


# ---- coverage -------------------------------------------------------------

def _fibonacci_sphere(n: int) -> np.ndarray:
    """n (n, 3) nearly equal-area unit vectors."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


_SPHERE_BINS = _fibonacci_sphere(N_SPHERE_BINS)


def sphere_coverage(mag_cal_uT: np.ndarray) -> float:
    """Fraction of direction bins hit; mag_cal_uT (N, 3) calibrated field."""
    u = mag_cal_uT / np.linalg.norm(mag_cal_uT, axis=1, keepdims=True)
    hit = np.unique(np.argmax(u @ _SPHERE_BINS.T, axis=1))
    return hit.size / N_SPHERE_BINS


def heading_coverage(heading_rad: np.ndarray) -> float:
    """Fraction of 10-degree heading sectors hit; heading_rad (N,)."""
    k = np.floor(np.mod(heading_rad, 2 * math.pi) / (2 * math.pi) * N_HEADING_BINS)
    return np.unique(k.astype(int) % N_HEADING_BINS).size / N_HEADING_BINS


def level_field(mag_b_uT: np.ndarray, down_b: np.ndarray) -> np.ndarray:
    """Field in the level frame (x north-ish, y east-ish, z down).

    mag_b_uT (N, 3) body field; down_b (N, 3) unit down direction in body.
    The level frame's z is ``down_b``; its x is body x projected on the
    horizontal plane (the yaw-free frame ``Ry(pitch) Rx(roll)`` of ZYX Euler
    angles).  Returns (N, 3).
    """
    x = np.array([1.0, 0.0, 0.0]) - down_b[:, :1] * down_b
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(down_b, x)
    return np.column_stack([np.sum(x * mag_b_uT, 1), np.sum(y * mag_b_uT, 1),
                            np.sum(down_b * mag_b_uT, 1)])


def _heading_of(mag_cal_uT: np.ndarray, down_b: np.ndarray | None) -> np.ndarray:
    if down_b is None:
        return np.arctan2(-mag_cal_uT[:, 1], mag_cal_uT[:, 0])
    h = level_field(mag_cal_uT, down_b)
    return np.arctan2(-h[:, 1], h[:, 0])


# ---- the 3D fit -----------------------------------------------------------

@dataclass(frozen=True)
class EllipsoidPrior:
    """Spread of the priors that keep the fit determined (1 sigma).

    soft_iron_std: of each element of A about the identity (soft iron of
        a board magnetometer is a few to ~15 %; this prior is what holds the
        z axis of level turns, which the data leave free).
    hard_iron_std_uT: of each element of b about zero.
    field_std_uT: of F about the expected field (used when one is given).
    mag_noise_uT: of a raw sample (weights the magnitude rows).
    vertical_noise_uT: of the vertical component (weights the rows with
        the down direction: covers roll and pitch errors of 2-4 deg at
        30-50 uT, as an attitude filter shows during accelerations; at 1 uT
        such errors, correlated with the turns, pulled the free z axis of
        a level-turn fit off by 75 % in the simulated rover).
    """

    soft_iron_std: float = 0.15
    hard_iron_std_uT: float = 100.0
    field_std_uT: float = 2.0
    mag_noise_uT: float = 0.5
    vertical_noise_uT: float = 2.0


_SYM = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_B, _A, _F, _V = slice(0, 3), slice(3, 9), 9, 10  # parameter vector layout


def _unpack(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    A = np.empty((3, 3))
    for v, (i, j) in zip(p[_A], _SYM):
        A[i, j] = A[j, i] = v
    return p[_B], A


def _residuals(p, mag, down, prior: EllipsoidPrior, field0_uT, data_only=False):
    """Weighted residuals of the ellipsoid fit (rows: data, then priors).

    With down directions, each sample gives two rows in the level frame:
    horizontal radius minus ``Bh = sqrt(F^2 - V^2)`` and vertical component
    minus ``V``.  Without, one row: magnitude minus ``F``.  Each data row is
    divided by the norm of its gradient with respect to the raw sample
    (Sampson's first-order distance), so it is in raw uT whatever ``A`` is:
    plain calibrated-space rows would reward shrinking ``A`` along a
    direction the data do not determine, which shrinks the noise with it
    (the z axis of level turns is exactly such a case).
    """
    b, A = _unpack(p)
    u = (mag - b) @ A.T
    F, V = p[_F], p[_V]
    if down is None:
        norm_u = np.linalg.norm(u, axis=1)
        g = np.linalg.norm((u / norm_u[:, None]) @ A, axis=1)
        rows = [(norm_u - F) / g / prior.mag_noise_uT]
    else:
        z = np.sum(down * u, axis=1)
        horiz_b = u - z[:, None] * down
        horiz = np.linalg.norm(horiz_b, axis=1)
        g_h = np.linalg.norm((horiz_b / np.maximum(horiz, 1e-9)[:, None]) @ A, axis=1)
        g_z = np.linalg.norm(down @ A, axis=1)
        bh = math.sqrt(max(F * F - V * V, 1e-6))
        rows = [(horiz - bh) / g_h / prior.mag_noise_uT, (z - V) / g_z / prior.vertical_noise_uT]
    if not data_only:
        a_eye = np.array([1.0 if i == j else 0.0 for i, j in _SYM])
        rows += [p[_B] / prior.hard_iron_std_uT, (p[_A] - a_eye) / prior.soft_iron_std]
        if field0_uT is not None:
            rows.append(np.array([(F - field0_uT) / prior.field_std_uT]))
    return np.concatenate(rows)


def _jacobian(fun, p: np.ndarray) -> np.ndarray:
    """Central differences (parameters are uT or near 1: one step size fits)."""
    cols = []
    for k in range(p.size):
        h = 1e-5 * (1.0 + abs(p[k]))
        dp = np.zeros_like(p)
        dp[k] = h
        cols.append((fun(p + dp) - fun(p - dp)) / (2 * h))
    return np.column_stack(cols)


def _levenberg_marquardt(fun, p0: np.ndarray, iterations: int = 60) -> np.ndarray:
    p, lam = p0.copy(), 1e-3
    r = fun(p)
    cost = r @ r
    for _ in range(iterations):
        J = _jacobian(fun, p)
        g = J.T @ r
        N = J.T @ J
        while True:
            step = np.linalg.solve(N + lam * np.diag(np.diag(N) + 1e-12), -g)
            r_new = fun(p + step)
            cost_new = r_new @ r_new
            if cost_new < cost:
                p, r, lam = p + step, r_new, max(lam / 3, 1e-9)
                break
            lam *= 4
            if lam > 1e9:
                return p
        if cost - cost_new < 1e-10 * (1 + cost):
            break
        cost = cost_new
    return p


def fit_ellipsoid(mag_raw_uT: np.ndarray, down_b: np.ndarray | None = None,
                  field_uT: float | None = None, prior: EllipsoidPrior = EllipsoidPrior(),
                  source: str = "auto") -> Calibration:
    """Hard and soft iron by an ellipsoid fit (module docstring).

    Parameters
    ----------
    mag_raw_uT : (N, 3) raw field, body frame, uT.
    down_b : (N, 3) unit down direction in the body frame per sample (from
        roll and pitch: ``[-sin(pitch), sin(roll) cos(pitch), cos(roll)
        cos(pitch)]``), or None.
    field_uT : expected earth-field strength (uT), or None to fit it (the
        scale of ``A`` is then set by its prior).
    """
    mag = np.asarray(mag_raw_uT, dtype=float)
    down = None if down_b is None else np.asarray(down_b, dtype=float)
    if mag.ndim != 2 or mag.shape[1] != 3 or mag.shape[0] < 12:
        raise CalibrationError("an ellipsoid fit needs at least 12 samples (N, 3)")
    # Start from the min-max centre on axes the samples sweep widely, from
    # the prior (zero) on the others: level turns leave z nearly constant,
    # and starting there at zero puts the vertical component on the side of
    # the raw reading (the right hemisphere) rather than on its mirror image.
    span = mag.max(axis=0) - mag.min(axis=0)
    b0 = np.where(span > 0.5 * span.max(), 0.5 * (mag.max(axis=0) + mag.min(axis=0)), 0.0)
    r0 = float(np.median(np.linalg.norm(mag - b0, axis=1)))
    f0 = field_uT if field_uT is not None else r0
    p0 = np.concatenate([b0, f0 / r0 * np.array([1.0, 0, 0, 1.0, 0, 1.0]), [f0, 0.0]])
    p0[_V] = 0.0 if down is None else float(np.median(np.sum(down * (mag - b0), 1))) * f0 / r0
    keep = np.ones(len(mag), dtype=bool)
    for _ in range(2):  # fit, drop outliers (> 4 robust sigma), refit
        m, d = mag[keep], None if down is None else down[keep]
        p = _levenberg_marquardt(lambda q, m=m, d=d: _residuals(q, m, d, prior, field_uT), p0)
        b, A = _unpack(p)
        res = np.abs(np.linalg.norm((mag - b) @ A.T, axis=1) - p[_F])
        sigma = 1.4826 * float(np.median(res)) + 1e-3
        new_keep = res < 4 * sigma
        if new_keep.all() or new_keep.sum() < 12:
            break
        keep, p0 = new_keep, p
    m, d = mag[keep], None if down is None else down[keep]
    J = _jacobian(lambda q: _residuals(q, m, d, prior, field_uT, data_only=True), p)
    # F is left out: with it the data rows have an exact scale degeneracy
    # (the expected field strength, not the data, sets the scale).
    scale = np.array([prior.hard_iron_std_uT] * 3 + [prior.soft_iron_std] * 6 + [f0, f0])
    cols = list(range(9)) + ([_V] if down is not None else [])
    Js = J[:, cols] * scale[cols]
    sv = np.linalg.svd(Js, compute_uv=False)
    cond = COND_MAX if sv[-1] <= sv[0] / COND_MAX else float(sv[0] / sv[-1])
    b, A = _unpack(p)
    m_cal = (m - b) @ A.T
    F = float(p[_F])
    inclination = None if down is None else math.asin(max(-1.0, min(1.0, p[_V] / F)))
    quality = Quality(
        coverage=sphere_coverage(m_cal), heading_coverage=heading_coverage(_heading_of(m_cal, d)),
        residual_rms_uT=float(np.sqrt(np.mean((np.linalg.norm(m_cal, axis=1) - F) ** 2))),
        cond=cond, n_samples=int(len(m)))
    return Calibration(b, A, F, "ellipsoid", source, inclination_rad=inclination,
                       quality=quality)


# ---- the planar fit (thesis) ----------------------------------------------

def fit_planar(mag_raw_uT: np.ndarray, source: str = "auto") -> Calibration:
    """The thesis's planar calibration from flat turns (seed notes 5.1.3).

    Fits the conic ``a x^2 + b xy + c y^2 + d x + e y + f = 0`` to the raw x-y
    field by total least squares on normalised coordinates (smallest
    singular vector), then reads off the centre ``(h, k)``, semi-axes and
    axis angle.  mag_raw_uT: (N, 3) raw field, body, uT.
    """
    mag = np.asarray(mag_raw_uT, dtype=float)
    if mag.ndim != 2 or mag.shape[1] != 3 or mag.shape[0] < 6:
        raise CalibrationError("a planar fit needs at least 6 samples (N, 3)")
    xy = mag[:, :2]
    mu = xy.mean(axis=0)
    s = float(xy.std()) or 1.0
    x, y = ((xy - mu) / s).T
    D = np.column_stack([x * x, x * y, y * y, x, y, np.ones_like(x)])
    _, sv, Vt = np.linalg.svd(D, full_matrices=False)
    a, b, c, d, e, f = Vt[-1]
    M = np.array([[a, b / 2], [b / 2, c]])
    if np.linalg.det(M) <= 0:
        raise CalibrationError("the x-y samples do not trace an ellipse")
    centre = np.linalg.solve(2 * M, -np.array([d, e]))
    f_c = f + 0.5 * np.array([d, e]) @ centre  # conic value at the centre
    Q = M / -f_c
    w, R = np.linalg.eigh(Q)
    if np.any(w <= 0):
        raise CalibrationError("the x-y samples do not trace an ellipse")
    semi = s / np.sqrt(w)
    h, k = mu + s * centre
    angle = math.atan2(R[1, 0], R[0, 0])
    planar = Planar(float(semi[0]), float(semi[1]), float(h), float(k),
                    float(math.remainder(angle, math.pi)))
    cal = planar_calibration(planar, source)
    m_cal = cal.apply(mag)
    quality = Quality(
        heading_coverage=heading_coverage(np.arctan2(-m_cal[:, 1], m_cal[:, 0])),
        residual_rms_uT=cal.residual_rms_uT(mag),
        cond=float(min(sv[0] / max(sv[-2], sv[0] / COND_MAX), COND_MAX)), n_samples=len(mag))
    return replace(cal, quality=quality)


def identity_calibration(mag_raw_uT: np.ndarray, down_b: np.ndarray | None = None,
                         source: str = "auto") -> Calibration:
    """The sensor as it is (a factory-calibrated magnetometer): no hard or soft iron;
    the field strength and dip are the samples' own (median magnitude, mean dip).
    Its quality figures are on the same footing as a fit's, so the two can be
    compared on the same evidence.  mag_raw_uT (N, 3) uT, down_b (N, 3) or None."""
    mag = np.asarray(mag_raw_uT, dtype=float)
    norm = np.linalg.norm(mag, axis=1)
    F = float(np.median(norm))
    inclination = None
    if down_b is not None:
        down = np.asarray(down_b, dtype=float)
        inclination = float(np.mean(np.arcsin(np.clip(np.sum(down * mag, 1) / norm, -1, 1))))
    quality = Quality(coverage=sphere_coverage(mag),
                      heading_coverage=heading_coverage(_heading_of(mag, down_b)),
                      residual_rms_uT=float(np.sqrt(np.mean((norm - F) ** 2))), cond=1.0,
                      n_samples=len(mag))
    return Calibration(np.zeros(3), np.eye(3), F, "identity", source,
                       inclination_rad=inclination, quality=quality)


def dip_of(cal: Calibration, mag_raw_uT: np.ndarray, down_b: np.ndarray) -> float:
    """Mean dip (rad, down positive) of the calibrated field over samples (N, 3), (N, 3)."""
    m = cal.apply(np.asarray(mag_raw_uT, dtype=float))
    n = np.linalg.norm(m, axis=1)
    return float(np.mean(np.arcsin(np.clip(np.sum(np.asarray(down_b) * m, 1) / n, -1, 1))))


# ---- what a user would pick otherwise (benchmark baselines) ---------------

def fit_sphere(mag_raw_uT: np.ndarray, field_uT: float | None = None,
               source: str = "auto") -> Calibration:
    """Plain linear least-squares sphere: hard iron only.

    ``|m|^2 = 2 m . b + (R^2 - |b|^2)``; the scale maps the radius R onto
    ``field_uT`` (or keeps it).  mag_raw_uT: (N, 3) uT.
    """
    mag = np.asarray(mag_raw_uT, dtype=float)
    G = np.column_stack([2 * mag, np.ones(len(mag))])
    sol, *_ = np.linalg.lstsq(G, np.sum(mag * mag, axis=1), rcond=None)
    b = sol[:3]
    radius = math.sqrt(max(sol[3] + b @ b, 1e-6))
    F = field_uT or radius
    cal = Calibration(b, np.eye(3) * F / radius, F, "sphere", source)
    return replace(cal, quality=Quality(residual_rms_uT=cal.residual_rms_uT(mag),
                                        n_samples=len(mag)))


def fit_minmax(mag_raw_uT: np.ndarray, field_uT: float | None = None,
               source: str = "auto") -> Calibration:
    """Hard iron from the per-axis (max + min) / 2; mag_raw_uT: (N, 3) uT."""
    mag = np.asarray(mag_raw_uT, dtype=float)
    b = 0.5 * (mag.max(axis=0) + mag.min(axis=0))
    radius = float(np.mean(np.linalg.norm(mag - b, axis=1)))
    F = field_uT or radius
    cal = Calibration(b, np.eye(3) * F / radius, F, "minmax", source)
    return replace(cal, quality=Quality(residual_rms_uT=cal.residual_rms_uT(mag),
                                        n_samples=len(mag)))
