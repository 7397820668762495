"""Heading math: tilt compensation against shared.frames, the calibration fits."""

import math

import numpy as np
import pytest

from services.heading.calib import (
    Calibration,
    CalibrationError,
    Planar,
    fit_ellipsoid,
    fit_planar,
    fit_sphere,
    heading_coverage,
    planar_calibration,
    sphere_coverage,
)
from services.heading.core import (
    calib_message,
    calibration_from_fields,
    down_b,
    tilt_compensated_heading,
)
from shared import frames

FIELD_UT = 48.0
INCLINATION_RAD = math.radians(55.0)
MAG_N_UT = FIELD_UT * np.array([math.cos(INCLINATION_RAD), 0.0, math.sin(INCLINATION_RAD)])


def iron(rng):
    """Hard iron within +-15 uT, symmetric soft iron within +-10 % / +-5 %."""
    b = rng.uniform(-15, 15, 3)
    W = np.diag(1 + rng.uniform(-0.1, 0.1, 3))
    off = rng.uniform(-0.05, 0.05, 3)
    W[0, 1] = W[1, 0] = off[0]
    W[0, 2] = W[2, 0] = off[1]
    W[1, 2] = W[2, 1] = off[2]
    return b, W


def samples(rng, n, max_tilt_deg, b, W, noise_uT=0.3, yaw_span_rad=2 * math.pi):
    """Raw field (n, 3) and down directions (n, 3) at random attitudes."""
    mag, down = [], []
    for _ in range(n):
        roll, pitch = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg, 2))
        C_nb = frames.euler_to_dcm(roll, pitch, rng.uniform(0, yaw_span_rad))
        mag.append(W @ (C_nb.T @ MAG_N_UT) + b + rng.normal(0, noise_uT, 3))
        down.append(down_b(roll, pitch))
    return np.array(mag), np.array(down)


def test_heading_equals_yaw_given_random_attitudes_when_tilt_compensated():
    rng = np.random.default_rng(0)
    for _ in range(500):
        roll = rng.uniform(-math.pi, math.pi)
        pitch = rng.uniform(-1.5, 1.5)
        yaw = rng.uniform(-math.pi, math.pi)
        q_nb = frames.euler_to_quat(roll, pitch, yaw)
        mag_b = frames.quat_to_dcm(q_nb).T @ MAG_N_UT  # oracle: NED field into body
        r, p, _ = frames.quat_to_euler(q_nb)
        assert tilt_compensated_heading(mag_b, r, p) == pytest.approx(frames.wrap_2pi(yaw),
                                                                      abs=1e-9)
        assert down_b(r, p) == pytest.approx(frames.quat_to_dcm(q_nb).T @ [0, 0, 1], abs=1e-12)


def test_thesis_formulas_agree_only_without_roll_given_fr_d_body_when_compared():
    """Thesis eqs. 2.16-2.17 with our sign (atan2(-Myc, Mxc)): right at zero
    roll, several degrees off at 30 deg roll and pitch."""
    def thesis(m, roll, pitch):
        mx, my, mz = m
        mxc = mx * math.cos(pitch) + mz * math.sin(pitch)
        myc = (mx * math.sin(roll) * math.sin(pitch) + my * math.cos(roll)
               - mz * math.sin(roll) * math.cos(pitch))
        return frames.wrap_2pi(math.atan2(-myc, mxc))

    m_flat_roll = frames.euler_to_dcm(0.0, 0.5, 1.0).T @ MAG_N_UT
    assert thesis(m_flat_roll, 0.0, 0.5) == pytest.approx(1.0, abs=1e-9)
    m_tilted = frames.euler_to_dcm(0.5, 0.5, 1.0).T @ MAG_N_UT
    assert abs(frames.wrap_pi(thesis(m_tilted, 0.5, 0.5) - 1.0)) > math.radians(5)
    assert tilt_compensated_heading(m_tilted, 0.5, 0.5) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_ellipsoid_fit_recovers_hard_and_soft_iron_given_tilts_and_turns(seed):
    rng = np.random.default_rng(seed)
    b, W = iron(rng)
    mag, down = samples(rng, 300, 80, b, W)
    cal = fit_ellipsoid(mag, down, FIELD_UT)
    assert cal.hard_iron_b_uT == pytest.approx(b, abs=0.3)  # uT
    assert cal.soft_iron == pytest.approx(np.linalg.inv(W), abs=0.01)
    assert cal.inclination_rad == pytest.approx(INCLINATION_RAD, abs=math.radians(0.5))
    assert cal.quality.residual_rms_uT < 0.5
    assert cal.quality.coverage > 0.6 and cal.quality.heading_coverage == 1.0
    assert cal.quality.cond < 100
    m_cal = cal.apply(mag)
    assert np.linalg.norm(m_cal, axis=1) == pytest.approx(FIELD_UT, abs=1.5)


