"""The smoother core against simulated truth and real KITTI data (no bus)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim.scenarios import make_truth
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from services.smoother import kitti
from services.smoother.core import SmootherCore
from services.smoother.settings import SmootherSettings
from shared import messages
from shared.config import ConfigError, from_table
from shared.core import Result
from shared.earth import LocalFrame
from shared.frames import quat_to_dcm
from shared.offline import merge_by_time, run_core
from tests.conftest import data_dir
from tests.helpers import nav_arrays, replay_navigator

pytestmark = pytest.mark.cost_s(65)


def smoother(settings: SmootherSettings) -> SmootherCore:
    """A smoother core that may take its origin from its own fix (it is alone)."""
    core = SmootherCore(settings)
    core.permit_own_origin(Result())
    return core


def steps(core, items):
    """Each ``(kind, msg)`` stepped in order straight into the core; the Results."""
    return [core.step(kind, msg) for kind, msg in items]


def navs_of(results) -> list[dict]:
    return [m for r in results for kind, m in r.out if kind == "nav"]


def diags_of(results) -> list[dict]:
    return [m for r in results for kind, m in r.out if kind == "diag"]


def horizontal_error_m(result, truth) -> np.ndarray:
    k = np.searchsorted(truth.t_s, result.t_s)
    return np.linalg.norm(result.pos_n_m[:, :2] - truth.pos_n_m[k, :2], axis=1)


@pytest.fixture(scope="module")
def heli():
    """240 s of the helicopter (rest, climb, circuits, the 20 s outage at 150 s and
    the 40 m glitch at 225 s), seed 0, default sensor errors, through the core."""
    truth = make_truth("heli", seed=0, duration_s=240.0)
    errors = SensorErrors()
    samples = simulate_imu(truth, errors, seed=0)
    gps = simulate_gps(truth, errors, seed=0)
    core = SmootherCore(SmootherSettings())
    result = replay_navigator(core, LocalFrame(*truth.origin_deg_m), imu_messages(samples, truth),
                              gps)
    return truth, samples, core, result


def test_position_coasts_within_metres_given_heli_when_gps_out_for_20_s(heli):
    truth, _, _, result = heli
    (t0, t1), = truth.gps_outages
    err = horizontal_error_m(result, truth)
    first_10_s = (result.t_s >= t0) & (result.t_s < t0 + 10.0)
    whole = (result.t_s >= t0) & (result.t_s < t1)
    assert err[first_10_s].max() < 5.0   # m
    assert err[whole].max() < 12.0       # m
    # the published sigma grows through the outage and is not over-confident
    std_h = np.hypot(result.pos_std_m[:, 0], result.pos_std_m[:, 1])
    assert std_h[whole][-1] > 4 * std_h[whole][0]
    assert err[whole][-1] < 3 * std_h[whole][-1]
    # the first fix after the outage passes the gate: the prediction's sigma opened it
    after = [d for d in result.diags if d["source"] == "gps" and d["t"] >= t1][0]
    assert after["fused"] and after["t"] == pytest.approx(t1)


def test_glitch_fixes_rejected_and_error_small_given_40_m_glitch_when_flying(heli):
    truth, _, core, result = heli
    (t0, t1, offset), = truth.gps_glitches
    glitch = [d for d in result.diags if d["source"] == "gps" and t0 <= d["t"] < t1]
    assert len(glitch) == 3
    assert not any(d["fused"] for d in glitch)
    assert all(d["reason"] == "innovation gate" and d["test_ratio"] > 1.0 for d in glitch)
    # innovation = predicted - measured: about minus the 40 m offset
    assert np.allclose(glitch[0]["innov"][:2], -np.asarray(offset[:2]), atol=3.0)
    err = horizontal_error_m(result, truth)
    through = (result.t_s >= t0) & (result.t_s < t1 + 2.0)
    assert err[through].max() < 3.0  # m
    assert core.counters()["gps_rejected_gate"] >= 3


def test_every_epoch_has_a_decision_given_heli_when_run(heli):
    truth, _, core, result = heli
    gps_diag = [d for d in result.diags if d["source"] == "gps"]
    n_epochs = int(truth.t_s[-1]) + 1  # 1 Hz receiver
    # the last fix waits for a keyframe after it: the run ends first; the first
    # waited for the first rest window to be judged and is left unused (the
    # second initialises)
    assert len({d["t"] for d in gps_diag}) == n_epochs - 1
    for d in gps_diag:
        messages.validate("diag", d)
        if d["innov"]:
            assert len(d["innov"]) == len(d["innov_var"]) == 3
            assert min(d["innov_var"]) > 0.0
    assert sum(d["reason"] == "no fix" for d in gps_diag) == 20
    c = core.counters()
    assert c["gps_received"] == n_epochs
    assert c["gps_used"] + c["gps_down_weighted"] + c["gps_rejected_gate"] + c["gps_no_fix"] \
        == n_epochs - 2
    assert c["gps_waiting"] == 1
    assert c["vel_used"] > 150


def test_biases_estimated_within_a_third_given_heli_when_flown(heli):
    _, samples, core, _ = heli
    acc_bias, gyr_bias = core.bias
    assert np.all(np.abs(acc_bias - samples.acc_bias_b_m_s2)
                  <= np.abs(samples.acc_bias_b_m_s2) / 3 + 0.01)   # m/s^2
    assert np.all(np.abs(gyr_bias - samples.gyr_bias_b_rad_s)
                  <= np.abs(samples.gyr_bias_b_rad_s) / 3 + 1e-4)  # rad/s


def errors_at_fixes(result, truth, fixes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(raw fix horizontal error (N,), navigator's at the fix times (N,), their
    indices into result (N,)) for the gps messages ``fixes``."""
    frame = LocalFrame(*truth.origin_deg_m)
    t = np.array([m["t"] for m in fixes])
    gps_n = np.array([frame.to_ned(m["lat"], m["lon"], m["alt"]) for m in fixes])
    k = np.searchsorted(truth.t_s, t)
    gps_err = np.linalg.norm(gps_n[:, :2] - truth.pos_n_m[k, :2], axis=1)
    i = np.searchsorted(result.t_s, t).clip(0, len(result.t_s) - 1)
    return gps_err, horizontal_error_m(result, truth)[i], i


