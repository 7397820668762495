"""shared.kalman: Joseph form, symmetrisation, gain, test ratio (numpy oracle)."""

import numpy as np
import pytest

from shared import kalman


def _spd(n, rng):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def test_joseph_equals_textbook_form_given_optimal_gain_when_updating():
    rng = np.random.default_rng(1)
    P, R = _spd(6, rng), _spd(2, rng)
    H = rng.normal(size=(2, 6))
    S = kalman.innovation_covariance(P, H, R)
    K = kalman.gain(P, H, S)
    np.testing.assert_allclose(K, P @ H.T @ np.linalg.inv(S), rtol=1e-12, atol=1e-12)
    textbook = (np.eye(6) - K @ H) @ P
    np.testing.assert_allclose(kalman.joseph_update(P, K, H, R), textbook, rtol=1e-10, atol=1e-12)


def test_joseph_stays_symmetric_positive_given_suboptimal_gain_when_updating():
    rng = np.random.default_rng(2)
    P, R = _spd(4, rng), _spd(3, rng)
    H = rng.normal(size=(3, 4))
    K = 3.0 * kalman.gain(P, H, kalman.innovation_covariance(P, H, R))  # far from optimal
    P_new = kalman.joseph_update(P, K, H, R)
    assert np.array_equal(P_new, P_new.T)
    assert np.linalg.eigvalsh(P_new).min() > 0.0


def test_symmetrise_removes_asymmetry_given_rounded_matrix():
    M = np.array([[1.0, 2.0], [2.0 + 1e-9, 3.0]])
    S = kalman.symmetrise(M)
    assert np.array_equal(S, S.T)
    assert S[0, 1] == pytest.approx(2.0 + 0.5e-9, abs=1e-15)


def test_test_ratio_is_nis_over_gate_given_known_innovation():
    S = np.diag([4.0, 1.0])
    innov = np.array([2.0, 1.0])  # NIS = 4/4 + 1/1 = 2
    assert kalman.test_ratio(innov, S, 13.82) == pytest.approx(2.0 / 13.82)
    assert kalman.test_ratio(3.0, np.array([[9.0]]), 1.0) == pytest.approx(1.0)
