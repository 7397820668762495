"""Rest is not a turn in place: a level vehicle turning at 5-60 deg/s at start-up.

A constant-rate turn in place is level, quiet and steady: an accelerometer
rest test passes and the gyro's spread is its noise, and the ITG-3200's
zero-rate offset can be tens of deg/s, so the gyro mean tells nothing.  The
estimators must not take the turn for gyro bias: they decide rest from the
magnetometer (``shared.rest``), and where nothing decides, tighten nothing.
Run as deployed (attitude and heading services, default profile, through
the services' input path), on the simulator's start-up spins and on a turn
that begins with the first sample.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim.compose import spin_truth
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from shared import frames, replay
from shared.offline import merge_by_time, run_services
from shared.profile import config_doc, load_profile
from shared.rest import MOTION, REST, RestSettings, RestWindow

ITG3200_NOISE_RAD_S = math.radians(0.05)  # what a rest of seconds leaves of its 0.38 deg/s rms


def deployed_attitude_and_heading(imu, gps):
    pipes = replay.pipelines(config_doc(load_profile("default")), ["attitude", "heading"], None)
    runs = run_services(pipes, merge_by_time({"gps": 0.3}, imu=imu, gps=gps))
    return runs, pipes


@pytest.mark.parametrize("seed", [0, 1, 2, 5])
def test_gyro_bias_and_yaw_right_given_a_turn_in_place_at_start_up(seed):
    truth = spin_truth(seed)
    errors = SensorErrors()
    samples = simulate_imu(truth, errors, seed=seed)
    imu = imu_messages(samples, truth)
    runs, pipes = deployed_attitude_and_heading(imu, simulate_gps(truth, errors, seed=seed))
    att = runs["attitude"].of("attitude")
    start = [d for d in runs["attitude"].of("diag") if d["source"] == "start"]
    assert len(start) == 1
    bias_err = np.array(att[-1]["gyro_bias"]) - samples.gyr_bias_b_rad_s
    assert np.abs(bias_err).max() < ITG3200_NOISE_RAD_S, np.degrees(bias_err)
    k = np.searchsorted(truth.t_s, att[-1]["t"])
    true_yaw = frames.quat_to_euler(truth.q_nb[k])[2]
    assert abs(frames.wrap_pi(att[-1]["yaw"] - true_yaw)) < math.radians(3.0)


def test_turn_from_the_first_sample_is_motion_and_tightens_nothing():
    # The window of a 30 deg/s turn from t = 0: the field turns 30 deg in the
    # body; the accelerometer and the gyro are as quiet as at rest.
    w = RestWindow(RestSettings())
    rate = math.radians(30.0)
    m_n = np.array([20.0, 3.0, 40.0])
    rng = np.random.default_rng(1)
    for k in range(101):
        t = 0.01 * k
        C_nb = frames.euler_to_dcm(0.0, 0.0, rate * t)
        w.add(t, (0.0, 0.0, -9.80665), (0.0, 0.0, rate + math.radians(20.0)),
              (C_nb.T @ m_n + rng.normal(0, 0.3, 3)).tolist())
    verdict, why = w.verdict()
    assert verdict == MOTION and "field turned" in why
    # the same window at rest is rest, whatever the gyro's offset
    w.clear()
    for k in range(101):
        w.add(0.01 * k, (0.0, 0.0, -9.80665), (0.0, 0.0, math.radians(20.0)),
              (m_n + rng.normal(0, 0.3, 3)).tolist())
    assert w.verdict()[0] == REST
