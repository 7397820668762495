"""The receiver's own speed and course accuracies (UBX NAV-PVT, MAVLink GPS_RAW_INT) set the
noise of GPS velocity in dead reckoning and of GPS course in the heading service; the
settings' values stand in only when a fix gives none (NMEA)."""

from __future__ import annotations

import math

from services.dr import make_core as make_dr
from services.dr.aid_sources import receiver_velocity_std
from services.dr.settings import DrSettings
from services.heading.core import HeadingCore
from services.heading.settings import HeadingSettings
from shared import frames
from shared.offline import merge_by_time, run_core
from tests.test_heading_core import gps_messages, stream
from tests.test_navigator import stream as rest_stream


def test_receiver_accuracies_used_given_a_fix_that_has_them_and_settings_when_not():
    assert receiver_velocity_std({"speed_acc_m_s": 0.04, "course_acc_rad": 0.01}, 0.1, 0.02) == (
        0.04, 0.01)
    assert receiver_velocity_std({}, 0.1, 0.02) == (0.1, 0.02)
    assert receiver_velocity_std({"speed_acc_m_s": None, "course_acc_rad": None}, 0.1, 0.02) == (
        0.1, 0.02)


def dr_speed_innovation_variances(speed_acc_m_s):
    msgs = []
    for kind, msg in rest_stream(6.0):
        if kind == "gps" and speed_acc_m_s is not None:
            msg = msg | {"speed_acc_m_s": speed_acc_m_s}
        msgs.append((kind, msg))
    run = run_core(make_dr(DrSettings()), msgs)
    return [d["innov_var"][0] for d in run.of("diag") if d["source"] == "gps_speed"]


def test_dr_trusts_gps_speed_as_the_receiver_says_given_its_speed_accuracy():
    tight, loose, nmea = (dr_speed_innovation_variances(a) for a in (0.02, 1.0, None))
    assert tight and loose and nmea
    assert tight[-1] < nmea[-1] < loose[-1]
    assert loose[-1] > 1.0 ** 2  # at least the receiver's own variance


def heading_course_variances(course_acc_rad):
    turning = lambda t: (0.0, 0.0, frames.wrap_pi(0.2 * t))  # noqa: E731
    msgs, truth = stream(turning, 12.0, mag=False)
    gps = gps_messages(truth, speed_m_s=3.0)
    if course_acc_rad is not None:
        gps = [g | {"course_acc_rad": course_acc_rad} for g in gps]
    core = HeadingCore(HeadingSettings(declination_rad=0.0))
    run = run_core(core, merge_by_time(imu=msgs, gps=gps))
    return [d["innov_var"][0] for d in run.of("diag") if d["source"] == "gps_course"]


def test_heading_trusts_gps_course_as_the_receiver_says_given_its_course_accuracy():
    tight, loose = heading_course_variances(math.radians(0.5)), heading_course_variances(0.3)
    nmea = heading_course_variances(None)
    assert tight and loose and nmea
    # the last correction's innovation variance holds the measurement's
    assert tight[-1] < nmea[-1] < loose[-1]
    assert loose[-1] > 0.3 ** 2  # at least the receiver's own variance
