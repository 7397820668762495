"""Simulated board: counts, conversions, error model, clock, magnetometer timing."""

import dataclasses
import math

import numpy as np
import pytest

from services.sim.scenarios import make_truth
from services.sim.sensors import (
    ACC_COUNTS_RANGE,
    SensorErrors,
    imu_messages,
    simulate_imu,
)
from services.sim.truth import continued
from shared import G0_M_S2, messages
from shared.board import FLAG_MAG_FRESH, FLAG_SATURATED, counts_to_body, decode_frame, encode_frame


@pytest.fixture(scope="module")
def rover():
    return make_truth("rover")


@pytest.fixture(scope="module")
def bench():
    return make_truth("bench")


def test_body_values_equal_acquisitions_conversion_given_counts_of_every_sample(rover):
    imu = simulate_imu(rover)
    sc = imu.scales
    for k in range(0, len(rover), 7):
        assert counts_to_body(imu.acc_counts[k].tolist(), sc.acc_m_s2_per_count,
                              sc.acc_axis_map) == imu.acc_b_m_s2[k].tolist()
        assert counts_to_body(imu.gyr_counts[k].tolist(), sc.gyr_rad_s_per_count,
                              sc.gyr_axis_map) == imu.gyr_b_rad_s[k].tolist()
        assert counts_to_body(imu.mag_counts[k].tolist(), sc.mag_uT_per_count,
                              sc.mag_axis_map) == imu.mag_b_uT[k].tolist()
    # counts are in sensor axes: the seed map diag(1, -1, 1) flips y
    at_rest = imu.acc_counts[:1000].mean(axis=0)
    assert at_rest[2] == pytest.approx(-256 + imu.acc_bias_b_m_s2[2] / sc.acc_m_s2_per_count[2],
                                       abs=0.5)
    assert at_rest[1] == pytest.approx(-imu.acc_bias_b_m_s2[1] / sc.acc_m_s2_per_count[1], abs=0.5)


def test_frames_round_trip_given_simulated_counts(rover):
    imu = simulate_imu(rover)
    for k in (0, 1, 5000, len(rover) - 1):
        f = decode_frame(encode_frame(imu.frame(k)))
        assert f.acc_counts == tuple(imu.acc_counts[k]) and f.seq == imu.seq[k]
        assert f.mag_counts == tuple(imu.mag_counts[k]) and f.flags == imu.flags[k]


def test_static_calibration_recovers_drawn_biases_given_1000_samples_at_rest(rover):
    """The thesis's calibration (fig 3.2): average 1000 samples at rest."""
    imu = simulate_imu(rover, seed=5)
    acc_mean = imu.acc_b_m_s2[:1000].mean(axis=0) - np.array([0.0, 0.0, -G0_M_S2])
    assert np.allclose(acc_mean, imu.acc_bias_b_m_s2, atol=0.01)  # m/s^2
    gyr_mean = imu.gyr_b_rad_s[:1000].mean(axis=0)
    assert np.allclose(gyr_mean, imu.gyr_bias_b_rad_s, atol=math.radians(0.04))  # rad/s
    limits = SensorErrors()
    assert np.all(np.abs(imu.acc_bias_b_m_s2) <= limits.acc_bias_limit_m_s2)
    assert np.all(np.abs(imu.gyr_bias_b_rad_s) <= limits.gyr_bias_limit_rad_s)
    assert np.all(np.abs(imu.mag_hard_iron_b_uT) <= 15.0)
    S = imu.mag_soft_iron
    assert np.array_equal(S, S.T) and np.all(np.abs(S - np.eye(3)) <= 0.1)


def test_noise_matches_datasheet_given_samples_at_rest(rover):
    imu = simulate_imu(rover, seed=2)
    gyr_std_deg_s = np.degrees(imu.gyr_b_rad_s[:1000].std(axis=0))
    # 0.03 deg/s/rt(Hz) at 100 Hz, plus quantisation (1/14.375 deg/s / sqrt(12))
    expected = math.hypot(0.03 * math.sqrt(100.0), 1 / 14.375 / math.sqrt(12))
    assert np.allclose(gyr_std_deg_s, expected, rtol=0.1)
    acc_std_counts = imu.acc_counts[:1000].std(axis=0)
    assert np.allclose(acc_std_counts, math.sqrt(1 + 1 / 12), rtol=0.12)


def test_magnetometer_follows_iron_model_given_fresh_samples_at_75_hz(bench):
    imu = simulate_imu(bench, seed=1)
    assert imu.mag_fresh.mean() == pytest.approx(0.75, abs=0.01)
    assert np.array_equal(imu.flags & FLAG_MAG_FRESH != 0, imu.mag_fresh)
    stale = np.flatnonzero(~imu.mag_fresh)
    assert np.array_equal(imu.mag_counts[stale], imu.mag_counts[stale - 1])
    fresh = imu.mag_fresh
    model = bench.mag_b_uT[fresh] @ imu.mag_soft_iron.T + imu.mag_hard_iron_b_uT
    resid = imu.mag_b_uT[fresh] - model
    assert np.abs(resid.mean(axis=0)).max() < 0.05  # uT
    assert resid.std(axis=0).max() == pytest.approx(0.3, abs=0.05)  # noise + 0.1 uT counts


