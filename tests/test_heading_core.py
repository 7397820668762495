"""Heading core on synthetic streams: calibration, disturbance, GPS-course fallback."""

import math

import numpy as np
import pytest

from services.heading.calib import Calibration
from services.heading.core import HeadingCore
from services.heading.settings import HeadingSettings
from shared import G0_M_S2, frames, messages
from shared.offline import merge_by_time, run_core

FIELD_UT = 48.0
INCLINATION_RAD = math.radians(55.0)
MAG_N_UT = FIELD_UT * np.array([math.cos(INCLINATION_RAD), 0.0, math.sin(INCLINATION_RAD)])
HARD_B_UT = np.array([12.0, -9.0, 14.0])
SOFT_W = np.array([[1.08, 0.04, -0.03], [0.04, 0.93, 0.02], [-0.03, 0.02, 1.05]])


def stream(euler, duration_s, rate_hz=100.0, mag_every=2, hard=HARD_B_UT, soft=SOFT_W,
           seed=0, mag=True):
    """IMU messages of a motion; euler(t) -> (roll, pitch, yaw) rad.

    Gyro from the Euler-rate kinematics (central differences), specific force
    of a vehicle at rest in place (f_b = -C_bn g_n), field with hard and soft
    iron and 0.3 uT noise, fresh every ``mag_every`` samples.  Returns the
    messages and the true (roll, pitch, yaw) (N, 3).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    out, truth = [], []
    for i, ti in enumerate(t):
        r, p, y = euler(ti)
        h = 1e-4
        d = (np.array(euler(ti + h)) - np.array(euler(ti - h))) / (2 * h)
        dr, dp, dy = d[0], d[1], frames.wrap_pi(d[2] * 2 * h) / (2 * h)
        gyr = [dr - dy * math.sin(p),
               dp * math.cos(r) + dy * math.cos(p) * math.sin(r),
               -dp * math.sin(r) + dy * math.cos(p) * math.cos(r)]
        C_nb = frames.euler_to_dcm(r, p, y)
        acc = (-C_nb.T @ [0.0, 0.0, G0_M_S2]).tolist()
        m = None
        if mag and i % mag_every == 0:
            m = (soft @ (C_nb.T @ MAG_N_UT) + hard + rng.normal(0, 0.3, 3)).tolist()
        out.append(messages.make("imu", t=float(ti), src_ns=i, seq=i, acc=acc, gyr=gyr, mag=m))
        truth.append((r, p, y))
    return out, np.array(truth)


def tumble(t):
    """Turns at 0.3 rad/s while rolling and pitching up to +-35 deg."""
    return (math.radians(35) * math.sin(0.11 * t), math.radians(35) * math.sin(0.07 * t + 1),
            frames.wrap_pi(0.3 * t))


def exact_calibration(**kw):
    return Calibration(HARD_B_UT, np.linalg.inv(SOFT_W), FIELD_UT, "manual", "manual",
                       inclination_rad=INCLINATION_RAD, **kw)


def run(core, msgs, gps=(), gps_delay_s=0.0):
    """Feed imu and gps (each fix published gps_delay_s after its t) through the
    service's input path; returns outputs by kind."""
    r = run_core(core, merge_by_time({"gps": gps_delay_s}, imu=msgs, gps=gps))
    return {kind: r.of(kind) for kind in ("heading", "diag", "calib_mag")} | {
        "dropped": r.dropped}


def heading_rms_deg(headings, truth, t_from_s):
    yaw = {round(i * 0.01, 6): y for i, y in enumerate(truth[:, 2])}
    err = [frames.wrap_pi(h["heading"] - yaw[round(h["t"], 6)])
           for h in headings if h["t"] >= t_from_s]
    return math.degrees(math.sqrt(np.mean(np.square(err))))


def gps_messages(truth, speed_m_s, period_s=0.2, rate_hz=100.0):
    step = int(period_s * rate_hz)
    return [messages.make("gps", t=i / rate_hz, src_ns=i, utc=None, lat=0.0, lon=0.0,
                          alt=0.0, geoid_sep=None, fix=1, sats=8, hdop=1.0, speed=speed_m_s,
                          course=frames.wrap_2pi(truth[i, 2]))
            for i in range(0, len(truth), step)]


def test_heading_within_1_deg_given_hard_and_soft_iron_when_auto_calibrated_while_tumbling():
    msgs, truth = stream(tumble, 90.0)
    core = HeadingCore(HeadingSettings(expected_field_uT=FIELD_UT))
    out = run(core, msgs)
    assert out["calib_mag"], "no calibration accepted"
    first, cal = out["calib_mag"][0], out["calib_mag"][-1]  # refined as coverage grows
    assert cal["method"] == "ellipsoid" and cal["source"] == "auto"
    assert cal["hard_iron_uT"] == pytest.approx(HARD_B_UT, abs=0.5)
    assert not out["heading"][0]["calibrated"] and out["heading"][-1]["calibrated"]
    # the first fit comes once the gyro has turned the vehicle through every
    # heading, from part of the sphere only; refits as coverage grows bring
    # the heading within half a degree
    assert heading_rms_deg(out["heading"], truth, first["t"] + 2.0) < 1.5
    assert heading_rms_deg(out["heading"], truth, cal["t"] + 2.0) < 0.5
    assert heading_rms_deg(out["heading"], truth, 0.0) > 3.0  # before: uncalibrated
    assert out["heading"][-1]["field"] == pytest.approx(FIELD_UT, abs=1.5)


