"""GPS-aided fixed-lag smoother: IMU preintegration and GPS in a GTSAM factor graph.

Pure core: validated messages in (``imu``, ``gps``, ``attitude``,
``heading``), messages out (``nav`` at IMU rate, ``diag`` per GPS epoch);
time is the messages' ``t``.  GTSAM types stay inside this module.

The graph (Forster et al. 2017, "On-manifold preintegration"; GTSAM's
``IMUKittiExampleGPS``):

* keyframes ``X(k)`` (Pose3: ``C_nb``, body position in NED), ``V(k)``
  (NED velocity), ``B(k)`` (accelerometer and gyro biases) at
  ``keyframe_rate_hz``, joined by ``CombinedImuFactor`` (preintegrated IMU
  plus the bias random walk), NED variant (``MakeSharedD``: gravity down);
* a GPS factor on the antenna position (lever arm in body) of the
  keyframe nearest each fix, the fix moved to the keyframe's time with the
  keyframe's velocity; Huber-robust, sigma from HDOP and fix quality.  The
  receiver's error is a slowly wandering part plus white noise: the slow
  part is a state ``G(k)`` (NED m) at every keyframe, chained by
  first-order Gauss-Markov factors (Groves 3.4.3; Brown and Hwang 8.x)
  as the bias is by its random walk, so that fixes are not averaged as if
  their errors were independent (which would make the estimate and its
  sigma over-confident); with ``gps_bias_std_m`` 0 it is ``GPSFactorArm``
  with white noise;
* a velocity prior on ``V(k)`` from the GPS speed and course (north, east;
  loose in down): it is what holds the solution through an outage;
* a yaw factor on ``X(k)`` from a calibrated compass heading (the heading
  service's ``heading_true``), one a second once the yaw is aligned;
* priors on the first keyframe from a static alignment.

Every fix is first gated: the innovation (predicted antenna position minus
measured, NED m) is tested against its variance (marginal covariance of the
keyframe, propagated through the lever arm, plus R) with a chi-square test;
so is every heading, against the keyframe's yaw.
A fixed-lag smoother on iSAM2 (QR factorisation; ``fixed_lag``, which keeps
the elimination in time order) keeps ``lag_s`` of keyframes, so every update
costs the same however long the run.
"""

from __future__ import annotations

import bisect
import math
import operator
from collections import deque

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, G, V, X

from services.smoother.factors import (
    gauss_markov_factor,
    gps_bias_factor,
    heading_factor,
    yaw_jacobian,
    yaw_of,
)
from services.smoother.fixed_lag import TimeOrderedFixedLag
from services.smoother.gnss import Fix, to_fix, unusable, with_track_velocity
from services.smoother.settings import SmootherSettings
from shared.aiding import diag_record
from shared.core import Result
from shared.earth import LocalFrame
from shared.frames import level_from_specific_force, skew, wrap_pi
from shared.navigator import NavigatorCore, nav_message
from shared.schedule import Inputs
from shared.state import age_reason, state_record

SOURCE = "smoother"
COUNTERS = (
    "imu_used", "imu_dropped", "resets", "keyframes", "gps_received", "gps_used",
    "gps_down_weighted", "gps_rejected_gate", "gps_gate_timeouts", "gps_ungated_after_gap",
    "gps_no_fix", "gps_dropped_bad",
    "gps_dropped_stale", "gps_waiting", "vel_used", "vel_rejected_gate", "vel_gate_timeouts",
    "yaw_alignments", "heading_used", "heading_rejected_gate", "heading_dropped_stale",
)
"""``SmootherCore.counters``: every GPS epoch ends used, down-weighted, rejected by
the gate, without fix, dropped bad or dropped stale (older than the lag);
``gps_waiting`` counts epochs that waited (for an origin or the alignment), some
of which then initialise (and count as used)."""


