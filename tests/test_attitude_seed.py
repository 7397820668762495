"""Seed mode: the thesis's equations (2.14, 3.1-3.13) and their Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.attitude import core_seed
from services.attitude.core_seed import SeedCore
from services.attitude.settings import AttitudeSettings
from shared import G0_M_S2, frames
from tests.helpers import step

RNG = np.random.default_rng(7)
POINTS = [(RNG.uniform(-1.2, 1.2), RNG.uniform(-1.2, 1.2), RNG.uniform(-3, 3)) for _ in range(5)]


def _central(fn, x, h=1e-6):
    x = np.asarray(x, dtype=float)
    return np.column_stack([(fn(x + h * e) - fn(x - h * e)) / (2 * h) for e in np.eye(len(x))])


@pytest.mark.parametrize("x", POINTS)
def test_thesis_jacobians_match_central_differences_given_state_and_rates(x):
    u = RNG.normal(0.0, 1.0, 3)
    np.testing.assert_allclose(core_seed.jacobian_F(x, u),
                               _central(lambda y: core_seed.euler_rates(y, u), x), atol=1e-6)
    np.testing.assert_allclose(core_seed.jacobian_G(x),
                               _central(lambda v: core_seed.euler_rates(x, v), u), atol=1e-6)
    np.testing.assert_allclose(core_seed.jacobian_H(x), _central(core_seed.observation, x),
                               atol=1e-6)


def test_observation_matches_frd_accelerometer_given_thesis_signs():
    roll, pitch = 0.3, -0.2
    f_b = frames.euler_to_dcm(roll, pitch, 1.0).T @ np.array([0.0, 0.0, -G0_M_S2])
    z = np.array([f_b[0], -f_b[1], -f_b[2]]) / G0_M_S2
    h = core_seed.observation([roll, pitch, 1.0])
    assert h[0] == pytest.approx(z[0]) and h[2] == pytest.approx(z[2])
    # the thesis's roll row is sin(roll): it leaves out the cos(pitch) of the true model
    assert h[1] == pytest.approx(z[1] / math.cos(pitch))


def test_rk4_is_fourth_order_given_constant_body_rate_when_integrating():
    w = np.array([0.4, -0.3, 0.5])
    x0 = np.array([0.2, 0.1, -0.3])
    q_true = frames.quat_mult(frames.euler_to_quat(*x0), frames.rotvec_to_quat(w * 1.0))
    exact = np.array(frames.quat_to_euler(q_true))
    errs = []
    for h in (0.1, 0.05):
        x = x0.copy()
        for _ in range(int(round(1.0 / h))):
            x = core_seed.rk4_step(x, w, h)
        errs.append(np.abs(frames.wrap_pi(x - exact)).max())
    assert errs[1] < 1e-6
    assert 12.0 < errs[0] / errs[1] < 20.0  # 2^4 = 16


def test_lwma_weights_newest_most_given_eq_3_1():
    assert core_seed.lwma([1.0] + [0.0] * 9) == pytest.approx(10 / 55)
    assert core_seed.lwma([0.0] * 9 + [1.0]) == pytest.approx(1 / 55)
    assert core_seed.lwma([2.0] * 10) == pytest.approx(2.0)


def test_static_calibration_sets_biases_q_and_r_given_rest_samples():
    s = AttitudeSettings(mode="seed", rest_samples=100)
    core = SeedCore(s)
    acc_bias = np.array([0.3, -0.2, 0.5])
    gyr_bias = np.array([0.01, -0.02, 0.03])
    rng = np.random.default_rng(0)
    for k in range(100):
        acc = np.array([0.0, 0.0, -G0_M_S2]) + acc_bias + rng.normal(0, 0.01, 3)
        gyr = gyr_bias + rng.normal(0, 1e-4, 3)
        out, _ = step(core, "imu", {"v": 1, "t": k * 0.01, "src_ns": 0, "seq": k,
                                    "acc": acc.tolist(), "gyr": gyr.tolist(), "mag": None})
        assert "diag" not in out and out["attitude"][0]["aligned"] == (k == 99)
    np.testing.assert_allclose(core.acc_bias_b_m_s2, acc_bias, atol=0.005)  # z keeps -1 g
    np.testing.assert_allclose(core.gyr_bias_b_rad_s, gyr_bias, atol=5e-5)
    np.testing.assert_allclose(np.diag(core.Q), core.gyr_bias_b_rad_s ** 2)  # eq. 3.12
    np.testing.assert_allclose(np.diag(core.R), (core.acc_bias_b_m_s2 / G0_M_S2) ** 2)  # 3.13
    out, _ = step(core, "imu", {"v": 1, "t": 1.0, "src_ns": 0, "seq": 100,
                                "acc": (np.array([0, 0, -G0_M_S2]) + acc_bias).tolist(),
                                "gyr": gyr_bias.tolist(), "mag": None})
    att, diag = out["attitude"][0], out["diag"][0]
    assert abs(att["roll"]) < 1e-3 and abs(att["pitch"]) < 1e-3  # level by definition
    assert diag["fused"] and len(diag["innov"]) == 3