def test_level_fit_converges_only_with_down_given_flat_turns_when_fitting():
    rng = np.random.default_rng(4)
    b, W = iron(rng)
    mag, down = samples(rng, 300, 2, b, W)
    with_down = fit_ellipsoid(mag, down, FIELD_UT)
    without = fit_ellipsoid(mag, None, FIELD_UT)
    assert with_down.hard_iron_b_uT[:2] == pytest.approx(b[:2], abs=0.5)

    def worst_heading_error(cal):  # over a level full turn
        err = [frames.wrap_pi(tilt_compensated_heading(
            cal.apply(W @ (frames.euler_to_dcm(0, 0, yaw).T @ MAG_N_UT) + b), 0.0, 0.0) - yaw)
            for yaw in np.linspace(0, 2 * math.pi, 37)]
        return np.max(np.abs(err))

    assert worst_heading_error(with_down) < math.radians(0.5)
    assert worst_heading_error(without) > 3 * worst_heading_error(with_down)
    # the data leave z nearly undetermined: the condition figure says so
    # (a fit over tilts and turns stays below 100)
    assert with_down.quality.cond > 300 and with_down.quality.coverage < 0.3


def test_planar_fit_recovers_a_b_h_k_given_flat_turns():
    rng = np.random.default_rng(5)
    truth = Planar(a_uT=31.0, b_uT=25.0, h_uT=-9.0, k_uT=12.5, angle_rad=0.3)
    yaw = rng.uniform(0, 2 * math.pi, 200)
    c, s = math.cos(truth.angle_rad), math.sin(truth.angle_rad)
    R = np.array([[c, -s], [s, c]])
    ellipse = (R @ (np.column_stack([truth.a_uT * np.cos(yaw),
                                     truth.b_uT * np.sin(yaw)]).T)).T
    xy = ellipse + [truth.h_uT, truth.k_uT] + rng.normal(0, 0.2, (200, 2))
    mag = np.column_stack([xy, np.full(200, 30.0)])
    cal = fit_planar(mag)
    p = cal.planar
    assert (p.a_uT, p.b_uT, p.h_uT, p.k_uT) == pytest.approx(
        (truth.a_uT, truth.b_uT, truth.h_uT, truth.k_uT), abs=0.3)
    assert frames.wrap_pi(2 * (p.angle_rad - truth.angle_rad)) / 2 == pytest.approx(0, abs=0.02)
    assert cal.quality.residual_rms_uT < 0.5 and cal.quality.heading_coverage > 0.9
    # the calibrated circle: radius sqrt(A B), centred
    radius = np.linalg.norm(cal.apply(mag)[:, :2], axis=1)
    assert radius == pytest.approx(math.sqrt(truth.a_uT * truth.b_uT), abs=0.8)


def test_coverage_grows_with_the_directions_seen_given_ring_arc_and_sphere():
    rng = np.random.default_rng(6)
    b, W = np.zeros(3), np.eye(3)
    arc, _ = samples(rng, 300, 0, b, W, yaw_span_rad=math.pi / 2)
    ring, _ = samples(rng, 300, 0, b, W)
    sphere, _ = samples(rng, 300, 90, b, W)
    cov = [sphere_coverage(m) for m in (arc, ring, sphere)]
    assert cov[0] < cov[1] < cov[2] and cov[2] > 0.6
    heading = [np.arctan2(m[:, 1], m[:, 0]) for m in (arc, ring)]
    assert heading_coverage(heading[0]) == pytest.approx(0.28, abs=0.04)
    assert heading_coverage(heading[1]) == 1.0


def test_sphere_fit_leaves_soft_iron_error_given_soft_iron_when_compared():
    rng = np.random.default_rng(7)
    b, W = iron(rng)
    mag, down = samples(rng, 300, 80, b, W)
    assert fit_sphere(mag).quality.residual_rms_uT > 3 * fit_ellipsoid(
        mag, down, FIELD_UT).quality.residual_rms_uT


def test_partial_update_keeps_other_fields_given_planar_calibration_when_h_changes():
    cal = planar_calibration(Planar(30.0, 28.0, 1.0, 2.0), "auto")
    new = calibration_from_fields({"planar_h_uT": 5.0}, cal, "manual", None)
    assert new.planar == Planar(30.0, 28.0, 5.0, 2.0)
    assert new.hard_iron_b_uT == pytest.approx([5.0, 2.0, 0.0])
    assert new.source == "manual" and new.method == "planar"
    msg = calib_message(new, 1.0, 0)
    assert msg["soft_iron"] == pytest.approx(new.soft_iron.ravel())


@pytest.mark.parametrize("update, why", [
    ({"planar_h_uT": 5.0}, "planar calibration needs"),
    ({"hard_iron_uT": [1.0, 2.0]}, "expected 3 elements"),
    ({"soft_iron": [0.0] * 9, "field_uT": 40.0}, "singular"),
    ({"hard_iron_uT": [1, 2, 3]}, "field_uT is needed"),
    ({"bogus": 1}, "unknown calibration field"),
    ({"hard_iron_uT": [1.0, float("nan"), 0.0], "field_uT": 40.0}, "non-finite"),
])
def test_update_refused_with_reason_given_bad_fields(update, why):
    with pytest.raises(CalibrationError, match=why):
        calibration_from_fields(update, None, "manual", None)


def test_calibration_refuses_non_finite_given_nan_soft_iron():
    with pytest.raises(CalibrationError):
        Calibration(np.zeros(3), np.full((3, 3), np.nan), 40.0, "manual", "manual")
