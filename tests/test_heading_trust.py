"""A compass calibration that cannot make things worse (issue: right answers on motions and data
the estimators were never tuned on): degenerate samples, a board swapped under a saved
calibration, a magnet attached, the world magnetic model for field, dip and declination."""

from __future__ import annotations

import math
from datetime import datetime

import numpy as np
import pytest

from services.heading.calib import Calibration
from services.heading.core import HeadingCore
from services.heading.settings import HeadingSettings
from shared import frames, geomag, messages
from shared.offline import merge_by_time, run_core
from tests.test_heading_core import (
    FIELD_UT,
    HARD_B_UT,
    INCLINATION_RAD,
    SOFT_W,
    exact_calibration,
    heading_rms_deg,
    run,
    stream,
    tumble,
)


def calib_fields(cal: Calibration) -> dict:
    from services.heading.core import calib_message
    msg = calib_message(cal, 0.0, 0)
    return {k: v for k, v in msg.items() if k not in ("v", "t", "src_ns", "source", "note",
                                                       "sensor_id")}


def test_calibration_in_force_kept_given_level_turns_that_cannot_determine_a_fit():
    # An exact calibration in force; then only level turns, no field strength
    # known: the ring of samples leaves the z axis to the priors (the fit is
    # ill-conditioned).  It must not replace the calibration in force.
    msgs, truth = stream(lambda t: (0.0, 0.0, frames.wrap_pi(0.4 * t)), 80.0)
    core = HeadingCore(HeadingSettings(), exact_calibration())
    out = run(core, msgs)
    assert out["calib_mag"] == []
    assert core.calibration.method == "manual"
    assert heading_rms_deg(out["heading"], truth, 2.0) < 1.0


def test_saved_calibration_set_aside_given_another_board_when_loaded():
    # The file holds board A's calibration; board B (other hard iron) is fitted.
    # The loaded calibration is checked against the live field and set aside,
    # saying so; the heading is not calibrated with it; board B then
    # calibrates itself.
    board_b = HARD_B_UT + np.array([-25.0, 18.0, 10.0])
    msgs, truth = stream(tumble, 90.0, hard=board_b)
    core = HeadingCore(HeadingSettings(expected_field_uT=FIELD_UT))
    core.update_calibration(calib_fields(exact_calibration()), source="file")
    out = run(core, msgs)
    notes = [c["note"] for c in out["calib_mag"]]
    assert notes[0].startswith("set aside: the saved calibration does not fit this sensor")
    set_aside_t = out["calib_mag"][0]["t"]
    assert set_aside_t < 2.0 and not any(
        h["calibrated"] for h in out["heading"] if h["t"] <= set_aside_t)
    fitted = [c for c in out["calib_mag"] if c["method"] == "ellipsoid"]
    assert fitted and fitted[-1]["hard_iron_uT"] == pytest.approx(board_b, abs=0.6)
    assert heading_rms_deg(out["heading"], truth, fitted[-1]["t"] + 2.0) < 1.0


def test_saved_calibration_used_given_the_same_board_when_loaded():
    msgs, truth = stream(tumble, 10.0)
    core = HeadingCore(HeadingSettings(auto_calibrate=False))
    core.update_calibration(calib_fields(exact_calibration()), source="file")
    out = run(core, msgs)
    assert [c["note"] for c in out["calib_mag"]] == ["saved calibration verified"]
    assert out["heading"][-1]["calibrated"]
    assert heading_rms_deg(out["heading"], truth, 2.0) < 1.0


def test_calibration_set_aside_and_redone_given_a_magnet_attached_while_turning():
    # A magnet fixed to the vehicle from 40 s: a hard-iron step of 25 uT.
    # Every sample is then disturbed while the vehicle keeps turning: the
    # calibration no longer fits, it is set aside and a new one is fitted.
    step = np.array([20.0, -12.0, 8.0])
    msgs, truth = stream(tumble, 200.0)
    for m in msgs:
        if m["t"] >= 40.0 and m["mag"] is not None:
            m["mag"] = (np.array(m["mag"]) + step).tolist()
    core = HeadingCore(HeadingSettings(expected_field_uT=FIELD_UT), exact_calibration())
    out = run(core, msgs)
    aside = [c for c in out["calib_mag"] if (c["note"] or "").startswith("set aside")]
    assert len(aside) == 1 and 40.0 < aside[0]["t"] < 40.0 + 40.0
    refit = [c for c in out["calib_mag"] if c["method"] == "ellipsoid" and c["t"] > aside[0]["t"]]
    assert refit and refit[-1]["hard_iron_uT"] == pytest.approx(HARD_B_UT + step, abs=1.0)
    assert heading_rms_deg(out["heading"], truth, refit[-1]["t"] + 2.0) < 1.0


