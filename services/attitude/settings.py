"""Settings of the attitude service (TOML table ``[attitude]``).

Defaults are sized for the seed's sensors (thesis annex B): ITG-3200 gyro
(0.03 deg/s/sqrt(Hz) noise density), ADXL345 accelerometer (under 1 LSB =
1/256 g rms at 100 Hz output rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared.rest import RestSettings
from shared.state import StateFileSettings

MODES = ("eskf", "seed")


@dataclass(frozen=True)
class AttitudeSettings:
    """Frozen settings of the attitude cores.

    Both modes
        mode: "eskf" (default: quaternion error-state Kalman filter) or
            "seed" (the thesis's method, to compare with and reproduce it).
        rest_samples: seed mode's static calibration (thesis fig. 3.2: the
            mean of the first 1000 samples at rest).
        rest_acc_tol_m_s2: seed mode: a sample whose specific force is farther
            than this from the running mean restarts that average.
        acc_level_at_rest: the vehicle stands level when it starts at rest
            (the thesis's calibration assumption, sec. 3.1): the start window's
            mean minus ``[0, 0, -g]`` is the accelerometer bias and is
            subtracted from then on.  This removes the bias a 6-state filter
            cannot observe (up to 3 deg of tilt with the ADXL345's offsets)
            but puts any real tilt at rest into every later estimate: set it
            false when the start-up pose is not level.  Never applied when
            the start is in motion.  Seed mode always calibrates so.
        dt_min_s, dt_max_s: bounds on the step between IMU samples; a sample
            out of them (or out of order) is dropped and counted.  After a gap
            longer than ``dt_max_s`` the next sample restarts the time base.
        gate_chi2: chi-square gate of the accelerometer correction
            (13.82: 2 dof at 99.9 %); the test ratio is NIS over it.  Seed
            mode reports its test ratio (3 dof) against it but never rejects,
            as in the thesis.

    eskf (6 error states: attitude in NED, gyro bias)
        gyr_arw_rad_rt_s: gyro angle random walk (white rate noise density).
        gyr_bias_rw_rad_s_rt_s: gyro bias random walk.
        rest: the rest test (``shared.rest.RestSettings``, table
            ``[attitude.rest]``): the start (the first window decides: at
            rest, in motion, or ambiguous) and the zero-rate updates of the
            gyro bias in every later window judged at rest (each to the
            gyro's white noise over the window and the slowest turn the
            rest so far could miss: ``shared.rest.RestSegment``).
        gyr_bias_unknown_std_rad_s: the same after a start in motion or an
            ambiguous one (the ITG-3200's zero-rate offset reaches 40 deg/s:
            nothing is assumed about it).
        motion_tilt_std_rad: roll/pitch 1 sigma after a start in motion (the
            window's mean specific force less the centripetal term), and
            after a restart levelled with GPS speed alone.
        aligned_max_tilt_std_rad: ``attitude.aligned`` is true once the
            filter runs and its roll and pitch std are both below this.
        state: the state file (``shared.state``, table ``[attitude.state]``):
            gyro bias and its covariance, the accelerometer bias of the
            levelling at rest.  A restart with a fresh one
            (``state_max_age_s`` of data time: a bias is still good minutes
            later, its variance grown by the random walk over the age) levels in
            motion at once, without the start-up window's verdict: the body
            turns are integrated with the known bias from the first sample,
            the specific force less ``omega x v`` is averaged in that
            rotating frame over the interval a navigator's ``nav`` speeds
            cover (at least ``restart_window_s``: their change is the
            along-track acceleration), or over ``restart_wait_s`` with GPS
            speed alone when no navigator speaks, and the tilt is that
            average's; the yaw comes from
            the heading service (``heading_aiding``).  The attitude itself
            is not taken from the file: it is stale by the time of the
            restart.
        state_max_age_s, restart_window_s, restart_wait_s,
        restart_tilt_std_rad: see ``state``; the last is the tilt's 1 sigma
            after a restart levelled with a navigator's speed and its change
            (what their errors leave: 0.2 m/s at 0.4 rad/s, 0.1 m/s^2 of
            acceleration, about 1 deg).
        gyr_scale_std: gyro scale-factor and misalignment error (fraction):
            attitude variance grows by ``(gyr_scale_std * angle turned)^2``
            per window.  Keeps S honest in fast rotations, where the
            innovation would otherwise look like acceleration to the motion
            detector below (BROAD's fast trial: 2.4 deg without it).
        tilt_init_std_rad: roll/pitch 1 sigma after a start at rest (covers
            an accelerometer bias of ~20 mg, which no 6-state filter observes).
        acc_vrw_m_s_rt_s: accelerometer white noise density (velocity random walk).
        acc_dyn_std_m_s2: unmodelled non-gravitational acceleration left
            after compensation (vibration, lever arm, speed error), 1 sigma.
        acc_dev_gain: extra 1 sigma (m/s^2) per m/s^2 of ``| |f| - g |``: the
            accelerometer's trust drops smoothly as the specific force departs
            from g.
        acc_reject_m_s2: beyond this ``| |f| - g |`` the correction is
            rejected outright ("|f| far from g").
        acc_innov_gain, acc_innov_time_s: motion detector on the
            innovation.  Innovation power above its predicted variance
            (``0.5 |innov|^2 - mean(P_tilt) - R``, rad^2), averaged with time
            constant ``acc_innov_time_s``, is added to R times
            ``acc_innov_gain``; the innovation's own slow mean (time constant
            ``acc_innov_mean_time_s``) is taken out first, so a lasting tilt
            error (which the correction must remove) does not lock the
            accelerometer out.  The gate tests the innovation against the
            model's R; the motion term only lowers the gain.  With no velocity source an along-track
            acceleration ``a`` tilts the measured gravity by ``a / g`` while
            ``| |f| - g |`` stays at ``a^2 / 2g``: only the innovation shows
            it, and a calibrated gyro deserves more trust than an
            accelerating accelerometer.  0 turns it off.
        gate_reset_s: after this long with every correction failing the gate
            (and none fused), the tilt is reset to the accelerometer's and
            its covariance re-initialised (``tilt_init_std_rad``): a wrong
            estimate must not lock the filter out for good.
        acc_update_period_s: the accelerometer is averaged (in NED) over this
            window and fused once per window; the covariance is propagated at
            the same rate.  Diagnostics come out once per window.
        centripetal: subtract ``omega x v`` (thesis eq. 2.20) with the
            velocity taken along body x (no sideslip).
        along_track: also subtract the along-track acceleration (speed
            derivative between velocity samples).  Off by default: with 1 Hz
            GPS speed (0.1 m/s noise) the derivative is too noisy and late:
            tests/bench/bench_attitude.py measures no gain on the rover and a
            worse pitch on the heli with it.
        velocity_stale_s: a velocity sample older than this is not used.
        min_speed_m_s: a speed below this is taken as zero: at a standstill
            GPS speed is noise (|v + n| has a non-zero mean), which would
            otherwise turn into false centripetal and along-track terms.

    yaw aiding (eskf, optional)
        heading_aiding: fuse ``ins/{vid}/heading`` (``heading_true`` when
            given, else the magnetic ``heading``; only once ``calibrated``) as
            a yaw observation.  Off by default: yaw then integrates the gyro
            only and the heading service owns heading.
        heading_std_rad: 1 sigma of that observation.
        heading_gate_chi2: its gate (1 dof; 10.83 is 99.9 %).
        heading_period_s: at most one heading fused per period: the heading
            service's output is filtered, its errors are correlated over
            seconds, and fused at the IMU rate as if independent they would
            make the yaw (and the gyro z bias learnt from it) overconfident.
        heading_reset_s: after this long of headings all rejected by the
            gate the yaw, not the compass, is taken as wrong: it is reset to
            the heading (its variance to the observation's).

    seed (thesis eqs. 2.14, 3.1-3.13)
        lwma_samples: N of the linear weighted moving average (eq. 3.1).
        seed_gyr_bias_floor_rad_s, seed_acc_bias_floor_g: floors on the
            calibration biases that make Q (eq. 3.12) and R (eq. 3.13): a
            bias that happens to average to zero would otherwise freeze the
            filter or make it trust one axis absolutely (project guard).
    """

    mode: str = "eskf"
    rest_samples: int = 1000
    acc_level_at_rest: bool = True
    rest_acc_tol_m_s2: float = 0.5
    dt_min_s: float = 1.0e-4
    dt_max_s: float = 0.1
    gate_chi2: float = 13.82

    gyr_arw_rad_rt_s: float = math.radians(0.03)
    gyr_bias_rw_rad_s_rt_s: float = 2.0e-5
    rest: RestSettings = RestSettings()
    gyr_bias_unknown_std_rad_s: float = math.radians(15.0)
    motion_tilt_std_rad: float = 0.1
    aligned_max_tilt_std_rad: float = 0.05
    state: StateFileSettings = StateFileSettings()
    state_max_age_s: float = 600.0
    restart_window_s: float = 0.5
    restart_tilt_std_rad: float = 0.02
    restart_wait_s: float = 1.5
    gyr_scale_std: float = 0.005
    tilt_init_std_rad: float = 0.02
    acc_vrw_m_s_rt_s: float = 0.0055
    acc_dyn_std_m_s2: float = 0.1
    acc_dev_gain: float = 1.0
    acc_reject_m_s2: float = 2.0
    acc_innov_gain: float = 30.0
    acc_innov_time_s: float = 1.0
    acc_innov_mean_time_s: float = 10.0
    acc_update_period_s: float = 0.1
    gate_reset_s: float = 10.0
    centripetal: bool = True
    along_track: bool = False
    velocity_stale_s: float = 2.0
    min_speed_m_s: float = 0.5

    heading_aiding: bool = False
    heading_std_rad: float = 0.05
    heading_gate_chi2: float = 10.83
    heading_period_s: float = 1.0
    heading_reset_s: float = 5.0

    lwma_samples: int = 10
    seed_gyr_bias_floor_rad_s: float = 1.0e-4
    seed_acc_bias_floor_g: float = 1.0e-3

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, not {self.mode!r}")
        if self.rest_samples < 1 or self.lwma_samples < 1:
            raise ValueError("rest_samples and lwma_samples must be >= 1")
        if not 0.0 < self.dt_min_s < self.dt_max_s:
            raise ValueError("need 0 < dt_min_s < dt_max_s")
        positive = ("gate_chi2", "gyr_arw_rad_rt_s", "gyr_bias_rw_rad_s_rt_s",
                    "gyr_bias_unknown_std_rad_s",
                    "motion_tilt_std_rad", "tilt_init_std_rad", "aligned_max_tilt_std_rad",
                    "state_max_age_s", "restart_window_s", "restart_tilt_std_rad", "restart_wait_s",
                    "acc_vrw_m_s_rt_s",
                    "acc_reject_m_s2", "acc_innov_time_s", "acc_innov_mean_time_s",
                    "acc_update_period_s", "gate_reset_s", "velocity_stale_s",
                    "seed_gyr_bias_floor_rad_s", "seed_acc_bias_floor_g", "rest_acc_tol_m_s2",
                    "heading_std_rad", "heading_gate_chi2", "heading_period_s",
                    "heading_reset_s")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")
        for name in ("acc_dyn_std_m_s2", "acc_dev_gain", "acc_innov_gain", "gyr_scale_std"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0")
