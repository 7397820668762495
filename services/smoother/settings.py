"""Settings of the GPS-aided smoother (TOML table ``[smoother]``).

Defaults are sized for the seed's sensors (thesis annex B): ADXL345
accelerometer, ITG-3200 gyroscope, LS20031 GPS at 1-5 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from shared import G0_M_S2
from shared.rest import RestSettings
from shared.state import StateFileSettings


@dataclass(frozen=True)
class SmootherSettings:
    """Frozen settings of the smoother core.

    Graph and cost
        keyframe_rate_hz: keyframes per second (IMU preintegrated between them).
        lag_s: span of keyframes kept in the fixed-lag smoother; older ones
            are marginalised, which bounds the cost of every update.
        loose_yaw_lag_s: the span while the yaw is not found yet (loose
            prior, until the in-motion alignment restarts the smoother): the
            unknown yaw swings from update to update and every update then
            relinearises the whole window (15 s: 17-20 ms each).
        relinearize_threshold: iSAM2 relinearisation threshold of attitude
            (rad) and gyro bias (rad/s); GTSAM's default 0.1 (at 0.05 the
            yaw's convergence after the alignment, a few degrees per fix
            across the whole window, relinearised the window at every fix
            for 30 s: 10-15 ms each, for the same accuracy).
        relinearize_pos_vel_threshold: the same for position (m), velocity
            (m/s) and accelerometer bias (m/s^2), in which the factors are
            linear but for the attitude they are seen through (the threshold
            is on the change of each since it was linearised; a shift of the
            whole window, as a fix or a slow-error update makes, changes
            nothing the factors' Jacobians depend on).

    IMU (continuous-time densities; GTSAM's ``PreintegrationCombinedParams``)
        acc_vrw_m_s_rt_s: accelerometer white noise (velocity random walk),
            m/s/sqrt(s) = m/s^2/sqrt(Hz).
        gyr_arw_rad_rt_s: gyroscope angle random walk, rad/sqrt(s) = rad/s/sqrt(Hz).
        acc_bias_rw_m_s2_rt_s, gyr_bias_rw_rad_s_rt_s: bias random walks.
        integration_rw_m_rt_s: preintegration (position) error density, m/sqrt(s).
        imu_max_dt_s: a larger gap between IMU samples resets the smoother.
        gravity_m_s2: magnitude of gravity, pointing down in NED.

    Initial priors (static alignment)
        align_window_s: IMU samples averaged for levelling and gyro bias.
        align_min_s: the alignment needs at least this span of IMU samples.
        init_fix_max_age_s: the fix that initialises must be this close to
            the latest IMU sample.
        rest: the rest test (``shared.rest.RestSettings``, table
            ``[smoother.rest]``), run on every window of IMU samples (and
            their field, and the GPS speed) until the smoother starts: only
            a rest segment the field shows still (not just a quiet gyro: a
            turn in place at a steady rate is as quiet) gives the gyro
            bias, its mean over the segment, to the gyro's white noise over
            it and the slowest turn the segment could miss
            (``shared.rest.RestSegment``); it also zeroes the vertical
            velocity and gives the vertical accelerometer bias.  In motion
            or ambiguous nothing is tightened (``gyr_bias_std_rad_s``).
        attitude_std_rad: roll and pitch prior.
        heading_std_rad: yaw prior from ``ins/{vid}/heading`` (true heading,
            calibrated compass).
        uncalibrated_heading_std_rad: the same before the compass is
            calibrated (hard and soft iron turn it by 20-35 deg: bench_heading).
        magnetic_heading_std_rad: yaw prior from a magnetic-only heading
            (declination unknown here).
        course_heading_std_rad: yaw prior from the GPS course when moving and
            no heading is available.
        loose_yaw_std_rad: yaw prior with neither; the yaw is then found in
            motion, once the GPS velocity has changed by yaw_align_dv_m_s
            within yaw_align_window_s, and restarted with sigma
            yaw_align_std_rad.
        min_course_speed_m_s: below this speed the GPS course says nothing.
        acc_bias_std_m_s2, gyr_bias_std_rad_s: bias priors (gyro: when not
            measured at rest; then about the attitude service's published
            gyro bias when there is one, which says no sigma of its own).
        acc_bias_rest_std_m_s2: accelerometer bias prior along the vertical
            when at rest (from the specific force's magnitude).
        vel_std_m_s: velocity prior in down, and when at rest without GPS speed.
        track_velocity_max_gap_s: a receiver that reports no speed: two fixes
            at most this far apart give the initial velocity and course.

    GPS (error = a slowly wandering part, estimated, + a white part)
        gps_uere_m: user equivalent range error of the white (epoch to epoch)
            part; its horizontal sigma is ``hdop * uere`` (Groves eq.
            9.94-style DOP scaling).  With no slow-error state
            (gps_bias_std_m 0) it stands for the whole error (then about
            2 m for this receiver).
        gps_min_std_m: floor on that sigma.
        gps_bias_std_m: sigma of the slowly wandering part of the receiver's
            horizontal error (atmosphere, orbits, multipath: Groves 9.3), per
            axis: a first-order Gauss-Markov state of the graph, one node per
            keyframe.  1.5 m and 100 s, white part 0.4 m (floor 0.2 m): the
            LS20031-class receiver the simulator models.  0 treats the whole
            error as white (fixes are then averaged as if independent: the
            error is larger and the graph's sigma a third of it, see
            gps_unmodelled_std_m).
        gps_bias_tau_s: its correlation time.
        gps_unmodelled_std_m: with no slow-error state (gps_bias_std_m 0), the
            sigma per horizontal axis of that slow error, which the graph
            then leaves out (vertical: times gps_vertical_factor): added in
            quadrature to the published ``pos_std`` only (the graph averages
            fixes whose slow errors are one and the same, so its marginal
            alone would claim a third of the real error).  1.5 m: the
            LS20031-class receiver the simulator models; 0 for RTK fixes.
        gps_vertical_factor: vertical sigma over horizontal (both parts; VDOP
            is typically 1.5-2 x HDOP, and 2 in the simulator).
        gps_dgps_factor: sigma multiplier for fix quality 2 (DGPS) and better.
        gps_default_hdop: HDOP used when a fix reports none.
        gps_gate_chi2: chi-square gate on the position innovation (3 dof;
            16.27 is the 99.9 % point); the test ratio is NIS over it.
        gps_gate_max_gap_s: a fix more than this after the last fused one is
            not gated (Huber only): after a long stretch on the IMU alone
            (fixes held out, an outage) the linearised prediction is not
            sure enough of itself to refuse a fix, and refusing it makes the
            next one worse (KITTI, fixes 10 s apart: 44 m then 181 m).
        gps_gate_timeout_s: fixes (or GPS velocities) rejected for longer
            than this are fused again (the prediction has lost them, not the
            receiver).
        gps_huber_k: Huber knee, in sigmas of the position innovation.
        gps_vel_std_m_s: GPS horizontal velocity sigma (receivers of the LS20031
            class specify 0.1 m/s).
        gps_vel_gate_chi2: gate on the horizontal velocity innovation (2 dof).
        gps_vel_down_std_m_s: the velocity factor's sigma in down (loose: GPS
            speed and course say nothing about it).
        lever_arm_b_m: GPS antenna position in the body frame (FRD), m.
        state: the state file (``shared.state``, table ``[smoother.state]``):
            the NED origin.  A restarted smoother keeps an origin younger
            than ``origin_max_age_s`` (data time; the one subscribers use) and
            initialises from the next good fix in it, as at any start.

    The receiver's own accuracies (``gps`` fields ``h_acc_m``, ``v_acc_m``,
    ``speed_acc_m_s``, ``course_acc_rad``; u-blox, MAVLink):
    when a fix has them they are its noise instead of HDOP x UERE and
    ``gps_vel_std_m_s`` (``services.smoother.gnss``)
        gps_acc_white_var_share: the share of the variance the receiver
            reports (its whole error) that is white from epoch to epoch; the
            rest is the slow-error state's, whose sigma then follows the
            receiver's figure.  0.04: the simulator's receiver (0.3 m of
            1.53 m); with gps_bias_std_m 0 all of it is taken as white.
        gps_acc_min_std_m: floor on that white sigma (an RTK fix claims
            millimetres; at 5 mm the rtklib walk's fixes, 4-14 cm off the
            prediction, were refused by the gate and the first outage ran
            524 m off; at 5 cm 6.4 m, velocity extrapolation 19.4 m).
        gps_acc_vel_min_std_m_s: floor on the speed accuracy.

    Heading (``ins/{vid}/heading``: calibrated, true north; once the yaw is aligned)
        heading_factor_period_s: at most one heading factor per this period
            (0: none).  The heading service's output is filtered and its
            error correlated from sample to sample: at its own rate it would
            count the same error a hundred times.
        heading_factor_std_rad: sigma of one such factor (a calibrated
            tilt-compensated compass: 0.5-1.5 deg RMS measured, with slow
            errors from residual soft iron and tilt).
        heading_gate_chi2: chi-square gate on its innovation (1 dof; 10.83
            is the 99.9 % point).

    Origin
        origin_lat_deg, origin_lon_deg, origin_alt_m: configured NED origin;
            when absent the first good fix sets it (or the active navigator's
            origin is adopted in standby).
    """

    keyframe_rate_hz: float = 5.0
    lag_s: float = 15.0
    loose_yaw_lag_s: float = 5.0
    relinearize_threshold: float = 0.1
    relinearize_pos_vel_threshold: float = 5.0

    acc_vrw_m_s_rt_s: float = 0.01
    gyr_arw_rad_rt_s: float = 1.0e-3
    acc_bias_rw_m_s2_rt_s: float = 1.0e-3
    gyr_bias_rw_rad_s_rt_s: float = 1.0e-4
    integration_rw_m_rt_s: float = 1.0e-4
    imu_max_dt_s: float = 0.5
    gravity_m_s2: float = G0_M_S2

    align_window_s: float = 1.0
    align_min_s: float = 0.2
    init_fix_max_age_s: float = 0.5
    rest: RestSettings = RestSettings()
    attitude_std_rad: float = 0.1
    heading_std_rad: float = 0.1
    uncalibrated_heading_std_rad: float = 0.6
    heading_factor_period_s: float = 1.0
    heading_factor_std_rad: float = 0.05
    heading_gate_chi2: float = 10.83
    magnetic_heading_std_rad: float = 0.3
    course_heading_std_rad: float = 0.5
    loose_yaw_std_rad: float = math.pi
    yaw_align_dv_m_s: float = 1.5
    yaw_align_window_s: float = 5.0
    yaw_align_std_rad: float = 0.1
    min_course_speed_m_s: float = 2.0
    acc_bias_std_m_s2: float = 0.5
    gyr_bias_std_rad_s: float = 0.05
    acc_bias_rest_std_m_s2: float = 0.02
    vel_std_m_s: float = 5.0
    track_velocity_max_gap_s: float = 2.0

    gps_uere_m: float = 0.4
    gps_min_std_m: float = 0.2
    gps_bias_std_m: float = 1.5
    gps_bias_tau_s: float = 100.0
    gps_unmodelled_std_m: float = 1.5
    gps_vertical_factor: float = 2.0
    gps_dgps_factor: float = 0.5
    gps_default_hdop: float = 2.0
    gps_gate_chi2: float = 16.27
    gps_gate_timeout_s: float = 5.0
    gps_gate_max_gap_s: float = 5.0
    gps_huber_k: float = 2.0
    gps_vel_std_m_s: float = 0.15
    gps_vel_gate_chi2: float = 13.82
    gps_vel_down_std_m_s: float = 100.0
    lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gps_acc_white_var_share: float = 0.04
    gps_acc_min_std_m: float = 0.05
    gps_acc_vel_min_std_m_s: float = 0.02
    state: StateFileSettings = StateFileSettings()
    origin_max_age_s: float = 600.0

    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    origin_alt_m: float | None = None

    def __post_init__(self):
        positive = ("keyframe_rate_hz", "lag_s", "loose_yaw_lag_s", "relinearize_threshold",
                    "relinearize_pos_vel_threshold", "acc_vrw_m_s_rt_s", "gyr_arw_rad_rt_s",
                    "acc_bias_rw_m_s2_rt_s", "gyr_bias_rw_rad_s_rt_s", "imu_max_dt_s",
                    "gravity_m_s2", "align_window_s", "align_min_s", "init_fix_max_age_s",
                    "attitude_std_rad", "heading_std_rad", "uncalibrated_heading_std_rad",
                    "magnetic_heading_std_rad", "course_heading_std_rad", "loose_yaw_std_rad",
                    "yaw_align_dv_m_s", "yaw_align_window_s", "yaw_align_std_rad",
                    "acc_bias_std_m_s2", "gyr_bias_std_rad_s",
                    "acc_bias_rest_std_m_s2", "heading_factor_std_rad", "heading_gate_chi2",
                    "vel_std_m_s", "gps_uere_m", "gps_min_std_m", "gps_vertical_factor",
                    "gps_dgps_factor", "gps_default_hdop", "gps_gate_chi2", "gps_gate_timeout_s",
                    "gps_gate_max_gap_s",
                    "gps_huber_k", "gps_bias_tau_s",
                    "gps_vel_std_m_s", "gps_vel_gate_chi2",
                    "gps_vel_down_std_m_s", "gps_acc_min_std_m", "gps_acc_vel_min_std_m_s",
                    "origin_max_age_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        for name in ("gps_bias_std_m", "gps_unmodelled_std_m", "heading_factor_period_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        if not 0.0 < self.gps_acc_white_var_share < 1.0:
            raise ValueError("gps_acc_white_var_share must be within (0, 1)")
        for name in ("lag_s", "loose_yaw_lag_s"):
            if getattr(self, name) * self.keyframe_rate_hz < 3:
                raise ValueError(f"{name} must span at least 3 keyframes")
        origin = (self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)
        if any(v is None for v in origin) and any(v is not None for v in origin):
            raise ValueError("origin_lat_deg, origin_lon_deg, origin_alt_m: give all or none")
        if self.origin_lat_deg is not None and not -90.0 <= self.origin_lat_deg <= 90.0:
            raise ValueError("origin_lat_deg must be within [-90, 90]")

    @property
    def configured_origin(self) -> tuple[float, float, float] | None:
        if self.origin_lat_deg is None:
            return None
        return (self.origin_lat_deg, self.origin_lon_deg, self.origin_alt_m)