def test_accelerometer_saturates_at_2_g_given_specific_force_beyond_range(rover):
    strong = dataclasses.replace(rover, f_b_m_s2=rover.f_b_m_s2 * 2.5)  # 2.5 g at rest
    imu = simulate_imu(strong, SensorErrors(acc_noise_std_counts=0.0))
    lo, hi = ACC_COUNTS_RANGE
    assert imu.acc_counts[:1000, 2].min() == lo
    sat = imu.flags & FLAG_SATURATED != 0
    assert sat[:1000].all()
    clipped = (imu.acc_counts == lo) | (imu.acc_counts == hi)
    assert np.array_equal(sat, clipped.any(axis=1))
    assert not (simulate_imu(rover).flags & FLAG_SATURATED).any()


def test_mcu_clock_wraps_and_drifts_given_start_10_s_before_2_pow_32(rover):
    errors = SensorErrors(clock_start_us=2 ** 32 - 10_000_000, clock_drift_limit_ppm=50.0)
    imu = simulate_imu(rover, errors, seed=9)
    assert imu.t_us.min() >= 0 and imu.t_us.max() < 2 ** 32
    steps = np.diff(imu.t_us.astype(np.int64)) % 2 ** 32
    wrap = np.flatnonzero(np.diff(imu.t_us.astype(np.int64)) < 0)
    assert len(wrap) == 1 and rover.t_s[wrap[0]] == pytest.approx(10.0, abs=0.02)
    assert abs(imu.clock_drift_ppm) <= 50.0 and imu.clock_drift_ppm != 0.0
    assert steps.mean() == pytest.approx(10_000 * (1 + imu.clock_drift_ppm * 1e-6), abs=1e-3)
    assert set(np.unique(steps)) <= {9999, 10000, 10001}
    assert np.array_equal(imu.seq, np.arange(len(rover)) % 65536)


def test_same_board_and_noise_given_same_seed_and_fresh_noise_given_next_lap(rover):
    a, b, c = simulate_imu(rover, seed=4), simulate_imu(rover, seed=4), simulate_imu(rover, seed=5)
    assert np.array_equal(a.acc_counts, b.acc_counts) and np.array_equal(a.t_us, b.t_us)
    assert np.array_equal(a.gyr_counts, b.gyr_counts) and np.array_equal(a.mag_counts, b.mag_counts)
    assert not np.array_equal(a.gyr_bias_b_rad_s, c.gyr_bias_b_rad_s)
    # the next lap: the same board, fresh noise, the clock and counter running on
    lap2 = simulate_imu(continued(rover, rover), seed=4)
    assert np.array_equal(lap2.acc_bias_b_m_s2, a.acc_bias_b_m_s2)
    assert not np.array_equal(lap2.acc_counts[:1000], a.acc_counts[:1000])
    assert (lap2.t_us[0] - a.t_us[-1]) % 2 ** 32 in (9999, 10000, 10001)
    assert lap2.seq[0] == (a.seq[-1] + 1) % 65536


def test_ideal_errors_give_the_truth_given_no_quantisation(rover):
    imu = simulate_imu(rover, SensorErrors.ideal())
    assert np.allclose(imu.acc_b_m_s2, rover.f_b_m_s2, atol=1e-12)
    assert np.allclose(imu.gyr_b_rad_s, rover.gyr_b_rad_s, atol=1e-12)
    fresh = imu.mag_fresh
    assert np.allclose(imu.mag_b_uT[fresh], rover.mag_b_uT[fresh], atol=1e-12)
    assert np.all(imu.acc_bias_b_m_s2 == 0) and imu.clock_drift_ppm == 0.0


def test_gyro_bias_walks_given_a_random_walk_setting(rover):
    imu = simulate_imu(rover, SensorErrors(gyr_bias_rw_rad_s_rt_s=math.radians(0.01)), seed=3)
    walk_end = imu.gyr_bias_walk_b_rad_s[-1]
    expected_std = math.radians(0.01) * math.sqrt(rover.t_s[-1])
    assert np.all(np.abs(walk_end) < 5 * expected_std) and np.any(walk_end != 0.0)
    assert np.all(simulate_imu(rover).gyr_bias_walk_b_rad_s == 0.0)


def test_imu_messages_are_interface_messages_given_samples(rover):
    imu = simulate_imu(rover)
    msgs = imu_messages(imu, rover)
    assert len(msgs) == len(rover)
    for k in (0, 1, 2, 3, 9000):
        m = messages.validate("imu", msgs[k])
        assert m["t"] == rover.t_s[k] and m["seq"] == imu.seq[k]
        assert m["acc"] == imu.acc_b_m_s2[k].tolist()
        assert (m["mag"] is None) == (not imu.mag_fresh[k])


def test_settings_reject_nonsense_given_negative_noise():
    with pytest.raises(ValueError, match="acc_noise_std_counts"):
        SensorErrors(acc_noise_std_counts=-1.0)
    with pytest.raises(ValueError, match="clock_start_us"):
        SensorErrors(clock_start_us=2 ** 32)
