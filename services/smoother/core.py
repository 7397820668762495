"""GPS-aided fixed-lag smoother: IMU preintegration and GPS in a GTSAM factor graph.

Pure core: validated messages in (``imu``, ``gps``, ``attitude``,
``heading``), messages out (``nav`` at IMU rate, ``diag`` per GPS epoch);
time is the messages' ``t``.  This module holds the graph and its
keyframes; its pieces are modules of their own: the factors (``factors``),
GNSS conditioning (``gnss``), the alignment (``alignment``: the first
keyframe's priors, the in-motion yaw), the gated aid sources
(``aid_sources``: GPS position, GPS velocity, compass heading) and the
fixed-lag wrapper (``fixed_lag``).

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
* priors on the first keyframe from the alignment.

Every fix is first gated (``aid_sources``): the innovation (predicted
antenna position minus measured, NED m) is tested against its variance
(marginal covariance of the keyframe, propagated through the lever arm,
plus R) with a chi-square test; so is its velocity, and every heading,
against the keyframe's yaw.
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

from services.smoother import aid_sources, alignment
from services.smoother.alignment import InMotionYaw, Priors
from services.smoother.factors import gauss_markov_factor, gps_bias_factor, heading_factor, yaw_of
from services.smoother.fixed_lag import TimeOrderedFixedLag
from services.smoother.gnss import Fix, to_fix, unusable, with_track_velocity
from services.smoother.settings import SmootherSettings
from shared.aiding import diag_record
from shared.core import Result
from shared.earth import C_ne, LocalFrame
from shared.frames import wrap_pi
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
``gps_waiting`` counts epochs that waited for the alignment, some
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
        # the frame nav is published in (the origin in force), and the one the
        # graph runs in: the origin in force when the first fix came, else that
        # fix's own (in standby, before the active navigator's origin is heard)
        self.frame: LocalFrame | None = None
        self.origin: tuple[float, float, float] | None = None
        self._graph_frame: LocalFrame | None = None
        self._to_published: tuple[np.ndarray, np.ndarray] | None = None  # (R, offset) or same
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
        """Fix the NED origin nav is published in (WGS-84 deg, m MSL); once only."""
        origin = (float(lat0_deg), float(lon0_deg), float(alt0_m))
        if self.origin is not None and origin != self.origin:
            raise RuntimeError("the origin cannot move once it is in force")
        self._publish_in(origin)

    def _publish_in(self, origin: tuple[float, float, float]):
        self.origin = tuple(float(v) for v in origin)
        self.frame = LocalFrame(*self.origin)
        self._to_published = None
        graph = self._graph_frame
        if graph is not None and (graph.lat0_deg, graph.lon0_deg, graph.alt0_m) != self.origin:
            # Two local frames about ECEF origins are one rigid motion apart:
            # p_pub = C_pub C_graph^T p_graph + C_pub (r_graph - r_pub).
            C_pub, C_graph = C_ne(*self.origin[:2]), C_ne(graph.lat0_deg, graph.lon0_deg)
            self._to_published = (C_pub @ C_graph.T, self.frame.to_ned(
                graph.lat0_deg, graph.lon0_deg, graph.alt0_m))

    def permit_own_origin(self, res: Result):
        """The smoother is the only navigator: its origin is its graph's (the first
        fix it had), or the next good fix."""
        self._may_pick_origin = True
        if self.origin is None and self._graph_frame is not None:
            g = self._graph_frame
            self._publish_in((g.lat0_deg, g.lon0_deg, g.alt0_m))
            if self.initialised:
                res.emit("nav_origin", self._origin_message(self._imu_t or 0.0, 0))

    def adopt(self, origin: tuple[float, float, float], nav: dict, res: Result):
        """The active navigator's origin: nav is published in its frame (the graph
        carries on in its own)."""
        self._restored = None  # the active navigator's origin is the one in force
        if tuple(origin) != self.origin:
            self._publish_in(origin)

    def on_attitude(self, msg: dict, res: Result):
        """Latest aligned ``attitude`` message: roll, pitch (and gyro bias) for the
        alignment (one still in its start-up says nothing yet)."""
        if msg.get("aligned", True):
            self._attitude = msg

    def on_heading(self, msg: dict, res: Result):
        """Latest compass ``heading`` message: yaw for the alignment; once the
        yaw is aligned, a calibrated true heading every
        ``heading_factor_period_s`` is a factor on the keyframe of its time
        (see ``_heading_factors``).  A heading the service took from the GPS
        course (or holds on the gyro since) is not the body's: it says where
        the vehicle moves, which GPS tells the smoother itself, and body x
        need not point there (a handheld device, a camera mount, reversing)."""
        if msg.get("heading_source", "mag") != "mag":
            return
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
        self._rest.add(t, msg["acc"], msg["gyr"], msg.get("mag"))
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
            try:
                self._add_keyframe(t, res)
            except RuntimeError as exc:
                self._solver_failed(exc, res)
                return
        self._yaw_refs.integrate(acc_b, gyr_b, dt)
        res.emit("nav", self._nav_message(t, msg["src_ns"]))

    def _solver_failed(self, exc: RuntimeError, res: Result):
        """iSAM2 could not solve the window (an indeterminate linear system:
        ill-conditioned, e.g. centimetre RTK fixes beside a yaw still loose):
        counted, and the graph starts again from the next fix.  Any other
        error is raised."""
        if "Indeterminate" not in str(exc):
            raise exc
        self.counters_["resets"] += 1
        res.drop("smoother reset: indeterminate linear system")
        self._reset_graph()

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
        if self._restored is not None:  # a state file's origin, checked at the first sample
            self.counters_["gps_waiting"] += 1
            out.emit("diag", diag_record(t, msg["src_ns"], "gps", reason="waiting for the "
                                         "state file's origin to be checked", attempt=False))
            return
        if self._graph_frame is None:
            self._graph_frame = self.frame or LocalFrame(msg["lat"], msg["lon"], msg["alt"])
            if self.origin is None and self._may_pick_origin:
                self._publish_in((msg["lat"], msg["lon"], msg["alt"]))
        fix = to_fix(msg, self._graph_frame, self.settings)
        if fix.slow_std_n_m is not None and self._gps_bias_std_n_m is not None:
            self._slow_std_n_m = fix.slow_std_n_m
        if msg["speed"] is not None:
            self._rest.add_speed(msg["speed"])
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
            try:
                self._align_yaw_in_motion(fix, out)
            except RuntimeError as exc:
                self._solver_failed(exc, out)
                return
        if fix.vel_ne_m_s is not None:
            self._last_vel_fix = fix
        self._pending.append(fix)

    def keyframe_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Smoothed body positions of the keyframes in the lag window.

        Returns t_s (K,) and pos_n_m (K, 3) NED; empty before initialisation.
        """
        if not self.initialised:
            return np.zeros(0), np.zeros((0, 3))
        oldest = self._oldest_usable()
        pos = np.array([self._smoother.calculateEstimatePose3(X(self._k0 + i)).translation()
                        for i in range(oldest, len(self._kf_t))]).reshape(-1, 3)
        if self._to_published is not None:
            R, offset = self._to_published
            pos = pos @ R.T + offset
        return np.array(self._kf_t[oldest:]), pos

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
        self._rest = alignment.RestTest(self.settings)
        self._init_fix: Fix | None = None
        self._prev_fix: Fix | None = None
        self._last_vel_fix: Fix | None = None  # the latest fix with a velocity, once running
        self._pending: list[Fix] = []
        self._heading_pending: list[dict] = []  # heading messages waiting for their keyframe
        self._heading_queued_t: float | None = None
        self._yaw_refs = InMotionYaw(self._imu_params, self.settings)
        # sigma (3,) of the receiver's slow error: for the next keyframe (the
        # latest fix's, from its accuracies, or the configured one) and at the
        # latest keyframe
        self._slow_std_n_m = self._slow_std_kf_n_m = self._gps_bias_std_n_m
        self._gps_pos = aid_sources.GpsPosition(self.settings)
        self._gps_vel = aid_sources.GpsVelocity(self.settings)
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
        if not self._align:
            return  # no IMU sample yet
        t0, _, _ = self._align[-1]
        if t0 - self._align[0][0] < s.align_min_s:
            return
        fix = self._init_fix
        if abs(t0 - fix.t) > s.init_fix_max_age_s:
            return  # the fix is not of this moment: wait for a fresher one
        if fix.vel_ne_m_s is None:
            return  # an unknown velocity: wait for a fix that tells it
        rest = self._rest
        if rest.verdict is None:
            return  # the first window is not judged yet
        acc = np.array([a for _, a, _ in self._align])
        g_var_n = np.zeros(3) if self._gps_bias_std_n_m is None else self._slow_std_n_m ** 2
        self._slow_std_kf_n_m = self._slow_std_n_m
        priors = alignment.static_priors(acc, rest, t0, fix, self._attitude, self._heading, s,
                                         self._lever_b_m, g_var_n)
        self._yaw_aligned = priors.yaw_aligned
        self._first_priors = priors
        # A yaw not found yet (the loose prior, at rest) swings by up to a radian
        # from one update to the next, and every update relinearises the whole
        # window for it: keep that window short until the in-motion alignment
        # (which needs the receiver's velocity; without it the graph alone finds
        # the yaw, in turns, and needs the whole lag for that).
        short = not self._yaw_aligned and self._prev_fix.vel_ne_m_s is not None
        self._start_smoother(0, t0, priors, s.loose_yaw_lag_s if short else s.lag_s)
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._imu_params, self._bias)
        self._yaw_refs.clear()
        self._init_fix = None
        self._align.clear()
        if self.origin is not None:
            out.emit("nav_origin", self._origin_message(t0, fix.src_ns))
        gyro = ("gyro bias from the rest before" if rest.bias is not None
                else "gyro bias loose")
        out.emit("diag", diag_record(t0, fix.src_ns, "start", fused=True,
                                     reason=f"{rest.verdict}: {rest.reason}; {gyro}",
                                     attempt=False))
        out.emit("diag", diag_record(fix.t, fix.src_ns, "gps", fused=True,
                                     reason="initial position prior", attempt=False))
        self.counters_["gps_used"] += 1
        self._gps_pos.initialised(fix.t)

    def _start_smoother(self, k: int, t: float, priors: Priors, lag_s: float):
        """A new smoother of ``lag_s`` whose first keyframe ``k`` at ``t`` has ``priors``."""
        Gaussian = gtsam.noiseModel.Gaussian.Covariance
        pose = gtsam.Pose3(gtsam.Rot3(priors.C_nb), priors.pos_n_m)
        vel_n = priors.vel_n_m_s
        bias = gtsam.imuBias.ConstantBias(priors.acc_bias_b_m_s2, priors.gyr_bias_b_rad_s)
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPose3(X(k), pose, Gaussian(priors.pose_cov)))
        graph.add(gtsam.PriorFactorVector(V(k), vel_n, Gaussian(priors.vel_cov)))
        graph.add(gtsam.PriorFactorConstantBias(B(k), bias, Gaussian(priors.bias_cov)))
        values = gtsam.Values()
        values.insert(X(k), pose)
        values.insert(V(k), vel_n)
        values.insert(B(k), bias)
        stamps = {X(k): t, V(k): t, B(k): t}
        if self._gps_bias_std_n_m is not None:
            graph.add(gtsam.PriorFactorVector(G(k), priors.gps_err_n_m,
                                              Gaussian(priors.gps_err_cov)))
            values.insert(G(k), priors.gps_err_n_m)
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
        """Yaw not aligned (no calibrated compass, no course at the start): find
        it from the first change of velocity (``alignment.InMotionYaw``) and
        restart turned by it."""
        s = self.settings
        oldest_t = self._kf_t[self._oldest_usable()]  # keyframes before it are marginalised
        turn = self._yaw_refs.offer(
            fix, oldest_t, self._bias,
            lambda t: self._smoother.calculateEstimatePose3(
                X(self._k0 + self._nearest_keyframe(t))).rotation().matrix())
        if turn is None:
            return
        self._yaw_aligned = True
        self._restart_with_yaw_turned(turn, fix, out)
        self.counters_["yaw_alignments"] += 1
        out.emit("diag", diag_record(fix.t, fix.src_ns, "yaw_align", [-turn],
                                     [s.yaw_align_std_rad ** 2], fused=True,
                                     reason="in-motion yaw alignment from the GPS velocity "
                                            "change", attempt=False))

    def _restart_with_yaw_turned(self, turn_rad: float, fix: Fix, out: Result):
        """Restart the smoother at its latest keyframe with the attitude turned by
        ``turn_rad`` about down (``alignment.turned_priors``)."""
        k = self._k0 + len(self._kf_t) - 1
        g_n, g_cov = np.zeros(3), np.zeros((3, 3))
        if self._gps_bias_std_n_m is not None:
            g_n = self._smoother.calculateEstimateVector(G(k))
            g_cov = self._smoother.marginalCovariance(G(k))
        rest = self._rest.bias
        if rest is not None:
            gyr_bias, gyr_std = rest.gyr_bias_b_rad_s, rest.std_at(self._kf_t[-1], self.settings)
        else:
            first = self._first_priors
            gyr_bias, gyr_std = first.gyr_bias_b_rad_s, math.sqrt(first.bias_cov[3, 3])
        acc_ne = np.zeros(2)
        last = self._last_vel_fix
        if last is not None and 0.0 < fix.t - last.t <= self.settings.track_velocity_max_gap_s:
            acc_ne = (fix.vel_ne_m_s - last.vel_ne_m_s) / (fix.t - last.t)
        priors = alignment.turned_priors(
            turn_rad, fix, self._kf_t[-1], self._state.attitude().matrix(),
            self._state.velocity()[2], self._smoother.marginalCovariance(V(k)),
            self._bias.accelerometer(), self._smoother.marginalCovariance(B(k)), g_n, g_cov,
            gyr_bias, gyr_std, acc_ne, self.settings, self._lever_b_m)
        for old in [f for f in self._pending if f.t < self._kf_t[-1]]:
            # their keyframes are gone with the old smoother
            self.counters_["gps_dropped_stale"] += 1
            out.emit("diag", diag_record(old.t, old.src_ns, "gps", reason="older than the yaw "
                                         "alignment restart", attempt=False))
        self._pending = [f for f in self._pending if f.t >= self._kf_t[-1]]
        # the preintegration since that keyframe carries on
        self._start_smoother(k, self._kf_t[-1], priors, self.settings.lag_s)
        self._gps_pos.restarted(fix.t)
        self._gps_vel.restarted(fix.t)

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
            dt = fix.t - self._kf_t[i]
            pose = self._smoother.calculateEstimatePose3(X(k))
            vel_n = self._smoother.calculateEstimateVector(V(k))
            vel_cov = self._smoother.marginalCovariance(V(k))
            C_nb = pose.rotation().matrix()
            if self._gps_bias_std_n_m is None:
                pred = aid_sources.predict_position(
                    fix, dt, C_nb, pose.translation(), vel_n,
                    self._smoother.marginalCovariance(X(k)), vel_cov, self._lever_b_m)
            else:
                joint = self._smoother.getISAM2().jointMarginalCovariance([X(k), G(k)])
                pred = aid_sources.predict_position(
                    fix, dt, C_nb, pose.translation(), vel_n, joint.at(X(k), X(k)), vel_cov,
                    self._lever_b_m, self._smoother.calculateEstimateVector(G(k)),
                    joint.at(X(k), G(k)), joint.at(G(k), G(k)))
            decision = self._gps_pos.decide(fix.t, pred)
            self._count(decision)
            if decision.fused:
                noise = gtsam.noiseModel.Robust.Create(
                    gtsam.noiseModel.mEstimator.Huber.Create(decision.huber_k),
                    gtsam.noiseModel.Gaussian.Covariance(pred.R))
                if self._gps_bias_std_n_m is None:
                    graph.add(gtsam.GPSFactorArm(X(k), pred.pos_kf_n_m, self._lever_b_m, noise))
                else:
                    graph.add(gps_bias_factor(X(k), G(k), pred.pos_kf_n_m, self._lever_b_m,
                                              noise))
            out.emit("diag", decision.diag(fix.t, fix.src_ns, "gps"))
            if fix.vel_ne_m_s is not None:
                self._velocity_factor(graph, out, fix, i, dt, vel_n, vel_cov)
        self._pending = waiting

    def _count(self, decision: aid_sources.Decision):
        for name in decision.counters:
            self.counters_[name] += 1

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
        acc_n = self._keyframe_rate(i, lambda k: self._smoother.calculateEstimateVector(V(k)),
                                    np.zeros(3))
        decision, meas = self._gps_vel.decide(fix.t, fix, dt, vel_n, vel_cov, acc_n)
        self._count(decision)
        if decision.fused:
            # speed and course: loose in down, about the current estimate
            cov = np.zeros((3, 3))
            cov[:2, :2] = fix.vel_cov_ne
            cov[2, 2] = s.gps_vel_down_std_m_s ** 2
            meas = np.array([*meas, vel_n[2]])
            noise = (gtsam.noiseModel.Diagonal.Sigmas(np.sqrt(np.diag(cov)))
                     if cov[0, 1] == 0.0 else gtsam.noiseModel.Gaussian.Covariance(cov))
            graph.add(gtsam.PriorFactorVector(V(k), meas, noise))
        out.emit("diag", decision.diag(fix.t, fix.src_ns, "gps_vel"))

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
            rate = self._keyframe_rate(i, self._keyframe_yaw, 0.0, lambda b, a: wrap_pi(b - a))
            decision, yaw_kf = aid_sources.compass_heading(
                msg["heading_true"], t - self._kf_t[i], rate,
                self._smoother.calculateEstimatePose3(X(k)).rotation().matrix(),
                self._smoother.marginalCovariance(X(k)), s)
            self._count(decision)
            if decision.fused:
                graph.add(heading_factor(X(k), yaw_kf, gtsam.noiseModel.Isotropic.Sigma(
                    1, s.heading_factor_std_rad)))
            out.emit("diag", decision.diag(t, msg["src_ns"], "heading"))
        self._heading_pending = waiting

    def _gauss_markov(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The receiver's slow error over dt_s: g(t + dt) = b g(t) + w; (b (3,), var(w) (3,)).

        A first-order Gauss-Markov step (b = exp(-dt / tau)) whose sigma moves
        from the latest keyframe's to the latest fix's (the receiver's
        accuracies: an RTK fix after a float one, an autonomous fix after an
        RTK one): shrinking, the error shrinks with it (b scaled by the
        ratio); growing, the step's noise makes up the difference.  Either
        way the error's variance becomes the new sigma squared.
        """
        a = math.exp(-dt_s / self.settings.gps_bias_tau_s)
        prev, new = self._slow_std_kf_n_m, self._slow_std_n_m
        b = a * np.minimum(1.0, new / prev)
        q_var = np.where(new == prev, new ** 2 * (1.0 - a * a), new ** 2 - (b * prev) ** 2)
        return b, q_var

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
            b, q_var = self._gauss_markov(t - self._kf_t[-1])
            graph.add(gauss_markov_factor(G(k_prev), G(k), b, np.sqrt(q_var)))
            values.insert(G(k), b * self._smoother.calculateEstimateVector(G(k_prev)))
            stamps[G(k)] = t
            self._slow_std_kf_n_m = self._slow_std_n_m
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

    def _origin_message(self, t: float, src_ns: int) -> dict:
        lat0, lon0, alt0 = self.origin
        return {"v": 1, "t": t, "src_ns": src_ns, "lat0": lat0, "lon0": lon0, "alt0": alt0}

    def _nav_message(self, t: float, src_ns: int) -> dict:
        """The latest keyframe's estimate propagated to ``t``, in the published frame."""
        state = self._pim.predict(self._state, self._bias)
        C_nb = state.attitude().matrix()
        # Pose3 covariance is in the body tangent space: position block to NED.
        pos_cov_n = C_nb @ self._pose_cov[3:, 3:] @ C_nb.T + self._unmodelled_cov_n_m2
        vel_cov_n = self._vel_cov
        pos_n, vel_n = state.position(), state.velocity()
        if self._to_published is None:
            q = state.attitude().toQuaternion()
        else:
            R, offset = self._to_published
            pos_n, vel_n = R @ pos_n + offset, R @ vel_n
            pos_cov_n, vel_cov_n = R @ pos_cov_n @ R.T, R @ vel_cov_n @ R.T
            q = gtsam.Rot3(R @ C_nb).toQuaternion()
        return nav_message(t, src_ns, SOURCE, self.frame, pos_n, vel_n,
                           np.sqrt(np.diag(pos_cov_n)), np.sqrt(np.diag(vel_cov_n)),
                           (q.w(), q.x(), q.y(), q.z()))