def test_horizontal_error_below_raw_gps_given_heli_when_glitch_counted(heli):
    truth, _, _, result = heli
    fixes = [m for m in simulate_gps(truth, SensorErrors(), seed=0) if m["lat"] is not None]
    gps_err, nav_err, _ = errors_at_fixes(result, truth, fixes)
    rms = lambda x: math.sqrt(np.mean(x ** 2))  # noqa: E731
    # the glitch's 40 m count for the receiver, not for the smoother that rejected them
    assert rms(nav_err) < 0.95 * rms(gps_err)


WHITE_GPS = dict(gps_bias_std_m=0.0, gps_uere_m=2.0, gps_min_std_m=0.5)
"""The receiver's whole error taken as white (no slow-error state)."""


def test_sigma_tells_the_error_and_beats_raw_gps_given_gps_error_state_when_glitch_left_out(heli):
    """The receiver's error wanders (Gauss-Markov, 1.5 m, 100 s): with it as a
    state (the default) fixes are not averaged as if independent, so the
    published sigma is the size of the error, and the error below the raw fix's."""
    truth, _, _, result = heli
    (g0, g1, _), = truth.gps_glitches
    fixes = [m for m in simulate_gps(truth, SensorErrors(), seed=0)
             if m["lat"] is not None and not g0 <= m["t"] < g1 and m["t"] >= 1.0]
    gps_err, nav_err, i = errors_at_fixes(result, truth, fixes)
    std_h = np.hypot(result.pos_std_m[i, 0], result.pos_std_m[i, 1])
    rms = lambda x: math.sqrt(np.mean(x ** 2))  # noqa: E731
    assert rms(nav_err) < 1.0 * rms(gps_err)
    assert 0.6 < rms(nav_err / std_h) < 1.5


