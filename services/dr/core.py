"""Dead-reckoning core: pure, no bus, no clock (time is the messages' ``t``).

Strapdown mechanisation in NED (thesis eqs. 2.18-2.20 written in the
navigation frame):

    f_n = C_nb f_b               specific force into NED
    a_n = f_n + g_n              gravity removal, g_n = [0, 0, g]
    v_n += a_n dt                velocity
    p_n += (v_prev + v_n)/2 dt   position, trapezoidal

The thesis integrates in the body frame and therefore has to remove the
rotation term ``(omega + Omega) x v_b`` (eqs. 2.20-2.22): a velocity
resolved in a rotating frame changes even at constant inertial velocity.
Here velocity is resolved in NED, which does not rotate with the body; the
body's rotation enters only through C_nb, which the attitude service
integrates, so the term is implicit and nothing is subtracted.  The earth's
rotation (7.3e-5 rad/s; Coriolis 2 Omega x v is 1.5e-3 m/s^2 at 10 m/s) and
transport rate are below the ADXL345's noise and bias and are neglected:
the project's flat-earth model (``shared.G0_M_S2``).

An IMU sample is the mean specific force over the interval ending at its
``t`` (what the simulator delivers and what a delta-v IMU gives), so it is
rotated with the attitude at the middle of that interval (mean of the
attitudes at both ends); the velocity step is then exact for constant
attitude, and the trapezoidal position step is exact for constant
acceleration within the interval.

Pairing: the attitude message for IMU sample ``seq`` arrives after that
sample (it derives from it), usually but not always.  Both are held in small
buffers keyed by ``seq``; a step runs when both halves of a pair are there
and their ``t`` agree, in increasing ``t``; samples left behind are dropped
and counted.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from services.dr.detector import StationaryDetector
from services.dr.kalman import (
    BIAS,
    BIAS_TILT,
    N_STATES,
    POS,
    TILT,
    VEL,
    YAW,
    gated_update,
    yaw_error_moments,
)
from services.dr.seed import SeedConditioner
from services.dr.settings import DrSettings
from shared import G0_M_S2, messages
from shared.earth import LocalFrame
from shared.frames import quat_to_dcm

SOURCE = "dr"
G_N_M_S2 = np.array([0.0, 0.0, G0_M_S2])


@dataclass
class DrResult:
    """What one input produced.

    out: ``(kind, message)`` pairs: ``nav``, ``nav_origin``, ``diag``.
    dropped: reasons of inputs dropped (the shell counts them).
    """

    out: list[tuple[str, dict]] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class _Obs:
    """A pending velocity observation from a speed source."""

    t_s: float
    src_ns: int
    source: str  # "gps_speed" or "odom"
    msg: dict


@dataclass(eq=False)
class _Step:
    """One integrated IMU sample, kept for delayed observations and roll-back.

    ``x0``, ``P0``: filter state before the step (default mode; None in seed
    mode).  ``pos_n_m``, ``vel_n_m_s``: after its corrections.  ``obs``: the
    speed observations fused at it.
    """

    t_s: float
    dt_s: float
    C_nb: np.ndarray
    f_b_m_s2: np.ndarray
    att_std_rad: list
    x0: np.ndarray | None
    P0: np.ndarray | None
    stationary: bool = False
    obs: list = field(default_factory=list)
    pos_n_m: np.ndarray | None = None
    vel_n_m_s: np.ndarray | None = None


def gravity_free_acc_n(C_nb: np.ndarray, f_b_m_s2: np.ndarray) -> np.ndarray:
    """Acceleration in NED (3,) m/s^2 from specific force f_b (3,) m/s^2 (thesis eq. 2.19).

    a_n = C_nb f_b + g_n: at rest f_n = -g_n and a_n = 0 (thesis eq. 2.18
    written the other way round: g_b = C_bn [0, 0, g]).
    """
    return C_nb @ f_b_m_s2 + G_N_M_S2


def _yaw_jacobian(a_n: np.ndarray) -> np.ndarray:
    """d (Rz(dpsi) a_n) / d [c, s]: (3, 2); ``Rz a = a + c [a_n, a_e, 0] + s [-a_e, a_n, 0]``."""
    return np.array([[a_n[0], -a_n[1]], [a_n[1], a_n[0]], [0.0, 0.0]])


def _body_vel_yaw_jacobian(C_bn_rows: np.ndarray, vel_n_m_s: np.ndarray) -> np.ndarray:
    """d (rows of C_bn applied to v_n) / d [c, s]: (k, 2).

    With ``C_nb = Rz(dpsi) C_in``: ``C_bn v = C_in^T Rz(-dpsi) v``, and
    ``Rz(-dpsi) v = v + c [v_n, v_e, 0] + s [v_e, -v_n, 0]``.
    """
    v = vel_n_m_s
    return C_bn_rows @ np.array([[v[0], v[1]], [v[1], -v[0]], [0.0, 0.0]])


def mid_quat(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Attitude half-way between two nearby unit quaternions (normalised mean)."""
    q_b = q_b if float(np.dot(q_a, q_b)) >= 0.0 else -q_b
    q = q_a + q_b
    return q / np.linalg.norm(q)


