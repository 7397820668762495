"""Default dead-reckoning core: strapdown mechanisation in a 13-state error filter.

Pure (``shared.core``): time is the messages' ``t``.  The mechanisation and
error model are ``services.dr.mechanisation``, the state layout and gated
update ``services.dr.kalman``, the aid sources ``services.dr.aid_sources``,
the step history ``services.dr.history``; what both DR cores share
(attitude per sample, origin, output) is ``services.dr.base``.

Corrections
    * zero-velocity updates while the stationary detector
      (``services.dr.detector``) says the vehicle stands and nothing else
      (the field turning in the body, a GPS speed) says it moves; at the start of
      motion the updates of the last ``zupt_rollback_s`` are undone (the
      detector needs its window to see a smooth start);
    * GPS speed and course as horizontal velocity, at the fix's own time;
    * odometer speed along body x, and optionally the non-holonomic
      constraint of a ground vehicle.
    At a stop the published position holds still from the stop's first
    quiet samples on (``services.dr.hold``).
    Every attempt yields a ``diag`` record; a source whose every attempt
    fails the gate for long enough resets the velocity onto it
    (``shared.aiding.RejectionTimer``).
"""

from __future__ import annotations

import numpy as np

from services.dr import aid_sources
from services.dr.base import DrBase
from services.dr.detector import RestEvidence, StationaryDetector
from services.dr.history import Obs, Step
from services.dr.hold import StopHold
from services.dr.kalman import BIAS, BIAS_TILT, N_STATES, POS, VEL, YAW, gated_update
from services.dr.mechanisation import G_N_M_S2, offset_jacobian, propagate, tilt_acc_n
from services.dr.settings import DrSettings
from shared.aiding import RejectionTimer, diag_record
from shared.core import Result


