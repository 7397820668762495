"""The smoother's GPS noise: the receiver's own accuracies when it gives them, HDOP when not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.smoother.gnss import position_noise, to_fix, velocity
from services.smoother.settings import SmootherSettings
from shared import messages
from shared.earth import LocalFrame

FRAME = LocalFrame(47.0, 8.0, 400.0)


def gps(**extra) -> dict:
    """A moving fix, HDOP 1.2; ``extra``: the receiver's extension fields."""
    return messages.make("gps", 10.0, 10_000_000_000, utc=None, lat=47.0001, lon=8.0001,
                         alt=401.0, geoid_sep=None, fix=1, sats=9, hdop=1.2, speed=5.0,
                         course=math.radians(30.0), **extra)


def test_noise_is_hdop_times_uere_given_nmea_fix_without_accuracies():
    s = SmootherSettings()
    white_var, slow = position_noise(gps(), s)
    std_h = 1.2 * s.gps_uere_m
    assert white_var == pytest.approx([std_h ** 2, std_h ** 2, (2.0 * std_h) ** 2])
    assert slow is None  # the configured slow error then
    vel_ne, vel_cov = velocity(gps(), s)
    assert vel_ne == pytest.approx(5.0 * np.array([math.cos(math.radians(30)),
                                                   math.sin(math.radians(30))]))
    assert vel_cov == pytest.approx(np.eye(2) * s.gps_vel_std_m_s ** 2)


def test_noise_follows_the_receiver_given_h_acc_v_acc_whatever_the_hdop():
    s = SmootherSettings()
    # an autonomous fix: the white and slow parts together are its whole error
    white_var, slow = position_noise(gps(h_acc_m=3.0, v_acc_m=5.0), s)
    assert white_var + slow ** 2 == pytest.approx(np.array([3.0, 3.0, 5.0]) ** 2)
    # an RTK fix: the slow part follows it, the white one stops at the floor
    white_var, slow = position_noise(gps(h_acc_m=0.02, v_acc_m=0.03), s)
    assert slow == pytest.approx(np.array([0.02, 0.02, 0.03]) * math.sqrt(0.96))
    assert np.sqrt(white_var) == pytest.approx([s.gps_acc_min_std_m] * 3)
    # the same fix with and without hdop: the receiver's figure decides
    with_hdop, _ = position_noise(gps(h_acc_m=0.5, v_acc_m=0.8), s)
    msg = gps(h_acc_m=0.5, v_acc_m=0.8)
    msg["hdop"] = None
    assert position_noise(msg, s)[0] == pytest.approx(with_hdop)


def test_all_of_it_white_given_no_slow_error_state():
    s = SmootherSettings(gps_bias_std_m=0.0)
    white_var, slow = position_noise(gps(h_acc_m=0.4, v_acc_m=0.6), s)
    assert white_var == pytest.approx([0.16, 0.16, 0.36]) and slow is None


def test_vertical_from_h_acc_given_no_v_acc():
    s = SmootherSettings(gps_bias_std_m=0.0)
    white_var, _ = position_noise(gps(h_acc_m=0.4), s)
    assert white_var[2] == pytest.approx((s.gps_vertical_factor * 0.4) ** 2)


def test_receivers_ned_velocity_not_used_given_speed_and_course_too():
    s = SmootherSettings()
    fix = to_fix(gps(vel_ned=[9.0, 9.0, -0.4], speed_acc_m_s=0.3), FRAME, s)
    assert fix.vel_ne_m_s == pytest.approx(5.0 * np.array([math.cos(math.radians(30)),
                                                           math.sin(math.radians(30))]))
    assert fix.vel_cov_ne == pytest.approx(np.eye(2) * 0.09)


def test_course_accuracy_widens_across_track_given_speed_and_course_only():
    s = SmootherSettings()
    course_acc = math.radians(5.0)
    vel_ne, cov = velocity(gps(speed_acc_m_s=0.1, course_acc_rad=course_acc), s)
    along = vel_ne / np.linalg.norm(vel_ne)
    across = np.array([-along[1], along[0]])
    assert along @ cov @ along == pytest.approx(0.01)
    assert across @ cov @ across == pytest.approx(0.01 + (5.0 * course_acc) ** 2)
