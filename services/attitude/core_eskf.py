"""Default attitude core: quaternion error-state (multiplicative) Kalman filter.

Nominal state: ``q_nb`` (body FRD to NED) and the gyro bias ``b_g`` (rad/s).
Error state (6): ``eps`` the attitude error as a small rotation in NED,
``q_true = dq(eps) * q_est`` (the global angular error of Sola,
"Quaternion kinematics for the error-state Kalman filter", 2017), and
``db`` with ``b_true = b_est + db``.  No Euler angles in
the state, so nothing is singular at pitch +-90 deg.

Propagation (rates bias-corrected, integrated with the exact quaternion
exponential per sample)::

    d(eps)/dt = -C_nb (db + n_g),   d(db)/dt = n_b
    Phi = [[I, -sum(C_nb dt)], [0, I]],
    Q = diag((arw^2 T + (scale_std * angle turned)^2) I, bias_rw^2 T I)

The covariance is propagated once per accelerometer window of length T
(``acc_update_period_s``): the transition of the window is exact because
its attitude block is the identity, so the windowed sum of ``C_nb dt`` is
all it needs.

Correction (gravity direction): the accelerometer, minus the centripetal
term ``omega x v`` (thesis eq. 2.20, velocity along body x) and optionally
the along-track acceleration, is rotated into NED and averaged over the window;
its direction ``u`` would be ``[0, 0, -1]`` with no error.  To first order
``u = [eps_y, -eps_x, -1]``, so the measurement is ``z = u[:2]``, predicted
``[0, 0]``, with the constant ``H = [[0, 1, 0, 0, 0, 0], [-1, 0, 0, 0, 0, 0]]``:
yaw error and gyro bias are reached only through their correlations.
``R`` grows smoothly with ``| |f| - g |`` (trust drops in manoeuvres and
vibration) and with the innovation power beyond its prediction (a motion
detector: along-track acceleration tilts the measured gravity but leaves
``|f|`` near g; ``acc_innov_gain``); beyond ``acc_reject_m_s2`` the step is rejected ("|f| far from
g"), and a test ratio above 1 rejects it too ("gate").  After
``gate_reset_s`` of gate failures the tilt is reset to the accelerometer's.
An optional yaw observation (``on_heading``) is a 1-D update.

The hot path is plain Python floats (the 6x6 covariance as a list of rows):
on 3x3 work that is several times faster than numpy.  The update is the
Joseph form, symmetrised; tests check it against ``shared.kalman``.
"""

from __future__ import annotations

import bisect
import math

from shared import G0_M_S2
from shared.aiding import RejectionTimer, diag_record
from shared.core import Core, Result
from shared.frames import level_from_specific_force
from shared.rest import MOTION, REST, RestSegment, RestWindow
from shared.schedule import Inputs
from shared.state import age_reason, state_record

from .common import SampleRejected, TimeGuard, attitude_message
from .heading_aid import HeadingAid, YawObservation
from .rotations import euler_quat, euler_std, quat_euler, quat_to_dcm, rotvec_quat, unit_product
from .settings import AttitudeSettings

N_STATES = 6
EPS = slice(0, 3)  # attitude error in NED, rad
BG = slice(3, 6)   # gyro bias error, rad/s
_EPS0 = EPS.start
_BG0 = BG.start
UNCOMPENSATED_TILT_STD_RAD = 0.5  # a level from specific force with no omega x v (rad)


class VelocityInput:
    """Best velocity at hand for the centripetal and along-track terms.

    The smoother's ``nav`` (source "smoother") wins while it is fresh; else
    GPS speed.  Dead reckoning's ``nav`` (source "dr") drifts too fast to help
    and is ignored.  A sample older than ``velocity_stale_s`` is not used.
    """

    __slots__ = ("stale_s", "min_speed_m_s", "source", "t_s", "speed_m_s", "rate_m_s2",
                 "_smoother_t_s")

    def __init__(self, settings: AttitudeSettings):
        self.stale_s = settings.velocity_stale_s
        self.min_speed_m_s = settings.min_speed_m_s
        self.source: str | None = None
        self.t_s = -math.inf
        self.speed_m_s = 0.0
        self.rate_m_s2 = 0.0
        self._smoother_t_s = -math.inf

    def restart(self):
        """Forget the velocity (its time is on a timeline that is gone)."""
        self.source = None
        self.t_s = self._smoother_t_s = -math.inf
        self.speed_m_s = self.rate_m_s2 = 0.0

    def on_gps(self, gps: dict):
        if gps["fix"] <= 0 or gps["speed"] is None:
            return
        if gps["t"] - self._smoother_t_s <= self.stale_s:
            return
        self._set("gps", gps["t"], gps["speed"])

    def on_nav(self, nav: dict):
        if nav["source"] != "smoother":
            return
        vn, ve, vd = nav["vel_ned"]
        self._smoother_t_s = nav["t"]
        self._set("smoother", nav["t"], math.sqrt(vn * vn + ve * ve + vd * vd))

    def _set(self, source: str, t_s: float, speed_m_s: float):
        if speed_m_s < self.min_speed_m_s:
            speed_m_s = 0.0
        if source == self.source:
            dt = t_s - self.t_s
            if dt <= 0.0:
                return
            moving = speed_m_s > 0.0 and self.speed_m_s > 0.0
            self.rate_m_s2 = ((speed_m_s - self.speed_m_s) / dt
                              if moving and dt <= self.stale_s else 0.0)
        else:
            self.rate_m_s2 = 0.0
        self.source = source
        self.t_s = t_s
        self.speed_m_s = speed_m_s


