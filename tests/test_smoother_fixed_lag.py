"""The time-ordered fixed-lag smoother against the batch solution of the whole graph."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

from services.smoother.factors import gauss_markov_factor
from services.smoother.fixed_lag import TimeOrderedFixedLag

DT_S = 0.2
LAG_S = 3.0


def position_plus_error_factor(key_x: int, key_g: int, z, std: float) -> gtsam.CustomFactor:
    """z = x + g + white (all (3,) vectors): a fix on a position and a slow error."""
    z = np.asarray(z, float)

    def error(this, values, H):
        if H is not None:
            H[0] = np.eye(3)
            H[1] = np.eye(3)
        return values.atVector(key_x) + values.atVector(key_g) - z
    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, std), [key_x, key_g], error)


def chain_updates(n: int, seed: int = 3):
    """Linear-Gaussian chain shaped like the smoother's graph: a position x(k)
    (random walk) and a slow error g(k) (Gauss-Markov) per step, a fix on
    x + g every third step, some of them late (on the keyframe 2 steps back).
    Yields (graph, values, stamps) per step; initial values are off by up
    to 0.5, so iSAM2 relinearises."""
    rng = np.random.default_rng(seed)
    x_true, g_true = np.zeros(3), np.zeros(3)
    history = []
    for k in range(n):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if k == 0:
            sigma = gtsam.noiseModel.Isotropic.Sigma
            graph.add(gtsam.PriorFactorVector(X(0), np.zeros(3), sigma(3, 1.0)))
            graph.add(gtsam.PriorFactorVector(G(0), np.zeros(3), sigma(3, 1.5)))
        else:
            x_true = x_true + rng.normal(0.0, 0.3, 3)
            g_true = 0.98 * g_true + rng.normal(0.0, 0.3, 3)
            graph.add(gauss_markov_factor(X(k - 1), X(k), 1.0, [0.3] * 3))
            graph.add(gauss_markov_factor(G(k - 1), G(k), 0.98, [0.3] * 3))
        history.append((x_true, g_true))
        values.insert(X(k), x_true + rng.uniform(-0.5, 0.5, 3))
        values.insert(G(k), g_true + rng.uniform(-0.5, 0.5, 3))
        if k % 3 == 0:
            j = k - 2 if (k % 9 == 0 and k >= 2) else k
            z = history[j][0] + history[j][1] + rng.normal(0.0, 0.2, 3)
            graph.add(position_plus_error_factor(X(j), G(j), z, 0.2))
        yield graph, values, {X(k): k * DT_S, G(k): k * DT_S}


def make_smoother(threshold: float) -> TimeOrderedFixedLag:
    params = gtsam.ISAM2Params()
    params.setFactorization("QR")
    thresholds = {"x": np.full(3, threshold), "g": np.full(3, threshold)}
    return TimeOrderedFixedLag(LAG_S, params, thresholds)


@pytest.mark.parametrize("threshold", [0.01, np.inf])
def test_window_equals_the_batch_solution_given_a_linear_chain_when_old_keys_marginalised(
        threshold):
    """Marginalising a linear-Gaussian graph is exact: the window's estimates and
    marginals are those of the whole graph solved at once, after 200 steps of
    which all but the last 3 s (15 steps) have been marginalised."""
    n = 200
    smoother = make_smoother(threshold)
    everything, initial = gtsam.NonlinearFactorGraph(), gtsam.Values()
    reeliminated = []
    for graph, values, stamps in chain_updates(n):
        smoother.update(graph, values, stamps)
        everything.push_back(graph)
        initial.insert(values)
        reeliminated.append(smoother.result.getVariablesReeliminated())
    batch = gtsam.GaussNewtonOptimizer(everything, initial).optimize()
    marginals = gtsam.Marginals(everything, batch)
    window = [k for k in range(n) if (n - 1 - k) * DT_S <= LAG_S]
    assert len(window) == 16
    assert not smoother.getISAM2().valueExists(X(window[0] - 1))  # marginalised
    for k in window:
        for key in (X(k), G(k)):
            np.testing.assert_allclose(smoother.calculateEstimateVector(key),
                                       batch.atVector(key), atol=1e-6)
            np.testing.assert_allclose(smoother.marginalCovariance(key),
                                       marginals.marginalCovariance(key), atol=1e-6)
    if threshold == np.inf:
        # the tree stays a chain in time: an update re-eliminates its own few
        # steps (iSAM2's count: the old keys plus those it observed), never the
        # 32-variable window
        assert max(reeliminated[20:]) <= 16, reeliminated


def test_new_keys_older_than_the_window_refused_given_a_smoother_when_updated():
    smoother = make_smoother(np.inf)
    for graph, values, stamps in chain_updates(5):
        smoother.update(graph, values, stamps)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorVector(X(99), np.zeros(3), gtsam.noiseModel.Unit.Create(3)))
    values = gtsam.Values()
    values.insert(X(99), np.zeros(3))
    with pytest.raises(ValueError, match="older"):
        smoother.update(graph, values, {X(99): 0.0})