def test_gps_bias_factor_jacobians_given_lever_arm_when_central_differences():
    import gtsam
    from gtsam.symbol_shorthand import G, X

    from services.smoother.factors import gauss_markov_factor, gps_bias_factor, heading_factor
    pose = gtsam.Pose3(gtsam.Rot3.Ypr(0.7, -0.2, 0.3), np.array([3.0, -1.0, 2.0]))
    g = np.array([0.4, -0.3, 1.1])
    values = gtsam.Values()
    values.insert(X(0), pose)
    values.insert(G(0), g)
    values.insert(G(1), -g)
    lever = np.array([0.5, -0.2, -0.3])
    noise = gtsam.noiseModel.Unit.Create(3)
    for factor, keys in ((gps_bias_factor(X(0), G(0), np.array([1.0, 2.0, 3.0]), lever, noise),
                          (X(0), G(0))),
                         (gauss_markov_factor(G(0), G(1), 0.9, [1.0] * 3), (G(0), G(1))),
                         (heading_factor(X(0), 0.5, gtsam.noiseModel.Unit.Create(1)), (X(0),))):
        lin = factor.linearize(values)
        A = lin.jacobian()[0]
        col = 0
        for key in keys:
            dim = 6 if key == X(0) else 3
            for j in range(dim):
                d = np.zeros(dim)
                d[j] = 1e-6
                plus, minus = gtsam.Values(values), gtsam.Values(values)
                if key == X(0):
                    plus.update(key, pose.retract(d))
                    minus.update(key, pose.retract(-d))
                else:
                    plus.update(key, values.atVector(key) + d)
                    minus.update(key, values.atVector(key) - d)
                numeric = (factor.unwhitenedError(plus) - factor.unwhitenedError(minus)) / 2e-6
                assert np.allclose(A[:, col], numeric, atol=1e-6)
                col += 1


def rest_stream(duration_s: float, t0_s: float = 100.0):
    """A level vehicle at rest at the Quito origin: IMU 100 Hz, GPS 1 Hz, exact."""
    lat0, lon0, alt0 = (-0.21, -78.49, 2800.0)
    imu = [messages.make("imu", t=t0_s + i / 100.0, src_ns=i, seq=i % 65536,
                         acc=[0.0, 0.0, -9.80665], gyr=[0.0, 0.0, 0.0], mag=None)
           for i in range(int(duration_s * 100) + 1)]
    gps = [gps_msg(t0_s + j, lat0, lon0, alt0) for j in range(int(duration_s) + 1)]
    return imu, gps


def gps_msg(t, lat, lon, alt, **over):
    return messages.make("gps", t=t, src_ns=int(t * 1e9), utc=None, lat=lat, lon=lon, alt=alt,
                         geoid_sep=None, fix=1, sats=8, hdop=1.0, speed=0.0, course=None) | over


def test_bad_gps_counted_and_dropped_given_corrupt_fields_when_fed():
    imu, gps = rest_stream(8.0)
    core = SmootherCore(SmootherSettings())
    items = merge_by_time(imu=imu, gps=gps)
    bad = [gps_msg(103.5, 95.0, -78.49, 2800.0), gps_msg(103.6, -0.21, 400.0, 2800.0),
           gps_msg(103.7, -0.21, -78.49, 2800.0, hdop=0.0),
           gps_msg(103.8, -0.21, -78.49, 2800.0, speed=-1.0),
           gps_msg(103.9, None, None, None, fix=1), gps_msg(103.95, -0.21, -78.49, 2800.0, fix=-1)]
    at = next(i for i, (_, m) in enumerate(items) if m["t"] > 103.45)
    items[at:at] = [("gps", m) for m in bad]
    stale_imu = messages.make("imu", t=102.0, src_ns=0, seq=0, acc=[0.0, 0.0, -9.8],
                              gyr=[0.0, 0.0, 0.0], mag=None)
    items.insert(at, ("imu", stale_imu))
    result = nav_arrays(run_core(core, items), LocalFrame(-0.21, -78.49, 2800.0))
    # what no receiver reports stops at the input path's limits; a fix without
    # a position at the core
    assert result.counters["limits_rejected_gps"] == 5
    assert core.counters()["gps_dropped_bad"] == 1
    assert any("latitude 95 deg outside" in r for r in result.dropped)
    assert any("hdop 0 outside" in r for r in result.dropped)
    assert "gps fix without lat, lon or alt" in result.dropped
    assert any("imu t broke the stream" in r for r in result.dropped)
    # and it kept navigating: at rest, within a metre of the antenna
    assert np.abs(result.pos_n_m[-1]).max() < 1.0
    assert result.t_s[-1] == pytest.approx(108.0)


