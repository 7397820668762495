"""Simulator truth: an ideal strapdown recovers it, the scenarios are what they claim."""

import dataclasses
import math

import numpy as np
import pytest

from services.sim import truth as T
from services.sim.scenarios import SCENARIOS, make_truth
from services.sim.sensors import SensorErrors, simulate_imu
from shared import G0_M_S2, frames

G_N = np.array([0.0, 0.0, G0_M_S2])


@pytest.fixture(scope="module")
def truths():
    return {name: make_truth(name) for name in SCENARIOS}


def strapdown(q0, v0, p0, gyr_b_rad_s, f_b_m_s2, dt):
    """Ideal strapdown in NED, flat earth, written independently of the
    simulator with shared.frames: attitude by the rotation-vector update
    q_k = q_{k-1} exp(w dt) (Groves eq. 5.73), velocity with the specific
    force rotated by the mid-interval attitude, position by the trapezoid."""
    n = len(gyr_b_rad_s)
    q, v, p = np.array(q0, float), np.array(v0, float), np.array(p0, float)
    qs, vs, ps = [q], [v], [p]
    for k in range(1, n):
        w = gyr_b_rad_s[k]
        q_mid = frames.quat_mult(q, frames.rotvec_to_quat(0.5 * dt * w))
        v_new = v + (frames.quat_to_dcm(q_mid) @ f_b_m_s2[k] + G_N) * dt
        p = p + 0.5 * (v + v_new) * dt
        v = v_new
        q = frames.quat_mult(q, frames.rotvec_to_quat(dt * w))
        q = q / np.linalg.norm(q)
        qs.append(q)
        vs.append(v)
        ps.append(p)
    return np.array(qs), np.array(vs), np.array(ps)


def attitude_error_deg(q_a, q_b):
    return np.degrees([frames.angle_between(a, b) for a, b in zip(q_a, q_b)])


@pytest.mark.parametrize("name", SCENARIOS)
def test_ideal_strapdown_recovers_truth_given_noise_free_imu_when_integrating_whole_scenario(
        truths, name):
    truth = truths[name]
    imu = simulate_imu(truth, SensorErrors.ideal())
    q, v, p = strapdown(truth.q_nb[0], truth.vel_n_m_s[0], truth.pos_n_m[0],
                        imu.gyr_b_rad_s, imu.acc_b_m_s2, truth.dt_s)
    every = slice(None, None, 25)
    assert attitude_error_deg(q[every], truth.q_nb[every]).max() < 0.01  # deg
    assert np.abs(v - truth.vel_n_m_s).max() < 1e-4  # m/s
    assert np.abs(p - truth.pos_n_m).max() < 1e-3  # m


def test_vectorised_rotations_match_shared_frames_given_random_rotations():
    rng = np.random.default_rng(1)
    phi = rng.normal(0, 1.0, (50, 3))
    q = T.rotvec_to_quat(phi)
    for i in range(50):
        assert np.allclose(q[i], frames.rotvec_to_quat(phi[i]), atol=1e-14)
        assert np.allclose(T.quat_to_rotvec(q[i]), frames.quat_to_rotvec(q[i]), atol=1e-12)
        assert np.allclose(T.quat_to_dcm(q[i]), frames.quat_to_dcm(q[i]), atol=1e-14)
        assert np.allclose(T.quat_mult(q[i], q[i - 1]), frames.quat_mult(q[i], q[i - 1]))
        e = T.quat_to_euler(q[i])
        assert np.allclose(e, frames.quat_to_euler(q[i]), atol=1e-12)
        assert frames.angle_between(T.euler_to_quat(*e), frames.euler_to_quat(*e)) < 1e-7
    tiny = np.array([[1e-9, -2e-9, 3e-9]])
    assert np.allclose(T.quat_to_rotvec(T.rotvec_to_quat(tiny)), tiny, rtol=1e-9, atol=0)


