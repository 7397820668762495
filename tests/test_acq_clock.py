"""MCU clock onto the host timeline: wrap, drift, jittery and bursty arrival, jumps."""

import numpy as np
import pytest

from shared.clock import ClockMapper, ClockSettings

DRIFT = 50e-6  # the MCU oscillator runs 50 ppm fast


def link(rate_hz: float, duration_s: float, t_us0: int, seed: int = 0):
    """True send times (host s), MCU stamps (uint32 us) and arrival times of a link.

    Delays are never negative: exponential (mean 2 ms, the USB/scheduler
    jitter), 1 % spikes of 10-50 ms, and every 40th frame starts a burst of 6
    frames that arrive in one read (at the arrival time of the last).
    """
    rng = np.random.default_rng(seed)
    n = int(rate_hz * duration_s)
    send_s = 5000.0 + np.arange(n) / rate_hz
    t_us = (t_us0 + np.round((send_s - send_s[0]) * (1 + DRIFT) * 1e6).astype(np.int64)) % 2**32
    delay_s = rng.exponential(2e-3, n)
    spikes = rng.random(n) < 0.01
    delay_s[spikes] += rng.uniform(0.01, 0.05, spikes.sum())
    arrival_s = send_s + delay_s
    for k in range(0, n - 6, 40):
        arrival_s[k:k + 6] = arrival_s[k:k + 6].max()
    arrival_s = np.maximum.accumulate(arrival_s)  # one byte stream: arrival is in order
    return send_s, t_us, arrival_s


def run(mapper, t_us, arrival_s):
    return np.array([mapper.map(int(u), float(a)) for u, a in zip(t_us, arrival_s)])


@pytest.mark.parametrize("rate_hz", [200.0, 1000.0])
def test_mapped_time_is_within_1ms_and_strictly_increasing_given_wrap_drift_jitter(rate_hz):
    # start 10 s before the uint32 wrap: it happens early in the run
    send_s, t_us, arrival_s = link(rate_hz, 40.0, 2**32 - 10_000_000)
    assert np.any(np.diff(t_us.astype(np.int64)) < 0)  # the wrap is in there
    mapper = ClockMapper()
    t_s = run(mapper, t_us, arrival_s)
    converged = send_s - send_s[0] > 5.0
    err_s = t_s - send_s
    assert np.abs(err_s[converged]).max() < 1e-3
    assert np.all(np.diff(t_s) > 0)
    assert np.all(t_s[converged] <= arrival_s[converged] + 1e-9)  # not stamped after receipt
    # smooth: sample spacing follows the true spacing, not the ms arrival jitter
    assert np.abs(np.diff(t_s) - np.diff(send_s))[converged[1:]].max() < 1e-4
    assert mapper.skew == pytest.approx(-DRIFT, abs=5e-6)
    assert mapper.reanchors == 0
    # the arrival times themselves are far worse: that is what the mapping removes
    assert np.abs(arrival_s - send_s).max() > 10e-3


def test_mapping_reanchors_and_reconverges_given_an_mcu_reset():
    send_a, t_us_a, arr_a = link(200.0, 20.0, 3_000_000_000, seed=1)
    # the board resets 0.3 s later: its counter starts again from 0
    send_b, t_us_b, arr_b = link(200.0, 20.0, 0, seed=2)
    shift_s = send_a[-1] + 0.3 - send_b[0]
    send_b, arr_b = send_b + shift_s, arr_b + shift_s
    mapper = ClockMapper()
    t_a = run(mapper, t_us_a, arr_a)
    t_b = run(mapper, t_us_b, arr_b)
    assert mapper.reanchors == 1
    t_s = np.concatenate([t_a, t_b])
    assert np.all(np.diff(t_s) > 0)
    after = send_b - send_b[0] > 5.0
    assert np.abs(t_b - send_b)[after].max() < 1e-3


def test_mapping_reanchors_given_the_mcu_clock_jumping_forwards():
    send_s, t_us, arrival_s = link(200.0, 30.0, 1000, seed=3)
    half = len(t_us) // 2
    t_us[half:] = (t_us[half:] + 7_000_000) % 2**32  # 7 s jump ahead
    mapper = ClockMapper()
    t_s = run(mapper, t_us, arrival_s)
    assert mapper.reanchors == 1
    assert np.all(np.diff(t_s) > 0)
    after = np.arange(len(t_s)) > half + 5 * 200
    assert np.abs(t_s - send_s)[after].max() < 1e-3


def test_no_reanchor_and_no_squeezed_samples_given_a_host_too_busy_to_read_for_two_seconds():
    # Until 40 s every read comes 12 ms late (a slow USB poll), and 20 s in
    # the host reads nothing for 3 s: the frames wait in the port's buffer
    # and arrive together.  From 40 s the reads are prompt: a new smallest
    # delay lowers the fit by 12 ms.  The device's clock never jumped.
    send_s, t_us, arrival_s = link(200.0, 70.0, 1000, seed=4)
    since_s = send_s - send_s[0]
    arrival_s[since_s < 40.0] += 0.012
    busy = (since_s > 20.0) & (since_s < 23.0)
    arrival_s[busy] = send_s[busy][-1] + 0.02
    arrival_s = np.maximum.accumulate(arrival_s)
    mapper = ClockMapper()
    t_s = run(mapper, t_us, arrival_s)
    assert mapper.reanchors == 0
    true_step = np.diff(send_s)
    converged = (send_s - send_s[0] > 5.0)[1:]
    ratio = np.diff(t_s)[converged] / true_step[converged]
    # within the slew of the device's step at the fitted skew, which tilts by
    # about 12 ms over the fit's 20 s window while the window holds both levels
    bound = ClockSettings().max_slew + 0.002
    assert 1.0 - bound <= ratio.min() and ratio.max() <= 1.0 + bound, (ratio.min(), ratio.max())
    # back within 1 ms once the fit's window has only the new level in it
    assert np.abs(t_s - send_s)[since_s > 62.0].max() < 1e-3


def test_settings_are_checked():
    with pytest.raises(ValueError):
        ClockSettings(block_s=0.0)
    with pytest.raises(ValueError):
        ClockSettings(window_blocks=1)
    with pytest.raises(ValueError):
        ClockSettings(max_slew=0.0)