def test_late_fix_attached_and_too_old_fix_dropped_given_delayed_sentences_when_fed():
    imu, gps = rest_stream(30.0)
    settings = SmootherSettings(lag_s=5.0)
    core = SmootherCore(settings)
    # the receiver falls silent after 104 s; at 114.5 s two delayed fixes arrive, in
    # order (the schedule drops a fix older than the last one before any core sees it)
    items = merge_by_time(imu=imu, gps=gps[:5])
    too_old = gps_msg(104.0 + 0.01, -0.21, -78.49, 2800.0)  # 10.5 s late: beyond the lag
    late = gps_msg(112.5, -0.21, -78.49, 2800.0)      # 2 s late: within it
    at = next(i for i, (_, m) in enumerate(items) if m["t"] > 114.5)
    items[at:at] = [("gps", too_old), ("gps", late)]
    result = nav_arrays(run_core(core, items), LocalFrame(-0.21, -78.49, 2800.0))
    late_diag = [d for d in result.diags if d["t"] == 112.5]
    assert late_diag and late_diag[0]["fused"]
    old_diag = [d for d in result.diags if d["t"] == pytest.approx(104.01)]
    assert old_diag and not old_diag[0]["fused"]
    assert old_diag[0]["reason"] == "older than the smoother lag"
    assert core.counters()["gps_dropped_stale"] == 1


def test_lever_arm_removed_given_antenna_offset_when_fixes_at_antenna():
    truth = make_truth("rover", seed=1, duration_s=30.0)
    errors = SensorErrors.ideal(gps_white_std_m=(0.05, 0.05, 0.05), gps_vel_std_m_s=0.02)
    samples = simulate_imu(truth, errors, seed=1)
    lever_b_m = np.array([0.0, 0.0, -1.5])   # antenna 1.5 m above the body origin
    frame = LocalFrame(*truth.origin_deg_m)
    gps = []
    for m in simulate_gps(truth, errors, seed=1):
        k = np.searchsorted(truth.t_s, m["t"])
        p = frame.to_ned(m["lat"], m["lon"], m["alt"]) + quat_to_dcm(truth.q_nb[k]) @ lever_b_m
        lat, lon, alt = frame.to_geodetic(p)
        gps.append(m | {"lat": lat, "lon": lon, "alt": alt})
    imu = imu_messages(samples, truth)
    errs = {}
    for arm in ((0.0, 0.0, 0.0), tuple(lever_b_m)):
        settings = SmootherSettings(lever_arm_b_m=arm, gps_uere_m=0.1, gps_min_std_m=0.1)
        result = replay_navigator(SmootherCore(settings), frame, imu, gps)
        k = np.searchsorted(truth.t_s, result.t_s)
        errs[arm] = np.abs(result.pos_n_m[:, 2] - truth.pos_n_m[k, 2])[result.t_s > 5].mean()
    assert errs[tuple(lever_b_m)] < 0.3       # m, the arm configured
    assert errs[(0.0, 0.0, 0.0)] > 1.0         # m, ignoring it puts the body 1.5 m high