def test_specific_force_reads_minus_g_given_rest_and_stays_along_body_z_when_heli_banks(truths):
    for truth in truths.values():
        rest = truth.stationary
        C_bn = np.swapaxes(T.quat_to_dcm(truth.q_nb[rest]), 1, 2)
        assert np.allclose(truth.f_b_m_s2[rest], -T.rotate(C_bn, G_N), atol=1e-9)
    heli = truths["heli"]
    roll = heli.euler_rad[:, 0]
    banked = np.abs(roll) > math.radians(20.0)
    assert banked.sum() > 1000
    f = heli.f_b_m_s2[banked]
    accel_roll = np.arctan2(-f[:, 1], -f[:, 2])  # what an accelerometer tilt reads
    assert np.median(np.abs(accel_roll)) < math.radians(1.0)
    assert np.degrees(np.abs(roll).max()) == pytest.approx(30.0, abs=1.5)
    # the rover does not bank: its turns show as lateral specific force V * course rate
    rover = truths["rover"]
    turning = np.abs(rover.gyr_b_rad_s[:, 2]) > 0.25
    speed = np.linalg.norm(rover.vel_n_m_s, axis=1)
    assert np.allclose(rover.f_b_m_s2[turning, 1], speed[turning] * rover.gyr_b_rad_s[turning, 2],
                       atol=0.2)  # m/s^2, vibration included


def test_stationary_flags_match_zero_velocity_given_rover_stops(truths):
    rover = truths["rover"]
    still = rover.stationary
    speed = np.linalg.norm(rover.vel_n_m_s, axis=1)
    assert np.all(speed[still] == 0.0) and np.all(rover.gyr_b_rad_s[still] == 0.0)
    both_zero = (speed[1:] == 0.0) & (speed[:-1] == 0.0)
    assert np.array_equal(still[1:], both_zero)
    edges = np.flatnonzero(np.diff(still.astype(int)))
    starts, ends = edges[1::2] + 1, np.append(edges[2::2] + 1, len(still))  # after the start
    assert still[-1] and len(starts) == len(ends) >= 4
    assert ((ends - starts) * rover.dt_s).min() >= 3.9


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_starts_with_10_s_at_rest_level_given_every_scenario(truths, name):
    truth = truths[name]
    first = truth.t_s <= 10.0
    assert truth.stationary[first].all()
    assert np.allclose(truth.euler_rad[first, :2], 0.0, atol=1e-12)


def test_scenarios_cover_their_manoeuvres_given_default_durations(truths):
    bench = truths["bench"]
    e = np.degrees(bench.euler_rad)
    assert e[:, 0].max() == pytest.approx(40, abs=1e-6) and e[:, 0].min() == pytest.approx(-40)
    assert e[:, 1].max() == pytest.approx(40, abs=1e-6) and e[:, 1].min() == pytest.approx(-40)
    yaw = np.unwrap(bench.euler_rad[:, 2])
    assert yaw.max() - yaw.min() >= 3 * 2 * math.pi - 1e-6
    tilted = np.abs(e[:, 0]) > 29.0
    assert np.ptp(np.unwrap(bench.euler_rad[tilted, 2])) > 2 * math.pi - 0.1
    assert np.all(bench.pos_n_m == 0.0)
    assert 100 < bench.t_s[-1] < 160

    rover = truths["rover"]
    path_m = np.linalg.norm(np.diff(rover.pos_n_m, axis=0), axis=1).sum()
    assert 250 < path_m < 400 and 150 < rover.t_s[-1] < 220
    assert np.abs(rover.pos_n_m[:, 2]).max() < 0.01

    heli = truths["heli"]
    speed = np.linalg.norm(heli.vel_n_m_s[:, :2], axis=1)
    assert 14.5 < speed.max() < 15.5 and heli.t_s[-1] == pytest.approx(300, abs=2)
    assert -heli.pos_n_m[:, 2].min() > 20.0 and abs(heli.pos_n_m[-1, 2]) < 1e-6
    (t0, t1), = heli.gps_outages
    assert t1 - t0 == 20.0
    (g0, g1, offset), = heli.gps_glitches
    assert g1 - g0 == 3.0 and np.linalg.norm(offset) == pytest.approx(40.0)
    flying = speed > 5.0
    assert np.all(flying[np.searchsorted(heli.t_s, [t0, t1 - 1, g0, g1 - 1])])


def test_heli_repeats_circuits_given_long_duration():
    heli = make_truth("heli", imu_rate_hz=20.0, duration_s=1800.0)
    assert heli.t_s[-1] == pytest.approx(1800.0, abs=2.0)
    assert len(heli.gps_outages) == 6 and len(heli.gps_glitches) == 6
    assert heli.stationary[-1] and abs(heli.pos_n_m[-1, 2]) < 1e-6