class SmootherCore(NavigatorCore):
    """The smoother (module docstring).

    Inputs: ``imu`` drives; ``gps`` fixes, the latest ``attitude`` (roll,
    pitch, gyro bias for the alignment) and ``heading`` (yaw for the
    alignment, then heading factors) aid.  Outputs: ``nav`` at the IMU rate
    once initialised, ``nav_origin`` on initialisation, a ``diag`` per GPS
    epoch and heading attempt.  Its origin is the configured one, the one
    the handover adopts, or (once permitted: it is the only navigator) its
    first good fix.

    Parameters
    ----------
    settings : SmootherSettings
    """

    inputs = Inputs(drive="imu", aiding=("gps", "attitude", "heading"))
    outputs = ("nav", "nav_origin", "diag")
    source = SOURCE

    def __init__(self, settings: SmootherSettings):
        self.settings = settings
        self._may_pick_origin = False
        self.counters_ = dict.fromkeys(COUNTERS, 0)
        self.frame: LocalFrame | None = None
        self.origin: tuple[float, float, float] | None = None
        if settings.configured_origin is not None:
            self.set_origin(*settings.configured_origin)
        self._lever_b_m = np.asarray(settings.lever_arm_b_m, float)
        self._imu_params = self._make_imu_params(settings)
        # sigma (3,) NED m of the receiver's slow error, None: white errors only
        self._gps_bias_std_n_m = (
            settings.gps_bias_std_m * np.array([1.0, 1.0, settings.gps_vertical_factor])
            if settings.gps_bias_std_m > 0 else None)
        # the slow GPS error the white model leaves out of the graph (pos_std only)
        unmodelled_m = 0.0 if self._gps_bias_std_n_m is not None else settings.gps_unmodelled_std_m
        self._unmodelled_cov_n_m2 = np.diag(
            (unmodelled_m * np.array([1.0, 1.0, settings.gps_vertical_factor])) ** 2)
        self._imu_t: float | None = None
        self._restored: dict | None = None  # a state file's state, checked at the first sample
        self._attitude: dict | None = None
        self._heading: dict | None = None
        self._reset_graph()

    # ---- public -------------------------------------------------------
    @property
    def initialised(self) -> bool:
        return self._smoother is not None

    def counters(self) -> dict:
        return dict(self.counters_)

    def snapshot(self) -> dict | None:
        """The origin (``shared.state``): a restart keeps the one in force."""
        if self.origin is None or self._imu_t is None:
            return None
        return state_record(SOURCE, self._imu_t, origin=list(self.origin))

    def restore(self, state: dict):
        self._restored = state

    def _check_restored(self, t_s: float):
        state, self._restored = self._restored, None
        reason = age_reason(state, SOURCE, t_s, self.settings.origin_max_age_s)
        try:
            origin = tuple(float(v) for v in state["origin"])
            if len(origin) != 3 or not all(np.isfinite(origin)):
                raise ValueError
        except (KeyError, TypeError, ValueError):
            reason = reason or "malformed"
        if reason is not None:
            key = f"state_ignored_{reason}"
            self.counters_[key] = self.counters_.get(key, 0) + 1
            return
        if self.frame is None:
            self.set_origin(*origin)
            self.counters_["state_origin_kept"] = 1

    def set_origin(self, lat0_deg: float, lon0_deg: float, alt0_m: float):
        """Fix the NED origin (WGS-84 deg, m MSL); only before initialisation."""
        if self.initialised:
            raise RuntimeError("the origin cannot move once the smoother runs")
        self.origin = (float(lat0_deg), float(lon0_deg), float(alt0_m))
        self.frame = LocalFrame(*self.origin)

    def permit_own_origin(self, res: Result):
        self._may_pick_origin = True

    def adopt(self, origin: tuple[float, float, float], nav: dict, res: Result):
        """The active navigator's origin (the smoother initialises on its next good fix)."""
        self._restored = None  # the active navigator's origin is the one in force
        if tuple(origin) == self.origin:
            return
        if self.initialised:
            self.counters_["resets"] += 1
            self._reset_graph()
        self.set_origin(*origin)

    def on_attitude(self, msg: dict, res: Result):
        """Latest ``attitude`` message: roll, pitch (and gyro bias) for the alignment."""
        self._attitude = msg

    def on_heading(self, msg: dict, res: Result):
        """Latest ``heading`` message: yaw for the alignment; once the yaw is
        aligned, a calibrated true heading every ``heading_factor_period_s``
        is a factor on the keyframe of its time (see ``_heading_factors``)."""
        self._heading = msg
        period = self.settings.heading_factor_period_s
        last = self._heading_queued_t
        due = last is None or msg["t"] - last >= period
        if (period > 0.0 and due and self.initialised and self._yaw_aligned
                and msg["calibrated"] and msg["heading_true"] is not None):
            self._heading_pending.append(msg)
            self._heading_queued_t = msg["t"]

    def on_time_reset(self, msg: dict, res: Result):
        """The IMU clock jumped: the graph starts again from the next fix."""
        self._imu_t = None
        if self.initialised:
            self.counters_["resets"] += 1
            res.drop("imu clock jumped: smoother reset")
        self._reset_graph()

    def on_imu(self, msg: dict, res: Result):
        t = msg["t"]
        if self._restored is not None:
            self._check_restored(t)
        acc_b = np.asarray(msg["acc"], float)
        gyr_b = np.asarray(msg["gyr"], float)
        dt = None if self._imu_t is None else t - self._imu_t
        self._imu_t = t
        self.counters_["imu_used"] += 1
        if dt is not None and dt > self.settings.imu_max_dt_s and self.initialised:
            # A hole in the IMU stream: preintegrating across it would be a
            # guess; start again from the next fix instead.
            self.counters_["resets"] += 1
            res.drop(f"imu gap {dt:.3f} s: smoother reset")
            self._reset_graph()
        if not self.initialised:
            self._align.append((t, acc_b, gyr_b))
            while self._align and self._align[0][0] < t - self.settings.align_window_s:
                self._align.popleft()
            if self._init_fix is not None:
                self._initialise(res)
            return
        # The sample is the mean specific force over (t - dt, t]: the body turned
        # through gyr dt meanwhile, so on average it was measured half a step
        # after the start attitude that preintegration applies it with;
        # rotate it back that half step (sculling, Groves eq. 5.84 to first order).
        acc_b = acc_b + np.cross(gyr_b, acc_b) * (0.5 * dt)
        self._pim.integrateMeasurement(acc_b, gyr_b, dt)
        if t - self._kf_t[-1] >= 1.0 / self.settings.keyframe_rate_hz - 1e-9:
            self._add_keyframe(t, res)
        for _, _, pim in self._yaw_refs:
            pim.integrateMeasurement(acc_b, gyr_b, dt)
        res.emit("nav", self._nav_message(t, msg["src_ns"]))

    def on_gps(self, msg: dict, res: Result):
        out = res
        self.counters_["gps_received"] += 1
        bad = unusable(msg)
        if bad is not None:
            self.counters_["gps_dropped_bad"] += 1
            res.drop(bad)
            return
        t = msg["t"]
        if msg["fix"] == 0 or msg["lat"] is None:
            self.counters_["gps_no_fix"] += 1
            out.emit("diag", diag_record(t, msg["src_ns"], "gps", reason="no fix", attempt=False))
            return
        if self.frame is None:
            if not self._may_pick_origin or self._restored is not None:
                self.counters_["gps_waiting"] += 1
                out.emit("diag", diag_record(t, msg["src_ns"], "gps", reason="waiting for the "
                                             "active navigator's origin", attempt=False))
                return
            self.set_origin(msg["lat"], msg["lon"], msg["alt"])
        fix = to_fix(msg, self.frame, self.settings)
        if not self.initialised:
            self._init_fix = with_track_velocity(fix, self._prev_fix,
                                                 self.settings.track_velocity_max_gap_s)
            self._prev_fix = fix
            self._initialise(out)
            if not self.initialised:
                self.counters_["gps_waiting"] += 1
                out.emit("diag", diag_record(t, fix.src_ns, "gps", reason="waiting for IMU "
                                             "samples to align", attempt=False))
            return
        oldest_t = self._kf_t[self._oldest_usable()]
        if t < oldest_t - 0.5 / self.settings.keyframe_rate_hz:
            self.counters_["gps_dropped_stale"] += 1
            out.emit("diag", diag_record(t, fix.src_ns, "gps", reason="older than the "
                                         "smoother lag", attempt=False))
            out.drop("gps fix older than the smoother lag")
            return
        if not self._yaw_aligned and fix.vel_ne_m_s is not None:
            self._align_yaw_in_motion(fix, out)
        self._pending.append(fix)

    def keyframe_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Smoothed body positions of the keyframes in the lag window.

        Returns t_s (K,) and pos_n_m (K, 3) NED; empty before initialisation.
        """
        if not self.initialised:
            return np.zeros(0), np.zeros((0, 3))
        oldest = self._oldest_usable()
        pos = [self._smoother.calculateEstimatePose3(X(self._k0 + i)).translation()
               for i in range(oldest, len(self._kf_t))]
        return np.array(self._kf_t[oldest:]), np.array(pos).reshape(-1, 3)

    @property
    def bias(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Latest estimate (acc_bias_b_m_s2 (3,), gyr_bias_b_rad_s (3,)), or None."""
        if not self.initialised:
            return None
        return self._bias.accelerometer(), self._bias.gyroscope()

    # ---- GTSAM set-up --------------------------------------------------
    @staticmethod
    def _make_imu_params(s: SmootherSettings):
        p = gtsam.PreintegrationCombinedParams.MakeSharedD(s.gravity_m_s2)
        eye = np.eye(3)
        p.setAccelerometerCovariance(eye * s.acc_vrw_m_s_rt_s ** 2)
        p.setGyroscopeCovariance(eye * s.gyr_arw_rad_rt_s ** 2)
        p.setIntegrationCovariance(eye * s.integration_rw_m_rt_s ** 2)
        p.setBiasAccCovariance(eye * s.acc_bias_rw_m_s2_rt_s ** 2)
        p.setBiasOmegaCovariance(eye * s.gyr_bias_rw_rad_s_rt_s ** 2)
        return p

    def _reset_graph(self):
        self._smoother = None
        self._align: deque = deque()
        self._init_fix: Fix | None = None
        self._prev_fix: Fix | None = None
        self._pending: list[Fix] = []
        self._heading_pending: list[dict] = []  # heading messages waiting for their keyframe
        self._heading_queued_t: float | None = None
        self._yaw_refs: deque = deque()
        self._gps_rejected_since: float | None = None  # t of the first of the rejected fixes
        self._gps_fused_t: float | None = None  # t of the latest fused fix
        self._vel_rejected_since: float | None = None  # same for the GPS velocity
        self._kf_t: list[float] = []   # keyframe times; index = keyframe number - self._k0
        self._k0 = 0

    def _new_smoother(self, lag_s: float):
        params = gtsam.ISAM2Params()
        # Measured while sizing: Cholesky failed on the second update of this
        # graph (indeterminant system); QR is robust to it.
        params.setFactorization("QR")
        # Per kind of variable.  Every factor here is linear in the receiver's
        # slow error, nearly so in position and velocity (the IMU factor's
        # Jacobians depend on them only through differences) and in the
        # accelerometer bias (preintegration applies it to first order): a fix
        # that shifts the whole window by decimetres, or its accelerometer bias
        # by centimetres per second squared (both common while the horizontal
        # bias is still being found), would otherwise relinearise, and
        # re-eliminate, the whole window.
        tr = self.settings.relinearize_threshold
        tr_pv = self.settings.relinearize_pos_vel_threshold
        thresholds = {"x": np.array([tr] * 3 + [tr_pv] * 3), "v": np.full(3, tr_pv),
                      "b": np.array([tr_pv] * 3 + [tr] * 3), "g": np.full(3, np.inf)}
        return TimeOrderedFixedLag(lag_s, params, thresholds)

    # ---- initialisation (static alignment) ------------------------------
    def _initialise(self, out: Result):
        s = self.settings
        t0, _, _ = self._align[-1]
        if t0 - self._align[0][0] < s.align_min_s:
            return
        fix = self._init_fix
        if abs(t0 - fix.t) > s.init_fix_max_age_s:
            return  # the fix is not of this moment: wait for a fresher one
        acc = np.array([a for _, a, _ in self._align])
        gyr = np.array([g for _, _, g in self._align])
        acc_mean = acc.mean(axis=0)
        if fix.vel_ne_m_s is None:
            return  # an unknown velocity: wait for a fix that tells it
        speed = float(np.hypot(*fix.vel_ne_m_s))
        # At rest, not just quiet: a steady cruise looks the same to the IMU.
        at_rest = (gyr.std(axis=0).max() < s.stationary_gyr_std_rad_s
                   and np.linalg.norm(acc, axis=1).std() < s.stationary_acc_std_m_s2
                   and speed < s.min_course_speed_m_s)
        if self._attitude is not None:
            roll, pitch = self._attitude["roll"], self._attitude["pitch"]
        else:
            roll, pitch = level_from_specific_force(acc_mean)
        if at_rest:
            gyr_bias, gyr_bias_std = gyr.mean(axis=0), s.gyr_bias_rest_std_rad_s
        elif self._attitude is not None:
            gyr_bias, gyr_bias_std = np.asarray(self._attitude["gyro_bias"]), s.gyr_bias_std_rad_s
        else:
            gyr_bias, gyr_bias_std = np.zeros(3), s.gyr_bias_std_rad_s
        yaw, yaw_std = self._initial_yaw(fix, speed)
        R_nb = gtsam.Rot3.Ypr(yaw, pitch, roll)
        C_nb = R_nb.matrix()
        vel_n = np.array([*fix.vel_ne_m_s, 0.0])
        # GPS says nothing about the vertical velocity, except that it is zero at rest
        vel_std = np.array([fix.vel_std_m_s] * 2 + [fix.vel_std_m_s if at_rest else s.vel_std_m_s])
        pos_n = fix.pos_n_m + vel_n * (t0 - fix.t) - C_nb @ self._lever_b_m
        pose = gtsam.Pose3(R_nb, pos_n)
        # Pose3 noise lives in the body tangent space [rotation, translation]:
        # rotate the NED-frame covariances into it (Sigma_b = C_bn Sigma_n C_nb).
        rot_cov_n = np.diag([s.attitude_std_rad ** 2] * 2 + [yaw_std ** 2])
        # the fix is position + slow error + white: the position's prior has both
        # (the slow error starts as its own prior, uncorrelated: a little lost)
        g_var_n = np.zeros(3) if self._gps_bias_std_n_m is None else self._gps_bias_std_n_m ** 2
        pos_cov_n = np.diag(fix.pos_var_n_m2 + g_var_n)
        pose_cov = np.zeros((6, 6))
        pose_cov[:3, :3] = C_nb.T @ rot_cov_n @ C_nb
        pose_cov[3:, 3:] = C_nb.T @ pos_cov_n @ C_nb
        # At rest |f| is g: the accelerometer bias along the measured vertical
        # is |f_mean| - g (the components across it are tilt, not observable yet).
        acc_bias = np.zeros(3)
        acc_bias_cov = np.eye(3) * s.acc_bias_std_m_s2 ** 2
        if at_rest:
            u_b = acc_mean / np.linalg.norm(acc_mean)
            acc_bias = (np.linalg.norm(acc_mean) - s.gravity_m_s2) * u_b
            acc_bias_cov += (s.acc_bias_rest_std_m_s2 ** 2 - s.acc_bias_std_m_s2 ** 2) \
                * np.outer(u_b, u_b)
        bias = gtsam.imuBias.ConstantBias(acc_bias, gyr_bias)
        bias_cov = np.zeros((6, 6))
        bias_cov[:3, :3] = acc_bias_cov
        bias_cov[3:, 3:] = np.eye(3) * gyr_bias_std ** 2

        self._pim = gtsam.PreintegratedCombinedMeasurements(self._imu_params, bias)
        self._yaw_aligned = yaw_std < s.loose_yaw_std_rad
        # A yaw not found yet (the loose prior, at rest) swings by up to a radian
        # from one update to the next, and every update relinearises the whole
        # window for it: keep that window short until the in-motion alignment
        # (which needs the receiver's velocity; without it the graph alone finds
        # the yaw, in turns, and needs the whole lag for that).
        short = not self._yaw_aligned and self._prev_fix.vel_ne_m_s is not None
        self._start_smoother(0, t0, pose, pose_cov, vel_n, np.diag(vel_std ** 2), bias, bias_cov,
                             np.zeros(3), np.diag(g_var_n),
                             s.loose_yaw_lag_s if short else s.lag_s)
        self._yaw_refs = deque()  # (t, vel_ne_m_s, preintegration since) of recent fixes
        self._init_fix = None
        self._align.clear()
        lat0, lon0, alt0 = self.origin
        out.emit("nav_origin", {"v": 1, "t": t0, "src_ns": fix.src_ns, "lat0": lat0,
                                "lon0": lon0, "alt0": alt0})
        out.emit("diag", diag_record(fix.t, fix.src_ns, "gps", fused=True,
                                     reason="initial position prior", attempt=False))
        self.counters_["gps_used"] += 1
        self._gps_fused_t = fix.t

    def _start_smoother(self, k, t, pose, pose_cov, vel_n, vel_cov, bias, bias_cov,
                        gps_err_n_m, gps_err_cov, lag_s: float):
        """A new smoother of ``lag_s`` whose first keyframe ``k`` at ``t`` has these priors.

        pose_cov (6, 6) in the Pose3 body tangent space [rotation, translation];
        vel_cov (3, 3) NED; bias_cov (6, 6) [acc, gyro]; gps_err_n_m (3,) and
        gps_err_cov (3, 3) NED: the receiver's slow error (unused without it).
        """
        Gaussian = gtsam.noiseModel.Gaussian.Covariance
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(X(k), pose, Gaussian(pose_cov)))
        graph.add(gtsam.PriorFactorVector(V(k), vel_n, Gaussian(vel_cov)))
        graph.add(gtsam.PriorFactorConstantBias(B(k), bias, Gaussian(bias_cov)))
        values = gtsam.Values()
        values.insert(X(k), pose)
        values.insert(V(k), vel_n)
        values.insert(B(k), bias)
        stamps = {X(k): t, V(k): t, B(k): t}
        if self._gps_bias_std_n_m is not None:
            graph.add(gtsam.PriorFactorVector(G(k), gps_err_n_m, Gaussian(gps_err_cov)))
            values.insert(G(k), gps_err_n_m)
            stamps[G(k)] = t
        self._smoother = self._new_smoother(lag_s)
        self._smoother.update(graph, values, stamps)
        self._k0 = k
        self._kf_t = [t]
        self._state = gtsam.NavState(pose, vel_n)
        self._bias = bias
        self._pose_cov = self._smoother.marginalCovariance(X(k))
        self._vel_cov = self._smoother.marginalCovariance(V(k))

    def _align_yaw_in_motion(self, fix: Fix, out: Result):
        """Yaw started loose (no heading, at rest): find it from the first change
        of velocity (in-motion alignment, Groves 14.2.3).  Since a recent fix
        the IMU's velocity change, preintegrated in that fix's body frame and
        turned into NED with the current estimate of its attitude, is the GPS
        velocity change turned by the yaw error.
        """
        s = self.settings
        refs = self._yaw_refs
        oldest_t = self._kf_t[self._oldest_usable()]  # keyframes before it are marginalised
        while refs and refs[0][0] < max(fix.t - s.yaw_align_window_s, oldest_t):
            refs.popleft()
        for t_ref, vel_ref_ne, pim in refs:
            d_gps = fix.vel_ne_m_s - vel_ref_ne
            if np.hypot(*d_gps) < s.yaw_align_dv_m_s:
                continue
            C_ref = self._smoother.calculateEstimatePose3(
                X(self._k0 + self._nearest_keyframe(t_ref))).rotation().matrix()
            d_imu = (C_ref @ pim.deltaVij())[:2]
            turn = math.atan2(d_imu[0] * d_gps[1] - d_imu[1] * d_gps[0], d_imu @ d_gps)
            self._yaw_aligned = True
            self._restart_with_yaw_turned(turn, fix, out)
            self._yaw_refs = deque()
            self.counters_["yaw_alignments"] += 1
            out.emit("diag", diag_record(fix.t, fix.src_ns, "yaw_align", [-turn],
                                       [s.yaw_align_std_rad ** 2], 0.0, True,
                                       "in-motion yaw alignment from the GPS velocity change"))
            return
        refs.append((fix.t, fix.vel_ne_m_s,
                     gtsam.PreintegratedCombinedMeasurements(self._imu_params, self._bias)))

    def _restart_with_yaw_turned(self, turn_rad: float, fix: Fix, out: Result):
        """Restart the smoother at its latest keyframe with the attitude turned by
        ``turn_rad`` about down; vertical velocity, biases and the receiver's slow
        error carry over with their marginal covariances; the horizontal
        velocity is the fix's, and so is the position: the old one was carried
        with the wrong yaw since the vehicle began to move.  Roll, pitch and the
        horizontal accelerometer bias start again from the alignment's priors:
        at rest only their sum is seen, and linearised about a yaw of unknown
        sign their marginals had shrunk to centimetres per second squared when
        the bias could be half a metre per second squared off (the turns that
        tell them apart then looked like velocity glitches)."""
        s = self.settings
        k = self._k0 + len(self._kf_t) - 1
        vel_cov = self._smoother.marginalCovariance(V(k))
        bias_cov = self._smoother.marginalCovariance(B(k))
        C_old = self._state.attitude().matrix()
        C_nb = gtsam.Rot3.Yaw(turn_rad).matrix() @ C_old
        rot_cov_n = np.diag([s.attitude_std_rad ** 2] * 2 + [s.yaw_align_std_rad ** 2])
        # accelerometer bias: the vertical (NED) part keeps its marginal
        acc_cov_n = C_old @ bias_cov[:3, :3] @ C_old.T
        acc_cov_n = np.diag([s.acc_bias_std_m_s2 ** 2] * 2 + [acc_cov_n[2, 2]])
        bias_cov = bias_cov.copy()
        bias_cov[:3, :] = bias_cov[:, :3] = 0.0
        bias_cov[:3, :3] = C_old.T @ acc_cov_n @ C_old
        g_n, g_cov = np.zeros(3), np.zeros((3, 3))
        if self._gps_bias_std_n_m is not None:
            g_n = self._smoother.calculateEstimateVector(G(k))
            g_cov = self._smoother.marginalCovariance(G(k))
        vel_n = np.array([*fix.vel_ne_m_s, self._state.velocity()[2]])
        pos_n = (fix.pos_n_m - g_n - C_nb @ self._lever_b_m
                 - vel_n * (fix.t - self._kf_t[-1]))
        pos_cov_n = np.diag(fix.pos_var_n_m2) + g_cov
        new_pose_cov = np.zeros((6, 6))
        new_pose_cov[:3, :3] = C_nb.T @ rot_cov_n @ C_nb
        new_pose_cov[3:, 3:] = C_nb.T @ pos_cov_n @ C_nb
        new_vel_cov = np.diag([fix.vel_std_m_s ** 2] * 2 + [vel_cov[2, 2]])
        pose = gtsam.Pose3(gtsam.Rot3(C_nb), pos_n)
        for old in [f for f in self._pending if f.t < self._kf_t[-1]]:
            # their keyframes are gone with the old smoother
            self.counters_["gps_dropped_stale"] += 1
            out.emit("diag", diag_record(old.t, old.src_ns, "gps", reason="older than the yaw "
                                         "alignment restart", attempt=False))
        self._pending = [f for f in self._pending if f.t >= self._kf_t[-1]]
        self._start_smoother(k, self._kf_t[-1], pose, new_pose_cov, vel_n, new_vel_cov,
                             self._bias, bias_cov, g_n, g_cov, s.lag_s)

    def _initial_yaw(self, fix: Fix, speed: float) -> tuple[float, float]:
        s = self.settings
        if self._heading is not None:
            if self._heading["heading_true"] is not None:
                return self._heading["heading_true"], (
                    s.heading_std_rad if self._heading["calibrated"]
                    else s.uncalibrated_heading_std_rad)
            return self._heading["heading"], s.magnetic_heading_std_rad
        if speed >= s.min_course_speed_m_s:
            return math.atan2(fix.vel_ne_m_s[1], fix.vel_ne_m_s[0]), s.course_heading_std_rad
        return 0.0, s.loose_yaw_std_rad

    # ---- GPS -------------------------------------------------------------
    def _oldest_usable(self) -> int:
        """Index in ``_kf_t`` of the oldest keyframe safely inside the lag."""
        horizon = self._kf_t[-1] - self._smoother.lag_s + 1.0 / self.settings.keyframe_rate_hz
        return min(bisect.bisect_left(self._kf_t, horizon), len(self._kf_t) - 1)

    def _nearest_keyframe(self, t: float) -> int:
        i = bisect.bisect_left(self._kf_t, t)
        if i == len(self._kf_t) or (i > 0 and t - self._kf_t[i - 1] < self._kf_t[i] - t):
            i -= 1
        return i

    def _gps_factors(self, graph, out: Result):
        """Gate the fixes whose keyframe has been optimised; add those that pass."""
        s = self.settings
        waiting = []
        oldest = self._oldest_usable()
        for fix in self._pending:
            if fix.t > self._kf_t[-1]:
                waiting.append(fix)
                continue
            i = self._nearest_keyframe(fix.t)
            if i < oldest:
                # a late sentence whose keyframe is about to be marginalised
                self.counters_["gps_dropped_stale"] += 1
                out.emit("diag", diag_record(fix.t, fix.src_ns, "gps", reason="older than the "
                                             "smoother lag", attempt=False))
                out.drop("gps fix older than the smoother lag")
                continue
            k = self._k0 + i
            t_kf = self._kf_t[i]
            dt = fix.t - t_kf
            pose = self._smoother.calculateEstimatePose3(X(k))
            vel_n = self._smoother.calculateEstimateVector(V(k))
            vel_cov = self._smoother.marginalCovariance(V(k))
            C_nb = pose.rotation().matrix()
            # antenna position at the fix time: p + C_nb l + v dt; its Jacobian
            # wrt the Pose3 tangent [dtheta, dp] (body) is [-C_nb [l]x, C_nb].
            pred_n = pose.translation() + C_nb @ self._lever_b_m + vel_n * dt
            J = np.hstack([-C_nb @ skew(self._lever_b_m), C_nb])
            R = np.diag(fix.pos_var_n_m2) + vel_cov * dt * dt
            if self._gps_bias_std_n_m is None:
                S = J @ self._smoother.marginalCovariance(X(k)) @ J.T + R
            else:
                # plus the receiver's slow error at the keyframe
                joint = self._smoother.getISAM2().jointMarginalCovariance([X(k), G(k)])
                JP_xg = J @ joint.at(X(k), G(k))
                pred_n = pred_n + self._smoother.calculateEstimateVector(G(k))
                S = (J @ joint.at(X(k), X(k)) @ J.T + JP_xg + JP_xg.T
                     + joint.at(G(k), G(k)) + R)
            innov = pred_n - fix.pos_n_m
            ratio = float(innov @ np.linalg.solve(S, innov)) / s.gps_gate_chi2
            # Rejected for longer than the timeout: the prediction, not GPS, is
            # what went wrong (an over-confident model); fuse again (the
            # reset-to-GPS of field filters, e.g. PX4 ekf2).
            timed_out = (self._gps_rejected_since is not None
                         and fix.t - self._gps_rejected_since > s.gps_gate_timeout_s)
            after_gap = (self._gps_fused_t is not None
                         and fix.t - self._gps_fused_t > s.gps_gate_max_gap_s)
            if ratio > 1.0 and not timed_out and not after_gap:
                if self._gps_rejected_since is None:
                    self._gps_rejected_since = fix.t
                self.counters_["gps_rejected_gate"] += 1
                out.emit("diag", diag_record(fix.t, fix.src_ns, "gps", innov, np.diag(S), ratio,
                                           False, "innovation gate"))
            else:
                # Huber knee at gps_huber_k sigmas of the innovation (S), expressed
                # on the factor's residual (whitened by R): a fix that the
                # prediction explains keeps full weight however small R is.
                dist_S = math.sqrt(ratio * s.gps_gate_chi2)
                dist_R = math.sqrt(float(innov @ np.linalg.solve(R, innov)))
                knee = s.gps_huber_k * dist_R / max(dist_S, 1e-9)
                reason = None
                if timed_out:
                    reason = "fused after the gate timeout"
                    knee = 1e9
                    self.counters_["gps_gate_timeouts"] += 1
                    self.counters_["gps_used"] += 1
                elif ratio > 1.0:  # after_gap
                    reason = (f"not gated: {fix.t - self._gps_fused_t:.1f} s since the last "
                              f"fused fix; Huber weight {s.gps_huber_k / dist_S:.2f}")
                    self.counters_["gps_ungated_after_gap"] += 1
                    self.counters_["gps_down_weighted"] += 1
                elif dist_S > s.gps_huber_k:
                    reason = f"down-weighted: Huber weight {s.gps_huber_k / dist_S:.2f}"
                    self.counters_["gps_down_weighted"] += 1
                else:
                    self.counters_["gps_used"] += 1
                noise = gtsam.noiseModel.Robust.Create(
                    gtsam.noiseModel.mEstimator.Huber.Create(max(knee, 1e-3)),
                    gtsam.noiseModel.Gaussian.Covariance(R))
                pos_kf_n = fix.pos_n_m - vel_n * dt  # the fix moved to the keyframe's time
                if self._gps_bias_std_n_m is None:
                    graph.add(gtsam.GPSFactorArm(X(k), pos_kf_n, self._lever_b_m, noise))
                else:
                    graph.add(gps_bias_factor(X(k), G(k), pos_kf_n, self._lever_b_m, noise))
                self._gps_rejected_since = None
                self._gps_fused_t = fix.t
                out.emit("diag", diag_record(fix.t, fix.src_ns, "gps", innov, np.diag(S), ratio,
                                           True, reason))
            if fix.vel_ne_m_s is not None:
                self._velocity_factor(graph, out, fix, i, dt, vel_n, vel_cov)
        self._pending = waiting

    def _keyframe_yaw(self, k: int) -> float:
        return yaw_of(self._smoother.calculateEstimatePose3(X(k)).rotation().matrix())

    def _keyframe_rate(self, i: int, value, zero, difference=operator.sub):
        """Rate of change of ``value(k)`` (keyframe number k) at keyframe index
        ``i``, by the difference of its neighbours (one-sided at the ends of
        the window); ``zero`` with a single keyframe."""
        i_a, i_b = max(i - 1, 0), min(i + 1, len(self._kf_t) - 1)
        if i_b == i_a:
            return zero
        return (difference(value(self._k0 + i_b), value(self._k0 + i_a))
                / (self._kf_t[i_b] - self._kf_t[i_a]))

    def _velocity_factor(self, graph, out, fix: Fix, i: int, dt: float, vel_n, vel_cov):
        s = self.settings
        k = self._k0 + i
        # The fix's velocity moved to the keyframe's time with the acceleration
        # of the neighbouring keyframes (in a turn the velocity turns by
        # degrees within half a keyframe interval).
        acc_n = self._keyframe_rate(i, lambda k: self._smoother.calculateEstimateVector(V(k)),
                                    np.zeros(3))
        vel_ne = fix.vel_ne_m_s - acc_n[:2] * dt
        innov = vel_n[:2] - vel_ne
        S = vel_cov[:2, :2] + np.eye(2) * fix.vel_std_m_s ** 2
        ratio = float(innov @ np.linalg.solve(S, innov)) / s.gps_vel_gate_chi2
        # as for positions: rejected for longer than the timeout, the prediction
        # is what went wrong (e.g. an accelerometer bias taken for tilt at rest,
        # found out in the first turns)
        timed_out = (self._vel_rejected_since is not None
                     and fix.t - self._vel_rejected_since > s.gps_gate_timeout_s)
        fused = ratio <= 1.0 or timed_out
        reason = None
        if fused:
            self._vel_rejected_since = None
            if ratio > 1.0:
                reason = "fused after the gate timeout"
                self.counters_["vel_gate_timeouts"] += 1
            self.counters_["vel_used"] += 1
            meas = np.array([*vel_ne, vel_n[2]])
            sigmas = np.array([fix.vel_std_m_s] * 2 + [s.gps_vel_down_std_m_s])
            graph.add(gtsam.PriorFactorVector(V(k), meas, gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
        else:
            if self._vel_rejected_since is None:
                self._vel_rejected_since = fix.t
            reason = "innovation gate"
            self.counters_["vel_rejected_gate"] += 1
        out.emit("diag", diag_record(fix.t, fix.src_ns, "gps_vel", innov, np.diag(S), ratio, fused,
                                   reason))

    def _heading_factors(self, graph, out: Result):
        """Gate the queued headings whose keyframe has been optimised; add those
        that pass.  The heading service's output is filtered, its errors
        correlated from sample to sample: one per ``heading_factor_period_s``
        with ``heading_factor_std_rad`` stands for them all."""
        s = self.settings
        waiting = []
        oldest = self._oldest_usable()
        for msg in self._heading_pending:
            t = msg["t"]
            if t > self._kf_t[-1]:
                waiting.append(msg)
                continue
            i = self._nearest_keyframe(t)
            if i < oldest:
                self.counters_["heading_dropped_stale"] += 1
                out.emit("diag", diag_record(t, msg["src_ns"], "heading", reason="older than "
                                             "the smoother lag", attempt=False))
                continue
            k = self._k0 + i
            C_nb = self._smoother.calculateEstimatePose3(X(k)).rotation().matrix()
            # the heading moved to the keyframe's time with the yaw rate of the
            # neighbouring keyframes (in a 22 deg/s turn 0.1 s is 2 deg)
            rate = self._keyframe_rate(i, self._keyframe_yaw, 0.0, lambda b, a: wrap_pi(b - a))
            yaw_kf = msg["heading_true"] - rate * (t - self._kf_t[i])
            J = yaw_jacobian(C_nb)
            S = float((J @ self._smoother.marginalCovariance(X(k)) @ J.T)[0, 0]) \
                + s.heading_factor_std_rad ** 2
            innov = wrap_pi(yaw_of(C_nb) - yaw_kf)
            ratio = innov * innov / S / s.heading_gate_chi2
            fused = ratio <= 1.0
            if fused:
                self.counters_["heading_used"] += 1
                graph.add(heading_factor(X(k), yaw_kf, gtsam.noiseModel.Isotropic.Sigma(
                    1, s.heading_factor_std_rad)))
            else:
                self.counters_["heading_rejected_gate"] += 1
            out.emit("diag", diag_record(t, msg["src_ns"], "heading", [innov], [S], ratio, fused,
                                       None if fused else "innovation gate"))
        self._heading_pending = waiting

    def _gauss_markov(self, dt_s: float) -> tuple[float, np.ndarray]:
        """The receiver's slow error over dt_s: g(t + dt) = a g(t) + w, var(w) (3,)."""
        a = math.exp(-dt_s / self.settings.gps_bias_tau_s)
        return a, self._gps_bias_std_n_m ** 2 * (1.0 - a * a)

    # ---- keyframes ---------------------------------------------------------
    def _add_keyframe(self, t: float, out: Result):
        k_prev = self._k0 + len(self._kf_t) - 1
        k = k_prev + 1
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.CombinedImuFactor(X(k_prev), V(k_prev), X(k), V(k), B(k_prev), B(k),
                                          self._pim))
        predicted = self._pim.predict(self._state, self._bias)
        values = gtsam.Values()
        values.insert(X(k), predicted.pose())
        values.insert(V(k), predicted.velocity())
        values.insert(B(k), self._bias)
        stamps = {X(k): t, V(k): t, B(k): t}
        if self._gps_bias_std_n_m is not None:
            # the receiver's slow error: one Gauss-Markov step per keyframe, like
            # the bias's random walk in the IMU factor (every factor then joins
            # neighbouring keyframes only, and the window eliminates as a chain)
            a, q_var = self._gauss_markov(t - self._kf_t[-1])
            graph.add(gauss_markov_factor(G(k_prev), G(k), a, np.sqrt(q_var)))
            values.insert(G(k), a * self._smoother.calculateEstimateVector(G(k_prev)))
            stamps[G(k)] = t
        self._gps_factors(graph, out)
        self._heading_factors(graph, out)
        self._smoother.update(graph, values, stamps)
        self._kf_t.append(t)
        self.counters_["keyframes"] += 1
        # forget keyframe times the smoother has marginalised
        drop = bisect.bisect_left(self._kf_t, t - self._smoother.lag_s - 1.0)
        if drop:
            del self._kf_t[:drop]
            self._k0 += drop
        self._state = gtsam.NavState(self._smoother.calculateEstimatePose3(X(k)),
                                     self._smoother.calculateEstimateVector(V(k)))
        self._bias = self._smoother.calculateEstimateConstantBias(B(k))
        self._pose_cov = self._smoother.marginalCovariance(X(k))
        self._vel_cov = self._smoother.marginalCovariance(V(k))
        self._pim.resetIntegrationAndSetBias(self._bias)

    def _nav_message(self, t: float, src_ns: int) -> dict:
        state = self._pim.predict(self._state, self._bias)
        C_nb = state.attitude().matrix()
        # Pose3 covariance is in the body tangent space: position block to NED.
        pos_cov_n = C_nb @ self._pose_cov[3:, 3:] @ C_nb.T + self._unmodelled_cov_n_m2
        q = state.attitude().toQuaternion()
        return nav_message(t, src_ns, SOURCE, self.frame, state.position(), state.velocity(),
                           np.sqrt(np.diag(pos_cov_n)), np.sqrt(np.diag(self._vel_cov)),
                           (q.w(), q.x(), q.y(), q.z()))