def test_disturbed_samples_rejected_and_heading_held_given_a_magnet_near_the_sensor():
    level = lambda t: (0.0, 0.0, 1.0)  # noqa: E731
    msgs, truth = stream(level, 6.0)
    for m in msgs[200:400]:  # 2 s with a magnet beside the sensor
        if m["mag"] is not None:
            m["mag"] = (np.array(m["mag"]) + [25.0, -20.0, 5.0]).tolist()
    core = HeadingCore(HeadingSettings(auto_calibrate=False), exact_calibration())
    out = run(core, msgs)
    bad = [d for d in out["diag"] if 2.0 <= d["t"] < 4.0]
    assert bad and all(not d["fused"] and d["reason"].startswith("disturbed") for d in bad)
    assert bad[-1]["disturbed"] == len(bad)
    held = [h["heading"] for h in out["heading"] if 2.0 <= h["t"] < 4.0]
    assert np.max(np.abs(np.array(held) - 1.0)) < math.radians(1.0)
    assert all(d["fused"] for d in out["diag"] if d["t"] >= 4.0)


def test_gps_course_takes_over_given_no_magnetometer_when_the_vehicle_moves():
    turning = lambda t: (0.0, 0.0, frames.wrap_pi(0.2 * t))  # noqa: E731
    msgs, truth = stream(turning, 30.0, mag=False)
    core = HeadingCore(HeadingSettings(declination_rad=math.radians(-2.5)))
    out = run(core, msgs, gps_messages(truth, speed_m_s=3.0))
    assert out["diag"] and {d["source"] for d in out["diag"]} == {"gps_course"}
    assert out["diag"][0]["reason"] == "init"
    last = out["heading"][-1]
    assert last["heading_source"] == "gps_course" and not last["calibrated"]
    # GPS course is true; the heading is magnetic: declination added back
    assert last["heading_true"] == pytest.approx(frames.wrap_2pi(last["heading"] - 0.0436332),
                                                 abs=1e-6)
    err = [frames.wrap_pi(h["heading_true"] - truth[round(h["t"] * 100), 2])
           for h in out["heading"] if h["t"] > 5.0]
    assert math.degrees(math.sqrt(np.mean(np.square(err)))) < 1.0


def test_gps_course_takes_over_given_a_disturbed_magnetometer_when_moving():
    turning = lambda t: (0.0, 0.0, frames.wrap_pi(0.2 * t))  # noqa: E731
    msgs, truth = stream(turning, 20.0)
    for m in msgs[500:]:  # from 5 s on, the field is swamped
        if m["mag"] is not None:
            m["mag"] = (np.array(m["mag"]) + [0.0, 0.0, 40.0]).tolist()
    core = HeadingCore(HeadingSettings(auto_calibrate=False), exact_calibration())
    out = run(core, msgs, gps_messages(truth, speed_m_s=2.0))
    gps = [d for d in out["diag"] if d["source"] == "gps_course"]
    assert gps and gps[0]["t"] > 5.0 and any(d["fused"] for d in gps)
    assert out["heading"][-1]["heading_source"] == "gps_course"
    assert heading_rms_deg(out["heading"], truth, 7.0) < 1.5


def test_gps_course_ignored_given_the_vehicle_too_slow_when_no_magnetometer():
    msgs, truth = stream(lambda t: (0.0, 0.0, 0.5), 5.0, mag=False)
    core = HeadingCore(HeadingSettings())
    out = run(core, msgs, gps_messages(truth, speed_m_s=0.5))
    assert out["diag"] == [] and out["heading"] == []


def test_gyro_carries_the_heading_given_the_compass_lost_when_turning():
    turning = lambda t: (0.0, 0.0, frames.wrap_pi(0.3 * t))  # noqa: E731
    msgs, truth = stream(turning, 10.0)
    for m in msgs[500:]:
        m["mag"] = None
    core = HeadingCore(HeadingSettings(auto_calibrate=False), exact_calibration())
    out = run(core, msgs)
    last = out["heading"][-1]
    assert last["heading_source"] == "gyro"
    assert frames.wrap_pi(last["heading"] - truth[-1, 2]) == pytest.approx(0.0, abs=0.02)


