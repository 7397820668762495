"""Restarts from a state file (``shared.state``), core by core, against known truth.

The deployed system's restarts (kill -9 while driving and flying) are
``tests/test_restart_deploy.py``; here the cores alone: a state taken from a
run, a new core restored from it in the middle of a manoeuvre.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from services.attitude.core_eskf import EskfCore
from shared import G0_M_S2, frames, state
from tests.helpers import replay_attitude as replay
from tests.test_attitude_eskf import NOISY, REST_S, SETTINGS, synthetic

SPEED_M_S, TURN_RAD_S = 12.0, 0.3  # bank atan(V w / g) = 20 deg
BANK_RAD = math.atan(SPEED_M_S * TURN_RAD_S / G0_M_S2)


def _turn(t):
    ramp = min(max((t - REST_S) / 4.0, 0.0), 1.0)
    return ramp * BANK_RAD, TURN_RAD_S * max(t - REST_S - 2.0, 0.0) * ramp


def _rate(t, q):
    h = 1e-4
    (r0, y0), (r1, y1) = _turn(t - h), _turn(t + h)
    roll, yaw_rate, roll_rate = 0.5 * (r0 + r1), (y1 - y0) / (2 * h), (r1 - r0) / (2 * h)
    return (roll_rate, yaw_rate * math.sin(roll), yaw_rate * math.cos(roll))


def _accel(t):
    roll, yaw = _turn(t)
    ramp = math.tan(roll) / math.tan(BANK_RAD)
    return G0_M_S2 * math.tan(BANK_RAD) * ramp * np.array([-math.sin(yaw), math.cos(yaw), 0.0])


def _gps(times):
    return [{"v": 1, "t": 100.0 + t, "src_ns": 0, "utc": None, "lat": 0.0, "lon": 0.0,
             "alt": 0.0, "geoid_sep": None, "fix": 1, "sats": 8, "hdop": 1.0,
             "speed": SPEED_M_S if t >= REST_S else 0.0, "course": None} for t in times]


def _coordinated_turn():
    return synthetic(_rate, 40.0, accel_n_m_s2=_accel, **NOISY)


def test_roll_within_1_deg_in_2_s_given_fresh_state_when_restarted_in_a_banked_turn():
    msgs, q_true = _coordinated_turn()
    first = EskfCore(SETTINGS)
    replay(first, msgs[:2000], _gps(np.arange(20.0)))
    saved = first.snapshot()
    assert saved["kind"] == "attitude" and saved["t"] == msgs[1999]["t"]
    restart_k = 2300  # 3 s later, banked 20 deg and turning
    core = EskfCore(SETTINGS)
    core.restore(saved)
    run = replay(core, msgs[restart_k:], _gps(np.arange(24.2, 40.0)))
    assert core.counters()["state_restored"] == 1
    true_roll = np.array([frames.quat_to_euler(q)[0] for q in q_true[restart_k:]])
    k = run.seq - restart_k
    err_deg = np.degrees(np.abs(frames.wrap_pi(run.euler_rad[:, 0] - true_roll[k])))
    after_2_s = run.t_s >= run.t_s[0] + 2.0
    assert err_deg[after_2_s].max() < 1.0, err_deg[after_2_s].max()
    # aligned only when it is: every sample published aligned is within 3 sigma
    sigma_deg = np.degrees(run.std_rad[:, 0])
    assert np.all(err_deg[run.aligned] < 3.0 * sigma_deg[run.aligned] + 0.2)
    np.testing.assert_allclose(run.gyro_bias_rad_s[0], saved["gyro_bias"])


def test_state_ignored_and_counted_given_a_stale_or_foreign_file_when_restarted():
    msgs, _ = _coordinated_turn()
    first = EskfCore(SETTINGS)
    replay(first, msgs[:700])
    saved = first.snapshot()
    cases = {"stale": dataclasses.replace(SETTINGS, state_max_age_s=1.0),
             "other_timeline": SETTINGS, "other_kind": SETTINGS}
    for reason, settings in cases.items():
        core = EskfCore(settings)
        if reason == "other_timeline":
            core.restore(saved | {"t": 1e9})
        elif reason == "other_kind":
            core.restore(saved | {"kind": "dr"})
        else:
            core.restore(saved)
        replay(core, msgs[1500:1700])
        assert core.counters().get(f"state_ignored_{reason}") == 1, (reason, core.counters())
        assert "state_restored" not in core.counters()
        assert core.start_verdict != "restart"


def test_state_file_round_trips_atomically_given_a_snapshot(tmp_path):
    path = tmp_path / "state" / "attitude-uav0-board.json"
    rec = state.state_record("attitude", 12.5, gyro_bias=[0.1, 0.2, 0.3])
    state.write_atomically(path, rec)
    assert state.read(path) == (rec, None)
    assert list(path.parent.iterdir()) == [path]  # no temporary file left behind
    path.write_text("{not json")
    got, error = state.read(path)
    assert got is None and "not JSON" in error
    assert state.read(tmp_path / "absent.json") == (None, None)


# ---- dead reckoning ----------------------------------------------------------

def _dr_runs(kill_s: float, down_s: float, **settings_kw):
    """A DR core over the rover up to ``kill_s``, and one restored from its last
    snapshot (taken 0.3 s before) that runs from ``kill_s + down_s``, beside one
    that never stopped: (truth, uninterrupted run, restarted run, restarted core)."""
    from services.dr import make_core
    from services.dr.settings import DrSettings
    from services.sim.scenarios import make_truth
    from shared.offline import run_core
    from tests.test_dr_sim import sim_stream

    truth = make_truth("rover", seed=3)
    t0 = truth.t_s[0]
    stream = [(k, m) for k, m in sim_stream(truth, seed=3)[0]
              if m["t"] < t0 + kill_s + down_s + 12.0]
    settings = DrSettings(**settings_kw)
    whole = run_core(make_core(settings), stream)
    first = make_core(settings)
    run_core(first, [(k, m) for k, m in stream if m["t"] < t0 + kill_s - 0.3])
    saved = first.snapshot()
    restarted = make_core(settings)
    restarted.restore(saved)
    run = run_core(restarted, [(k, m) for k, m in stream if m["t"] >= t0 + kill_s + down_s])
    return truth, whole, run, restarted, saved


def _h_err(truth, nav: list[dict]) -> dict:
    k = np.round((np.array([m["t"] for m in nav]) - truth.t_s[0]) * truth.imu_rate_hz).astype(int)
    err = np.array([m["pos_ned"] for m in nav]) - truth.pos_n_m[k]
    return dict(zip(k.tolist(), err[:, :2]))


def test_dr_resumes_in_its_origin_given_fresh_state_when_restarted_entering_a_turn():
    # the rover turns at 36-41 s (0.3 rad/s at 2 m/s): killed at 35.5 s, down 2.5 s
    truth, whole, run, core, saved = _dr_runs(35.5, 2.5)
    assert core.origin == tuple(saved["origin"])
    assert [m for m in run.of("nav_origin")] and all(
        (o["lat0"], o["lon0"], o["alt0"]) == core.origin for o in run.of("nav_origin"))
    c = core.counters()
    assert c["state_restored"] == 1 and c["resume_bridged_by_gps"] == 1, c
    ref, got = _h_err(truth, whole.of("nav")), _h_err(truth, run.of("nav"))
    k10 = min(got) + 1000  # 10 s after the restart
    # the restart's own error: against the run that never stopped (same origin)
    added = got[k10] - ref[k10]
    added_m = float(np.hypot(*added))
    # 2.8 s at 2 m/s into a turn: the saved velocity is 0.8 m/s off by then
    assert added_m < 1.0, added_m
    nav10 = run.of("nav")[1000]
    assert nav10["t"] == truth.t_s[k10]
    sigma_added = np.sqrt(np.square(nav10["pos_std"][:2]) - np.square(saved["pos_std"][:2]))
    assert np.all(np.abs(added) < 3.0 * sigma_added), (added, sigma_added)  # honest


def test_dr_keeps_origin_and_resumes_from_gps_given_a_state_too_old_to_resume_from():
    truth, whole, run, core, saved = _dr_runs(35.5, 2.5, resume_max_age_s=1.0)
    c = core.counters()
    assert c["state_ignored_stale"] == 1 and c["resumed_from_gps"] == 1, c
    assert core.origin == tuple(saved["origin"])
    got = _h_err(truth, run.of("nav"))
    ref = _h_err(truth, whole.of("nav"))
    k = min(got)
    assert float(np.hypot(*(got[k] - ref[k]))) < 6.0  # a fix's error, not a new frame


def test_bridge_is_the_chord_given_a_steady_turn_and_linear_given_no_turn():
    from services.dr.base import bridge_displacement
    speed, rate, gap = 12.0, 0.38, 6.0  # a helicopter's turn, a loaded host's restart
    c0, c1 = 0.3, 0.3 + rate * gap
    v0 = np.array([speed * math.cos(c0), speed * math.sin(c0), -1.0])
    v1 = np.array([speed * math.cos(c1), speed * math.sin(c1), 1.0])
    radius = speed / rate
    chord = radius * np.array([math.sin(c1) - math.sin(c0), math.cos(c0) - math.cos(c1)])
    got = bridge_displacement(v0, v1, gap, 1.0, steps=256)
    np.testing.assert_allclose(got[:2], chord, atol=0.01)
    assert got[2] == 0.0
    straight = bridge_displacement(np.array([2.0, 0, 0]), np.array([4.0, 0, 0]), 3.0, 1.0)
    np.testing.assert_allclose(straight, [9.0, 0.0, 0.0], atol=1e-9)  # constant acceleration