def test_settings_from_toml_given_units_in_names_when_loaded():
    s = from_table(SmootherSettings, {"lag_s": 12.0, "lever_arm_b_m": [0.1, 0.0, -0.3]},
                   "smoother")
    assert s.lag_s == 12.0 and s.lever_arm_b_m == (0.1, 0.0, -0.3)
    with pytest.raises(ConfigError, match="unknown setting"):
        from_table(SmootherSettings, {"lag": 12.0}, "smoother")
    with pytest.raises(ConfigError, match="give all or none"):
        from_table(SmootherSettings, {"origin_lat_deg": 1.0}, "smoother")


def test_kitti_held_out_fixes_within_metres_given_every_other_fix_when_first_minute():
    """Real data: GTSAM's KITTI drive (z up, converted to NED once in
    services.smoother.kitti).  The first 100 s; every other fix used, the
    others held out and scored in 3-D."""
    data = kitti.load(data_dir("gtsam_kitti"))
    t_end = data.t_imu_s[0] + 100.0
    n = int(np.searchsorted(data.t_gps_s, t_end))
    used = [i for i in range(n) if i % 2 == 0 or i == 1]
    held = [i for i in range(n) if i not in used]
    imu = [m for m in kitti.imu_messages(data) if m["t"] < t_end]
    core = SmootherCore(SmootherSettings(**kitti.SETTINGS))
    result = replay_navigator(core, LocalFrame(*kitti.ORIGIN_DEG_M), imu,
                              kitti.gps_messages(data, used))
    held = [i for i in held if data.t_gps_s[i] > result.t_s[0]]
    est = np.column_stack([np.interp(data.t_gps_s[held], result.t_s, result.pos_n_m[:, a])
                           for a in range(3)])
    err_3d = np.linalg.norm(est - data.pos_n_m[held], axis=1)
    assert len(held) > 40
    assert math.sqrt(np.mean(err_3d ** 2)) < 1.5   # m
    assert core.counters()["gps_rejected_gate"] <= 2


def test_settings_reject_nonsense_given_bad_values_when_built():
    with pytest.raises(ValueError, match="keyframe_rate_hz"):
        SmootherSettings(keyframe_rate_hz=0.0)
    with pytest.raises(ValueError, match="3 keyframes"):
        SmootherSettings(lag_s=0.2)


def test_restarts_from_next_fix_given_imu_gap_when_stream_resumes():
    imu, gps = rest_stream(10.0)
    gap = [m for m in imu if not 104.0 < m["t"] < 105.0]   # 1 s without IMU
    core = SmootherCore(SmootherSettings())
    result = replay_navigator(core, LocalFrame(-0.21, -78.49, 2800.0), gap, gps)
    assert core.counters()["resets"] == 1
    assert any("imu gap 1.000 s: smoother reset" in r for r in result.dropped)
    assert not np.any((result.t_s > 104.0) & (result.t_s < 105.0))
    assert result.t_s[-1] == pytest.approx(110.0) and np.abs(result.pos_n_m[-1]).max() < 1.0
    assert sum(d["reason"] == "initial position prior" for d in result.diags) == 2


def test_nav_in_the_adopted_frame_given_standby_when_fixes_arrive_first():
    imu, gps = rest_stream(4.0)
    core = SmootherCore(SmootherSettings())  # standby: no origin of its own
    items = merge_by_time(imu=imu, gps=gps)
    first = steps(core, items[:250])
    assert core.initialised  # in the frame of its first fix
    assert not any(kind == "nav_origin" for r in first for kind, _ in r.out)
    core.adopt((-0.2101, -78.49, 2800.0), {}, Result())  # the active navigator's, 11 m south
    outs = steps(core, items[250:])
    assert not any(kind == "nav_origin" for r in outs for kind, _ in r.out)
    # pos_ned in the adopted frame: the vehicle sits 11 m north of that origin
    assert navs_of(outs)[-1]["pos_ned"][0] == pytest.approx(11.1, abs=0.5)
    assert navs_of(outs)[-1]["lat"] == pytest.approx(-0.21, abs=1e-5)
    with pytest.raises(RuntimeError, match="cannot move"):
        core.set_origin(0.0, 0.0, 0.0)


