"""Settings of the heading service (TOML table ``[heading]``).

Defaults are sized for the seed's sensors (thesis annex B): LSM303DLM
magnetometer at +-1.3 gauss (~0.1 uT per count), ITG-3200 gyro (zero-rate
offset up to +-40 deg/s, 0.03 deg/s/sqrt(Hz) noise), the LS20031 GPS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

CALIB_METHODS = ("ellipsoid", "planar")


@dataclass(frozen=True)
class HeadingSettings:
    """Frozen settings of the heading core.

    Earth field
        declination_rad: magnetic declination (east of true north positive)
            to use instead of the World Magnetic Model's; None (the
            default): the model's at the GPS position (``shared.geomag``),
            ``heading_true`` nil until a fix gives one.
        expected_field_uT: earth-field strength to use instead of the
            model's; None: the model's once a fix gives the position, else
            what the fit finds.
        field_model_tol_frac: a calibration's field strength must be within
            this fraction of the model's (when known) to be accepted.
        dip_model_tol_rad: likewise for its inclination.

    Calibration
        calib_path: JSON file the calibration is loaded from at start and
            saved to on every change; ``{vid}`` and ``{sensor_id}`` in it are
            the vehicle id and ``sensor_id`` (one file per vehicle and
            magnetometer); None: not persisted.
        sensor_id: which magnetometer this is (a board swap is a new one).
        calib_verify_samples: a loaded calibration is used only once this
            many fresh field samples, over at least ``calib_verify_s``, fit
            it (magnitude, dip, and the model's when known); one that does
            not is set aside and automatic calibration starts again.
        auto_calibrate: collect samples while moving and fit.
        calib_method: "ellipsoid" (3D, with the down direction) or "planar"
            (the thesis's x-y ellipse, for vehicles that only turn flat).
        calib_sample_period_s: at most one sample kept per this period.
        calib_min_step_rad: a sample is kept only once the field direction
            has turned by this much since the last one (the vehicle moves).
        calib_max_samples: sliding buffer of kept samples.
        calib_min_samples: no fit below this many samples.
        calib_fit_period_s: a fit is tried at most this often.
        calib_min_heading_coverage: fraction of 10-degree heading sectors
            the samples must cover before a fit is tried and accepted.
        calib_max_residual_uT: a calibration is accepted only below this rms.
        calib_min_gain: a fit is preferred to the sensor as it is (the
            identity: a factory-calibrated magnetometer) only if its rms is
            below this fraction of the identity's.
        calib_max_hard_iron_uT, calib_max_soft_iron_ratio, calib_max_cond:
            plausibility of a fit (largest offset; largest over smallest
            singular value of A; condition number of the fit: above it the
            priors, not the data, decide some parameter).
        calib_replace_margin: a new calibration replaces the one in force
            only when better on the same samples: its rms below this fraction
            of the one in force's, its coverage not smaller, its condition
            number not larger (a refit can never make the compass worse).
        calib_disturbed_reset_s: every sample taken as disturbed for this
            long while the vehicle turns means the calibration no longer
            fits (a magnet attached, a new mounting): it is set aside and
            automatic calibration starts again.

    Disturbance
        field_gate_frac: a calibrated magnitude off the expected one by more
            than this fraction marks the sample disturbed (rejected).
        dip_gate_rad: same for the dip of the field below the horizontal,
            when the calibration knows the inclination and roll and pitch
            are known.

    Filter (states: magnetic heading, residual vertical gyro bias)
        mag_heading_std_rad: 1 sigma of a calibrated compass heading.
        uncal_heading_std_rad: 1 sigma of a compass heading without any
            calibration.
        gate_sigma: innovation gate; ``test_ratio = innov^2 / (gate^2 S)``,
            fused when <= 1.
        mag_reset_s: mag rejected by the gate (not disturbed) this long: the
            filter resets onto the compass.
        gyr_arw_rad_rt_s: yaw-rate white noise density.
        gyr_bias_rw_rad_s_rt_s: random walk of the vertical gyro bias.
        gyr_bias_init_std_rad_s: 1 sigma of the residual bias at start
            (the attitude service removes most of it; without attitude the
            raw ITG-3200 offset can reach 40 deg/s).
        tilt_std_rad: roll and pitch error (1 sigma) of the attitude input;
            with the body rate it sets how far the Euler yaw rate can be
            trusted (see ``HeadingCore._predict``).
        mag_timing_std_s: timing skew (1 sigma) between a field sample and
            the roll/pitch it is compensated with (sensor sampling, transport
            of the attitude message); the compass is trusted less while the
            body turns fast.
        dt_max_s: a larger step between IMU samples restarts the time base
            (no prediction across the gap, heading variance inflated).
        attitude_max_age_s: roll and pitch older than this are not used; the
            accelerometer's level estimate is used instead.

    GPS course fallback
        gps_min_speed_m_s: course over ground is used above this speed.
        gps_course_std_m_s: velocity noise; the course 1 sigma is this over
            the speed (plus ``gps_course_min_std_rad``), or the receiver's
            own ``course_acc_rad`` when the fix gives it.
        gps_max_age_s: a fix older than this (against IMU time) is ignored.
        gps_reset_s: course rejected by the gate this long: reset onto it.
        mag_timeout_s: no compass fused for this long means the compass is
            absent or disturbed: GPS course takes over.
    """

    declination_rad: float | None = None
    expected_field_uT: float | None = None
    field_model_tol_frac: float = 0.15
    dip_model_tol_rad: float = math.radians(6.0)

    calib_path: str | None = None
    sensor_id: str = "board"
    calib_verify_samples: int = 30
    calib_verify_s: float = 1.0
    auto_calibrate: bool = True
    calib_method: str = "ellipsoid"
    calib_sample_period_s: float = 0.1
    calib_min_step_rad: float = math.radians(3.0)
    calib_max_samples: int = 600
    calib_min_samples: int = 60
    calib_fit_period_s: float = 5.0
    calib_min_heading_coverage: float = 0.8
    calib_max_residual_uT: float = 1.5
    calib_min_gain: float = 0.5
    calib_max_hard_iron_uT: float = 300.0
    calib_max_soft_iron_ratio: float = 1.6
    calib_max_cond: float = 3.0e4
    calib_replace_margin: float = 0.9
    calib_disturbed_reset_s: float = 20.0

    field_gate_frac: float = 0.15
    dip_gate_rad: float = math.radians(8.0)

    mag_heading_std_rad: float = math.radians(2.0)
    uncal_heading_std_rad: float = math.radians(20.0)
    gate_sigma: float = 4.0
    mag_reset_s: float = 2.0
    gyr_arw_rad_rt_s: float = 2e-3
    gyr_bias_rw_rad_s_rt_s: float = 1e-4
    gyr_bias_init_std_rad_s: float = 0.1
    tilt_std_rad: float = math.radians(1.0)
    mag_timing_std_s: float = 0.005
    dt_max_s: float = 0.5
    attitude_max_age_s: float = 0.5

    gps_min_speed_m_s: float = 1.5
    gps_course_std_m_s: float = 0.15
    gps_course_min_std_rad: float = math.radians(1.0)
    gps_max_age_s: float = 1.5
    gps_reset_s: float = 10.0
    mag_timeout_s: float = 1.0

    def __post_init__(self):
        if self.calib_method not in CALIB_METHODS:
            raise ValueError(f"calib_method must be one of {CALIB_METHODS}, "
                             f"not {self.calib_method!r}")
        for name in ("calib_sample_period_s", "calib_fit_period_s", "mag_heading_std_rad",
                     "uncal_heading_std_rad", "gate_sigma", "dt_max_s", "gps_course_std_m_s",
                     "mag_timeout_s", "field_gate_frac"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if self.expected_field_uT is not None and not self.expected_field_uT > 0:
            raise ValueError("expected_field_uT must be > 0")
        if self.calib_min_samples < 12 or self.calib_max_samples < self.calib_min_samples:
            raise ValueError("need 12 <= calib_min_samples <= calib_max_samples")