class DrCore:
    """The dead-reckoning estimator.

    Feed it validated messages with ``on_imu``, ``on_attitude``, ``on_gps``,
    ``on_odom``; each returns a ``DrResult``.  A ``nav`` message is produced
    for every integrated IMU sample once the attitude is good enough
    (``start_max_tilt_std_rad``).

    Parameters
    ----------
    settings : DrSettings
    """

    def __init__(self, settings: DrSettings):
        s = settings
        self.settings = s
        self.seed_mode = s.mode == "seed"
        self._imu: dict[int, dict] = {}
        self._att: dict[int, dict] = {}
        self._last_imu_t = -math.inf
        self._last_att_t = -math.inf
        self.t_s: float | None = None  # time of the last integrated sample
        self.t0_s: float | None = None  # time integration started
        self._q_prev: np.ndarray | None = None
        self.started = False
        self.origin: tuple[float, float, float] | None = None
        self._frame: LocalFrame | None = None
        self._origin_to_announce = False
        if s.configured_origin is not None:
            self._set_origin(s.configured_origin)
        # Kalman state (default mode); see services.dr.kalman for the layout.
        self.x = np.zeros(N_STATES)
        self.P = np.zeros((N_STATES, N_STATES))
        self.P[VEL, VEL] = np.eye(3) * s.initial_vel_std_m_s ** 2
        self.P[BIAS, BIAS] = np.eye(3) * s.initial_acc_bias_std_m_s2 ** 2
        # TILT starts at zero variance: the attitude's levelling at its rest is
        # the reference (at rest a tilt and a bias are one offset, which the
        # zero-velocity updates give entirely to the bias, as the attitude
        # service's acc_level_at_rest does); the states carry how the
        # attitude's error changes from then on.  Starting them at the
        # attitude's std instead split that offset by the priors, and the
        # wrong split showed after every turn (tests/bench/bench_dr.py).
        window = max(2, round(s.stationary_window_s * s.imu_rate_hz))
        self.detector = StationaryDetector(
            window, s.stationary_acc_std_m_s2, s.stationary_acc_change_m_s2,
            s.stationary_acc_mean_m_s2, round(s.stationary_acc_mean_window_s * s.imu_rate_hz),
            s.stationary_gyr_rad_s)
        self.stationary = False
        self._next_nhc_t_s = -math.inf
        self._last_zupt_t_s: float | None = None
        self._stationary_since_s = math.inf
        self._stationary_last_s = -math.inf  # time of the latest stationary step
        self._zupt_rejected_since_s: float | None = None
        self._speed_rejected_since_s: float | None = None
        self._obs: list[_Obs] = []
        # The latest steps, for observations stamped in the past and roll-back.
        keep_s = max(s.max_obs_lag_s, s.zupt_rollback_s)
        self._hist: deque[_Step] = deque(maxlen=int(keep_s * s.imu_rate_hz * 1.5) + 8)
        # Seed mode.
        self.seed = SeedConditioner(s)
        self._calib_sum_b = np.zeros(3)
        self._calib_n = 0
        self.seed_acc_bias_b_m_s2: np.ndarray | None = None

    # ---- state access -------------------------------------------------
    @property
    def pos_n_m(self) -> np.ndarray:
        return self.seed.pos_n_m if self.seed_mode else self.x[POS]

    @property
    def vel_n_m_s(self) -> np.ndarray:
        return self.seed.vel_n_m_s if self.seed_mode else self.x[VEL]

    @property
    def pos_std_m(self) -> np.ndarray | None:
        """1 sigma of position (3,) m from the filter; None in seed mode (no covariance)."""
        return None if self.seed_mode else np.sqrt(np.diag(self.P)[POS])

    # ---- inputs -------------------------------------------------------
    def on_imu(self, msg: dict) -> DrResult:
        res = DrResult()
        if msg["t"] <= self._last_imu_t:
            res.dropped.append("imu: t not increasing")
            return res
        self._last_imu_t = msg["t"]
        self._hold(self._imu, msg, "imu", res)
        self._pair(msg["seq"], res)
        return res

    def on_attitude(self, msg: dict) -> DrResult:
        res = DrResult()
        if msg["t"] <= self._last_att_t:
            res.dropped.append("attitude: t not increasing")
            return res
        self._last_att_t = msg["t"]
        self._hold(self._att, msg, "attitude", res)
        self._pair(msg["seq"], res)
        return res

    def on_gps(self, msg: dict) -> DrResult:
        """A GPS fix: sets the origin (first good fix) and queues speed and course."""
        res = DrResult()
        s = self.settings
        if msg["fix"] < 1:
            return res
        if (self.origin is None and msg["hdop"] is not None and msg["hdop"] <= s.origin_max_hdop
                and None not in (msg["lat"], msg["lon"], msg["alt"])):
            self._origin_from_fix(msg, res)
        if s.use_gps_speed and not self.seed_mode and msg["speed"] is not None:
            self._queue_obs(_Obs(msg["t"], msg["src_ns"], "gps_speed", msg), res)
        return res

    def on_odom(self, msg: dict) -> DrResult:
        """An odometer speed along body x."""
        res = DrResult()
        if self.settings.use_odometry and not self.seed_mode:
            self._queue_obs(_Obs(msg["t"], msg["src_ns"], "odom", msg), res)
        return res

    def adopt(self, origin: tuple[float, float, float], nav: dict):
        """Continue from the other navigator's origin and latest nav (handover).

        Position is carried from the nav message's ``t`` to the current time
        with its velocity, so the output is continuous across the swap.
        """
        s = self.settings
        self._set_origin(origin)
        self._origin_to_announce = False  # the other navigator published it already
        lag_s = 0.0 if self.t_s is None else self.t_s - nav["t"]
        vel = np.array(nav["vel_ned"])
        pos = np.array(nav["pos_ned"]) + vel * lag_s
        if self.seed_mode:
            self.seed.seed(pos, vel)
        else:
            self.x[POS], self.x[VEL] = pos, vel
            pos_std = nav["pos_std"] if nav["pos_std"] is not None else [1.0, 1.0, 1.0]
            self.P[POS, :] = self.P[:, POS] = 0.0
            self.P[VEL, :] = self.P[:, VEL] = 0.0
            self.P[POS, POS] = np.diag(np.square(pos_std))
            self.P[VEL, VEL] = np.eye(3) * s.handover_vel_std_m_s ** 2
        self._hist.clear()

    # ---- pairing ------------------------------------------------------
    def _hold(self, buf: dict, msg: dict, what: str, res: DrResult):
        buf[msg["seq"]] = msg
        if len(buf) > self.settings.max_pending:
            del buf[min(buf, key=lambda k: buf[k]["t"])]
            res.dropped.append(f"{what}: no partner, buffer full")

    def _pair(self, seq: int, res: DrResult):
        imu, att = self._imu.get(seq), self._att.get(seq)
        if imu is None or att is None:
            return
        del self._imu[seq], self._att[seq]
        if abs(imu["t"] - att["t"]) > self.settings.pair_tolerance_s:
            res.dropped.append("attitude and imu with the same seq but different t")
            return
        t = imu["t"]
        if self.t_s is not None and t <= self.t_s:
            res.dropped.append("imu/attitude pair older than the last step")
            return
        # Samples older than this pair will never be paired now.
        for buf, what in ((self._imu, "imu"), (self._att, "attitude")):
            for k in [k for k, m in buf.items() if m["t"] < t]:
                del buf[k]
                res.dropped.append(f"{what}: partner never came")
        self._step(imu, att, res)

    # ---- integration --------------------------------------------------
    def _step(self, imu: dict, att: dict, res: DrResult):
        s = self.settings
        t = imu["t"]
        src_ns = max(imu["src_ns"], att["src_ns"])
        q = np.asarray(att["q"], dtype=float)
        q = q / np.linalg.norm(q)
        if not self.started:
            if (not att.get("aligned", True)
                    or max(att["std"][0], att["std"][1]) > s.start_max_tilt_std_rad):
                return  # attitude not yet levelled: integrating it would only add error
            self.started = True
            self.t0_s = self.t_s = t
            self._q_prev = q
            self._emit(t, src_ns, res)
            return
        dt = t - self.t_s
        if dt > s.max_dt_s:
            # A gap: do not integrate across it; restart the time base here.
            res.dropped.append(f"dt {dt:.3f} s above max_dt_s")
            self.t_s, self._q_prev = t, q
            self.detector.reset()
            return
        C_nb = quat_to_dcm(mid_quat(self._q_prev, q))
        f_b = np.asarray(imu["acc"], dtype=float)
        self.t_s, self._q_prev = t, q
        if self.seed_mode:
            step = _Step(t, dt, C_nb, f_b, att["std"], None, None)
            self._seed_step(t, dt, C_nb, f_b)
        else:
            step = _Step(t, dt, C_nb, f_b, att["std"], self.x.copy(), self.P.copy())
            acc_n = self._propagate(dt, C_nb, f_b, att["std"])
            gyr_b = np.asarray(imu["gyr"], dtype=float) - np.asarray(att["gyro_bias"])
            # The detector's offset estimate: bias and tilt error in NED
            # (3 sigma of their sum widens its mean-acceleration test).
            J = self._offset_jacobian(C_nb)
            offset_n = C_nb @ self.x[BIAS] - self._tilt_acc_n(-G_N_M_S2)
            offset_std = float(np.sqrt(np.trace(J @ self.P[BIAS_TILT, BIAS_TILT] @ J.T)))
            was_stationary = self.stationary
            self.stationary = step.stationary = self.detector.step(
                f_b, acc_n, offset_n, gyr_b, 3.0 * offset_std)
            if self.stationary:
                # A rest begins after motion longer than zupt_rollback_s; a
                # shorter "motion" is the detector flickering within the rest.
                if not was_stationary and t - self._stationary_last_s > s.zupt_rollback_s:
                    self._stationary_since_s = t
                self._stationary_last_s = t
        self._hist.append(step)
        if not self.seed_mode:
            if was_stationary and not self.stationary and s.zupt_rollback_s > 0:
                self._roll_back()
            self._correct(step, src_ns, res)
        step.pos_n_m, step.vel_n_m_s = self.pos_n_m.copy(), self.vel_n_m_s.copy()
        self._emit(t, src_ns, res)

    def _roll_back(self):
        """Undo the zero-velocity updates of the last ``zupt_rollback_s`` at a start.

        The detector needs its window to see a smooth start, so the last
        zero-velocity updates before it said "moving" were made while the
        vehicle was already creeping off; they would pull the bias estimate
        and leave a velocity error for the whole next leg.  The filter goes
        back to its state before those steps and integrates them again with
        their speed observations but without zero-velocity updates.  The nav
        messages already published are not revised; the current state is.
        """
        s = self.settings
        steps = list(self._hist)
        if steps[-1].t_s - self._stationary_since_s < 2.0 * s.zupt_rollback_s:
            return  # a short rest (or the detector flickering): keep what it learnt
        first = len(steps) - 1
        while first > 0 and steps[-1].t_s - steps[first - 1].t_s <= s.zupt_rollback_s:
            first -= 1
        self.x, self.P = steps[first].x0.copy(), steps[first].P0.copy()
        for i, st in enumerate(steps[first:], start=first):
            st.x0, st.P0 = self.x.copy(), self.P.copy()
            self._propagate(st.dt_s, st.C_nb, st.f_b_m_s2, st.att_std_rad)
            if i == len(steps) - 1:
                break  # the current step: its corrections come next
            for obs in st.obs:
                self._fuse_obs(obs, None)
            st.pos_n_m, st.vel_n_m_s = self.pos_n_m.copy(), self.vel_n_m_s.copy()

    def _propagate(self, dt: float, C_nb: np.ndarray, f_b: np.ndarray,
                   att_std_rad) -> np.ndarray:
        """Mechanisation and covariance propagation, F and Q (11, 11).

        ``a_n = f_n + f_n x psi + g_n`` with ``f_n = C_nb (f_b - b)`` (the
        incoming attitude corrected by the tilt-error estimate).  The tilt
        error is a first-order Gauss-Markov process of the attitude's
        reported roll/pitch std and correlation time ``tilt_corr_time_s``
        (the ``f_n x psi`` term of the INS error model, Groves 2013 ch. 14).

        Returns the gravity-free acceleration a_n (3,) m/s^2 of the step.
        """
        s = self.settings
        v0 = self.x[VEL].copy()
        f_n = C_nb @ (f_b - self.x[BIAS])
        a_n = f_n + self._tilt_acc_n(f_n) + G_N_M_S2
        self.x[VEL] = v0 + a_n * dt
        self.x[POS] += 0.5 * (v0 + self.x[VEL]) * dt
        F = np.eye(N_STATES)
        F[POS, VEL] = np.eye(3) * dt
        J = self._offset_jacobian(C_nb, f_n)  # d a_n / d [bias, tilt]
        F[POS, BIAS_TILT] = 0.5 * dt * dt * J
        F[VEL, BIAS_TILT] = dt * J
        # The yaw error turns the horizontal specific force: Rz(dpsi) f_n.
        turn = _yaw_jacobian(f_n)
        F[POS, YAW] = 0.5 * dt * dt * turn
        F[VEL, YAW] = dt * turn
        phi = math.exp(-dt / s.tilt_corr_time_s)
        F[TILT, TILT] = np.eye(2) * phi
        dv_var = np.full(3, (s.acc_noise_std_m_s2 * dt) ** 2)
        G = np.vstack([0.5 * dt * np.eye(3), np.eye(3)])  # (6, 3): dv into pos and vel
        Q = np.zeros((N_STATES, N_STATES))
        Q[0:6, 0:6] = G @ np.diag(dv_var) @ G.T
        Q[BIAS, BIAS] = np.eye(3) * s.acc_bias_rw_m_s2_rt_s ** 2 * dt
        Q[TILT, TILT] = np.diag(np.square(att_std_rad[:2])) * (1.0 - phi * phi)
        self.P = F @ self.P @ F.T + Q
        self._follow_attitude_yaw_std(att_std_rad[2])
        return a_n

    def _follow_attitude_yaw_std(self, yaw_std_rad: float):
        """Give the yaw consider states the moments of the attitude's reported yaw std.

        Each row and column is scaled by one factor (a congruence, so P stays
        positive semi-definite): the correlations the yaw error has built
        with velocity and position are kept, its size is the attitude's.
        From zero variance (the start) each simply takes its moment.
        """
        P = self.P
        for i, target in zip(range(YAW.start, YAW.stop), yaw_error_moments(yaw_std_rad)):
            var = P[i, i]
            if var <= 1e-300:
                P[i, :] = P[:, i] = 0.0
                P[i, i] = target
                continue
            k = math.sqrt(target / var)
            P[i, :] *= k
            P[:, i] *= k

    def _tilt_acc_n(self, f_n: np.ndarray) -> np.ndarray:
        """Acceleration (3,) m/s^2 the tilt-error estimate adds: ``f_n x psi``."""
        psi_n, psi_e = self.x[TILT]
        return np.array([-f_n[2] * psi_e, f_n[2] * psi_n, f_n[0] * psi_e - f_n[1] * psi_n])

    def _offset_jacobian(self, C_nb: np.ndarray, f_n: np.ndarray = -G_N_M_S2) -> np.ndarray:
        """d a_n / d [bias (3), tilt (2)]: (3, 5); ``[-(I - [psi x]) C_nb, [f_n x][:, :2]]``."""
        psi_n, psi_e = self.x[TILT]
        psi_x = np.array([[0.0, 0.0, psi_e], [0.0, 0.0, -psi_n], [-psi_e, psi_n, 0.0]])
        return np.hstack([-(C_nb - psi_x @ C_nb), np.array([[0.0, -f_n[2]], [f_n[2], 0.0],
                                                             [-f_n[1], f_n[0]]])])

    def _seed_step(self, t: float, dt: float, C_nb: np.ndarray, f_b: np.ndarray):
        """Thesis fig 3.2 static calibration, then section 5.4 conditioning."""
        s = self.settings
        if self.seed_acc_bias_b_m_s2 is None:
            if t - self.t0_s < s.seed_calibration_s:
                # At rest the accelerometer should read -g resolved in body.
                self._calib_sum_b += f_b + C_nb.T @ G_N_M_S2
                self._calib_n += 1
                return
            self.seed_acc_bias_b_m_s2 = self._calib_sum_b / max(1, self._calib_n)
        self.seed.step(gravity_free_acc_n(C_nb, f_b - self.seed_acc_bias_b_m_s2), dt)

    # ---- corrections --------------------------------------------------
    def _queue_obs(self, obs: _Obs, res: DrResult):
        if self.t_s is not None and obs.t_s < self.t_s - self.settings.max_obs_lag_s:
            res.dropped.append(f"{obs.source}: older than max_obs_lag_s")
            return
        self._obs.append(obs)
        if len(self._obs) > self.settings.max_pending:
            self._obs.pop(0)
            res.dropped.append("speed observations: buffer full")

    def _state_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Velocity (3,) and C_nb (3, 3) at a past time, from the step history.

        The newest step is the current one (its velocity is the state's).
        """
        for st in reversed(self._hist):
            if st.t_s <= t_s:
                vel = self.vel_n_m_s if st is self._hist[-1] else st.vel_n_m_s
                return vel, st.C_nb
        st = self._hist[0]
        return (self.vel_n_m_s if len(self._hist) == 1 else st.vel_n_m_s), st.C_nb

    def _correct(self, step: _Step, src_ns: int, res: DrResult):
        due = [o for o in self._obs if o.t_s <= step.t_s]
        self._obs = [o for o in self._obs if o.t_s > step.t_s]
        for obs in sorted(due, key=lambda o: o.t_s):
            self._fuse_obs(obs, res)
            step.obs.append(obs)
        s = self.settings
        if s.nhc and not self.stationary and step.t_s >= self._next_nhc_t_s:
            self._next_nhc_t_s = step.t_s + s.nhc_period_s
            self._fuse(step.t_s, src_ns, "nhc", *self._nhc(step.C_nb), res)
        if self.stationary and s.use_zupt:
            self._zupt(step.t_s, src_ns, res)
        elif not self.stationary:
            self._zupt_rejected_since_s = None

    def _zupt(self, t: float, src_ns: int, res: DrResult):
        """Zero-velocity update: z = 0, H = [0 I 0], R = zupt_vel_std^2 I."""
        s = self.settings
        H = np.zeros((3, N_STATES))
        H[:, VEL] = np.eye(3)
        R = np.eye(3) * s.zupt_vel_std_m_s ** 2
        innov = self.x[VEL].copy()
        onset = self._last_zupt_t_s is None or self._last_zupt_t_s < self._stationary_since_s
        corrects = s.zupt_position == "always" or (s.zupt_position == "onset" and onset)
        fused = self._fuse(t, src_ns, "zupt", innov, H, R, res,
                           consider=None if corrects else POS)
        if fused:
            self._last_zupt_t_s, self._zupt_rejected_since_s = t, None
            return
        if self._zupt_rejected_since_s is None:
            self._zupt_rejected_since_s = t
        if t - self._zupt_rejected_since_s < s.zupt_reset_after_s:
            return
        # Still for zupt_reset_after_s and every update rejected: the filter's
        # velocity is wrong and overconfident (e.g. a tilt error far beyond
        # the attitude's std).  Reset it rather than drift on; the position
        # error a velocity error growing over the leg leaves is about
        # |dv| T / 2, which widens the position variance.
        leg_s = t - (self._last_zupt_t_s if self._last_zupt_t_s is not None else self.t0_s)
        self.x[VEL] = 0.0
        self.P[VEL, :] = self.P[:, VEL] = 0.0
        self.P[VEL, VEL] = R
        self.P[POS, POS] += np.eye(3) * (0.5 * float(np.linalg.norm(innov)) * leg_s) ** 2
        self._last_zupt_t_s, self._zupt_rejected_since_s = t, None
        if res is not None:
            res.out.append(("diag", {
                "v": messages.VERSION, "t": t, "src_ns": src_ns, "source": "zupt",
                "innov": innov.tolist(), "innov_var": np.diag(R).tolist(), "test_ratio": 0.0,
                "fused": True, "reason": f"velocity reset after {s.zupt_reset_after_s:g} s "
                                         "of rejected zero-velocity updates"}))

    def _fuse_obs(self, obs: _Obs, res: DrResult | None):
        unit = self._gps_speed if obs.source == "gps_speed" else self._odom
        innov, H, R = unit(obs)
        fused = self._fuse(obs.t_s, obs.src_ns, obs.source, innov, H, R, res)
        if obs.source == "gps_speed":
            self._reset_if_speed_keeps_failing(obs, fused, innov, R, res)

    def _reset_if_speed_keeps_failing(self, obs: _Obs, fused: bool, innov: np.ndarray,
                                      R: np.ndarray, res: DrResult | None):
        """After ``speed_reset_after_s`` of rejected GPS speed, take the GPS velocity.

        The gate protects against a bad fix; a filter whose own velocity is
        wrong (integrated in a frame whose yaw was not known yet, or after a
        long unaided stretch) would otherwise reject every good fix forever.
        """
        s = self.settings
        if fused:
            self._speed_rejected_since_s = None
            return
        if self._speed_rejected_since_s is None:
            self._speed_rejected_since_s = obs.t_s
        if obs.t_s - self._speed_rejected_since_s < s.speed_reset_after_s:
            return
        horiz = slice(VEL.start, VEL.start + 2)
        self.x[horiz] -= innov  # the velocity at the fix time minus the fix's own
        self.P[horiz, :] = self.P[:, horiz] = 0.0
        self.P[horiz, horiz] = R
        widen = 0.5 * float(np.linalg.norm(innov)) * s.speed_reset_after_s
        self.P[POS, POS] += np.eye(3) * widen ** 2
        self._speed_rejected_since_s = None
        if res is not None:
            res.out.append(("diag", {
                "v": messages.VERSION, "t": obs.t_s, "src_ns": obs.src_ns,
                "source": "gps_speed", "innov": innov.tolist(),
                "innov_var": np.diag(R).tolist(), "test_ratio": 0.0, "fused": True,
                "reason": f"velocity reset after {s.speed_reset_after_s:g} s of rejected "
                          "GPS speed"}))

    def _gps_speed(self, obs: _Obs):
        """Horizontal velocity from GPS speed and course: (innov (2,), H (2, 9), R (2, 2)).

        Course is the direction of horizontal velocity.  Below
        ``gps_min_course_speed_m_s`` course is noise, and what the fix says is
        that horizontal velocity is within ``speed`` of zero.
        """
        s = self.settings
        vel, _ = self._state_at(obs.t_s)
        speed, course = obs.msg["speed"], obs.msg["course"]
        H = np.zeros((2, N_STATES))
        H[:, VEL] = np.eye(3)[:2]
        if course is None or speed < s.gps_min_course_speed_m_s:
            z = np.zeros(2)
            R = np.eye(2) * (s.gps_speed_std_m_s ** 2 + speed ** 2)
        else:
            u = np.array([math.cos(course), math.sin(course)])  # along track
            w = np.array([-u[1], u[0]])  # cross track
            z = speed * u
            cross_var = s.gps_speed_std_m_s ** 2 + (speed * s.gps_course_std_rad) ** 2
            R = s.gps_speed_std_m_s ** 2 * np.outer(u, u) + cross_var * np.outer(w, w)
        return vel[:2] - z, H, R

    def _odom(self, obs: _Obs):
        """Odometer speed along body x: (innov (1,), H (1, 9), R (1, 1))."""
        vel, C_nb = self._state_at(obs.t_s)
        H = np.zeros((1, N_STATES))
        H[0, VEL] = C_nb[:, 0]  # body x in NED: v_b,x = C_nb[:, 0] . v_n
        H[0, YAW] = _body_vel_yaw_jacobian(C_nb[:, 0:1].T, vel)[0]
        R = np.array([[self.settings.odom_speed_std_m_s ** 2]])
        return np.array([C_nb[:, 0] @ vel - obs.msg["speed"]]), H, R

    def _nhc(self, C_nb: np.ndarray):
        """Ground vehicle: zero lateral and vertical body velocity (innov (2,), H, R)."""
        C_bn_yz = C_nb.T[1:]
        H = np.zeros((2, N_STATES))
        H[:, VEL] = C_bn_yz
        H[:, YAW] = _body_vel_yaw_jacobian(C_bn_yz, self.x[VEL])
        R = np.eye(2) * self.settings.nhc_vel_std_m_s ** 2
        return C_bn_yz @ self.x[VEL], H, R

    def _fuse(self, t: float, src_ns: int, source: str, innov: np.ndarray, H: np.ndarray,
              R: np.ndarray, res: DrResult | None, consider: slice | None = None) -> bool:
        """One gated update and its diag record (none when ``res`` is None: a replay)."""
        gate_chi2 = self.settings.gate_chi2_by_dof[len(innov) - 1]
        held = YAW if consider is None else np.r_[consider, YAW]
        self.x, self.P, innov_var, ratio, fused = gated_update(
            self.x, self.P, innov, H, R, gate_chi2, held)
        if res is not None:
            res.out.append(("diag", {
                "v": messages.VERSION, "t": t, "src_ns": src_ns, "source": source,
                "innov": innov.tolist(), "innov_var": innov_var.tolist(), "test_ratio": ratio,
                "fused": fused, "reason": None if fused else "innovation gate"}))
        return fused

    # ---- origin and output -------------------------------------------
    def _set_origin(self, origin: tuple[float, float, float]):
        self.origin = tuple(float(v) for v in origin)
        self._frame = LocalFrame(*self.origin)
        self._origin_to_announce = True

    def _origin_from_fix(self, msg: dict, res: DrResult):
        """First good fix: the vehicle was at the origin at the fix time."""
        self._set_origin((msg["lat"], msg["lon"], msg["alt"]))
        if self._hist:
            t_fix = msg["t"]
            at_fix = next((st for st in reversed(self._hist) if st.t_s <= t_fix), self._hist[0])
            shift = at_fix.pos_n_m.copy()
            if self.seed_mode:
                self.seed.pos_n_m = self.seed.pos_n_m - shift
            else:
                self.x[POS] -= shift
            for st in self._hist:
                st.pos_n_m = st.pos_n_m - shift
                if st.x0 is not None:
                    st.x0[POS] -= shift
        if self.t_s is not None:
            self._announce_origin(self.t_s, msg["src_ns"], res)

    def _announce_origin(self, t: float, src_ns: int, res: DrResult):
        lat0, lon0, alt0 = self.origin
        res.out.append(("nav_origin", messages.make("nav_origin", t=t, src_ns=src_ns,
                                                    lat0=lat0, lon0=lon0, alt0=alt0)))
        self._origin_to_announce = False

    def _emit(self, t: float, src_ns: int, res: DrResult):
        if self._origin_to_announce:
            self._announce_origin(t, src_ns, res)
        res.out.append(("nav", self.nav_message(t, src_ns)))

    def nav_message(self, t: float, src_ns: int) -> dict:
        """The ``nav`` message of the current state."""
        pos = self.pos_n_m
        lat = lon = alt = None
        if self._frame is not None:
            lat, lon, alt = self._frame.to_geodetic(pos)
        std = self.pos_std_m
        # Plain dicts on the hot path: the shell's publisher validates on encode.
        return {"v": messages.VERSION, "t": t, "src_ns": src_ns, "source": SOURCE,
                "pos_ned": pos.tolist(), "vel_ned": self.vel_n_m_s.tolist(), "lat": lat,
                "lon": lon, "alt": alt, "pos_std": None if std is None else std.tolist()}