class DrCore(DrBase):
    """The dead-reckoning filter (module docstring)."""

    def __init__(self, settings: DrSettings):
        super().__init__(settings)
        s = settings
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
        self.evidence = RestEvidence(s.rest, s.stationary_window_s)
        self.hold = StopHold(s.stop_hold_max_speed_m_s, s.stop_hold_max_s, s.stop_release_s)
        self.stationary = False
        self._next_nhc_t_s = -np.inf
        self._last_zupt_t_s: float | None = None
        self._stationary_since_s = np.inf
        self._stationary_last_s = -np.inf  # time of the latest stationary step
        self._zupt_timer = RejectionTimer(s.zupt_reset_after_s)
        self._speed_timer = RejectionTimer(s.speed_reset_after_s)
        self._obs: list[Obs] = []

    # ---- state access -------------------------------------------------
    @property
    def pos_n_m(self) -> np.ndarray:
        return self.x[POS]

    @property
    def vel_n_m_s(self) -> np.ndarray:
        return self.x[VEL]

    @property
    def pos_std_m(self) -> np.ndarray:
        return np.sqrt(np.diag(self.P)[POS])

    @property
    def vel_std_m_s(self) -> np.ndarray:
        return np.sqrt(np.diag(self.P)[VEL])

    def _shift(self, shift_n_m: np.ndarray):
        self.x[POS] -= shift_n_m
        self.hold.shift(shift_n_m)

    def published_pos_n_m(self, t: float) -> np.ndarray:
        return self.hold.published(t, self.x[POS])

    def counters(self) -> dict:
        return {**super().counters(), "stop_holds": self.hold.holds,
                "stop_holds_released_unconfirmed": self.hold.released_unconfirmed}

    def _continue_from(self, pos_n_m, vel_n_m_s, pos_std_m, vel_std_m_s=None):
        self.x[POS], self.x[VEL] = pos_n_m, vel_n_m_s
        pos_std = pos_std_m if pos_std_m is not None else [1.0, 1.0, 1.0]
        vel_std = (vel_std_m_s if vel_std_m_s is not None
                   else [self.settings.handover_vel_std_m_s] * 3)
        self.P[POS, :] = self.P[:, POS] = 0.0
        self.P[VEL, :] = self.P[:, VEL] = 0.0
        self.P[POS, POS] = np.diag(np.square(pos_std))
        self.P[VEL, VEL] = np.diag(np.square(vel_std))
        self.hold.clear()

    def _narrow_position_std(self, pos_std_m: np.ndarray, was_std_m: np.ndarray):
        # the variance the resume put in is replaced by the bridge's; what the
        # filter added since stays
        for i, (new, was) in enumerate(zip(pos_std_m, was_std_m)):
            k = POS.start + i
            self.P[k, k] = max(self.P[k, k] + new ** 2 - was ** 2, new ** 2)

    def _snapshot_filter(self) -> dict:
        return {"acc_bias": self.x[BIAS].tolist(), "acc_bias_cov": self.P[BIAS, BIAS].tolist()}

    def _restore_filter(self, fields: dict):
        bias = np.array(fields["acc_bias"], dtype=float)
        cov = np.array(fields["acc_bias_cov"], dtype=float)
        if bias.shape != (3,) or cov.shape != (3, 3) or not (
                np.isfinite(bias).all() and np.isfinite(cov).all()):
            raise ValueError("acc bias")
        self.x[BIAS] = bias
        self.P[BIAS, :] = self.P[:, BIAS] = 0.0
        self.P[BIAS, BIAS] = cov

    def _on_gap(self):
        self.detector.reset()

    def on_time_reset(self, msg: dict, res: Result):
        super().on_time_reset(msg, res)
        self.detector.reset()
        self.evidence.clear()
        self.hold.clear()
        self._obs.clear()
        self._zupt_timer.clear()
        self._speed_timer.clear()
        self._last_zupt_t_s = None
        self._stationary_since_s = np.inf
        self._stationary_last_s = -np.inf
        self._next_nhc_t_s = -np.inf

    # ---- aiding inputs ------------------------------------------------
    def on_imu(self, imu: dict, res: Result):
        if imu["mag"] is not None:
            self.evidence.add_mag(imu["t"], imu["mag"])
        super().on_imu(imu, res)

    def on_gps(self, msg: dict, res: Result):
        if msg["fix"] >= 1 and msg["speed"] is not None:
            self.evidence.add_fix(msg["t"], msg["speed"])
        super().on_gps(msg, res)

    def _gps_speed(self, msg: dict, res: Result):
        self._queue_obs(Obs(msg["t"], msg["src_ns"], "gps_speed", msg), res)

    def _odom(self, msg: dict, res: Result):
        self._queue_obs(Obs(msg["t"], msg["src_ns"], "odom", msg), res)

    def _queue_obs(self, obs: Obs, res: Result):
        if self.t_s is not None and obs.t_s < self.t_s - self.settings.max_obs_lag_s:
            res.drop(f"{obs.source}: older than max_obs_lag_s")
            return
        self._obs.append(obs)

    # ---- integration --------------------------------------------------
    def _integrate(self, t, dt, C_nb, f_b, gyr_b, att_std, src_ns, res):
        s = self.settings
        step = Step(t, dt, C_nb, f_b, list(att_std), self.x.copy(), self.P.copy())
        acc_n = propagate(self.x, self.P, dt, C_nb, f_b, att_std, s)
        # The detector's offset estimate: bias and tilt error in NED
        # (3 sigma of their sum widens its mean-acceleration test).
        J = offset_jacobian(self.x, C_nb)
        offset_n = C_nb @ self.x[BIAS] - tilt_acc_n(self.x, -G_N_M_S2)
        offset_std = float(np.sqrt(np.trace(J @ self.P[BIAS_TILT, BIAS_TILT] @ J.T)))
        was_stationary = self.stationary
        still = self.detector.step(f_b, acc_n, offset_n, gyr_b, 3.0 * offset_std)
        moving_why = self.evidence.motion(t) if still or self.detector.quiet else None
        self.stationary = step.stationary = still and moving_why is None
        if self.stationary:
            # A rest begins after motion longer than zupt_rollback_s; a
            # shorter "motion" is the detector flickering within the rest.
            if not was_stationary and t - self._stationary_last_s > s.zupt_rollback_s:
                self._stationary_since_s = t
            self._stationary_last_s = t
        self.hist.append(step)
        if (was_stationary and not self.stationary and s.zupt_rollback_s > 0
                and self._last_zupt_t_s is not None
                and t - self._last_zupt_t_s <= s.zupt_rollback_s):
            self._roll_back()  # (only when there are zero-velocity updates to undo)
        self._correct(step, src_ns, res)
        if s.stop_hold and s.use_zupt and s.zupt_position == "hold":
            # a fix before the hold began says nothing about the stop
            since_s = self.hold.since_s if self.hold.holding else t
            quiet = self.hold.holding or self.detector.quiet or self.stationary
            self._hold_at_stop(t, self.evidence.motion(t, since_s) if quiet else None)
        step.pos_n_m, step.vel_n_m_s = self.pos_n_m.copy(), self.vel_n_m_s.copy()

    def _hold_at_stop(self, t: float, moving_why: str | None):
        """The published position through a stop (``services.dr.hold``).

        While the stop is confirmed the filter's position is the held one:
        the vehicle has stood there since the hold began, what the filter
        integrated (and a GPS speed corrected) since was its velocity error.
        The steps kept since then are moved with it, so a roll-back at the
        start goes on from there.
        """
        confirmed = self.hold.confirmed
        speed = float(np.linalg.norm(self.x[VEL]))
        if not self.hold.step(t, self.x[POS], speed, self.detector.quiet, self.stationary,
                              moving_why):
            return
        delta = self.hold.pos_n_m - self.x[POS]
        if not confirmed:
            for st in self.hist.steps:
                if st.t_s > self.hold.since_s and st.x0 is not None:
                    st.x0[POS] += delta
                    if st.pos_n_m is not None:
                        st.pos_n_m = st.pos_n_m + delta
        self.x[POS] = self.hold.pos_n_m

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
        steps = list(self.hist.steps)
        if steps[-1].t_s - self._stationary_since_s < 2.0 * s.zupt_rollback_s:
            return  # a short rest (or the detector flickering): keep what it learnt
        first = len(steps) - 1
        while first > 0 and steps[-1].t_s - steps[first - 1].t_s <= s.zupt_rollback_s:
            first -= 1
        self.x, self.P = steps[first].x0.copy(), steps[first].P0.copy()
        for i, st in enumerate(steps[first:], start=first):
            st.x0, st.P0 = self.x.copy(), self.P.copy()
            propagate(self.x, self.P, st.dt_s, st.C_nb, st.f_b_m_s2, st.att_std_rad, s)
            if i == len(steps) - 1:
                break  # the current step: its corrections come next
            for obs in st.obs:
                self._fuse_obs(obs, None)
            st.pos_n_m, st.vel_n_m_s = self.pos_n_m.copy(), self.vel_n_m_s.copy()

    # ---- corrections --------------------------------------------------
    def _correct(self, step: Step, src_ns: int, res: Result):
        due = [o for o in self._obs if o.t_s <= step.t_s]
        self._obs = [o for o in self._obs if o.t_s > step.t_s]
        for obs in sorted(due, key=lambda o: o.t_s):
            self._fuse_obs(obs, res)
            step.obs.append(obs)
        s = self.settings
        if s.nhc and not self.stationary and step.t_s >= self._next_nhc_t_s:
            self._next_nhc_t_s = step.t_s + s.nhc_period_s
            innov, H, R = aid_sources.non_holonomic(self.x[VEL], step.C_nb, s.nhc_vel_std_m_s)
            self._fuse(step.t_s, src_ns, "nhc", innov, H, R, res)
        if self.stationary and s.use_zupt:
            self._zupt(step.t_s, src_ns, res)
        elif not self.stationary:
            self._zupt_timer.clear()

    def _zupt(self, t: float, src_ns: int, res: Result):
        s = self.settings
        innov, H, R = aid_sources.zero_velocity(self.x[VEL], s.zupt_vel_std_m_s)
        onset = self._last_zupt_t_s is None or self._last_zupt_t_s < self._stationary_since_s
        corrects = s.zupt_position == "always" or (s.zupt_position == "onset" and onset)
        fused = self._fuse(t, src_ns, "zupt", innov, H, R, res,
                           consider=None if corrects else POS)
        if fused:
            self._last_zupt_t_s = t
            self._zupt_timer.fused(t)
            return
        if not self._zupt_timer.rejected(t):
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
        self._last_zupt_t_s = t
        res.emit("diag", diag_record(
            t, src_ns, "zupt", innov, np.diag(R), fused=True,
            reason=f"velocity reset after {s.zupt_reset_after_s:g} s of rejected "
                   "zero-velocity updates", attempt=False))

    def _fuse_obs(self, obs: Obs, res: Result | None):
        s = self.settings
        vel, C_nb = self.hist.state_at(obs.t_s, self.x[VEL])
        if obs.source == "gps_speed":
            msg = obs.msg
            speed_std, course_std = aid_sources.receiver_velocity_std(
                msg, s.gps_speed_std_m_s, s.gps_course_std_rad)
            innov, H, R = aid_sources.gps_velocity(
                vel, msg["speed"], msg["course"], speed_std, course_std,
                s.gps_min_course_speed_m_s)
        else:
            innov, H, R = aid_sources.odometer(vel, C_nb, obs.msg["speed"], s.odom_speed_std_m_s)
        fused = self._fuse(obs.t_s, obs.src_ns, obs.source, innov, H, R, res)
        if obs.source == "gps_speed":
            self._reset_if_speed_keeps_failing(obs, fused, innov, R, res)

    def _reset_if_speed_keeps_failing(self, obs: Obs, fused: bool, innov: np.ndarray,
                                      R: np.ndarray, res: Result | None):
        """After ``speed_reset_after_s`` of rejected GPS speed, take the GPS velocity.

        The gate protects against a bad fix; a filter whose own velocity is
        wrong (integrated in a frame whose yaw was not known yet, or after a
        long unaided stretch) would otherwise reject every good fix forever.
        """
        s = self.settings
        if fused:
            self._speed_timer.fused(obs.t_s)
            return
        if not self._speed_timer.rejected(obs.t_s):
            return
        horiz = slice(VEL.start, VEL.start + 2)
        self.x[horiz] -= innov  # the velocity at the fix time minus the fix's own
        self.P[horiz, :] = self.P[:, horiz] = 0.0
        self.P[horiz, horiz] = R
        widen = 0.5 * float(np.linalg.norm(innov)) * s.speed_reset_after_s
        self.P[POS, POS] += np.eye(3) * widen ** 2
        if res is not None:
            res.emit("diag", diag_record(
                obs.t_s, obs.src_ns, "gps_speed", innov, np.diag(R), fused=True,
                reason=f"velocity reset after {s.speed_reset_after_s:g} s of rejected GPS "
                       "speed", attempt=False))

    def _fuse(self, t: float, src_ns: int, source: str, innov: np.ndarray, H: np.ndarray,
              R: np.ndarray, res: Result | None, consider: slice | None = None) -> bool:
        """One gated update and its diag record (none when ``res`` is None: a replay)."""
        gate_chi2 = self.settings.gate_chi2_by_dof[len(innov) - 1]
        held = YAW if consider is None else np.r_[consider, YAW]
        self.x, self.P, innov_var, ratio, fused = gated_update(
            self.x, self.P, innov, H, R, gate_chi2, held)
        if res is not None:
            res.emit("diag", diag_record(t, src_ns, source, innov, innov_var, ratio, fused,
                                         None if fused else "innovation gate"))
        return fused
