"""Attitude cores on the simulator's scenarios (the board's error model, GPS speed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.attitude import make_core
from services.attitude.settings import AttitudeSettings
from services.sim.scenarios import make_truth
from services.sim.sensors import imu_messages, simulate_gps, simulate_imu
from shared import frames
from tests.helpers import replay_attitude as replay

# Roll and pitch RMS error limits, deg, for the default mode (the targets).
ESKF_LIMIT_DEG = {"bench": 0.1, "rover": 0.5, "heli": 0.5}


def _run(name, settings, seed=0):
    truth = make_truth(name, seed=seed)
    samples = simulate_imu(truth, seed=seed)
    gps = simulate_gps(truth, seed=seed) if settings.mode == "eskf" else ()
    run = replay(make_core(settings), imu_messages(samples, truth), gps)
    k = np.searchsorted(truth.t_s, run.t_s)
    err = frames.wrap_pi(run.euler_rad[:, :2] - truth.euler_rad[k, :2])
    return run, err[run.aligned], samples


@pytest.mark.parametrize("name", sorted(ESKF_LIMIT_DEG))
def test_eskf_roll_pitch_within_limits_given_scenario(name):
    run, err, samples = _run(name, AttitudeSettings())
    rms_deg = np.degrees(np.sqrt(np.mean(err ** 2, axis=0)))
    assert np.all(rms_deg <= ESKF_LIMIT_DEG[name]), rms_deg
    ratio = np.sqrt(np.mean((err / run.std_rad[run.aligned, :2]) ** 2, axis=0))
    assert np.all((0.3 < ratio) & (ratio < 3.0)), ratio  # rms(err / sigma), roll and pitch
    bias_err = run.gyro_bias_rad_s[-1] - samples.gyr_bias_b_rad_s
    assert np.all(np.abs(bias_err) < math.radians(0.05)), bias_err  # rad/s
    assert run.dropped == []


def test_seed_mode_reproduces_thesis_tilt_given_bench():
    _, err, _ = _run("bench", AttitudeSettings(mode="seed"))
    rms_deg = np.degrees(np.sqrt(np.mean(err ** 2, axis=0)))
    assert np.all(rms_deg < 0.5), rms_deg


def test_sigma_covers_peak_errors_given_rover_accelerations_when_filtering():
    # Starting and braking tilt the measured gravity by a / g while |f| stays
    # near g; the innovation-based motion detector must keep the tilt error
    # small and inside the reported sigma there (dead reckoning consumes it).
    run, err, _ = _run("rover", AttitudeSettings(), seed=1)
    std = run.std_rad[run.aligned, :2]
    assert np.degrees(np.abs(err).max()) < 0.4  # deg, roll and pitch (was 0.63 before it)
    assert np.mean(np.abs(err) > 3.0 * std) < 0.003
    ratio = np.sqrt(np.mean((err / std) ** 2, axis=0))
    assert np.all((0.3 < ratio) & (ratio < 1.5)), ratio
