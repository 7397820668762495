"""Default attitude core (quaternion ESKF) against synthetic truth and numpy oracles.

Synthetic motion here is the test's own: body rates as functions of time,
integrated finely (10 sub-steps per IMU sample) into the true q_nb; the gyro
reports the mean rate over each sample interval, the accelerometer the
specific force ``C_nb^T (a_n - g_n)`` at the sample time.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from services.attitude.core_eskf import BG, EPS, EskfCore
from services.attitude.rotations import euler_std, quat_to_dcm
from services.attitude.settings import AttitudeSettings
from shared import G0_M_S2, frames, kalman
from tests.helpers import replay_attitude as replay
from tests.helpers import step

DEG = math.pi / 180.0
G_N = np.array([0.0, 0.0, G0_M_S2])
FS_HZ = 100.0
REST_S = 5.0
SETTINGS = AttitudeSettings(acc_level_at_rest=False)


MAG_N_UT = np.array([22.0, -2.0, 40.0])  # a field fixed in NED (what tells rest from a turn)


def synthetic(rate_b_rad_s, duration_s, *, q0=(1.0, 0.0, 0.0, 0.0), accel_n_m_s2=None,
              gyr_bias_b_rad_s=(0.0, 0.0, 0.0), acc_noise_m_s2=0.0, gyr_noise_rad_s=0.0,
              seed=0, fs_hz=FS_HZ, mag=True):
    """IMU messages and true q_nb (N, 4) for body rates ``rate_b_rad_s(t, q) -> (3,)``.

    accel_n_m_s2(t) -> (3,) kinematic acceleration in NED (default none);
    the magnetometer reads ``MAG_N_UT`` in the body with 0.3 uT noise (or
    nothing with ``mag=False``).
    """
    rng = np.random.default_rng(seed)
    dt = 1.0 / fs_hz
    n = int(round(duration_s * fs_hz))
    q = np.asarray(q0, dtype=float)
    msgs, qs = [], []
    sub = 10
    for k in range(n):
        t = k * dt
        w_mean = np.zeros(3)
        if k:
            for j in range(sub):
                w = np.asarray(rate_b_rad_s(t - dt + (j + 0.5) * dt / sub, q), dtype=float)
                q = frames.quat_mult(q, frames.rotvec_to_quat(w * dt / sub))
                w_mean += w / sub
            q = q / np.linalg.norm(q)
        a_n = np.zeros(3) if accel_n_m_s2 is None else np.asarray(accel_n_m_s2(t))
        f_b = frames.quat_to_dcm(q).T @ (a_n - G_N)
        acc = f_b + rng.normal(0.0, acc_noise_m_s2, 3)
        gyr = w_mean + np.asarray(gyr_bias_b_rad_s) + rng.normal(0.0, gyr_noise_rad_s, 3)
        m_b = (frames.quat_to_dcm(q).T @ MAG_N_UT + rng.normal(0.0, 0.3, 3)).tolist()
        msgs.append({"v": 1, "t": 100.0 + t, "src_ns": k, "seq": k, "acc": acc.tolist(),
                     "gyr": gyr.tolist(), "mag": m_b if mag else None})
        qs.append(q.copy())
    return msgs, np.array(qs)


def tumbling(t, q):
    if t < REST_S:
        return (0.0, 0.0, 0.0)
    return (0.6 * math.sin(0.9 * t), 0.5 * math.cos(0.7 * t), 0.4 * math.sin(0.5 * t))


def inclination_err_rad(q_est, q_true):
    """Angle between estimated and true body z axes seen in NED (BROAD's inclination)."""
    z_est = np.array([frames.quat_to_dcm(q)[2] for q in q_est])
    z_true = np.array([frames.quat_to_dcm(q)[2] for q in q_true])
    return np.arccos(np.clip(np.sum(z_est * z_true, axis=1), -1.0, 1.0))


NOISY = dict(gyr_bias_b_rad_s=(0.02, -0.015, 0.01), acc_noise_m_s2=0.04,
             gyr_noise_rad_s=math.radians(0.3))


@pytest.fixture(scope="module")
def tumble_run():
    msgs, q_true = synthetic(tumbling, 70.0, q0=frames.euler_to_quat(0.1, -0.05, 0.3), **NOISY)
    return replay(EskfCore(SETTINGS), msgs), q_true


def test_tilt_within_tolerance_given_tumbling_motion_when_filtering(tumble_run):
    run, q_true = tumble_run
    moving = run.t_s >= 100.0 + REST_S + 5.0
    tilt = inclination_err_rad(run.q_nb[moving], q_true[moving])
    assert np.sqrt(np.mean(tilt ** 2)) < 0.15 * DEG
    assert tilt.max() < 0.6 * DEG
    true_euler = np.array([frames.quat_to_euler(q) for q in q_true[moving]])
    away = np.abs(true_euler[:, 1]) < 60 * DEG  # roll is ill-defined near pitch +-90
    err = frames.wrap_pi(run.euler_rad[moving][away, :2] - true_euler[away, :2])
    rms_deg = np.degrees(np.sqrt(np.mean(err ** 2, axis=0)))
    assert rms_deg[0] < 0.2 and rms_deg[1] < 0.15, rms_deg  # roll, pitch (deg)
    bias_err = run.gyro_bias_rad_s[-1] - np.array(NOISY["gyr_bias_b_rad_s"])
    assert np.all(np.abs(bias_err) < 3e-4), bias_err  # rad/s, all axes observable tumbling


def test_sigma_is_consistent_given_tumbling_motion_when_filtering(tumble_run):
    run, q_true = tumble_run
    moving = run.t_s >= 100.0 + REST_S + 5.0
    true_euler = np.array([frames.quat_to_euler(q) for q in q_true[moving]])
    away = np.abs(true_euler[:, 1]) < 60 * DEG
    err = frames.wrap_pi(run.euler_rad[moving][away, :2] - true_euler[away, :2])
    ratio = np.sqrt(np.mean((err / run.std_rad[moving][away, :2]) ** 2, axis=0))
    assert np.all((0.3 < ratio) & (ratio < 3.0)), ratio


def test_quaternion_invariants_hold_given_tumbling_motion_when_filtering(tumble_run):
    run, _ = tumble_run
    np.testing.assert_allclose(np.linalg.norm(run.q_nb, axis=1), 1.0, atol=1e-12)
    assert np.all(run.q_nb[:, 0] >= 0.0)
    for (roll, pitch, yaw), q in zip(run.euler_rad[::97], run.q_nb[::97]):
        np.testing.assert_allclose(frames.euler_to_quat(roll, pitch, yaw), q, atol=1e-9)
    assert not run.aligned[0] and run.aligned[-1]
    # aligned after one rest window, at rest (the field fixed in the body)
    assert np.count_nonzero(~run.aligned) == round(SETTINGS.rest.window_s * FS_HZ)
    start = [d for d in run.diags if d["source"] == "start"]
    assert len(start) == 1 and start[0]["reason"].startswith("aligned at rest")


def test_stays_correct_given_pitch_through_90_deg_when_looping():
    def loop(t, q):  # pitch about body y by up to 344 deg: through +90 and -90, and back
        if t < REST_S:
            return (0.0, 0.0, 0.0)
        return (0.0, 1.2 * math.sin(0.4 * (t - REST_S)), 0.0)
    msgs, q_true = synthetic(loop, 30.0, **NOISY)
    run = replay(EskfCore(SETTINGS), msgs)
    pitch_true = np.array([frames.quat_to_euler(q)[1] for q in q_true])
    assert pitch_true.max() > 89.7 * DEG and pitch_true.min() < -89.7 * DEG
    assert np.all(np.isfinite(run.euler_rad)) and np.all(np.isfinite(run.std_rad))
    assert np.all(run.std_rad <= math.pi)
    after = run.t_s >= 100.0 + REST_S
    tilt = inclination_err_rad(run.q_nb[after], q_true[after])
    assert tilt.max() < 0.5 * DEG
    # The full attitude (yaw included) too: the gyro carries it through.
    total = [frames.angle_between(a, b) for a, b in zip(run.q_nb[after], q_true[after])]
    assert max(total) < 1.0 * DEG


def test_roll_holds_bank_given_gps_speed_when_turning_coordinated():
    speed, turn = 12.0, 0.3  # m/s, rad/s: bank atan(V w / g) = 20 deg
    bank = math.atan(speed * turn / G0_M_S2)

    def attitude(t):
        ramp = min(max((t - REST_S) / 4.0, 0.0), 1.0)
        return ramp * bank, turn * max(t - REST_S - 2.0, 0.0) * ramp

    def rate(t, q):  # body rates of roll(t) and yaw(t) by finite differences
        h = 1e-4
        (r0, y0), (r1, y1) = attitude(t - h), attitude(t + h)
        roll, yaw_rate, roll_rate = 0.5 * (r0 + r1), (y1 - y0) / (2 * h), (r1 - r0) / (2 * h)
        return (roll_rate, yaw_rate * math.sin(roll), yaw_rate * math.cos(roll))

    def accel(t):  # centripetal: a = w x v in the turn's level frame
        roll, yaw = attitude(t)
        ramp = math.tan(roll) / math.tan(bank)
        return G0_M_S2 * math.tan(bank) * ramp * np.array([-math.sin(yaw), math.cos(yaw), 0.0])

    msgs, q_true = synthetic(rate, 40.0, accel_n_m_s2=accel, **NOISY)
    gps = [{"v": 1, "t": 100.0 + t, "src_ns": 0, "utc": None, "lat": 0.0, "lon": 0.0,
            "alt": 0.0, "geoid_sep": None, "fix": 1, "sats": 8, "hdop": 1.0,
            "speed": speed if t >= REST_S else 0.0, "course": None} for t in np.arange(40.0)]
    true_roll = np.array([frames.quat_to_euler(q)[0] for q in q_true])
    errs = {}
    for centripetal in (True, False):
        core = EskfCore(dataclasses.replace(SETTINGS, centripetal=centripetal, along_track=False))
        run = replay(core, msgs, gps)
        turning = run.t_s > 100.0 + REST_S + 8.0
        e = frames.wrap_pi(run.euler_rad[turning, 0] - true_roll[turning])
        errs[centripetal] = np.degrees(np.sqrt(np.mean(e ** 2)))
    assert errs[True] < 0.3, errs  # deg
    # Uncompensated, the turn's centripetal acceleration tilts the measured
    # gravity by the bank angle; the innovation-based de-weighting
    # (acc_innov_gain) limits the damage, but the compensation still matters.
    assert errs[False] > 2 * errs[True], errs


def _aligned_core(**overrides):
    """A core aligned at rest at t = 0 (the default rest window of 1 s before it:
    a shorter one leaves the gyro bias loose, since it could miss a faster turn)."""
    core = EskfCore(dataclasses.replace(SETTINGS, **overrides))
    for k in range(-100, 1):
        core.step("imu", {"v": 1, "t": 0.01 * k, "src_ns": 0, "seq": k % 65536,
                          "acc": [0.0, 0.0, -G0_M_S2], "gyr": [0.0, 0.0, 0.0],
                          "mag": MAG_N_UT.tolist()})
    assert core.aligned and core.start_verdict == "rest"
    return core


def _on_imu(core, msg):
    """(attitude or None, diag or None) of one IMU step; asserts nothing was dropped."""
    out, dropped = step(core, "imu", msg)
    assert not dropped, dropped
    acc = [d for d in out.get("diag", []) if d["source"] == "acc"]
    return out["attitude"][0], acc[0] if acc else None


def _imu(t, acc=(0.0, 0.0, -G0_M_S2), gyr=(0.0, 0.0, 0.0)):
    return {"v": 1, "t": t, "src_ns": 0, "seq": int(t * 100), "acc": list(acc),
            "gyr": list(gyr), "mag": None}


def test_sample_dropped_and_stream_goes_on_given_bad_timing_when_receiving():
    core = _aligned_core()
    _on_imu(core, _imu(0.01))
    for bad in (0.01, 0.005, 0.01 + 1e-6):  # repeated, out of order, dt below dt_min_s
        out, dropped = step(core, "imu", _imu(bad))
        assert not out and len(dropped) == 1
    out, dropped = step(core, "imu", _imu(5.0))
    assert not out and "gap" in dropped[0]
    att, _ = _on_imu(core, _imu(5.01))  # the time base restarted at the gap
    assert att["t"] == 5.01 and att["aligned"]


def test_correction_rejected_with_reason_given_large_accelerations_when_fusing():
    core = _aligned_core()
    t, diags = 0.0, []
    for acc in ((0.0, 0.0, -1.5 * G0_M_S2), (0.0, 0.35 * G0_M_S2, -G0_M_S2)):
        for _ in range(10):
            t += 0.01
            _, diag = _on_imu(core, _imu(t, acc=acc))
            if diag:
                diags.append(diag)
    assert [(d["fused"], d["reason"]) for d in diags] == [(False, "|f| far from g"),
                                                          (False, "gate")]
    assert diags[1]["test_ratio"] > 1.0
    assert diags[1]["innov"][1] == pytest.approx(-0.35 / math.hypot(1.0, 0.35), rel=1e-9)


# ---- Jacobians and the float hot path against numpy -------------------------

def _h(eps):
    """Exact gravity direction model: measured u[:2] for a true error eps (NED rad)."""
    C_err = frames.quat_to_dcm(frames.rotvec_to_quat(eps))  # C_true = C_err @ C_est
    u = C_err.T @ np.array([0.0, 0.0, -1.0])
    return u[:2]


H = np.zeros((2, 6))
H[0, EPS.start + 1] = 1.0
H[1, EPS.start] = -1.0


def test_measurement_jacobian_matches_central_differences():
    h = 1e-6
    J = np.zeros((2, 6))
    for i in range(3):
        d = np.zeros(3)
        d[i] = h
        J[:, EPS.start + i] = (_h(d) - _h(-d)) / (2 * h)
    np.testing.assert_allclose(J, H, atol=1e-9)


def test_transition_matches_central_differences_given_gyro_bias_error():
    rng = np.random.default_rng(3)
    q0 = frames.euler_to_quat(0.3, -0.4, 1.0)
    rates = rng.normal(0.0, 0.8, (50, 3))
    dt = 0.01

    def eps_after(db):  # true error after 50 samples when the bias estimate is off by db
        q_est, q_true = q0.copy(), q0.copy()
        for w in rates:
            q_true = frames.quat_mult(q_true, frames.rotvec_to_quat(w * dt))
            q_est = frames.quat_mult(q_est, frames.rotvec_to_quat((w + db) * dt))
        return frames.quat_to_rotvec(frames.quat_mult(q_true, frames.quat_conj(q_est)))

    h = 1e-6
    J = np.column_stack([(eps_after(h * e) - eps_after(-h * e)) / (2 * h) for e in np.eye(3)])
    core = _aligned_core(acc_update_period_s=10.0)
    core.q = tuple(q0)
    t = 0.0
    for w in rates:
        t += dt
        _on_imu(core, _imu(t, acc=(0.0, 0.0, -G0_M_S2), gyr=w))
    # Phi_eps,bg = -sum(C_nb dt) is d eps / d(db), db = b_true - b_est (the estimate
    # integrates w + db).  The core sums C at the end of each sample: good to O(w dt).
    np.testing.assert_allclose(J, -np.reshape(core._A, (3, 3)), atol=5e-4)


def test_euler_sigma_matches_numerical_jacobian_given_attitude_covariance():
    rng = np.random.default_rng(4)
    roll, pitch, yaw = 0.4, -0.7, 2.0
    q = frames.euler_to_quat(roll, pitch, yaw)
    h = 1e-6
    cols = []
    for e in np.eye(3):
        qp = frames.quat_mult(frames.rotvec_to_quat(h * e), q)
        qm = frames.quat_mult(frames.rotvec_to_quat(-h * e), q)
        cols.append(frames.wrap_pi(np.subtract(frames.quat_to_euler(qp),
                                               frames.quat_to_euler(qm))) / (2 * h))
    J = np.column_stack(cols)
    A = rng.normal(size=(6, 6))
    P = A @ A.T * 1e-4
    expected = np.sqrt(np.diag(J @ P[EPS, EPS] @ J.T))
    np.testing.assert_allclose(euler_std(P.tolist(), pitch, yaw), expected, rtol=1e-6)


def test_float_filter_matches_numpy_kalman_given_random_covariance():
    rng = np.random.default_rng(5)
    core = _aligned_core()
    A = rng.normal(size=(6, 6))
    P = A @ A.T * 1e-5 + np.eye(6) * 1e-6
    core.P = P.tolist()
    q0 = np.array(frames.euler_to_quat(0.2, 0.1, -0.5))
    core.q = tuple(q0)
    core.bias_b_rad_s = (0.0, 0.0, 0.0)
    # one window: 10 samples, constant rate, slightly tilted gravity
    w = np.array([0.1, -0.2, 0.3])
    f_n = np.array([0.02, -0.01, -1.0]) * G0_M_S2
    Asum, fsum, q = np.zeros((3, 3)), np.zeros(3), q0
    for k in range(1, 11):
        q = frames.quat_mult(q, frames.rotvec_to_quat(w * 0.01))
        C = np.array(quat_to_dcm(*q)).reshape(3, 3)
        Asum += C * 0.01
        f_b = C.T @ f_n
        fsum += C @ f_b
        _, diag = _on_imu(core, _imu(k * 0.01, acc=f_b, gyr=w))
    assert diag["fused"]
    # numpy oracle: Phi P Phi^T + Q, then the Joseph update
    Phi = np.eye(6)
    Phi[EPS, BG] = -Asum
    s = SETTINGS
    q_att = s.gyr_arw_rad_rt_s ** 2 * 0.1 + (s.gyr_scale_std * np.linalg.norm(w) * 0.1) ** 2
    Q = np.diag([q_att] * 3 + [s.gyr_bias_rw_rad_s_rt_s ** 2 * 0.1] * 3)
    P_pred = Phi @ P @ Phi.T + Q
    r = diag["innov_var"][0] - P_pred[1, 1]
    R = np.eye(2) * r
    u = fsum / 10 / np.linalg.norm(fsum / 10)
    innov = -u[:2]
    S = kalman.innovation_covariance(P_pred, H, R)
    np.testing.assert_allclose(np.diag(S), diag["innov_var"], rtol=1e-9)
    np.testing.assert_allclose(innov, diag["innov"], rtol=1e-9)
    K = kalman.gain(P_pred, H, S)
    np.testing.assert_allclose(core.P, kalman.joseph_update(P_pred, K, H, R), rtol=1e-7,
                               atol=1e-15)
    dx = -K @ innov
    q_expected = frames.quat_mult(frames.rotvec_to_quat(dx[EPS]), q)
    np.testing.assert_allclose(frames.quat_normalize(core.q), frames.quat_normalize(q_expected),
                               atol=1e-12)
    np.testing.assert_allclose(core.bias_b_rad_s, dx[BG], atol=1e-15)
    # The gate uses the model's R; the motion term (acc_innov_gain) only lowers the gain.
    dev = abs(np.linalg.norm(fsum / 10) - G0_M_S2)
    r_model = (s.acc_vrw_m_s_rt_s ** 2 / 0.1 + s.acc_dyn_std_m_s2 ** 2
               + (s.acc_dev_gain * dev) ** 2) / G0_M_S2 ** 2
    S_gate = S - np.eye(2) * (r - r_model)
    assert diag["test_ratio"] == pytest.approx(kalman.test_ratio(innov, S_gate, s.gate_chi2))


def _gps(t, speed, fix=1):
    return {"v": 1, "t": t, "src_ns": 0, "utc": None, "lat": 0.0, "lon": 0.0, "alt": 0.0,
            "geoid_sep": None, "fix": fix, "sats": 8, "hdop": 1.0, "speed": speed,
            "course": None}


def _nav(t, vel, source):
    return {"v": 1, "t": t, "src_ns": 0, "source": source, "pos_ned": [0.0, 0.0, 0.0],
            "vel_ned": list(vel), "lat": None, "lon": None, "alt": None, "pos_std": None}


def test_velocity_prefers_fresh_smoother_and_ignores_dr_given_all_sources():
    core = _aligned_core()
    vel = core.velocity
    step(core, "gps", _gps(1.0, 5.0))
    step(core, "gps", _gps(2.0, 6.0))
    assert (vel.source, vel.speed_m_s, vel.rate_m_s2) == ("gps", 6.0, 1.0)
    step(core, "nav", _nav(2.5, (3.0, 4.0, 0.0), "dr"))  # dead reckoning: ignored
    assert vel.source == "gps"
    step(core, "nav", _nav(3.0, (3.0, 4.0, 0.0), "smoother"))
    step(core, "gps", _gps(3.5, 9.0))  # GPS while the smoother is fresh: ignored
    assert (vel.source, vel.speed_m_s, vel.rate_m_s2) == ("smoother", 5.0, 0.0)
    step(core, "gps", _gps(5.5, 7.0))  # the smoother is stale by now
    assert (vel.source, vel.speed_m_s) == ("gps", 7.0)
    step(core, "gps", _gps(6.5, 0.3))  # below min_speed_m_s: a standstill, not noise to use
    step(core, "gps", _gps(7.5, None, fix=0))  # no fix: nothing
    assert (vel.speed_m_s, vel.rate_m_s2, vel.t_s) == (0.0, 0.0, 6.5)


def test_stale_velocity_not_used_given_gps_older_than_limit_when_turning():
    # The same yaw-rate samples with speed known 1 s ago or 3 s ago: only the fresh
    # one makes the centripetal term (the window's mean down-axis force shifts).
    means = []
    for age_s in (1.0, 3.0):
        core = _aligned_core(acc_update_period_s=10.0)
        step(core, "gps", _gps(0.05 - age_s, 10.0))
        for k in range(1, 11):
            _on_imu(core, _imu(0.01 * k, gyr=(0.0, 0.0, 0.2)))
        means.append(np.array(core._fn) / core._n)
    lateral = np.linalg.norm(means[0][:2] - means[1][:2])
    assert lateral == pytest.approx(10.0 * 0.2, rel=0.02)  # |w x v| = 2 m/s^2


def test_tilt_resets_to_accelerometer_given_estimate_wrong_beyond_gate_when_gated_long():
    core = _aligned_core()
    core.q = tuple(frames.euler_to_quat(math.radians(40.0), math.radians(-30.0), 1.0))
    reasons, t = [], 0.0
    roll = pitch = None
    while t < SETTINGS.gate_reset_s + 3.0:
        t += 0.01
        att, diag = _on_imu(core, _imu(t))
        if diag:
            reasons.append(diag["reason"])
        roll, pitch = att["roll"], att["pitch"]
    n_gated = int(round(SETTINGS.gate_reset_s / SETTINGS.acc_update_period_s))
    k = reasons.index("gate: tilt reset to the accelerometer")
    assert k in (n_gated - 1, n_gated)  # after gate_reset_s of windows (sums of dt round)
    assert reasons[:k] == ["gate"] * k
    assert set(reasons[k + 1:]) == {None}  # fused from then on
    assert abs(roll) < 1e-6 and abs(pitch) < 1e-6
    assert att["yaw"] == pytest.approx(frames.quat_to_euler(
        frames.euler_to_quat(math.radians(40.0), math.radians(-30.0), 1.0))[2], abs=0.7)


def test_yaw_follows_heading_given_gyro_z_bias_off_when_heading_aiding():
    # rad/s: z bias off from the rest average by twice what the rest could tell
    step = np.array([0.0, 0.0, 0.0015])

    def turning(t, q):
        return (0.0, 0.0, 0.0) if t < REST_S else (0.05 * math.sin(t), 0.0, 0.2)

    msgs, q_true = synthetic(turning, 35.0, **NOISY)
    for m in msgs:
        if m["t"] >= 100.0 + REST_S:
            m["gyr"] = (np.array(m["gyr"]) + step).tolist()
    rng = np.random.default_rng(8)
    yaw_true = np.array([frames.quat_to_euler(q)[2] for q in q_true])
    headings = [{"v": 1, "t": m["t"], "src_ns": 0, "calibrated": k > 700, "field": 30.0,
                 "heading": float(frames.wrap_2pi(yaw_true[k] + rng.normal(0.0, 0.03))),
                 "heading_true": None} for k, m in enumerate(msgs) if k % 10 == 0]
    late = slice(-1000, None)
    errs = {}
    for aiding in (True, False):
        core = EskfCore(dataclasses.replace(SETTINGS, heading_aiding=aiding))
        run = replay(core, msgs, heading=headings)
        errs[aiding] = np.degrees(np.sqrt(np.mean(
            frames.wrap_pi(run.euler_rad[late, 2] - yaw_true[late]) ** 2)))
        fused = [d for d in run.diags if d["source"] == "heading"]
        if aiding:
            assert fused and all(d["fused"] for d in fused[1:])
            bias_z = NOISY["gyr_bias_b_rad_s"][2] + step[2]
            # learnt from the heading alone, at 1 Hz: under way and within the
            # filter's own 3 sigma of it
            err = abs(run.gyro_bias_rad_s[-1, 2] - bias_z)
            assert err < 0.6 * step[2] and err < 3.0 * math.sqrt(core.P[5][5]), err
        else:
            assert not fused
    assert errs[True] < 1.0 and errs[False] > 2.0, errs  # deg (unaided: the step over 30 s)


def test_yaw_observation_jacobian_matches_central_differences():
    q = frames.euler_to_quat(0.3, -0.6, 2.2)
    h = 1e-6
    num = []
    for e in np.eye(3):
        yp = frames.quat_to_euler(frames.quat_mult(frames.rotvec_to_quat(h * e), q))[2]
        ym = frames.quat_to_euler(frames.quat_mult(frames.rotvec_to_quat(-h * e), q))[2]
        num.append(frames.wrap_pi(yp - ym) / (2 * h))
    tp = math.tan(-0.6)
    np.testing.assert_allclose(num, [tp * math.cos(2.2), tp * math.sin(2.2), 1.0], atol=1e-8)


def test_yaw_takes_the_compass_heading_given_it_starts_unknown_when_heading_aiding():
    # The core levels at 0 yaw; the vehicle actually faces 2.5 rad. A calibrated
    # heading (or one from GPS course) must bring yaw there; an uncalibrated
    # magnetic one must not be trusted.
    msgs, _ = synthetic(lambda t, q: (0.0, 0.0, 0.0), 20.0, **NOISY)
    for source, calibrated, expect_rad in (("mag", True, 2.5), ("gps_course", False, 2.5),
                                           ("mag", False, 0.0)):
        headings = [{"v": 1, "t": m["t"], "src_ns": 0, "calibrated": calibrated, "field": 30.0,
                     "heading": 2.5, "heading_true": None, "heading_source": source,
                     "heading_std": 0.05} for k, m in enumerate(msgs) if k % 10 == 0]
        core = EskfCore(dataclasses.replace(SETTINGS, heading_aiding=True))
        run = replay(core, msgs, heading=headings)
        assert run.euler_rad[-1, 2] == pytest.approx(expect_rad, abs=0.05), (source, calibrated)


def test_yaw_reset_to_the_heading_given_every_heading_rejected_for_the_reset_time():
    # Yaw referenced to 1.0 rad and then sure of it; the calibrated compass
    # then says 1.7 rad (40 deg away) for good: the gate rejects it for
    # heading_reset_s, then yaw is reset to it.
    msgs, _ = synthetic(lambda t, q: (0.0, 0.0, 0.0), 40.0, **NOISY)
    headings = [{"v": 1, "t": m["t"], "src_ns": 0, "calibrated": True, "field": 30.0,
                 "heading": 1.0 if m["t"] < 100.0 + REST_S + 10.0 else 1.7,
                 "heading_true": None, "heading_source": "mag", "heading_std": 0.02}
                for k, m in enumerate(msgs) if k % 10 == 0]
    settings = dataclasses.replace(SETTINGS, heading_aiding=True)
    run = replay(EskfCore(settings), msgs, heading=headings)
    diags = [d for d in run.diags if d["source"] == "heading"]
    rejected = [d for d in diags if not d["fused"]]
    reset = [d for d in diags if (d["reason"] or "").startswith("reset")]
    assert len(reset) == 1 and rejected
    assert reset[0]["t"] - rejected[0]["t"] == pytest.approx(settings.heading_reset_s, abs=1.01)
    assert run.euler_rad[-1, 2] == pytest.approx(1.7, abs=0.02)
    # at most one heading fused per heading_period_s
    t_fused = np.array([d["t"] for d in diags])
    assert np.all(np.diff(t_fused) >= settings.heading_period_s - 1e-9)