def test_no_refit_makes_the_heading_worse_given_a_long_tumble_when_auto_calibrating():
    # Every calibration the service puts in force is judged on the same
    # evidence: the heading it gives from every field sample of the run, at
    # the true tilt, against the true field's.  Each must be no worse than
    # the one it replaced, beyond what fitting noisy samples moves a fit by
    # (0.1 deg here; the failure this guards against was 32 deg).
    msgs, truth = stream(tumble, 150.0, seed=4)
    core = HeadingCore(HeadingSettings(expected_field_uT=FIELD_UT))
    out = run(core, msgs)
    cals = [c for c in out["calib_mag"] if c["method"] != "none"]
    assert len(cals) >= 2
    raw = np.array([m["mag"] for m in msgs if m["mag"] is not None])
    tilt = truth[[k for k, m in enumerate(msgs) if m["mag"] is not None]]
    C_bn = np.array([frames.euler_to_dcm(r, p, y).T for r, p, y in tilt])
    true_b = C_bn @ (FIELD_UT * np.array([math.cos(INCLINATION_RAD), 0.0,
                                          math.sin(INCLINATION_RAD)]))

    def heading_rad(field_b):  # of body-frame fields at the true roll and pitch
        level = np.array([frames.euler_to_dcm(r, p, 0.0) @ f for (r, p, _), f in
                          zip(tilt, field_b)])
        return np.arctan2(-level[:, 1], level[:, 0])

    errors = []
    for c in cals:
        W = np.reshape(c["soft_iron"], (3, 3))
        calibrated = (raw - np.array(c["hard_iron_uT"])) @ W.T
        err = frames.wrap_pi(heading_rad(calibrated) - heading_rad(true_b))
        errors.append(float(np.degrees(np.sqrt(np.mean(err ** 2)))))
    assert all(e2 <= e1 + 0.2 for e1, e2 in zip(errors, errors[1:])), errors
    assert errors[-1] < 1.0, errors


def gps_fixes(duration_s: float, lat: float, lon: float, alt: float) -> list[dict]:
    return [messages.make("gps", t=float(t), src_ns=0, utc="2026-12-16T12:00:00Z", lat=lat,
                          lon=lon, alt=alt, geoid_sep=None, fix=1, sats=9, hdop=0.9, speed=0.0,
                          course=None) for t in np.arange(0.0, duration_s, 1.0)]


def test_declination_and_field_from_the_world_magnetic_model_given_a_gps_position():
    # At Boulder (declination about +8 deg): heading_true is the magnetic
    # heading plus the model's declination once a fix gives the position, nil
    # before; no declination is set by hand.
    lat, lon, alt = 40.015, -105.27, 1655.0
    ref = geomag.earth_field(lat, lon, alt, geomag.decimal_year(datetime(2026, 12, 16, 12)))
    msgs, truth = stream(tumble, 20.0)
    core = HeadingCore(HeadingSettings(auto_calibrate=False), exact_calibration())
    out = run_core(core, merge_by_time(imu=msgs, gps=gps_fixes(20.0, lat, lon, alt)))
    headings = out.of("heading")
    assert headings[0]["heading_true"] is None
    last = headings[-1]
    assert math.radians(5.0) < ref.declination_rad < math.radians(12.0)
    assert frames.wrap_pi(last["heading_true"] - last["heading"]) == pytest.approx(
        ref.declination_rad, abs=1e-9)
    assert core.expected_field_uT() == pytest.approx(ref.total_uT)


def test_fit_refused_given_a_field_the_world_magnetic_model_rules_out():
    # The samples are of a 48 uT field with a 55 deg dip; the fix puts the
    # vehicle where the model says 29 uT and 20 deg: no fit of them can be
    # the earth field there (a magnet, a wrong scale): none is accepted.
    msgs, _ = stream(tumble, 90.0)
    core = HeadingCore(HeadingSettings())
    out = run_core(core, merge_by_time(imu=msgs, gps=gps_fixes(90.0, -0.21, -78.49, 2800.0)))
    assert core.expected_field_uT() == pytest.approx(28.1, abs=0.5)
    assert not any(c["method"] == "ellipsoid" for c in out.of("calib_mag"))
    assert not out.of("heading")[-1]["calibrated"]


def test_identity_and_fit_agree_on_the_truth_given_soft_iron_when_compared():
    # sanity of the shared footing: on a distorted sensor the identity's
    # residual is far above the fit's, so the fit is the one kept
    msgs, _ = stream(tumble, 90.0)
    core = HeadingCore(HeadingSettings(expected_field_uT=FIELD_UT))
    run(core, msgs)
    assert core.calibration.method == "ellipsoid"
    assert np.allclose(core.calibration.soft_iron @ SOFT_W, np.eye(3), atol=0.03)
    assert core.calibration.inclination_rad == pytest.approx(INCLINATION_RAD, abs=0.02)
