"""Dead reckoning against the simulator's truth, with the simulated board errors.

``sim_stream`` builds the message stream the service would see (also used by
``tests.bench.bench_dr``): the board's imu messages, attitude messages
(from the truth, so that DR error is separated from attitude error, or from
the attitude service's core), GPS messages delivered ``GPS_LATENCY_S`` after
their fix time, odometry simulated from the true body-x speed with noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.attitude import make_core as make_attitude_core
from services.attitude.settings import AttitudeSettings
from services.dr import make_core
from services.dr.settings import DrSettings
from services.sim.scenarios import make_truth
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from services.sim.truth import Truth, quat_to_dcm, quat_to_euler, rotate
from shared import messages
from shared.offline import merge_by_time, run_core

pytestmark = pytest.mark.cost_s(60)

GPS_LATENCY_S = 0.15
"""NMEA arrives after its fix: the stream delivers gps this late."""
TRUTH_ATT_STD_RAD = 1e-3


def truth_attitude_messages(truth: Truth, imus: list[dict], gyro_bias_b_rad_s) -> list[dict]:
    """Attitude messages carrying the true q (and the true gyro bias), one per imu."""
    euler = quat_to_euler(truth.q_nb).tolist()
    bias = np.broadcast_to(gyro_bias_b_rad_s, (len(truth), 3)).tolist()
    return [messages.make("attitude", t=m["t"], src_ns=m["src_ns"], seq=m["seq"],
                          roll=euler[k][0], pitch=euler[k][1], yaw=euler[k][2],
                          q=truth.q_nb[k].tolist(), std=[TRUTH_ATT_STD_RAD] * 3,
                          gyro_bias=bias[k]) for k, m in enumerate(imus)]


def core_attitude_messages(imus: list[dict], gps: list[dict]) -> list[dict]:
    """Attitude messages from the attitude service's core (default settings)."""
    run = run_core(make_attitude_core(AttitudeSettings()),
                   merge_by_time({"gps": GPS_LATENCY_S}, imu=imus, gps=gps))
    return [messages.validate("attitude", m) for m in run.of("attitude")]


def run(settings: DrSettings, stream) -> tuple[list[dict], list[dict], list[str]]:
    """(nav, diag, dropped) of a dead-reckoning core over a stream, through its input path."""
    r = run_core(make_core(settings), stream)
    return r.of("nav"), r.of("diag"), r.dropped


def odometry_messages(truth: Truth, seed: int, rate_hz: float = 10.0,
                      std_m_s: float = 0.05) -> list[dict]:
    """Odometer speed along body x: the true one plus white noise."""
    rng = np.random.default_rng([seed, 77])
    step = int(round(truth.imu_rate_hz / rate_hz))
    idx = np.arange(0, len(truth), step)
    C_bn = np.swapaxes(quat_to_dcm(truth.q_nb[idx]), -1, -2)
    speed = rotate(C_bn, truth.vel_n_m_s[idx])[:, 0] + rng.normal(0.0, std_m_s, len(idx))
    return [messages.make("odom", t=float(truth.t_s[k]), src_ns=int(round(truth.t_s[k] * 1e9)),
                          speed=float(s)) for k, s in zip(idx, speed)]


def sim_stream(truth: Truth, seed: int, attitude: str = "truth", gps: bool = True,
               odom: bool = False, errors: SensorErrors | None = None):
    """The time-ordered ``(kind, message)`` stream the DR service would receive.

    Returns
    -------
    stream : list of (kind, msg)
    samples : services.sim.sensors.ImuSamples (the true board errors)
    """
    errors = SensorErrors() if errors is None else errors
    samples = simulate_imu(truth, errors, seed=seed)
    imus = imu_messages(samples, truth)
    gps_msgs = simulate_gps(truth, errors, seed=seed) if gps else []
    if attitude == "truth":
        atts = truth_attitude_messages(truth, imus, samples.gyr_bias_b_rad_s)
    else:
        atts = core_attitude_messages(imus, gps_msgs)
    timed = []
    for m, a in zip(imus, atts):
        timed += [(m["t"], 0, "imu", m), (a["t"], 1, "attitude", a)]
    timed += [(m["t"] + GPS_LATENCY_S, 2, "gps", m) for m in gps_msgs]
    if odom:
        timed += [(m["t"], 2, "odom", m) for m in odometry_messages(truth, seed)]
    timed.sort(key=lambda x: (x[0], x[1]))
    return [(kind, m) for _, _, kind, m in timed], samples


def stop_intervals(truth: Truth) -> list[tuple[int, int]]:
    """(first, last) sample indices of every stationary interval of the truth."""
    st = truth.stationary.astype(int)
    edges = np.flatnonzero(np.diff(np.r_[0, st, 0]))
    return [(a, b - 1) for a, b in zip(edges[::2], edges[1::2])]


def nav_arrays(nav: list[dict], truth: Truth):
    """(index into truth (M,), pos (M, 3), pos_std (M, 3) or None) of nav messages."""
    k = np.round((np.array([m["t"] for m in nav]) - truth.t_s[0]) * truth.imu_rate_hz)
    pos = np.array([m["pos_ned"] for m in nav])
    std = None if nav[0]["pos_std"] is None else np.array([m["pos_std"] for m in nav])
    return k.astype(int), pos, std


@pytest.fixture(scope="module")
def rover():
    return make_truth("rover", seed=3)


