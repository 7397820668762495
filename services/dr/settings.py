"""Settings of the dead-reckoning navigator: TOML table ``[dr]``."""

from __future__ import annotations

from dataclasses import dataclass

from shared.rest import RestSettings
from shared.state import StateFileSettings

MODES = ("default", "seed")
ZUPT_POSITION = ("hold", "onset", "always")


@dataclass(frozen=True)
class DrSettings:
    """Dead-reckoning settings; every name carries its unit.

    imu_rate_hz: nominal IMU rate: sizes the detector window and designs the
        seed filters.
    Guards
        max_dt_s: a step longer than this is not integrated (counted; the
            time base restarts at the new sample).
        attitude_coast_s: how long a missing attitude is carried on with the
            gyro (``services.dr.base``); beyond it samples are dropped.
        attitude_coast_std_rate_rad_s: growth of the attitude's std while
            carried on so (the gyro bias's residual, rad/s).
        max_obs_lag_s: a speed observation older than this (behind the
            integration time) is stale and dropped.
        start_max_tilt_std_rad: integration starts once the attitude is
            ``aligned`` (attitude extension field; absent counts as aligned)
            and its roll and pitch std are both below this: the attitude
            service levels at its start-up rest and its q jumps then.
    Stationary detector (default mode)
        stationary_window_s: length of the test window.
        stationary_acc_std_m_s2: std of ``|f|`` over the window must be below.
        stationary_acc_change_m_s2: the gravity-free acceleration averaged over
            the newest ``stationary_acc_mean_window_s`` must differ from its
            mean over the window by less than this (a smooth start).
        stationary_acc_mean_m_s2: the window's mean gravity-free acceleration
            (bias estimate removed) must be below this plus 3 sigma of the
            bias uncertainty (loose: a tilt error of the attitude adds g
            times its angle here).
        stationary_gyr_rad_s: rms of the bias-corrected ``|omega|`` must be below.
    Filter noise (default mode)
        acc_noise_std_m_s2: white accelerometer noise, 1 sigma per sample.
        tilt_corr_time_s: correlation time of the incoming attitude's
            roll/pitch error, modelled as two Gauss-Markov states of the
            filter with the attitude message's std as their sigma.  A long
            time: at rest a zero-velocity update learns tilt plus bias, which
            stays valid over the next leg; the attitude's error during
            accelerations shows as velocity error at the next stop.
        acc_bias_rw_m_s2_rt_s: accelerometer bias random walk.
        initial_vel_std_m_s, initial_acc_bias_std_m_s2: initial 1 sigma.
        use_zupt: zero-velocity updates at detected stops.
        zupt_vel_std_m_s: 1 sigma of a zero-velocity observation.
        zupt_position: what a zero-velocity update does to position.
            "hold" (default): it leaves position alone (a Schmidt "consider"
            update), so position holds still at every stop.  "onset": the
            first fused update of each rest corrects position once, through
            its correlation with the velocity, bias and tilt errors that grew
            together over the leg (the smoother-like correction of the leg,
            made at stop detection), then position is held: smaller error at
            stops, but the position jumps (metres after a long leg) when the
            stop is detected.  "always": every update corrects position (it
            keeps creeping during the stop as the estimates settle).
        zupt_reset_after_s: stationary this long with every zero-velocity
            update rejected by the gate means the velocity estimate, not the
            detector, is wrong: velocity is reset to zero (and position
            variance widened) instead of drifting on forever.
        speed_reset_after_s: GPS speed and course rejected by the gate for
            this long means the velocity estimate is wrong (say, it was
            integrated before the yaw was known): horizontal velocity is reset
            to the GPS velocity and position variance widened.
        stop_hold: with ``use_zupt`` and ``zupt_position`` "hold", hold the published position
            from the first quiet samples of a stop (``services.dr.hold``):
            the detector's window is not waited for.
        stop_hold_max_speed_m_s: a hold starts on the newest samples' quiet
            only while the filter's speed is below this (on the detector's
            whole window whatever it is), and is confirmed only below it.
        stop_hold_max_s: a hold not confirmed after this long is released
            (above ``zupt_reset_after_s`` plus the detector's window: a stop
            whose zero-velocity updates are refused is confirmed by the reset).
        stop_release_s: a released hold returns to the filter's position over
            this time (no step in the published position).
        rest: what says motion when the IMU is quiet (``shared.rest.RestSettings``,
            table ``[dr.rest]``: ``mag_turn_rad``, the field turning in the
            body over the detector's window, and ``speed_m_s``, a GPS speed
            inside it): a turn in place is no stop, whatever the gyro bias.
        zupt_rollback_s: when the vehicle starts moving, the zero-velocity
            updates of up to this long before are undone (the detector sees a
            smooth start late); 0 turns it off.
        gate_chi2_by_dof: chi-square gate on the normalised innovation for
            1, 2 and 3 degrees of freedom (default: the 99.99 % quantiles).
    Origin
        origin_lat_deg, origin_lon_deg, origin_alt_m: configured origin of
            the NED frame (all three or none); the vehicle starts there.
            Without it, the first good GPS fix sets it (the vehicle is there
            at the fix time): ``fix >= 1`` and the receiver's own horizontal
            accuracy ``h_acc_m <= origin_max_h_acc_m`` when it reports one
            (UBX, MAVLink), else ``hdop <= origin_max_hdop``; a fix with
            neither is taken.
    Speed aiding (default mode)
        use_gps_speed: fuse GPS speed and course as horizontal velocity.
        gps_speed_std_m_s, gps_course_std_rad: their 1 sigma when the fix does not
            give the receiver's own (``speed_acc_m_s``, ``course_acc_rad``).
        gps_min_course_speed_m_s: below it the course is meaningless and the
            observation is "horizontal velocity within ``speed`` of zero".
        use_odometry: fuse ``odom`` speed along body x.
        odom_speed_std_m_s: its 1 sigma.
        nhc: ground vehicle (non-holonomic constraint): while it moves, every
            ``nhc_period_s`` observe zero lateral and vertical body velocity
            (no sideslip, no leaving the ground).  Off for aircraft.
        nhc_vel_std_m_s: 1 sigma of those zero observations.
    Restart (``services/dr/base.py``, "Restart")
        state: the state file (``shared.state``, table ``[dr.state]``): the
            origin, position, velocity and their std, the accelerometer bias.
        resume_max_age_s: a state younger than this (data time at the first
            IMU sample) is resumed from; an older one is ignored (counted).
        origin_max_age_s: the origin of a state younger than this is still
            the one in force: kept even when the rest is too old.
        resume_acc_std_m_s2: 1 sigma of the acceleration in a restart's gap
            while it is bridged by the saved velocity alone: the position std
            grows by ``a gap^2 / 2`` (until the first GPS velocity bridges it:
            ``services/dr/base.py``, "Restart").
        resume_gps_std_m: position 1 sigma of a fix resumed from (per
            axis) when the fix gives no ``h_acc_m``.
        handover_vel_std_m_s: velocity 1 sigma taken over from the other
            navigator at a handover (nav carries no velocity std).
    Seed mode (thesis section 5.4)
        seed_calibration_s: the vehicle rests this long at start; the mean
            specific force minus gravity over it is the bias (thesis fig 3.2).
        seed_lowpass_hz: 2nd-order Butterworth low-pass on acceleration.
        seed_highpass_hz: 2nd-order Butterworth high-pass on velocity.
        seed_band_m_s: velocity inside +-band snaps to zero (thesis: 0.01).
        seed_release_m_s: a snapped axis is released above this (hysteresis).
        seed_sign_samples: a sign flip shorter than this many samples is a
            braking spike and is undone (thesis: 3).
    """

    mode: str = "default"
    imu_rate_hz: float = 100.0
    max_dt_s: float = 0.1
    attitude_coast_s: float = 10.0
    attitude_coast_std_rate_rad_s: float = 1.0e-3
    max_obs_lag_s: float = 1.0
    start_max_tilt_std_rad: float = 0.1
    stationary_window_s: float = 0.3
    stationary_acc_std_m_s2: float = 0.12
    stationary_acc_change_m_s2: float = 0.04
    stationary_acc_mean_m_s2: float = 0.3
    stationary_acc_mean_window_s: float = 0.1
    stationary_gyr_rad_s: float = 0.03
    acc_noise_std_m_s2: float = 0.04
    tilt_corr_time_s: float = 60.0
    acc_bias_rw_m_s2_rt_s: float = 2e-4
    initial_vel_std_m_s: float = 0.5
    initial_acc_bias_std_m_s2: float = 1.5
    use_zupt: bool = True
    zupt_vel_std_m_s: float = 0.01
    zupt_position: str = "hold"
    zupt_rollback_s: float = 1.0
    stop_hold: bool = True
    stop_hold_max_speed_m_s: float = 0.5
    stop_hold_max_s: float = 1.5
    stop_release_s: float = 0.5
    rest: RestSettings = RestSettings()
    zupt_reset_after_s: float = 1.0
    speed_reset_after_s: float = 5.0
    gate_chi2_by_dof: tuple[float, float, float] = (15.13, 18.42, 21.11)
    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    origin_alt_m: float | None = None
    origin_max_hdop: float = 3.0
    origin_max_h_acc_m: float = 5.0
    use_gps_speed: bool = True
    gps_speed_std_m_s: float = 0.1
    gps_course_std_rad: float = 0.02
    gps_min_course_speed_m_s: float = 1.0
    use_odometry: bool = True
    odom_speed_std_m_s: float = 0.05
    nhc: bool = False
    nhc_period_s: float = 0.1
    nhc_vel_std_m_s: float = 0.1
    handover_vel_std_m_s: float = 0.2
    state: StateFileSettings = StateFileSettings()
    resume_max_age_s: float = 30.0
    origin_max_age_s: float = 600.0
    resume_acc_std_m_s2: float = 1.0
    resume_gps_std_m: float = 3.0
    seed_calibration_s: float = 2.0
    seed_lowpass_hz: float = 5.0
    seed_highpass_hz: float = 0.05
    seed_band_m_s: float = 0.01
    seed_release_m_s: float = 0.02
    seed_sign_samples: int = 3

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {self.mode!r}")
        if self.zupt_position not in ZUPT_POSITION:
            raise ValueError(f"zupt_position must be one of {ZUPT_POSITION}, "
                             f"not {self.zupt_position!r}")
        origin = (self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)
        if any(v is None for v in origin) and any(v is not None for v in origin):
            raise ValueError("origin_lat_deg, origin_lon_deg, origin_alt_m: give all or none")
        positive = ("max_dt_s", "attitude_coast_s", "max_obs_lag_s", "stationary_window_s",
                    "stationary_acc_std_m_s2", "stationary_acc_change_m_s2",
                    "stationary_acc_mean_m_s2", "stationary_acc_mean_window_s",
                    "stationary_gyr_rad_s", "acc_noise_std_m_s2",
                    "tilt_corr_time_s", "initial_vel_std_m_s", "initial_acc_bias_std_m_s2",
                    "zupt_vel_std_m_s", "zupt_reset_after_s", "stop_hold_max_speed_m_s",
                    "origin_max_h_acc_m",
                    "stop_hold_max_s", "stop_release_s", "speed_reset_after_s",
                    "gps_speed_std_m_s",
                    "gps_course_std_rad", "odom_speed_std_m_s", "nhc_period_s", "nhc_vel_std_m_s",
                    "handover_vel_std_m_s", "resume_acc_std_m_s2", "resume_max_age_s",
                    "origin_max_age_s",
                    "resume_gps_std_m", "imu_rate_hz", "seed_lowpass_hz",
                    "seed_highpass_hz", "seed_band_m_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if min(self.gate_chi2_by_dof) <= 0:
            raise ValueError("gate_chi2_by_dof must be > 0")
        if self.zupt_rollback_s < 0:
            raise ValueError("zupt_rollback_s must be >= 0")
        if self.seed_sign_samples < 1:
            raise ValueError("seed_sign_samples must be >= 1")
        if self.seed_release_m_s < self.seed_band_m_s:
            raise ValueError("seed_release_m_s must be >= seed_band_m_s")
        if max(self.seed_highpass_hz, self.seed_lowpass_hz) >= 0.5 * self.imu_rate_hz:
            raise ValueError("seed filter cut-offs must be below half of imu_rate_hz")

    @property
    def configured_origin(self) -> tuple[float, float, float] | None:
        if self.origin_lat_deg is None:
            return None
        return (self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)