def test_same_truth_given_same_seed_and_other_heading_given_other_seed():
    a, b, c = make_truth("rover", seed=3), make_truth("rover", seed=3), make_truth("rover", seed=4)
    for f in ("pos_n_m", "q_nb", "gyr_b_rad_s", "f_b_m_s2", "stationary"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert abs(frames.wrap_pi(a.euler_rad[0, 2] - c.euler_rad[0, 2])) > 1e-3


def test_continued_run_joins_without_jump_given_a_lap_after_another(truths):
    lap1 = truths["rover"]
    lap2 = T.continued(lap1, lap1)
    assert lap2.t_s[0] == pytest.approx(lap1.t_s[-1] + lap1.dt_s)
    assert np.allclose(lap2.pos_n_m[0], lap1.pos_n_m[-1]) and np.all(lap2.vel_n_m_s[0] == 0)
    assert frames.angle_between(lap2.q_nb[0], lap1.q_nb[-1]) < 1e-9
    # an ideal strapdown runs straight across the seam into the second lap
    n = 3000
    gyr = np.concatenate([lap1.gyr_b_rad_s[-10:], lap2.gyr_b_rad_s[:n]])
    f = np.concatenate([lap1.f_b_m_s2[-10:], lap2.f_b_m_s2[:n]])
    q, v, p = strapdown(lap1.q_nb[-10], lap1.vel_n_m_s[-10], lap1.pos_n_m[-10], gyr, f, lap1.dt_s)
    assert attitude_error_deg(q[-1:], lap2.q_nb[n - 1:n])[0] < 0.01
    assert np.abs(p[-1] - lap2.pos_n_m[n - 1]).max() < 1e-3
    assert np.allclose(lap2.mag_b_uT, T.rotate(
        np.swapaxes(T.quat_to_dcm(lap2.q_nb), 1, 2), lap2.mag_n_uT))
    held = T.at_rest(lap2, 5.0)
    assert held.stationary.all() and np.allclose(held.pos_n_m, lap2.pos_n_m[-1])
    assert held.t_s[0] == pytest.approx(lap2.t_s[-1] + lap2.dt_s)


def test_make_truth_rejects_bad_arguments_given_unknown_scenario_or_rate():
    with pytest.raises(ValueError, match="unknown scenario"):
        make_truth("boat")
    with pytest.raises(ValueError, match="imu_rate_hz"):
        make_truth("rover", imu_rate_hz=1.0)
    with pytest.raises(ValueError, match="duration_s"):
        make_truth("heli", duration_s=4000.0)


def test_truth_is_frozen_given_an_attempt_to_change_it(truths):
    with pytest.raises(dataclasses.FrozenInstanceError):
        truths["bench"].imu_rate_hz = 50.0


def test_samples_are_interval_means_not_point_samples_given_heli_vibration():
    """The 100 Hz outputs equal the mean of the same flight's 1 kHz outputs
    over each interval (to the coning and sculling terms), far closer than a
    point sample of the vibrating motion would be."""
    coarse = make_truth("heli", imu_rate_hz=100.0, duration_s=90.0)
    fine = make_truth("heli", imu_rate_hz=1000.0, duration_s=90.0)
    n = len(coarse) - 1
    gyr_mean = fine.gyr_b_rad_s[1:1 + 10 * n].reshape(n, 10, 3).mean(axis=1)
    f_mean = fine.f_b_m_s2[1:1 + 10 * n].reshape(n, 10, 3).mean(axis=1)
    gyr_err = np.abs(gyr_mean - coarse.gyr_b_rad_s[1:]).max()
    f_err = np.abs(f_mean - coarse.f_b_m_s2[1:]).max()
    assert gyr_err < 1e-4 and f_err < 3e-3  # rad/s, m/s^2
    gyr_point = np.abs(fine.gyr_b_rad_s[10::10] - coarse.gyr_b_rad_s[1:]).max()
    f_point = np.abs(fine.f_b_m_s2[10::10] - coarse.f_b_m_s2[1:]).max()
    assert gyr_point > 100 * gyr_err and f_point > 50 * f_err
