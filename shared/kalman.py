"""Kalman filter primitives: pure functions on numpy arrays.

Conventions (project-wide, see ``shared``): the innovation is
``predicted - measured``, so the state correction is ``x - K @ innov``.
Shapes: state n, measurement m; ``P`` (n, n), ``H`` (m, n), ``R`` (m, m).
Filters whose hot path is written with plain floats test it against these.
"""

from __future__ import annotations

import numpy as np


def symmetrise(P: np.ndarray) -> np.ndarray:
    """``(P + P.T) / 2``: removes the asymmetry that rounding leaves."""
    P = np.asarray(P, dtype=float)
    return 0.5 * (P + P.T)


def innovation_covariance(P: np.ndarray, H: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``S = H P H^T + R`` (m, m)."""
    return H @ P @ H.T + R


def gain(P: np.ndarray, H: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Kalman gain ``K = P H^T S^-1`` (n, m), solved rather than inverted."""
    return np.linalg.solve(S, H @ P).T


def joseph_update(P: np.ndarray, K: np.ndarray, H: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Posterior covariance in Joseph form, symmetrised.

    ``(I - K H) P (I - K H)^T + K R K^T`` stays positive semi-definite for any
    gain ``K``, not only the optimal one (Groves, *Principles of GNSS,
    Inertial, and Multisensor Integrated Navigation Systems*, 2nd ed., ch. 3).
    """
    L = np.eye(P.shape[0]) - K @ H
    return symmetrise(L @ P @ L.T + K @ R @ K.T)


def test_ratio(innov: np.ndarray, S: np.ndarray, gate_chi2: float) -> float:
    """Normalised innovation squared over the chi-square gate.

    ``innov^T S^-1 innov / gate_chi2``: above 1 the measurement fails the gate
    (PX4 ``EstimatorAidSource*`` ``test_ratio``).  ``gate_chi2`` is the
    chi-square quantile for ``m`` degrees of freedom (e.g. 13.82 for 2 dof at
    99.9 %).
    """
    innov = np.atleast_1d(np.asarray(innov, dtype=float))
    return float(innov @ np.linalg.solve(S, innov)) / gate_chi2