class EskfCore(Core):
    """Quaternion ESKF attitude core (see the module docstring).

    Inputs: ``imu`` drives; ``gps`` and ``nav`` feed the velocity used for
    compensation; ``heading`` (with ``heading_aiding``) the yaw observation.
    Outputs: one ``attitude`` per accepted IMU sample, a ``diag`` per
    correction attempt.
    """

    inputs = Inputs(drive="imu", aiding=("gps", "nav", "heading"))
    outputs = ("attitude", "diag")

    def __init__(self, settings: AttitudeSettings):
        self.settings = settings
        self._time = TimeGuard(settings)
        self._rest = RestWindow(settings.rest)
        self._rest_segment = RestSegment(settings.rest)
        self.start_verdict: str | None = None
        self.counters_ = {"zero_rate_updates": 0}
        self.velocity = VelocityInput(settings)
        self.heading_aid = HeadingAid(settings)
        self._heading_timer = RejectionTimer(settings.heading_reset_s)
        self.aligned = False
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.bias_b_rad_s = (0.0, 0.0, 0.0)
        self.acc_bias_b_m_s2 = (0.0, 0.0, 0.0)
        self.P = [[0.0] * N_STATES for _ in range(N_STATES)]
        self.std = (settings.tilt_init_std_rad, settings.tilt_init_std_rad, 0.0)
        self._qa = settings.gyr_arw_rad_rt_s ** 2
        self._qb = settings.gyr_bias_rw_rad_s_rt_s ** 2
        self._acc_noise2 = settings.acc_vrw_m_s_rt_s ** 2
        self._acc_dyn2 = settings.acc_dyn_std_m_s2 ** 2
        self._dev_gain2 = settings.acc_dev_gain ** 2
        self._period_s = settings.acc_update_period_s
        self._gate_failed_s = 0.0  # time since the last fused correction, all gated
        self._innov_excess_var = 0.0  # running mean of the innovation power beyond S, rad^2
        self._innov_mean = [0.0, 0.0]  # slow running mean of the innovation, rad
        self._restored: dict | None = None  # a state file's state, checked at the first sample
        self._restart: RestartLevelling | None = None
        self._reset_window()

    def counters(self) -> dict:
        return dict(self.counters_)

    # ---- state file (shared.state) ------------------------------------
    def snapshot(self) -> dict | None:
        """Gyro bias (and its covariance block) and the levelling's accelerometer bias."""
        if not self.aligned or self._time.t_s is None:
            return None
        return state_record("attitude", self._time.t_s, gyro_bias=list(self.bias_b_rad_s),
                            gyro_bias_var=[row[BG] for row in self.P[BG]],
                            acc_bias=list(self.acc_bias_b_m_s2))

    def restore(self, state: dict):
        self._restored = state

    def _check_restored(self, t_s: float):
        """At the first sample: a fresh state starts the restart levelling, else why not."""
        state, self._restored = self._restored, None
        s = self.settings
        reason = age_reason(state, "attitude", t_s, s.state_max_age_s)
        if reason is None:
            try:
                bias = tuple(float(v) for v in state["gyro_bias"])
                acc_bias = tuple(float(v) for v in state["acc_bias"])
                var = [[float(v) for v in row] for row in state["gyro_bias_var"]]
                if len(bias) != 3 or len(acc_bias) != 3 or [len(r) for r in var] != [3, 3, 3]:
                    raise ValueError
                if not all(map(math.isfinite, bias + acc_bias + tuple(sum(var, [])))):
                    raise ValueError
            except (KeyError, TypeError, ValueError):
                reason = "malformed"
        if reason is not None:
            self.counters_[f"state_ignored_{reason}"] = (
                self.counters_.get(f"state_ignored_{reason}", 0) + 1)
            return
        age_s = t_s - state["t"]
        for i in range(3):  # the bias walked on while the service was down
            var[i][i] += self._qb * age_s
        self.bias_b_rad_s = bias
        self.acc_bias_b_m_s2 = acc_bias
        self._restart = RestartLevelling(var)
        self.counters_["state_restored"] = self.counters_.get("state_restored", 0) + 1

    # ---- inputs -------------------------------------------------------
    def on_gps(self, gps: dict, res: Result):
        self.velocity.on_gps(gps)

    def on_nav(self, nav: dict, res: Result):
        self.velocity.on_nav(nav)
        if self._restart is not None:  # any navigator's speed, to level a restart with
            vn, ve, vd = nav["vel_ned"]
            self._restart.add_speed(nav["t"], math.sqrt(vn * vn + ve * ve + vd * vd))

    def on_time_reset(self, msg: dict, res: Result):
        """The IMU clock jumped: a new time base; the attitude itself carries on."""
        self._time.restart()
        self._rest.clear()
        self._rest_segment.clear()
        self.heading_aid.restart()
        self._heading_timer.clear()
        self.velocity.restart()
        self._reset_window()

    def on_heading(self, heading: dict, res: Result):
        """Yaw observation from the heading service (``services.attitude.heading_aid``).

        The covariance is that of the last accelerometer window (at most
        ``acc_update_period_s`` old).  After ``heading_reset_s`` of
        rejections the yaw is reset onto the heading.
        """
        s = self.settings
        if not (s.heading_aiding and self.aligned and self.heading_aid.due(heading)):
            return
        _, pitch, yaw = quat_euler(*self.q)
        obs = self.heading_aid.observe(heading, pitch, yaw)
        if isinstance(obs, str):
            res.emit("diag", diag_record(heading["t"], heading["src_ns"], "heading",
                                         fused=False, reason=obs, attempt=False))
            return
        res.emit("diag", self._fuse_yaw(heading, obs))

    def _fuse_yaw(self, heading: dict, obs: YawObservation) -> dict:
        s = self.settings
        t, innov, h, r = heading["t"], obs.innov, obs.h, obs.r
        P = self.P
        PH = [row[0] * h[0] + row[1] * h[1] + row[2] for row in P]
        S = PH[0] * h[0] + PH[1] * h[1] + PH[2] + r
        ratio = innov * innov / S / s.heading_gate_chi2
        if not 0.0 <= ratio <= 1.0:
            if self._heading_timer.rejected(t):
                self._reset_yaw(innov, r)
                return diag_record(t, heading["src_ns"], "heading", (innov,), (S,), ratio, True,
                                   f"reset: rejected for {s.heading_reset_s:g} s")
            return diag_record(t, heading["src_ns"], "heading", (innov,), (S,), ratio, False,
                               "gate")
        self._heading_timer.fused(t)
        K = [v / S for v in PH]
        # Joseph form with L = I - K h^T: M = P - K PH^T, N = M - (M h) K^T + r K K^T.
        M = [[p - k * ph for p, ph in zip(row, PH)] for row, k in zip(P, K)]
        Mh = [row[0] * h[0] + row[1] * h[1] + row[2] for row in M]
        N = [[m - mh * kj + r * ki * kj for m, kj in zip(row, K)]
             for row, mh, ki in zip(M, Mh, K)]
        self.P = [[0.5 * (a + b) for a, b in zip(row, col)] for row, col in zip(N, zip(*N))]
        self._inject([-k * innov for k in K])
        self._refresh_std()
        return diag_record(t, heading["src_ns"], "heading", (innov,), (S,), ratio, True, None)

    def on_imu(self, imu: dict, res: Result):
        try:
            dt = self._time.step(imu["t"])
        except SampleRejected as exc:
            res.drop(str(exc))
            return
        acc = imu["acc"]
        gyr = imu["gyr"]
        if not self.aligned:
            if self._restored is not None:
                self._check_restored(imu["t"])
            start = self._restart_levelling if self._restart is not None else self._start
            res.emit("attitude", start(imu, acc, gyr, dt, res))
            return
        self._rest_update(imu, acc, gyr, res)
        if dt is None:  # the first sample after a time reset: nothing to integrate over
            dt = 0.0
        bx, by, bz = self.bias_b_rad_s
        wx = gyr[0] - bx
        wy = gyr[1] - by
        wz = gyr[2] - bz
        # q <- q * exp(w dt): body rates, exact over the sample (rate held constant).
        self.q = qw, qx, qy, qz = unit_product(self.q, rotvec_quat(wx * dt, wy * dt, wz * dt))
        C = quat_to_dcm(qw, qx, qy, qz)
        A = self._A
        for i in range(9):
            A[i] += C[i] * dt
        self._T += dt
        self._angle_rad += math.sqrt(wx * wx + wy * wy + wz * wz) * dt
        # Specific force minus the kinematic acceleration a_b = dv/dt + omega x v
        # (thesis eq. 2.20, v_b = [V, 0, 0]): a_b = [dV/dt, wz V, -wy V].
        ab = self.acc_bias_b_m_s2
        fx, fy, fz = acc[0] - ab[0], acc[1] - ab[1], acc[2] - ab[2]
        vel = self.velocity
        if imu["t"] - vel.t_s <= vel.stale_s:
            speed = vel.speed_m_s
            if self.settings.centripetal:
                fy -= wz * speed
                fz += wy * speed
            if self.settings.along_track:
                fx -= vel.rate_m_s2
        fn = self._fn
        fn[0] += C[0] * fx + C[1] * fy + C[2] * fz
        fn[1] += C[3] * fx + C[4] * fy + C[5] * fz
        fn[2] += C[6] * fx + C[7] * fy + C[8] * fz
        self._n += 1
        diag = None
        if self._T + 0.5 * dt >= self._period_s:
            diag = self._correct(imu)
            qw, qx, qy, qz = self.q
        roll, pitch, yaw = quat_euler(qw, qx, qy, qz)
        if self.settings.heading_aiding:
            self.heading_aid.record_yaw(imu["t"], yaw)
        q_out = (qw, qx, qy, qz) if qw >= 0.0 else (-qw, -qx, -qy, -qz)
        res.emit("attitude", attitude_message(imu, roll, pitch, yaw, q_out, self.std,
                                              self.bias_b_rad_s, self._tilt_known()))
        res.emit("diag", diag)

    def _tilt_known(self) -> bool:
        """``aligned`` as published: the filter runs and roll and pitch are known."""
        return max(self.std[0], self.std[1]) <= self.settings.aligned_max_tilt_std_rad

    # ---- start-up -----------------------------------------------------
    def _restart_levelling(self, imu: dict, acc, gyr, dt, res: Result) -> dict:
        """Restart with a fresh state file: level in motion with the known gyro bias.

        From the first sample the body's turn relative to its attitude then
        is integrated with the known bias, and the specific force is summed
        in that first body frame, with the sums ``omega x e_x`` and ``e_x``
        that the kinematic acceleration ``a_b = [dV/dt, wz V, -wy V]``
        (thesis eq. 2.20) is made of (``RestartLevelling``).  A navigator's
        ``nav`` gives V and dV/dt over the interval its speeds cover (the
        specific force averaged over that same interval): the tilt is known
        to ``restart_tilt_std_rad``.  No navigator heard by ``restart_wait_s``
        (its ``nav`` comes a schedule hold and its own latency late): with GPS
        speed alone (no dV/dt) the tilt std is ``motion_tilt_std_rad``; with
        no velocity, the level of the specific force alone.  The attitude now
        is that tilt carried by the turn since; yaw unknown until the heading
        (``heading_aiding``).
        """
        s, lev, vel = self.settings, self._restart, self.velocity
        ab = self.acc_bias_b_m_s2
        lev.add(imu["t"], acc[0] - ab[0], acc[1] - ab[1], acc[2] - ab[2], gyr,
                self.bias_b_rad_s, dt)
        span_s = lev.span_s
        nav = lev.from_nav(s.restart_window_s) if s.centripetal else None
        gps = s.centripetal and not lev.speeds and imu["t"] - vel.t_s <= vel.stale_s
        if nav is not None:
            q, tilt_std, how = nav, s.restart_tilt_std_rad, "a navigator's speed and its change"
        elif gps and span_s >= s.restart_wait_s:  # a navigator's nav may still be on its way
            q, tilt_std, how = lev.attitude(lev.t_first, lev.t_last, vel.speed_m_s, 0.0), \
                s.motion_tilt_std_rad, f"GPS speed {vel.speed_m_s:.1f} m/s"
        elif span_s >= s.restart_wait_s:
            q, tilt_std, how = lev.attitude(lev.t_first, lev.t_last, 0.0, 0.0), \
                UNCOMPENSATED_TILT_STD_RAD, "no velocity at hand"
        else:
            q = lev.attitude(lev.t_first, lev.t_last, vel.speed_m_s if gps else 0.0, 0.0)
            roll, pitch, _ = quat_euler(*q)
            # Honest meanwhile: without a velocity a turn's centripetal
            # acceleration tilts the average by the bank angle.
            std = s.motion_tilt_std_rad if gps else UNCOMPENSATED_TILT_STD_RAD
            return attitude_message(imu, roll, pitch, 0.0, q, (std, std, math.pi),
                                    self.bias_b_rad_s, False)
        self._restart = None
        self.q = q
        P = [[0.0] * N_STATES for _ in range(N_STATES)]
        P[_EPS0][_EPS0] = P[_EPS0 + 1][_EPS0 + 1] = tilt_std ** 2
        if s.heading_aiding:  # yaw unknown until the heading speaks
            P[_EPS0 + 2][_EPS0 + 2] = math.pi ** 2
        for i in range(3):
            for j in range(3):
                P[_BG0 + i][_BG0 + j] = lev.bias_var[i][j]
        self.P = P
        self.aligned = True
        self.start_verdict = "restart"
        self._refresh_std()
        self._reset_window()
        roll, pitch, yaw = quat_euler(*self.q)
        res.emit("diag", diag_record(
            imu["t"], imu["src_ns"], "start", fused=True, attempt=False,
            reason=f"restart from the state file: levelled in motion over {span_s:.2f} s "
                   f"with {how}"))
        return attitude_message(imu, roll, pitch, yaw, self.q, self.std, self.bias_b_rad_s,
                                self._tilt_known())

    def _start(self, imu: dict, acc, gyr, dt, res: Result) -> dict:
        """Start-up: the first ``rest.window_s`` of samples decides how to align.

        At rest (the field fixed in the body: ``shared.rest``) the window's
        mean gyro is the bias (to the gyro's noise over the window and the
        slowest turn the window could miss: ``shared.rest``) and its mean
        specific force the level (``acc_level_at_rest``).  Ambiguous (quiet,
        but no magnetometer to tell rest from a steady turn) the mean is the
        bias's best guess but nothing is tightened
        (``gyr_bias_unknown_std_rad_s``).  In motion (a turn in place, a
        restart while driving or flying) the tilt is the window's specific
        force less the centripetal term of the velocity at hand
        (``motion_tilt_std_rad``) and the gyro bias is unknown.  Roll and
        pitch are published meanwhile, unaligned.
        """
        s, w = self.settings, self._rest
        vel = self.velocity
        if not self._window_add(imu, acc, gyr):
            roll, pitch = level_from_specific_force(w.mean_acc())
            self.q = euler_quat(roll, pitch, 0.0)
            return attitude_message(imu, roll, pitch, 0.0, self.q, self.std, self.bias_b_rad_s,
                                    False)
        verdict, why = w.verdict()
        acc_mean, gyr_mean = w.mean_acc(), w.mean_gyr()
        if verdict == REST:
            unseen_rate_std = self._rest_segment.extend(w)
            rest_bias_std = math.sqrt(s.gyr_arw_rad_rt_s ** 2 / max(imu["t"] - w.t0, 1e-3)
                                      + unseen_rate_std ** 2)
        w.clear()
        tilt_std, bias_std = s.tilt_init_std_rad, s.gyr_bias_unknown_std_rad_s
        bias = gyr_mean
        fx, fy, fz = acc_mean
        if verdict == MOTION:
            bias, tilt_std = (0.0, 0.0, 0.0), s.motion_tilt_std_rad
            if imu["t"] - vel.t_s <= vel.stale_s and s.centripetal:
                speed = vel.speed_m_s  # a_b = [dV/dt, wz V, -wy V] (thesis eq. 2.20)
                fy -= gyr_mean[2] * speed
                fz += gyr_mean[1] * speed
        elif verdict == REST:
            bias_std = rest_bias_std
        self.bias_b_rad_s = tuple(bias)
        roll, pitch = level_from_specific_force((fx, fy, fz))
        self.q = euler_quat(roll, pitch, 0.0)
        if s.acc_level_at_rest and verdict != MOTION:
            self.acc_bias_b_m_s2 = (fx, fy, fz + G0_M_S2)
            roll = pitch = 0.0
            self.q = (1.0, 0.0, 0.0, 0.0)
        P = [[0.0] * N_STATES for _ in range(N_STATES)]
        for i in range(2):
            P[_EPS0 + i][_EPS0 + i] = tilt_std ** 2
        if s.heading_aiding:  # yaw starts at 0 but is unknown until the compass speaks
            P[_EPS0 + 2][_EPS0 + 2] = math.pi ** 2
        for i in range(3):
            P[_BG0 + i][_BG0 + i] = bias_std ** 2
        self.P = P
        self.aligned = True
        self.start_verdict = verdict
        self.std = euler_std(P, pitch, 0.0)
        self._reset_window()
        res.emit("diag", diag_record(imu["t"], imu["src_ns"], "start", fused=True,
                                     reason=f"aligned {'at rest' if verdict == REST else verdict}"
                                            f": {why}", attempt=False))
        return attitude_message(imu, roll, pitch, 0.0, self.q, self.std, self.bias_b_rad_s,
                                self._tilt_known())

    def _window_add(self, imu: dict, acc, gyr) -> bool:
        """Add the sample (and the speed at hand) to the rest window: is it full?"""
        w, vel = self._rest, self.velocity
        w.add(imu["t"], acc, gyr, imu["mag"])
        if imu["t"] - vel.t_s <= vel.stale_s:
            w.add_speed(vel.speed_m_s)
        return w.full(imu["t"])

    def _rest_update(self, imu: dict, acc, gyr, res: Result):
        """Zero-rate update of the gyro bias at the end of every window judged at rest."""
        s, w = self.settings, self._rest
        if not self._window_add(imu, acc, gyr):
            return
        P = self.P
        bias_std = max(math.sqrt(max(P[_BG0 + i][_BG0 + i], 0.0)) for i in range(3))
        known = self.bias_b_rad_s if bias_std < s.rest.gyr_known_bias_rad_s else None
        verdict, why = w.verdict(known)
        mean = w.mean_gyr()
        span_s = imu["t"] - w.t0
        if verdict != REST:
            self._rest_segment.clear()
            w.clear()
            return
        unseen_rate_std = self._rest_segment.extend(w)
        w.clear()
        # z = mean rate, h(x) = b: innov = b - mean; H picks each bias axis in turn.
        # The window's noise is its own; the turn it cannot see shrinks as the rest goes on.
        r = s.gyr_arw_rad_rt_s ** 2 / max(span_s, 1e-3) + unseen_rate_std ** 2
        innov_all, var_all = [], []
        for i in range(3):
            k = _BG0 + i
            innov = self.bias_b_rad_s[i] - mean[i]
            S = P[k][k] + r
            innov_all.append(innov)
            var_all.append(S)
            K = [row[k] / S for row in P]
            Pk = list(P[k])
            P = [[p - ki * pk for p, pk in zip(row, Pk)] for row, ki in zip(P, K)]
            self.P = P = [[0.5 * (a + b) for a, b in zip(row, col)] for row, col in zip(P, zip(*P))]
            self._inject([-kk * innov for kk in K])
        self.counters_["zero_rate_updates"] += 1
        res.emit("diag", diag_record(imu["t"], imu["src_ns"], "zaru", innov_all, var_all, 0.0,
                                     True, f"zero-rate update: at rest ({why})"))
        self._refresh_std()

    # ---- correction ---------------------------------------------------
    def _reset_window(self):
        self._A = [0.0] * 9  # sum of C_nb dt over the window
        self._T = 0.0
        self._angle_rad = 0.0  # angle turned over the window
        self._fn = [0.0, 0.0, 0.0]  # sum of C_nb f_b
        self._n = 0

    def _propagate(self):
        """P <- Phi P Phi^T + Q for the window; Phi = [[I, B], [0, I]], B = -sum(C_nb dt).

        In blocks: ``Z = Ptb + B Pbb`` is the new ``Ptb``; the new ``Ptt`` is
        ``Ptt + Z B^T + (Ptb B^T)^T`` (symmetric: upper triangle mirrored).
        """
        P, T = self.P, self._T
        b00, b01, b02, b10, b11, b12, b20, b21, b22 = (-x for x in self._A)
        e = _EPS0
        t0, t1, t2 = P[e][_BG0:], P[e + 1][_BG0:], P[e + 2][_BG0:]      # Ptb rows
        p0, p1, p2 = P[_BG0][_BG0:], P[_BG0 + 1][_BG0:], P[_BG0 + 2][_BG0:]  # Pbb rows
        z = []
        for bi0, bi1, bi2, ti in ((b00, b01, b02, t0), (b10, b11, b12, t1), (b20, b21, b22, t2)):
            z.append([t + bi0 * x + bi1 * y + bi2 * w for t, x, y, w in zip(ti, p0, p1, p2)])
        # W[i][j] = Ptb_i . B_j ; V[i][j] = Z_i . B_j
        Bs = ((b00, b01, b02), (b10, b11, b12), (b20, b21, b22))
        W = [[ti[0] * c0 + ti[1] * c1 + ti[2] * c2 for c0, c1, c2 in Bs] for ti in (t0, t1, t2)]
        V = [[zi[0] * c0 + zi[1] * c1 + zi[2] * c2 for c0, c1, c2 in Bs] for zi in z]
        # Gyro scale-factor and misalignment error: attitude error in
        # proportion to the angle turned (Groves 2013 ch. 4, gyro errors).
        qa = self._qa * T + (self.settings.gyr_scale_std * self._angle_rad) ** 2
        qb = self._qb * T
        for i in range(3):
            Pi = P[e + i]
            for j in range(i, 3):
                v = Pi[e + j] + V[i][j] + W[j][i]
                if i == j:
                    v += qa
                Pi[e + j] = P[e + j][e + i] = v
            zi = z[i]
            for j in range(3):
                Pi[_BG0 + j] = P[_BG0 + j][e + i] = zi[j]
            P[_BG0 + i][_BG0 + i] += qb

    def _correct(self, imu: dict) -> dict:
        self._propagate()
        s = self.settings
        P = self.P
        nrm = 1.0 / self._n
        mx, my, mz = self._fn[0] * nrm, self._fn[1] * nrm, self._fn[2] * nrm
        T = self._T
        self._reset_window()
        f_m_s2 = math.sqrt(mx * mx + my * my + mz * mz)
        dev_m_s2 = abs(f_m_s2 - G0_M_S2)
        # Direction noise (rad^2): white noise averaged over T, unmodelled
        # acceleration, and a term growing with | |f| - g |.
        r = (self._acc_noise2 / T + self._acc_dyn2 + self._dev_gain2 * dev_m_s2 * dev_m_s2) / (
            G0_M_S2 * G0_M_S2)
        # Innovation predicted - measured: h(0) = [0, 0], z = u[:2].
        inv_f = 1.0 / f_m_s2 if f_m_s2 > 0.0 else 0.0
        v0, v1 = -mx * inv_f, -my * inv_f
        P0, P1 = P[0], P[1]
        # Motion detector on the innovation: a calibrated gyro keeps the tilt
        # within sqrt(P) over seconds, so innovation power persistently above
        # its prediction S is acceleration the accelerometer cannot tell from
        # gravity (along-track acceleration leaves | |f| - g | at a^2 / 2g).
        # Its running mean (time constant acc_innov_time_s) joins R.
        m = self._innov_mean
        b = min(T / s.acc_innov_mean_time_s, 1.0)
        m[0] += b * (v0 - m[0])
        m[1] += b * (v1 - m[1])
        d0, d1 = v0 - m[0], v1 - m[1]
        excess = max(0.5 * (d0 * d0 + d1 * d1) - 0.5 * (P0[0] + P1[1]) - r, 0.0)
        a = min(T / s.acc_innov_time_s, 1.0)
        self._innov_excess_var += a * (excess - self._innov_excess_var)
        # The gate tests the innovation against the model's S (base R); the
        # detected motion only lowers the gain of what passes it.
        s00 = P1[1] + r
        s01 = -P1[0]
        s11 = P0[0] + r
        det = s00 * s11 - s01 * s01
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        ratio = (v0 * (i00 * v0 + i01 * v1) + v1 * (i01 * v0 + i11 * v1)) / s.gate_chi2
        r_motion = s.acc_innov_gain * self._innov_excess_var
        if r_motion > 0.0:
            r += r_motion
            s00 += r_motion
            s11 += r_motion
            det = s00 * s11 - s01 * s01
            i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        if dev_m_s2 > s.acc_reject_m_s2:
            self._refresh_std()
            return diag_record(imu["t"], imu["src_ns"], "acc", (v0, v1), (s00, s11), ratio, False,
                               "|f| far from g")
        if not 0.0 <= ratio <= 1.0 or mz >= 0.0:  # mz >= 0: gravity seen upwards, a gross error
            self._gate_failed_s += T
            reason = "gate"
            if self._gate_failed_s >= s.gate_reset_s:
                self._reset_tilt(-mx * inv_f, -my * inv_f, -mz * inv_f)  # measured down
                reason = "gate: tilt reset to the accelerometer"
            self._refresh_std()
            return diag_record(imu["t"], imu["src_ns"], "acc", (v0, v1), (s00, s11), ratio, False,
                               reason)
        self._gate_failed_s = 0.0
        # K = P H^T S^-1 with P H^T = [P[:, 1], -P[:, 0]].
        K0 = [a * i00 - b * i01 for a, b in zip(P1, P0)]
        K1 = [a * i01 - b * i11 for a, b in zip(P1, P0)]
        # Joseph form: M = (I - K H) P, N = M (I - K H)^T + r K K^T, with
        # (K H)[:, 0] = -K1 and (K H)[:, 1] = K0; then symmetrised.
        N = []
        for Pi, k0i, k1i in zip(P, K0, K1):
            Mi = [p + k1i * p0 - k0i * p1 for p, p0, p1 in zip(Pi, P0, P1)]
            mi0, mi1 = Mi[0], Mi[1]
            rk0, rk1 = r * k0i, r * k1i
            N.append([m + (mi0 + rk1) * k1 + (rk0 - mi1) * k0 for m, k0, k1 in zip(Mi, K0, K1)])
        self.P = P = [[0.5 * (a + b) for a, b in zip(row, col)] for row, col in zip(N, zip(*N))]
        # Correction dx = -K innov, injected into the nominal state.
        self._inject([-(k0 * v0 + k1 * v1) for k0, k1 in zip(K0, K1)])
        self._refresh_std()
        return diag_record(imu["t"], imu["src_ns"], "acc", (v0, v1), (s00, s11), ratio, True,
                           None)

    def _inject(self, dx: list):
        """Error-state correction into the nominal state: q <- dq(eps) q, b <- b + db."""
        self._rotate_in_nav(rotvec_quat(dx[_EPS0], dx[_EPS0 + 1], dx[_EPS0 + 2]))
        b = self.bias_b_rad_s
        self.bias_b_rad_s = (b[0] + dx[_BG0], b[1] + dx[_BG0 + 1], b[2] + dx[_BG0 + 2])

    def _reset_yaw(self, innov_rad: float, var_rad2: float):
        """Turn q about NED down by -innov (yaw becomes the heading); yaw variance var."""
        self._rotate_in_nav(rotvec_quat(0.0, 0.0, -innov_rad))
        k = _EPS0 + 2
        for row in self.P:
            row[k] = 0.0
        self.P[k] = [0.0] * N_STATES
        self.P[k][k] = var_rad2
        self._heading_timer.clear()
        self._refresh_std()

    def _rotate_in_nav(self, e: tuple):
        """q <- e * q, renormalised: a rotation e expressed in the NED frame."""
        self.q = unit_product(e, self.q)

    def _reset_tilt(self, dx: float, dy: float, dz: float):
        """Rotate q about a horizontal NED axis (yaw kept) so that gravity points
        where the accelerometer says: ``d`` is the measured down direction in
        the estimated NED frame, ``R(eps) d = [0, 0, 1]`` defines the error.

        A reset instead of a huge linearised step: after ``gate_reset_s`` of
        rejections the estimate, not the accelerometer, is taken as wrong.
        """
        ax, ay = dy, -dx  # d x [0, 0, 1]
        s_ang = math.hypot(ax, ay)
        angle = math.atan2(s_ang, dz)
        if s_ang > 0.0:
            ax, ay = ax / s_ang, ay / s_ang
        else:
            ax, ay = 1.0, 0.0
        self._rotate_in_nav(rotvec_quat(angle * ax, angle * ay, 0.0))
        var = self.settings.tilt_init_std_rad ** 2
        for i in (_EPS0, _EPS0 + 1):
            for j in range(N_STATES):
                self.P[i][j] = self.P[j][i] = 0.0
            self.P[i][i] = var
        self._gate_failed_s = 0.0
        self._innov_excess_var = 0.0
        self._innov_mean = [0.0, 0.0]

    def _refresh_std(self):
        _, pitch, yaw = quat_euler(*self.q)
        self.std = euler_std(self.P, pitch, yaw)


