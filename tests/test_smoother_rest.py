"""Rest is not a turn in place: the smoother started on a vehicle turning at 5-60 deg/s.

The smoother's start-up takes the gyro bias from a rest only when
``shared.rest`` says rest (the field fixed in the body, not just a quiet
gyro: a turn in place at a steady rate is as quiet); in motion or where
nothing decides it tightens nothing.  Run as deployed (attitude, heading
and the smoother as the only navigator, default profile, through the
services' input path) on the simulator's start-up spins.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim.compose import spin_truth
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from services.smoother.alignment import RestTest
from services.smoother.settings import SmootherSettings
from shared import frames, replay
from shared.earth import LocalFrame
from shared.offline import merge_by_time, run_services
from shared.profile import config_doc, load_profile
from shared.rest import AMBIGUOUS, MOTION, REST

# each spin through three services: minutes on a loaded host
pytestmark = [pytest.mark.timeout(1200), pytest.mark.cost_s(90)]

ITG3200_NOISE_RAD_S = math.radians(0.05)  # what a rest of seconds leaves of its 0.38 deg/s rms


def deployed_smoother(imu, gps):
    doc = config_doc(load_profile("default"))
    pipes = replay.pipelines(doc, ["attitude", "heading", "smoother"], "smoother")
    runs = run_services(pipes, merge_by_time({"gps": 0.3}, imu=imu, gps=gps))
    return runs, pipes


def horizontal_rms_m(msgs: list[dict], truth) -> float:
    """RMS horizontal error of messages with ``lat``, ``lon``, ``alt`` (nav or gps),
    in the truth's frame (the smoother's origin is its own first fix)."""
    frame = LocalFrame(*truth.origin_deg_m)
    pos = np.array([frame.to_ned(m["lat"], m["lon"], m["alt"]) for m in msgs])
    k = np.clip(np.searchsorted(truth.t_s, [m["t"] for m in msgs]), 0, len(truth.t_s) - 1)
    return float(np.sqrt(np.mean(np.sum((pos[:, :2] - truth.pos_n_m[k, :2]) ** 2, axis=1))))


def seeds(*missed):
    """The spin seeds, those the smoother is known to miss as strict xfails (issue 10
    open: its zero-rate factors were taken out, as they made the smoother alone on a
    helicopter at rest diverge by 13.7 m; without them the gyro bias a start-up turn
    leaves stays loose on these seeds)."""
    return [pytest.param(k, marks=pytest.mark.xfail(strict=True, reason=seeds.__doc__))
            if k in missed else k for k in (0, 1, 2, 5)]


@pytest.fixture(scope="module")
def spin(request):
    seed = request.param
    truth = spin_truth(seed)
    errors = SensorErrors()
    samples = simulate_imu(truth, errors, seed=seed)
    gps = simulate_gps(truth, errors, seed=seed)
    runs, pipes = deployed_smoother(imu_messages(samples, truth), gps)
    return truth, samples, gps, runs["smoother"], pipes["smoother"].core


@pytest.mark.parametrize("spin", seeds(0, 2), indirect=True)
def test_gyro_bias_within_the_gyros_noise_given_a_turn_in_place_at_start_up(spin):
    _, samples, _, run, core = spin
    start = [d for d in run.of("diag") if d["source"] == "start"]
    assert len(start) == 1
    _, gyr_bias = core.bias
    bias_err = gyr_bias - samples.gyr_bias_b_rad_s
    assert np.abs(bias_err).max() < ITG3200_NOISE_RAD_S, np.degrees(bias_err)


@pytest.mark.parametrize("spin", seeds(2), indirect=True)
def test_yaw_right_at_the_end_given_a_turn_in_place_at_start_up(spin):
    truth, _, _, run, _ = spin
    nav = run.of("nav")[-1]
    k = np.searchsorted(truth.t_s, nav["t"])
    true_yaw = frames.quat_to_euler(truth.q_nb[k])[2]
    assert abs(frames.wrap_pi(nav["yaw"] - true_yaw)) < math.radians(3.0)


@pytest.mark.parametrize("spin", seeds(2), indirect=True)
def test_position_no_worse_than_raw_gps_given_a_turn_in_place_at_start_up(spin):
    truth, _, gps, run, _ = spin
    navs = run.of("nav")
    fixes = [m for m in gps if m["lat"] is not None and m["t"] >= navs[0]["t"]]
    assert horizontal_rms_m(navs, truth) <= horizontal_rms_m(fixes, truth)


def feed(rest: RestTest, rate_rad_s: float, bias_rad_s: float, n: int, t0_s: float = 0.0,
         seed: int = 1):
    """n samples at 100 Hz of a level turn at rate_rad_s about down (0: rest), the
    gyro reading bias_rad_s on top, the earth's field turning with the body."""
    rng = np.random.default_rng(seed)
    m_n = np.array([20.0, 3.0, 40.0])
    for k in range(n):
        t = t0_s + 0.01 * k
        C_nb = frames.euler_to_dcm(0.0, 0.0, rate_rad_s * t)
        rest.add(t, (0.0, 0.0, -9.80665),
                 (0.0, 0.0, rate_rad_s + bias_rad_s + rng.normal(0.0, 0.006)),
                 (C_nb.T @ m_n + rng.normal(0.0, 0.3, 3)).tolist())


def test_rest_segment_gives_the_bias_and_a_turn_none_given_steady_gyro_when_judged():
    bias = math.radians(20.0)
    rest = RestTest(SmootherSettings())
    feed(rest, math.radians(30.0), bias, 101)
    assert rest.verdict == MOTION and rest.bias is None
    rest = RestTest(SmootherSettings())
    feed(rest, 0.0, bias, 303)
    assert rest.verdict == REST
    assert abs(rest.bias.gyr_bias_b_rad_s[2] - bias) < 3.0 * rest.bias.std_rad_s
    one_window_std = rest.bias.std_rad_s
    feed(rest, 0.0, bias, 303, t0_s=3.03)  # the rest goes on: the bias is surer
    assert rest.bias.std_rad_s < one_window_std
    # then a turn: the verdict says motion, the bias of the rest stays
    feed(rest, math.radians(30.0), bias, 101, t0_s=6.06)
    assert rest.verdict == MOTION
    assert abs(rest.bias.gyr_bias_b_rad_s[2] - bias) < 3.0 * rest.bias.std_rad_s


def test_quiet_gyro_without_field_is_ambiguous_and_gives_no_bias():
    rest = RestTest(SmootherSettings())
    for k in range(101):
        rest.add(0.01 * k, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.3), None)
    assert rest.verdict == AMBIGUOUS and rest.bias is None
