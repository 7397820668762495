"""Dead-reckoning core: mechanisation, detector, seed conditioning, guards, origin, handover."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal
from scipy.spatial.transform import Rotation

from services.dr import make_core
from services.dr.core import DrCore
from services.dr.core_seed import HysteresisBand, SignRule, butterworth2
from services.dr.detector import StationaryDetector
from services.dr.kalman import BIAS_TILT, TILT
from services.dr.mechanisation import (
    body_vel_yaw_jacobian,
    gravity_free_acc_n,
    mid_quat,
    offset_jacobian,
    propagate,
    yaw_jacobian,
)
from services.dr.settings import DrSettings
from shared import G0_M_S2, messages
from shared.config import ConfigError, section
from shared.core import Result
from shared.earth import LocalFrame
from shared.frames import euler_to_dcm, euler_to_quat, quat_to_dcm
from shared.offline import run_core

RATE_HZ = 100.0
DT_S = 1.0 / RATE_HZ
ORIGIN = (-0.21, -78.49, 2800.0)


def imu_msg(k: int, acc, gyr=(0.0, 0.0, 0.0), t=None) -> dict:
    t = k * DT_S if t is None else t
    return messages.make("imu", t=t, src_ns=k, seq=k % 65536, acc=list(acc), gyr=list(gyr),
                         mag=None)


def att_msg(k: int, q, std=(1e-3, 1e-3, 1e-3), t=None) -> dict:
    t = k * DT_S if t is None else t
    return messages.make("attitude", t=t, src_ns=k, seq=k % 65536, roll=0.0, pitch=0.0, yaw=0.0,
                         q=list(q), std=list(std), gyro_bias=[0.0, 0.0, 0.0])


def navs(res) -> list[dict]:
    return [m for kind, m in res.out if kind == "nav"]


def dr(settings: DrSettings):
    """A dead-reckoning core that may take its origin from its own fix (it is alone)."""
    core = make_core(settings)
    core.permit_own_origin(Result())
    return core


def step_pair(core, k: int, acc_b, q, gyr=(0.0, 0.0, 0.0), std=(1e-3, 1e-3, 1e-3)) -> Result:
    """One IMU sample as the schedule hands it over: its attitude, then the sample."""
    res = core.step("attitude", att_msg(k, q, std=std))
    res.extend(core.step("imu", imu_msg(k, acc_b, gyr)))
    return res


def feed(core: DrCore, acc_b, q, n: int, k0: int = 0, gyr=(0.0, 0.0, 0.0)) -> list[dict]:
    out = []
    for k in range(k0, k0 + n):
        out += navs(step_pair(core, k, acc_b, q, gyr))
    return out


# ---- gravity removal ----------------------------------------------------------

@pytest.mark.parametrize("roll_deg, pitch_deg, yaw_deg", [(0, 0, 0), (20, -35, 120),
                                                          (-60, 10, 300), (5, 80, 45)])
def test_acceleration_is_zero_given_rest_at_any_attitude_when_gravity_removed(roll_deg, pitch_deg,
                                                                              yaw_deg):
    C_nb = euler_to_dcm(*np.radians([roll_deg, pitch_deg, yaw_deg]))
    f_b = C_nb.T @ np.array([0.0, 0.0, -G0_M_S2])  # what the accelerometer reads at rest
    assert np.allclose(gravity_free_acc_n(C_nb, f_b), 0.0, atol=1e-12)


def test_acceleration_is_recovered_given_known_specific_force_when_gravity_removed():
    # thesis eq. 2.18: level reading [0, 0, -g]; pitched up 30 deg it is
    # [g sin 30, 0, -g cos 30] (FRD); scipy Rotation is the independent oracle.
    C_nb = euler_to_dcm(0.0, math.radians(30.0), 0.0)
    f_b = np.array([G0_M_S2 * 0.5, 0.0, -G0_M_S2 * math.cos(math.radians(30.0))])
    assert np.allclose(gravity_free_acc_n(C_nb, f_b), 0.0, atol=1e-12)
    a_n = np.array([1.5, -0.7, 0.3])
    rot = Rotation.from_euler("ZYX", [2.0, 0.3, -0.4])  # yaw, pitch, roll: C_nb
    f_b = rot.inv().apply(a_n - np.array([0.0, 0.0, G0_M_S2]))
    assert np.allclose(gravity_free_acc_n(rot.as_matrix(), f_b), a_n, atol=1e-12)


def test_mid_attitude_is_the_slerp_midpoint_given_two_attitudes_when_integrating():
    q_a, q_b = euler_to_quat(0.1, -0.2, 1.0), euler_to_quat(0.15, -0.1, 1.3)
    q_mid = mid_quat(q_a, -q_b)  # the sign of either quaternion must not matter
    ref = Rotation.from_quat(np.roll(q_a, -1)) * Rotation.from_rotvec(
        0.5 * (Rotation.from_quat(np.roll(q_a, -1)).inv()
               * Rotation.from_quat(np.roll(q_b, -1))).as_rotvec())
    assert np.allclose(quat_to_dcm(q_mid), ref.as_matrix(), atol=1e-12)


# ---- integration exactness -------------------------------------------------------

def test_position_is_exact_given_constant_acceleration_when_integrating_noise_free():
    q = euler_to_quat(0.2, -0.1, 2.5)
    C_nb = quat_to_dcm(q)
    a_n = np.array([0.4, -0.3, 0.05])
    f_b = C_nb.T @ (a_n - np.array([0.0, 0.0, G0_M_S2]))
    core = dr(DrSettings(use_zupt=False))
    out = feed(core, f_b, q, 1001)
    t = out[-1]["t"] - out[0]["t"]
    assert t == pytest.approx(10.0)
    assert np.allclose(out[-1]["pos_ned"], 0.5 * a_n * t * t, atol=1e-9)
    assert np.allclose(out[-1]["vel_ned"], a_n * t, atol=1e-9)


def test_position_is_exact_given_noise_free_rover_truth_when_driving_and_stopping():
    from services.sim.scenarios import make_truth
    from services.sim.sensors import SensorErrors
    from tests.test_dr_sim import nav_arrays, run, sim_stream
    truth = make_truth("rover", seed=2, duration_s=70.0)  # drive, turn, stop at 56 s
    stream, _ = sim_stream(truth, seed=2, gps=False, errors=SensorErrors.ideal())
    # The mechanisation alone reproduces the truth (the simulator's samples
    # are interval means rotated at mid-interval, which is what it assumes).
    nav, diag, dropped = run(DrSettings(use_zupt=False), stream)
    k, pos, _ = nav_arrays(nav, truth)
    assert not dropped and not diag
    assert np.abs(pos - truth.pos_n_m[k]).max() < 1e-3  # m, over ~80 m with turns
    # With the detector on, zero-velocity updates at the very end of a smooth
    # stop (speed a few mm/s) cost a few centimetres, no more.
    nav, diag, _ = run(DrSettings(), stream)
    k, pos, _ = nav_arrays(nav, truth)
    assert any(d["source"] == "zupt" for d in diag)
    assert np.abs(pos - truth.pos_n_m[k]).max() < 0.1


# ---- stationary detector ------------------------------------------------------------

def _detector():
    return StationaryDetector(window=30, acc_std_m_s2=0.12, acc_change_m_s2=0.04,
                              acc_mean_m_s2=0.3, mean_window=10, gyr_rad_s=0.03)


def test_detector_says_rest_given_noisy_still_samples_and_motion_given_vibration():
    rng = np.random.default_rng(0)
    f_rest = np.array([0.3, -0.2, -9.7])  # a biased accelerometer at rest
    det = _detector()
    still = [det.step(f_rest + rng.normal(0, 0.038, 3), rng.normal(0, 0.004, 3), np.zeros(3),
                      rng.normal(0, 0.005, 3)) for _ in range(60)]
    assert not any(still[:29]) and all(still[29:])
    # driving: 4 Hz vertical vibration of 0.3 m/s^2
    moving = [det.step(f_rest + [0.0, 0.0, 0.3 * math.sin(2 * math.pi * 4.1 * k * DT_S)],
                       np.zeros(3), np.zeros(3), np.zeros(3)) for k in range(60)]
    assert not any(moving[30:])


def test_detector_says_motion_given_smooth_acceleration_or_turn_without_vibration():
    det = _detector()
    f = np.array([0.0, 0.0, -G0_M_S2])
    assert [det.step(f, np.zeros(3), np.zeros(3), np.zeros(3)) for _ in range(40)][-1]
    # a smooth start, no vibration at all: 0.1 m/s^2 is "moving" within 0.07 s
    # (the newest 0.1 s against the window); 0.4 m/s^2 held stays "moving".
    start = [det.step(f, np.array([0.1, 0.0, 0.0]), np.zeros(3), np.zeros(3))
             for _ in range(15)]
    assert all(start[:5]) and not any(start[6:])
    det.reset()
    held = [det.step(f, np.array([0.4, 0.0, 0.0]), np.zeros(3), np.zeros(3))
            for _ in range(100)]
    assert not any(held)
    det.reset()
    turning = [det.step(f, np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 0.3]))
               for _ in range(40)]
    assert not any(turning)


# ---- seed mode -------------------------------------------------------------------------

@pytest.mark.parametrize("kind, cutoff_hz", [("lowpass", 5.0), ("highpass", 0.05),
                                             ("highpass", 2.0)])
def test_butterworth_matches_scipy_given_cutoff_when_designing(kind, cutoff_hz):
    b, a = butterworth2(cutoff_hz, RATE_HZ, kind)
    b_ref, a_ref = signal.butter(2, cutoff_hz, btype=kind, fs=RATE_HZ)
    assert np.allclose(b, b_ref, rtol=1e-10, atol=1e-14)
    assert np.allclose(a, a_ref, rtol=1e-10, atol=1e-14)


def test_velocity_snaps_to_zero_with_hysteresis_given_crafted_velocities():
    band = HysteresisBand(band=0.01, release=0.02, channels=1)
    v_in = [0.005, 0.015, 0.025, 0.015, 0.008, 0.015, -0.03, -0.009]
    out = [float(band.step(np.array([v]))[0]) for v in v_in]
    # at rest: 0.015 is inside the release band; 0.025 releases; 0.015 stays
    # (not yet inside +-0.01); 0.008 snaps; 0.015 held; -0.03 releases; -0.009 snaps.
    assert out == [0.0, 0.0, 0.025, 0.015, 0.0, 0.0, -0.03, 0.0]


def test_brief_sign_flip_is_corrected_and_long_one_kept_given_crafted_velocities():
    rule = SignRule(samples=3, channels=1)
    v_in = [0.0, 0.2, 0.3, -0.1, -0.05, 0.2,      # a 2-sample braking spike: corrected
            0.1, -0.1, -0.2, -0.3, -0.2, 0.0]      # a reversal: kept from its 3rd sample
    out = [float(rule.step(np.array([v]))[0]) for v in v_in]
    assert out == [0.0, 0.2, 0.3, 0.1, 0.05, 0.2, 0.1, 0.1, 0.2, -0.3, -0.2, 0.0]


def test_seed_mode_holds_position_at_rest_given_static_calibration_and_no_pos_std():
    q = euler_to_quat(0.05, -0.03, 1.0)
    bias_b = np.array([0.3, -0.5, 0.8])
    f_b = quat_to_dcm(q).T @ np.array([0.0, 0.0, -G0_M_S2]) + bias_b
    core = dr(DrSettings(mode="seed"))
    out = feed(core, f_b, q, 1500)
    assert np.allclose(core.acc_bias_b_m_s2, bias_b, atol=1e-9)
    assert out[-1]["pos_std"] is None
    assert np.allclose(out[-1]["pos_ned"], 0.0, atol=1e-6)


# ---- guards: order, pairing, gaps -------------------------------------------------

def test_bad_timing_counted_and_dropped_given_a_stream_through_the_input_path():
    q = euler_to_quat(0.0, 0.0, 0.0)
    f_b = [0.0, 0.0, -G0_M_S2]
    stream = []
    for k in list(range(10)) + [5] + list(range(10, 20)) + list(range(40, 45)):
        stream += [("attitude", att_msg(k, q)), ("imu", imu_msg(k, f_b))]
    run = run_core(dr(DrSettings()), stream)
    # the repeated sample 5 (t back) and its attitude are dropped by the
    # schedule, the 0.2 s gap (19 -> 40) by the core (not integrated across);
    # the stream goes on
    assert run.dropped == ["attitude came after its imu sample was used",
                           "imu t broke the stream and the next sample did not confirm it",
                           "dt 0.210 s above max_dt_s"]
    assert [m["t"] for m in run.of("nav")][-5:] == pytest.approx(
        [k * DT_S for k in (19, 41, 42, 43, 44)])


def test_attitude_carried_on_by_the_gyro_given_it_goes_missing_for_a_while():
    # Turning at 0.2 rad/s; the attitude messages stop for 1 s (the attitude
    # service restarts) and DR carries the attitude on with the gyro: the
    # output goes on, counted, and the turn is in it.  Beyond attitude_coast_s
    # the samples are dropped until the attitude comes back.
    settings = DrSettings(use_zupt=False, attitude_coast_s=2.0)
    core = dr(settings)
    rate = 0.2
    f_b = [0.0, 0.0, -G0_M_S2]
    out = []
    for k in range(600):
        t = k * DT_S
        q = euler_to_quat(0.0, 0.0, rate * t)
        missing = 100 <= k < 200 or 300 <= k < 550
        res = Result() if missing else core.step("attitude", att_msg(k, q))
        res.extend(core.step("imu", imu_msg(k, f_b, gyr=(0.0, 0.0, rate))))
        out.append((k, navs(res), res.dropped))
    coasted = [nav[0] for k, nav, _ in out if 100 <= k < 200]
    assert len(coasted) == 100 and core.counters()["attitude_coasted"] >= 100
    yaw_end = coasted[-1]["yaw"]
    assert yaw_end == pytest.approx(rate * 199 * DT_S, abs=1e-6)  # the gyro's turn
    dropped = [k for k, nav, d in out if d == ["imu without its attitude"]]
    assert dropped[0] == 500 and max(dropped) == 549  # 2 s after the last attitude (k 299)
    assert out[-1][1]  # back with the attitude


def test_integration_waits_given_attitude_not_levelled_yet():
    q = euler_to_quat(0.0, 0.0, 0.0)
    core = dr(DrSettings(start_max_tilt_std_rad=0.05))
    assert not navs(step_pair(core, 0, [0.0, 0.0, -G0_M_S2], q, std=(0.2, 0.2, 1.0)))
    assert navs(step_pair(core, 1, [0.0, 0.0, -G0_M_S2], q, std=(0.01, 0.01, 1.0)))


# ---- origin, geodetic output, handover ------------------------------------------------

def gps_msg(t: float, lat, lon, alt, hdop=0.9, fix=1, speed=0.0, course=None) -> dict:
    return messages.make("gps", t=t, src_ns=0, utc=None, lat=lat, lon=lon, alt=alt,
                         geoid_sep=None, fix=fix, sats=8, hdop=hdop, speed=speed, course=course)


def test_origin_is_first_good_fix_given_poor_fixes_first_when_gps_arrives():
    q = euler_to_quat(0.0, 0.0, 0.0)
    core = dr(DrSettings())
    f_b = [0.0, 0.0, -G0_M_S2]
    feed(core, f_b, q, 10)
    assert core.step("gps", gps_msg(0.05, *ORIGIN, hdop=8.0)).out == []  # poor fix: ignored
    assert core.step("gps", gps_msg(0.06, None, None, None, fix=0)).out == []
    res = core.step("gps", gps_msg(0.07, *ORIGIN))
    (kind, origin), = res.out
    assert kind == "nav_origin" and (origin["lat0"], origin["lon0"], origin["alt0"]) == ORIGIN
    nav = feed(core, f_b, q, 1, k0=10)[-1]
    assert nav["lat"] == pytest.approx(ORIGIN[0], abs=1e-9)
    assert nav["alt"] == pytest.approx(ORIGIN[2], abs=1e-3)


def test_geodetic_output_matches_local_frame_given_configured_origin_when_moving():
    q = euler_to_quat(0.0, 0.0, 0.0)
    a_n = np.array([1.0, 0.5, 0.0])
    f_b = a_n - np.array([0.0, 0.0, G0_M_S2])
    core = dr(DrSettings(origin_lat_deg=ORIGIN[0], origin_lon_deg=ORIGIN[1],
                         origin_alt_m=ORIGIN[2], use_zupt=False))
    first = step_pair(core, 0, f_b, q)
    assert [kind for kind, _ in first.out] == ["nav_origin", "nav"]
    nav = feed(core, f_b, q, 500, k0=1)[-1]
    lat, lon, alt = LocalFrame(*ORIGIN).to_geodetic(nav["pos_ned"])
    assert (nav["lat"], nav["lon"], nav["alt"]) == pytest.approx((lat, lon, alt), abs=1e-12)
    assert np.linalg.norm(nav["pos_ned"]) > 10.0


def test_output_continues_other_navigator_given_adopt_when_handing_over():
    q = euler_to_quat(0.0, 0.0, 0.0)
    f_b = [0.0, 0.0, -G0_M_S2]
    core = dr(DrSettings(use_zupt=False))
    feed(core, f_b, q, 50)
    other = messages.make("nav", t=0.45, src_ns=0, source="smoother", pos_ned=[100.0, -20.0, -5.0],
                          vel_ned=[2.0, 1.0, 0.0], lat=None, lon=None, alt=None,
                          pos_std=[0.5, 0.5, 1.0])
    core.adopt(ORIGIN, other, Result())  # the core is at t = 0.49 s: 0.04 s after that nav
    assert core.origin == ORIGIN
    assert np.allclose(core.pos_n_m, [100.08, -19.96, -5.0])
    nav = feed(core, f_b, q, 1, k0=50)[-1]
    assert np.allclose(nav["pos_ned"], [100.10, -19.95, -5.0], atol=1e-9)
    assert nav["pos_std"][0] == pytest.approx(0.5, abs=0.01)


def test_settings_load_from_dr_table_given_toml_and_reject_typos():
    s = section({"dr": {"mode": "seed", "origin_lat_deg": 1.0, "origin_lon_deg": 2.0,
                        "origin_alt_m": 3.0, "use_gps_speed": False}}, "dr", DrSettings)
    assert s.mode == "seed" and s.configured_origin == (1.0, 2.0, 3.0) and not s.use_gps_speed
    with pytest.raises(ConfigError):
        section({"dr": {"mode": "fancy"}}, "dr", DrSettings)
    with pytest.raises(ConfigError):
        section({"dr": {"origin_lat_deg": 1.0}}, "dr", DrSettings)
    with pytest.raises(ConfigError):
        section({"dr": {"zupt_std": 0.1}}, "dr", DrSettings)


def test_bias_and_tilt_jacobian_matches_finite_differences_given_random_state():
    rng = np.random.default_rng(11)
    C_nb = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    f_b = rng.normal(size=3) * 3.0 + C_nb.T @ np.array([0.0, 0.0, -G0_M_S2])
    x0 = np.r_[rng.normal(size=3) * 0.1, rng.normal(size=2) * 0.01]  # bias m/s^2, tilt rad
    settings = DrSettings()

    def acc_n(xb):  # the mechanisation's a_n as a function of [bias, tilt]
        x, P = np.zeros(13), np.zeros((13, 13))
        x[BIAS_TILT] = xb
        x_before = x.copy()
        return propagate(x, P, 1e-3, C_nb, f_b, (0.0, 0.0, 0.0), settings), x_before

    h = 1e-6
    numeric = np.column_stack([(acc_n(x0 + h * e)[0] - acc_n(x0 - h * e)[0]) / (2 * h)
                               for e in np.eye(5)])
    _, x = acc_n(x0)
    analytic = offset_jacobian(x, C_nb, C_nb @ (f_b - x0[:3]))
    np.testing.assert_allclose(analytic, numeric, atol=1e-6)  # m/s^2 per (m/s^2 | rad)


def test_tilt_error_removed_given_wrong_attitude_when_estimated():
    # A tilt of the incoming attitude by psi (NED) is undone exactly by the
    # state: C_true = (I - [psi x]) C_in, to first order.
    psi = np.array([0.01, -0.02, 0.0])  # rad
    C_true = euler_to_dcm(0.1, -0.05, 1.0)
    C_in = Rotation.from_rotvec(psi).as_matrix() @ C_true
    f_b = C_true.T @ np.array([1.0, 0.5, -G0_M_S2])
    x = np.zeros(13)
    x[TILT] = psi[:2]
    a_n = propagate(x, np.zeros((13, 13)), 1e-3, C_in, f_b, (0.0, 0.0, 0.0), DrSettings())
    np.testing.assert_allclose(a_n, C_true @ f_b + [0.0, 0.0, G0_M_S2], atol=5e-3)  # m/s^2


def test_velocity_is_reset_to_gps_given_gps_speed_rejected_for_seconds():
    # The filter is sure it moves north at 5 m/s; GPS keeps saying east at 5 m/s.
    q = euler_to_quat(0.0, 0.0, 0.0)
    f_b = [0.0, 0.0, -G0_M_S2]
    settings = DrSettings(use_zupt=False, origin_lat_deg=ORIGIN[0], origin_lon_deg=ORIGIN[1],
                          origin_alt_m=ORIGIN[2])
    core = dr(settings)
    feed(core, f_b, q, 10)
    core.adopt(ORIGIN, messages.make(
        "nav", t=0.09, src_ns=0, source="smoother", pos_ned=[0.0, 0.0, 0.0],
        vel_ned=[5.0, 0.0, 0.0], lat=None, lon=None, alt=None, pos_std=[0.1, 0.1, 0.1]),
        Result())
    diags, k = [], 10
    for _ in range(16):
        results = [core.step("gps", gps_msg(k * DT_S, *ORIGIN, speed=5.0, course=math.pi / 2))]
        for _ in range(100):
            results.append(step_pair(core, k, f_b, q))
            k += 1
        diags += [m for r in results for kind, m in r.out if kind == "diag"]
    speed = [d for d in diags if d["source"] == "gps_speed"]
    i_reset = next(i for i, d in enumerate(speed)
                   if (d["reason"] or "").startswith("velocity reset"))
    last_fused = max((i for i in range(i_reset) if speed[i]["fused"]), default=-1)
    run_start = speed[last_fused + 1]["t"]  # the first of the rejections that led to it
    assert speed[i_reset]["t"] - run_start >= settings.speed_reset_after_s
    before = np.linalg.norm(speed[i_reset]["innov"])
    after = np.linalg.norm(speed[i_reset + 1]["innov"])
    assert after < 0.5 * before, (before, after)  # m/s: back near the GPS velocity


@pytest.mark.parametrize("yaw_std_rad, holds", [(math.pi, True), (1e-3, False)])
def test_gps_velocity_rules_given_an_attitude_whose_yaw_is_not_referenced_yet(yaw_std_rad, holds):
    # The vehicle drives north (accelerates, cruises, brakes); the attitude's
    # yaw says 120 deg because nothing has referenced it to north yet, and
    # says so with a std of pi.  GPS speed and course are true.  With that std
    # the filter must take the GPS velocity and stay within 2 % of distance;
    # told the yaw is good to 1 mrad it trusts the wrong frame (the contrast).
    q_wrong = euler_to_quat(0.0, 0.0, math.radians(120.0))
    core = dr(DrSettings(origin_lat_deg=ORIGIN[0], origin_lon_deg=ORIGIN[1],
                         origin_alt_m=ORIGIN[2], use_zupt=False))  # cruise reads as rest
    std = (1e-3, 1e-3, yaw_std_rad)
    pos_n = vel_n = 0.0
    last = None
    for k in range(int(40.0 * RATE_HZ)):
        t = k * DT_S
        acc_n = 0.5 if 5.0 <= t < 9.0 else -0.5 if 30.0 <= t < 34.0 else 0.0
        pos_n += vel_n * DT_S + 0.5 * acc_n * DT_S ** 2
        vel_n += acc_n * DT_S
        if k % 100 == 50:
            core.step("gps", gps_msg(t, *ORIGIN, speed=abs(vel_n),
                                     course=0.0 if vel_n > 1.0 else None))
        out = navs(step_pair(core, k, (acc_n, 0.0, -G0_M_S2), q_wrong, std=std))
        last = out[-1] if out else last
    distance_m = pos_n
    error_m = math.hypot(last["pos_ned"][0] - pos_n, last["pos_ned"][1])
    assert distance_m > 40.0
    assert (error_m < 0.02 * distance_m) == holds, error_m


def test_yaw_error_jacobians_match_finite_differences_given_random_vectors():
    # c = cos(dpsi) - 1, s = sin(dpsi): the true C_nb is Rz(dpsi) C_in.  Both
    # maps are linear in (c, s), so the Jacobians hold at any dpsi.
    rng = np.random.default_rng(5)
    a_n, v_n = rng.normal(size=3), rng.normal(size=3)
    C_in = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()

    def Rz(d):
        return Rotation.from_euler("z", d).as_matrix()

    for dpsi in (0.0, 0.3, 2.5):
        c, s = math.cos(dpsi) - 1.0, math.sin(dpsi)
        np.testing.assert_allclose(a_n + yaw_jacobian(a_n) @ [c, s], Rz(dpsi) @ a_n, atol=1e-12)
        C_true = Rz(dpsi) @ C_in
        np.testing.assert_allclose(C_in.T @ v_n + body_vel_yaw_jacobian(C_in.T, v_n) @ [c, s],
                                   C_true.T @ v_n, atol=1e-12)