class RestartLevelling:
    """Sums of a restart's levelling in motion (``EskfCore._restart_levelling``).

    Per IMU sample: its ``t``, ``q_rel`` (the body then relative to the body
    at the first sample, the known bias removed from the rates) and the
    running sums, in that first frame, of the specific force (``f``), of
    ``omega x e_x`` (``w``: ``omega x v = V omega x e_x`` with ``v_b = [V, 0,
    0]``) and of ``e_x`` (``x``: an along-track acceleration ``a`` adds
    ``a e_x``), so that any interval's mean is a difference.
    ``speeds``: (t, speed) of the navigators' ``nav``: a navigator's velocity
    comes at the IMU rate, so its change over an interval is the along-track
    acceleration then (a vehicle accelerating at 1.5 m/s^2 tilts a level
    from specific force alone by 9 deg).
    ``bias_var``: the restored gyro bias covariance (3x3, rad^2/s^2).
    """

    __slots__ = ("q_rel", "rows", "speeds", "bias_var")

    def __init__(self, bias_var):
        self.q_rel = (1.0, 0.0, 0.0, 0.0)
        self.rows: list = []  # (t, q_rel, f sum, w sum, x sum, n)
        self.speeds: list = []
        self.bias_var = bias_var

    @property
    def t_first(self) -> float:
        return self.rows[0][0]

    @property
    def t_last(self) -> float:
        return self.rows[-1][0]

    @property
    def span_s(self) -> float:
        return self.t_last - self.t_first

    def add(self, t_s, fx, fy, fz, gyr, bias, dt):
        wx, wy, wz = gyr[0] - bias[0], gyr[1] - bias[1], gyr[2] - bias[2]
        if dt is not None and self.rows:
            self.q_rel = unit_product(self.q_rel, rotvec_quat(wx * dt, wy * dt, wz * dt))
        C = quat_to_dcm(*self.q_rel)
        f, w, x, n = ([0.0] * 3, [0.0] * 3, [0.0] * 3, 0) if not self.rows else \
            (list(self.rows[-1][2]), list(self.rows[-1][3]), list(self.rows[-1][4]),
             self.rows[-1][5])
        for i in range(3):
            r = C[3 * i: 3 * i + 3]
            f[i] += r[0] * fx + r[1] * fy + r[2] * fz
            w[i] += r[1] * wz - r[2] * wy  # C (omega x e_x), omega x e_x = [0, wz, -wy]
            x[i] += r[0]
        self.rows.append((t_s, self.q_rel, f, w, x, n + 1))

    def add_speed(self, t_s: float, speed_m_s: float):
        if self.rows and t_s >= self.t_first:
            self.speeds.append((t_s, speed_m_s))

    def from_nav(self, min_span_s: float):
        """q_nb now from the navigators' speeds over the interval they cover (at least
        ``min_span_s``), or None."""
        sp = self.speeds
        if len(sp) < 2 or sp[-1][0] - sp[0][0] < min_span_s:
            return None
        (ta, va), (tb, vb) = sp[0], sp[-1]
        accel = (vb - va) / (tb - ta)
        return self.attitude(ta, tb, sum(v for _, v in sp) / len(sp), accel)

    def attitude(self, t_a: float, t_b: float, speed_m_s: float, accel_m_s2: float):
        """q_nb now (yaw of the first frame taken as 0) from the mean over [t_a, t_b] of the
        specific force less ``[accel, wz V, -wy V]``."""
        rows = self.rows
        ia = bisect.bisect_left(rows, t_a, key=_row_t)
        ib = bisect.bisect_right(rows, t_b, key=_row_t) - 1
        before = rows[ia - 1] if ia > 0 else (None, None, [0.0] * 3, [0.0] * 3, [0.0] * 3, 0)
        last = rows[max(ib, ia)]
        n = last[5] - before[5]
        f = [((fb - fa) - speed_m_s * (wb - wa) - accel_m_s2 * (xb - xa)) / n
             for fa, fb, wa, wb, xa, xb in zip(before[2], last[2], before[3], last[3],
                                               before[4], last[4])]
        roll0, pitch0 = level_from_specific_force(f)
        return unit_product(euler_quat(roll0, pitch0, 0.0), self.q_rel)


def _row_t(row) -> float:
    return row[0]