def test_alignment_takes_attitude_and_heading_given_their_messages_when_initialising():
    imu, gps = rest_stream(3.0)
    core = smoother(SmootherSettings())
    roll, pitch, yaw = 0.0, 0.0, 1.2
    core.step("attitude", messages.make(
        "attitude", t=100.0, src_ns=0, seq=0, roll=roll, pitch=pitch, yaw=0.0,
        q=[1.0, 0.0, 0.0, 0.0], std=[0.01] * 3, gyro_bias=[0.0] * 3))
    core.step("heading", messages.make("heading", t=100.0, src_ns=0, heading=1.25,
                                       heading_true=yaw, calibrated=True, field=30.0))
    navs = navs_of(steps(core, merge_by_time(imu=imu, gps=gps)))
    assert navs[-1]["yaw"] == pytest.approx(yaw, abs=0.02)
    assert navs[-1]["q"][0] == pytest.approx(math.cos(yaw / 2), abs=0.01)


@pytest.mark.parametrize("period_s", [1.0, 0.0])
def test_compass_corrects_a_wrong_start_yaw_given_heading_factors_when_climbing(period_s):
    """Heli, the first 34 s (12 s at rest, spin-up, vertical climb to a hover):
    the first heading (at the alignment) is 14 deg off, the calibrated ones
    after it are right (0.5 deg noise).  GPS says nothing about the yaw until
    the vehicle accelerates (35 s): only heading factors bring it back
    (period 0: none, the contrast)."""
    truth = make_truth("heli", seed=0, duration_s=45.0)
    errors = SensorErrors()
    imu = imu_messages(simulate_imu(truth, errors, seed=0), truth)
    gps = simulate_gps(truth, errors, seed=0)
    core = smoother(SmootherSettings(heading_factor_period_s=period_s))
    true_yaw = np.array([math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
                         for w, x, y, z in truth.q_nb])
    rng = np.random.default_rng(5)
    yaw_err, diag = [], []
    for kind, msg in merge_by_time(imu=imu, gps=gps):
        if msg["t"] > 34.0:
            break
        if kind == "gps":
            diag += diags_of([core.step("gps", msg)])
            continue
        k = np.searchsorted(truth.t_s, msg["t"])
        off = 0.25 if not core.initialised else rng.normal(0.0, math.radians(0.5))
        core.step("heading", messages.make("heading", t=msg["t"], src_ns=msg["src_ns"],
                                           heading=0.0, heading_true=float(true_yaw[k] + off),
                                           calibrated=True, field=30.0))
        out = core.step("imu", msg)
        diag += diags_of([out])
        for nav in navs_of([out]):
            if msg["t"] > 25.0:  # climbing and hovering
                yaw_err.append(abs(math.remainder(nav["yaw"] - true_yaw[k], math.tau)))
    worst_deg = math.degrees(max(yaw_err))
    heading_diag = [d for d in diag if d["source"] == "heading"]
    if period_s > 0.0:
        assert worst_deg < 2.0, worst_deg
        # one a second from the alignment (at 0.2 s) on, all fused
        assert 32 <= len(heading_diag) <= 34
        assert core.counters()["heading_used"] == len(heading_diag)
    else:
        assert worst_deg > 10.0, worst_deg
        assert not heading_diag