@pytest.fixture(scope="module")
def rover_stream(rover):
    return sim_stream(rover, seed=3, odom=True)[0]


def _run_rover(rover, stream, **kw):
    nav, diag, dropped = run(DrSettings(**kw), stream)
    k, pos, std = nav_arrays(nav, rover)
    return k, pos, std, diag, dropped


@pytest.fixture(scope="module")
def rover_zupt(rover, rover_stream):
    return _run_rover(rover, rover_stream, use_gps_speed=False, use_odometry=False)


@pytest.fixture(scope="module")
def rover_odom(rover, rover_stream):
    return _run_rover(rover, rover_stream, use_gps_speed=False, nhc=True)


def test_position_holds_within_5_cm_given_board_errors_when_rover_stops(rover, rover_zupt):
    k, pos, _, diag, dropped = rover_zupt
    assert not dropped
    row = {int(kk): i for i, kk in enumerate(k)}
    stops = stop_intervals(rover)
    assert len(stops) == 5  # the start and four stops
    for a, b in stops:
        drift_m = np.linalg.norm(pos[row[b]] - pos[row[a]])
        assert drift_m < 0.05, (rover.t_s[a], drift_m)
    assert any(d["source"] == "zupt" and d["fused"] for d in diag)


def test_error_at_stops_is_small_part_of_distance_given_zupt_when_driving(rover, rover_zupt):
    k, pos, _, _, _ = rover_zupt
    err_m = np.linalg.norm(pos - rover.pos_n_m[k], axis=1)
    dist_m = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(rover.pos_n_m, axis=0), axis=1))][k]
    row = {int(kk): i for i, kk in enumerate(k)}
    # the IMU alone, ~300 m in 190 s: plain integration is kilometres off by
    # the end (tests.bench.bench_dr); with zero-velocity updates every stop is
    # within 10 % of the distance driven (requirement: 50 %).
    for _, b in stop_intervals(rover)[1:]:
        assert err_m[row[b]] < 0.10 * dist_m[row[b]], (rover.t_s[b], err_m[row[b]])


def test_error_within_2_percent_of_distance_given_odometry_when_driving(rover, rover_odom):
    k, pos, _, diag, _ = rover_odom
    err_m = np.linalg.norm(pos - rover.pos_n_m[k], axis=1)
    dist_m = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(rover.pos_n_m, axis=0), axis=1))][k]
    moved = dist_m > 10.0
    assert (err_m[moved] / dist_m[moved]).max() < 0.02
    odo = [d for d in diag if d["source"] == "odom"]
    assert odo and sum(d["fused"] for d in odo) / len(odo) > 0.95


def test_error_within_2_percent_of_distance_given_gps_speed_when_driving(rover, rover_stream):
    k, pos, _, diag, _ = _run_rover(rover, rover_stream, use_odometry=False, nhc=True)
    err_m = np.linalg.norm(pos - rover.pos_n_m[k], axis=1)
    dist_m = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(rover.pos_n_m, axis=0), axis=1))][k]
    moved = dist_m > 50.0  # 1 Hz speed with 0.1 m/s noise: the first metres are noisier
    assert (err_m[moved] / dist_m[moved]).max() < 0.02
    assert any(d["source"] == "gps_speed" and d["fused"] for d in diag)


def test_error_within_reported_sigma_given_board_errors_when_driving(rover, rover_odom):
    k, pos, std, _, _ = rover_odom
    moving = k > 12 * rover.imu_rate_hz + 50
    z = (pos - rover.pos_n_m[k])[moving, :2] / std[moving, :2]
    rms = float(np.sqrt(np.mean(z ** 2)))
    assert 0.2 < rms < 2.0, rms
    assert np.mean(np.abs(z) < 3.0) > 0.95


def test_first_stop_error_within_30_percent_given_attitude_core_when_driving_imu_only():
    # (worst of seeds 1-3 over all stops: tests/bench/results/dr.json, rover/core/zupt)
    # What a user runs: the attitude service's default core, DR from the IMU
    # alone (zero-velocity updates, no GPS positions, no speed source).  The
    # first leg is the longest (82 m in 44 s); seed mode is 78 % off there.
    truth = make_truth("rover", seed=2, duration_s=70.0)
    stream = sim_stream(truth, seed=2, attitude="core")[0]
    att0 = next(m for kind, m in stream if kind == "attitude" and m["aligned"])
    k0 = int(round((att0["t"] - truth.t_s[0]) * truth.imu_rate_hz))
    dpsi = att0["yaw"] - float(quat_to_euler(truth.q_nb[k0])[2])  # the core's yaw is relative
    c, s = np.cos(dpsi), np.sin(dpsi)
    true_pos = truth.pos_n_m @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
    k, pos, _, _, dropped = _run_rover(truth, stream, use_gps_speed=False, use_odometry=False)
    assert not dropped
    row = {int(kk): i for i, kk in enumerate(k)}
    a, b = stop_intervals(truth)[1]
    dist_m = np.sum(np.linalg.norm(np.diff(truth.pos_n_m[:b + 1], axis=0), axis=1))
    err_m = np.linalg.norm(pos[row[b]] - true_pos[b])
    assert err_m < 0.30 * dist_m, (err_m, dist_m)
    assert np.linalg.norm(pos[row[b]] - pos[row[a]]) < 0.05  # m: held over the whole stop