def test_sample_dropped_not_fatal_given_time_going_backwards():
    msgs, _ = stream(lambda t: (0.0, 0.0, 0.5), 1.0)
    core = HeadingCore(HeadingSettings(auto_calibrate=False), exact_calibration())
    r = run_core(core, [("imu", m) for m in msgs[:50] + [msgs[10]] + msgs[50:]])
    assert r.dropped == ["imu t broke the stream and the next sample did not confirm it"]
    assert r.of("heading")[-1]["t"] == msgs[-1]["t"]  # the stream goes on


def test_heading_snaps_to_the_compass_given_a_new_calibration_when_set():
    msgs, truth = stream(lambda t: (0.0, 0.0, 0.5), 4.0)
    core = HeadingCore(HeadingSettings(auto_calibrate=False), exact_calibration())
    out = run(core, msgs[:200])
    assert out["heading"][-1]["heading"] == pytest.approx(0.5, abs=0.01)
    # shift the hard iron by 10 uT along body y: a field seen 10 uT further
    # "right" of the nose means the nose points further west
    core.update_calibration({"hard_iron_uT": (HARD_B_UT - [0.0, 10.0, 0.0]).tolist()})
    out = run(core, msgs[200:])
    reset = [d for d in out["diag"] if d["reason"] and d["reason"].startswith("reset")]
    assert reset and reset[0]["reason"] == "reset: calibration changed"
    assert out["heading"][-1]["heading"] < 0.5 - math.radians(5)


def test_gps_course_preferred_given_an_uncalibrated_compass_when_moving():
    turning = lambda t: (0.0, 0.0, frames.wrap_pi(0.2 * t))  # noqa: E731
    msgs, truth = stream(turning, 20.0)
    core = HeadingCore(HeadingSettings(auto_calibrate=False))
    out = run(core, msgs, gps_messages(truth, speed_m_s=2.0))
    skipped = [d for d in out["diag"] if d["reason"] == "uncalibrated: heading known better"]
    assert skipped and all(not d["fused"] for d in skipped)
    assert out["heading"][-1]["heading_source"] == "gps_course"
    assert not out["heading"][-1]["calibrated"]
    assert heading_rms_deg(out["heading"], truth, 5.0) < 1.5


def test_gps_course_compared_at_its_fix_time_given_fixes_delivered_late_in_a_fast_turn():
    # 20 deg/s, fixes (t = their epoch) reaching the service 0.4 s after
    # their t: compared with the heading of now they would be 8 deg behind.
    turning = lambda t: (0.0, 0.0, frames.wrap_pi(0.35 * t))  # noqa: E731
    msgs, truth = stream(turning, 20.0)
    gps = gps_messages(truth, speed_m_s=12.0, period_s=1.0)
    core = HeadingCore(HeadingSettings(auto_calibrate=False))
    out = run(core, msgs, gps, gps_delay_s=0.4)
    assert out["heading"][-1]["heading_source"] == "gps_course"
    assert heading_rms_deg(out["heading"], truth, 5.0) < 1.0


def test_heading_held_on_the_gyro_given_an_uncalibrated_compass_when_stopped_after_gps_course():
    # 20 s turning with GPS course, then 20 s still facing one way (no course
    # at zero speed): the uncalibrated compass, tens of degrees off, must not
    # drag the GPS-course heading to its own error.
    def motion(t):
        return 0.0, 0.0, frames.wrap_pi(0.25 * min(t, 20.0))  # stops at 5 rad
    msgs, truth = stream(motion, 40.0)
    gps = [g | {"speed": 2.0 if g["t"] < 20.0 else 0.0} for g in gps_messages(truth, 2.0)]
    core = HeadingCore(HeadingSettings(auto_calibrate=False))
    out = run(core, msgs, gps)
    still = [h for h in out["heading"] if h["t"] >= 22.0]
    assert still and all(h["heading_source"] == "gyro" for h in still)
    assert heading_rms_deg(still, truth, 22.0) < 1.0
    compass = [d for d in out["diag"] if d["source"] == "mag" and d["t"] >= 22.0]
    assert math.degrees(math.sqrt(np.mean(np.square([d["innov"][0] for d in compass])))) > 10.0


def test_sensor_taken_as_it_is_given_it_is_calibrated_already_when_tumbling():
    # A factory-calibrated magnetometer: no fit beats the sensor as it is, so
    # the calibration is the identity, and the heading is calibrated.
    msgs, truth = stream(tumble, 40.0, hard=np.zeros(3), soft=np.eye(3))
    core = HeadingCore(HeadingSettings(expected_field_uT=FIELD_UT))
    out = run(core, msgs)
    assert [c["method"] for c in out["calib_mag"]] == ["identity"]
    assert out["calib_mag"][0]["field_uT"] == pytest.approx(FIELD_UT, abs=0.3)
    assert out["heading"][-1]["calibrated"]
    assert heading_rms_deg(out["heading"], truth, 5.0) < 1.0