def test_uncalibrated_compass_start_left_to_gps_given_29_deg_off_when_accelerating():
    """Heli: the only heading is at the alignment, uncalibrated and 29 deg off.
    It is a first guess only (the yaw is not aligned by it): the in-motion
    alignment at the first accelerations (35-50 s) brings the yaw within
    2 deg."""
    truth = make_truth("heli", seed=0, duration_s=45.0)
    errors = SensorErrors()
    imu = imu_messages(simulate_imu(truth, errors, seed=0), truth)
    core = smoother(SmootherSettings())
    true_yaw = np.array([math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
                         for w, x, y, z in truth.q_nb])
    yaw_err = []
    for kind, msg in merge_by_time(imu=imu, gps=simulate_gps(truth, errors, seed=0)):
        if kind == "gps":
            core.step("gps", msg)
            continue
        k = np.searchsorted(truth.t_s, msg["t"])
        if not core.initialised:
            core.step("heading", messages.make("heading", t=msg["t"], src_ns=msg["src_ns"],
                                               heading=0.0, heading_true=float(true_yaw[k] + 0.5),
                                               calibrated=False, field=30.0))
        for nav in navs_of([core.step("imu", msg)]):
            if msg["t"] > 50.0:
                yaw_err.append(abs(math.remainder(nav["yaw"] - true_yaw[k], math.tau)))
    worst_deg = math.degrees(max(yaw_err))
    assert worst_deg < 2.0, worst_deg
    assert core.counters()["yaw_alignments"] == 1


@pytest.mark.parametrize("max_gap_s, rejected", [(5.0, False), (1e9, True)])
def test_sparse_fixes_not_refused_given_10_s_between_them_on_kitti(max_gap_s, rejected):
    """Real data, GTSAM's example setting: every 10th KITTI fix, the first 270 s.
    After 10 s on the IMU alone the prediction through a turn is 44 m off and
    over-confident; a fix that long after the last is fused (Huber), not refused
    (with the rule off, the contrast: refused, and the next one is worse)."""
    data = kitti.load(data_dir("gtsam_kitti"))
    t_end = data.t_imu_s[0] + 270.0
    n = int(np.searchsorted(data.t_gps_s, t_end))
    used = sorted({1, 2} | {i for i in range(n) if i % 10 == 0})
    held = [i for i in range(n) if i not in used and i > 2]
    imu = [m for m in kitti.imu_messages(data) if m["t"] < t_end]
    core = SmootherCore(SmootherSettings(**(kitti.SETTINGS | {"gps_gate_max_gap_s": max_gap_s})))
    result = replay_navigator(core, LocalFrame(*kitti.ORIGIN_DEG_M), imu,
                              kitti.gps_messages(data, used))
    est = np.column_stack([np.interp(data.t_gps_s[held], result.t_s, result.pos_n_m[:, a])
                           for a in range(3)])
    rms_3d = math.sqrt(np.mean(np.linalg.norm(est - data.pos_n_m[held], axis=1) ** 2))
    assert (core.counters()["gps_rejected_gate"] > 0) == rejected, core.counters
    assert (rms_3d < 12.0) != rejected, rms_3d  # m, real time (each estimate before the next fix)


def test_sigma_counts_the_receivers_slow_error_given_the_white_gps_model():
    """White GPS model: the graph averages fixes whose slow errors are one and
    the same; the published sigma adds that error back (gps_unmodelled_std_m),
    so it is the size of the real error, not a third."""
    truth = make_truth("heli", seed=0, duration_s=120.0)
    errors = SensorErrors()
    samples = simulate_imu(truth, errors, seed=0)
    core = SmootherCore(SmootherSettings(**WHITE_GPS))
    result = replay_navigator(core, LocalFrame(*truth.origin_deg_m),
                              imu_messages(samples, truth), simulate_gps(truth, errors, seed=0))
    moving = result.t_s > 60.0  # aligned, GPS in use
    err = horizontal_error_m(result, truth)[moving]
    std_h = np.hypot(result.pos_std_m[moving, 0], result.pos_std_m[moving, 1])
    z = math.sqrt(np.mean((err / std_h) ** 2))
    assert 0.5 < z < 2.0, z
    s = core.settings.gps_unmodelled_std_m
    graph_only = np.sqrt(np.maximum(std_h ** 2 - 2.0 * s * s, 1e-12))
    assert math.sqrt(np.mean((err / graph_only) ** 2)) > 2.0  # what the marginal alone claims
