"""What both dead-reckoning cores share: inputs, attitude per sample, origin, output.

A dead-reckoning core (``services.dr.core`` the default filter,
``services.dr.core_seed`` the thesis's method) is a ``NavigatorCore``: the
IMU drives it, each sample with the attitude the attitude service derived
from it (paired by the input schedule), GPS and odometry aid it; it
publishes ``nav`` for every integrated sample, ``nav/origin`` and ``diag``.

Attitude per sample
    The attitude of an IMU sample is its paired ``attitude`` message.  When
    it is missing (the attitude service restarts, or lags behind), the last
    one is carried on with this sample's gyro, less the attitude's gyro bias,
    for up to ``attitude_coast_s``, its std growing by
    ``attitude_coast_std_rate_rad_s``: seconds of a missing attitude cost a
    little accuracy, not the navigation.  Beyond that the samples are
    dropped (counted) until the attitude comes back.
    Once integrating, a paired attitude that is not aligned, or whose yaw is
    not referenced (std above 0.5 rad) where the coasted one's is (a
    restarted attitude service before its first heading), is not taken
    either: the coasted attitude is better, for up to ``attitude_coast_s``.
Start
    Integration starts once the attitude is aligned and its roll and pitch
    std are below ``start_max_tilt_std_rad``.
Restart (``shared.state``)
    The state file keeps the origin, the last position and velocity with
    their std (and the filter's accelerometer bias).  Restarted with a
    fresh one (``resume_max_age_s`` of data time) the navigator keeps that
    origin (it is the one subscribers use) and resumes from that state at
    once: across the gap the position is carried by the saved velocity, its
    std grown by ``resume_acc_std_m_s2 gap^2 / 2``.  The first GPS velocity
    after the restart then bridges the gap better: across it the course is
    taken as turning at a constant rate and the speed as changing linearly
    from the saved velocity to the one at the restart (the GPS velocity less
    what the IMU added since: ``bridge_displacement``), which is exact
    through a steady turn and for a constant acceleration; the position
    moves by the difference and its std becomes that
    bridge's: the velocity change ``dv`` may have happened anywhere in the
    gap (a turn that began in it), ``dv gap / 2`` either side of the linear
    bridge, taken as uniform, and the two velocities' errors.  A state too old to resume
    from but whose origin is younger than ``origin_max_age_s`` keeps
    the origin and resumes from the first good GPS fix
    (``resume_gps_std_m``).  An active navigator heard on the bus
    overrides both (``adopt``).
Origin
    The configured one, the one adopted from the active navigator, or (once
    the handover permits it: this navigator is alone) the first good fix:
    the vehicle was at the origin at that fix's time, so the positions kept
    in the history shift by where it was then.
"""

from __future__ import annotations

import math

import numpy as np

from services.dr.history import History
from services.dr.settings import DrSettings
from shared.core import Result
from shared.earth import LocalFrame
from shared.frames import quat_mult, quat_to_dcm, rotvec_to_quat
from shared.navigator import NavigatorCore, nav_message
from shared.schedule import Inputs
from shared.state import age_reason, state_record

from .mechanisation import mid_quat

SOURCE = "dr"
UNREFERENCED_YAW_STD_RAD = 0.5  # an attitude whose yaw std is above this has no north yet


def bridge_displacement(v0_n_m_s: np.ndarray, v1_n_m_s: np.ndarray, gap_s: float,
                        min_course_speed_m_s: float, steps: int = 32) -> np.ndarray:
    """Displacement (3,) m NED across a gap from velocity v0 to v1 (3,) m/s NED.

    Horizontally the course turns at a constant rate from v0's to v1's (by
    the shorter way) while the speed changes linearly: a steady turn is
    then exact (a chord, where a linear change of the velocity vector cuts
    the corner: 27 m short after 6 s of a helicopter's 0.38 rad/s turn at
    12 m/s).  Below ``min_course_speed_m_s`` at either end there is no course
    to turn: linear.  Vertically linear.
    """
    h0, h1 = np.hypot(*v0_n_m_s[:2]), np.hypot(*v1_n_m_s[:2])
    out = 0.5 * (v0_n_m_s + v1_n_m_s) * gap_s
    if min(h0, h1) < min_course_speed_m_s:
        return out
    c0 = math.atan2(v0_n_m_s[1], v0_n_m_s[0])
    turn = math.remainder(math.atan2(v1_n_m_s[1], v1_n_m_s[0]) - c0, 2.0 * math.pi)
    u = (np.arange(steps) + 0.5) / steps  # midpoint rule over the gap
    speed, course = h0 + (h1 - h0) * u, c0 + turn * u
    out[0] = float(np.sum(speed * np.cos(course))) * gap_s / steps
    out[1] = float(np.sum(speed * np.sin(course))) * gap_s / steps
    return out


def good_for_origin(fix: dict, settings: DrSettings) -> bool:
    """Whether a fix (``fix`` >= 1) is good enough to be the origin: the
    receiver's own horizontal accuracy when it reports one (UBX, MAVLink),
    else its HDOP (NMEA); a fix that reports neither is taken as it is."""
    h_acc_m = fix.get("h_acc_m")
    if h_acc_m is not None:
        return h_acc_m <= settings.origin_max_h_acc_m
    return fix["hdop"] is None or fix["hdop"] <= settings.origin_max_hdop


class DrBase(NavigatorCore):
    """The shared part of both dead-reckoning cores (module docstring).

    Subclasses implement ``_integrate(t, dt, C_nb, f_b, gyr_b, att_std,
    src_ns, res)`` (one step: C_nb (3, 3) mid-interval attitude, f_b (3,)
    m/s^2, gyr_b (3,) bias-corrected rad/s, att_std (3,) rad),
    ``_gps_speed(msg, res)``, ``_odom(msg, res)``, ``_shift(shift_n_m)``,
    ``_continue_from(pos_n_m, vel_n_m_s, pos_std_m)`` and the state
    properties ``pos_n_m``, ``vel_n_m_s``, ``pos_std_m``, ``vel_std_m_s``.
    """

    inputs = Inputs(drive="imu", paired="attitude", aiding=("gps", "odom"))
    outputs = ("nav", "nav_origin", "diag")
    source = SOURCE

    def __init__(self, settings: DrSettings):
        s = self.settings = settings
        self._att: dict | None = None  # the latest attitude message
        self._coast_since_t: float | None = None
        self._coast_std_rad = 0.0
        self.t_s: float | None = None  # time of the last integrated sample
        self.t0_s: float | None = None  # time integration started
        self._q_prev: np.ndarray | None = None
        self._gyro_bias = np.zeros(3)
        self._att_std = np.zeros(3)
        self.started = False
        self.origin: tuple[float, float, float] | None = None
        self._frame: LocalFrame | None = None
        self._origin_to_announce = False
        self._may_pick_origin = False
        self.counters_: dict[str, int] = {"attitude_coasted": 0, "imu_without_attitude": 0}
        self._restored: dict | None = None  # a state file's state, checked at the first sample
        self._resume: dict | None = None  # what a restart resumes from (module docstring)
        self._bridge: dict | None = None  # a resume's gap, until a GPS velocity bridges it
        if s.configured_origin is not None:
            self._set_origin(s.configured_origin)
        keep_s = max(s.max_obs_lag_s, s.zupt_rollback_s)
        self.hist = History(int(keep_s * s.imu_rate_hz * 1.5) + 8)

    def counters(self) -> dict:
        return dict(self.counters_)

    # ---- state file (shared.state) ------------------------------------
    def snapshot(self) -> dict | None:
        if not self.started or self.origin is None or self.t_s is None:
            return None
        pos_std, vel_std = self.pos_std_m, self.vel_std_m_s
        if pos_std is None or vel_std is None:
            return None  # a core without a covariance has nothing honest to resume from
        return state_record(
            SOURCE, self.t_s, origin=list(self.origin),
            pos_ned=[float(v) for v in self.pos_n_m], vel_ned=[float(v) for v in self.vel_n_m_s],
            pos_std=[float(v) for v in pos_std], vel_std=[float(v) for v in vel_std],
            filter=self._snapshot_filter())

    def restore(self, state: dict):
        self._restored = state

    def _snapshot_filter(self) -> dict:
        """What the subclass's filter keeps beyond position and velocity."""
        return {}

    def _restore_filter(self, fields: dict):
        """The subclass's part of a restored state (``_snapshot_filter``)."""

    def _check_restored(self, t_s: float):
        state, self._restored = self._restored, None
        s = self.settings
        reason = age_reason(state, SOURCE, t_s, s.resume_max_age_s)
        try:
            origin = tuple(float(v) for v in state["origin"])
            pos, vel = (np.array(state[k], dtype=float) for k in ("pos_ned", "vel_ned"))
            pos_std, vel_std = (np.array(state[k], dtype=float) for k in ("pos_std", "vel_std"))
            arrays = (np.array(origin), pos, vel, pos_std, vel_std)
            if len(origin) != 3 or any(a.shape != (3,) or not np.isfinite(a).all()
                                       for a in arrays):
                raise ValueError
        except (KeyError, TypeError, ValueError):
            reason = "malformed"
        if reason in (None, "stale") and t_s - state["t"] <= s.origin_max_age_s \
                and s.configured_origin is None:
            self._set_origin(origin)  # the origin in force: never a new one over it
            self.counters_["state_origin_kept"] = 1
        if reason is not None:
            self.counters_[f"state_ignored_{reason}"] = (
                self.counters_.get(f"state_ignored_{reason}", 0) + 1)
            if self.origin is not None and not self.started:
                self._resume = {"from_gps": True, "fix": None}
            return
        self.counters_["state_restored"] = 1
        self._resume = {"from_gps": False, "t": state["t"],
                        "pos": pos, "vel": vel, "pos_std": pos_std, "vel_std": vel_std}
        try:
            self._restore_filter(state.get("filter") or {})
        except (KeyError, TypeError, ValueError):
            self.counters_["state_filter_malformed"] = 1

    def _gps_vel_n_m_s(self, msg: dict, v_down_m_s: float) -> np.ndarray | None:
        """A fix's NED velocity (its own, or speed and course), or None."""
        s = self.settings
        vel = msg.get("vel_ned")
        if vel is None and msg["speed"] is not None:
            if msg["course"] is not None and msg["speed"] >= s.gps_min_course_speed_m_s:
                vel = [msg["speed"] * np.cos(msg["course"]), msg["speed"] * np.sin(msg["course"]),
                       v_down_m_s]
            elif msg["speed"] < s.gps_min_course_speed_m_s:
                vel = [0.0, 0.0, v_down_m_s]
        return None if vel is None else np.array(vel, dtype=float)

    def _resume_from_fix(self, msg: dict):
        """A stale state but the origin in force: the first good fix is where it resumes."""
        s = self.settings
        vel = self._gps_vel_n_m_s(msg, 0.0)
        if vel is None or None in (msg["lat"], msg["lon"], msg["alt"]) or msg["hdop"] is None \
                or msg["hdop"] > s.origin_max_hdop:
            return
        self._resume["fix"] = {"t": msg["t"], "vel": vel,
                               "pos": self._frame.to_ned(msg["lat"], msg["lon"], msg["alt"]),
                               "pos_std": msg.get("h_acc_m") or s.resume_gps_std_m}

    def _resumed_state(self, t_s: float):
        """(pos (3,), vel (3,), pos_std (3,), vel_std (3,)) at ``t_s`` to resume from."""
        s, r = self.settings, self._resume
        a_std = s.resume_acc_std_m_s2
        if r["from_gps"]:
            fix = r["fix"]
            lag = t_s - fix["t"]
            pos = np.asarray(fix["pos"]) + fix["vel"] * lag
            pos_std = np.full(3, float(fix["pos_std"])) + a_std * lag ** 2 / 2
            return pos, fix["vel"], pos_std, np.full(3, s.gps_speed_std_m_s)
        gap = t_s - r["t"]
        pos = r["pos"] + r["vel"] * gap
        pos_std = np.hypot(r["pos_std"], np.hypot(a_std * gap ** 2 / 2.0, r["vel_std"] * gap))
        return pos, r["vel"], pos_std, np.hypot(r["vel_std"], a_std * gap)

    def _bridge_gap(self, msg: dict):
        """The first GPS velocity after a resume from the state: bridge the gap with it
        (module docstring, "Restart")."""
        s, b = self.settings, self._bridge
        if msg["t"] < b["t_start"] or not self.hist:
            return
        v_dr = self.hist.state_at(msg["t"], self.vel_n_m_s)[0]
        v_fix = self._gps_vel_n_m_s(msg, float(v_dr[2]))
        if v_fix is None:
            return
        self._bridge = None
        # The velocity error the restart began with is still in the integrated
        # velocity at the fix (the IMU added the true change to both).
        dv = v_dr - v_fix
        gap = b["gap_s"]
        v_start = v_fix + (b["v_saved"] - v_dr)  # the true velocity at the start, as estimated
        # resumed at the saved velocity: off by (saved - true at start) since the start, and
        # by what the saved velocity alone carried across the gap against the bridge
        shift = (b["v_saved"] - v_start) * (msg["t"] - b["t_start"]) + (
            b["v_saved"] * gap - bridge_displacement(b["v_saved"], v_start, gap,
                                                     s.gps_min_course_speed_m_s))
        self._shift(shift)
        self.hist.shift_positions(shift, slice(0, 3))
        # The bridge is the middle of what the velocity can have done in the gap:
        # changed anywhere between at once (the saved velocity wrong by dv all
        # along) and at the end (right all along): dv gap / 2 either way, a
        # uniform spread of that half-width (a manoeuvre that began within the
        # gap is near one end), beside the two velocities' own errors.
        bridge_std = np.hypot(np.abs(dv) * gap / (2.0 * math.sqrt(3.0)),
                              0.5 * gap * np.hypot(b["vel_std"], s.gps_speed_std_m_s))
        self._narrow_position_std(np.hypot(b["pos_std"], bridge_std), b["start_pos_std"])
        self.counters_["resume_bridged_by_gps"] = 1

    def _narrow_position_std(self, pos_std_m: np.ndarray, was_std_m: np.ndarray):
        """The position std at the start was ``was_std_m``, is ``pos_std_m`` (subclasses)."""

    # ---- inputs -------------------------------------------------------
    def on_attitude(self, msg: dict, res: Result):
        self._att = msg

    def on_gps(self, msg: dict, res: Result):
        """A GPS fix: the origin (first good fix, once permitted) and speed and course."""
        s = self.settings
        if msg["fix"] < 1:
            return
        if self._resume is not None and self._resume["from_gps"] and not self.started:
            self._resume_from_fix(msg)
        if self._bridge is not None:
            self._bridge_gap(msg)
        if (self.origin is None and self._may_pick_origin and self._restored is None
                and good_for_origin(msg, s)
                and None not in (msg["lat"], msg["lon"], msg["alt"])):
            self._origin_from_fix(msg, res)
        if s.use_gps_speed and msg["speed"] is not None:
            self._gps_speed(msg, res)

    def on_odom(self, msg: dict, res: Result):
        if self.settings.use_odometry:
            self._odom(msg, res)

    def on_time_reset(self, msg: dict, res: Result):
        """The IMU clock jumped: a new time base (no integration across the jump)."""
        self.t_s = None
        self._q_prev = None
        self._coast_since_t = None
        self.hist.clear()

    def permit_own_origin(self, res: Result):
        self._may_pick_origin = True

    def adopt(self, origin: tuple[float, float, float], nav: dict, res: Result):
        """Continue from the other navigator's origin and latest nav (handover).

        Position is carried from the nav message's ``t`` to the current time
        with its velocity, so the output is continuous across the swap.
        """
        # the active navigator's origin is the one in force
        self._restored = self._resume = self._bridge = None
        self._set_origin(origin)
        self._origin_to_announce = False  # the other navigator published it already
        lag_s = 0.0 if self.t_s is None else self.t_s - nav["t"]
        vel = np.array(nav["vel_ned"])
        pos = np.array(nav["pos_ned"]) + vel * lag_s
        self._continue_from(pos, vel, nav["pos_std"])
        self.hist.clear()

    def on_imu(self, imu: dict, res: Result):
        s = self.settings
        t = imu["t"]
        if self._restored is not None:
            self._check_restored(t)
        att = self._attitude_of(imu)
        if att is None:
            self.counters_["imu_without_attitude"] += 1
            res.drop("imu without its attitude")
            return
        q, att_std, aligned = att
        if not self.started:
            if not aligned or max(att_std[0], att_std[1]) > s.start_max_tilt_std_rad:
                return  # attitude not yet levelled: integrating it would only add error
            if self._resume is not None:
                r = self._resume
                if r["from_gps"] and r["fix"] is None:
                    return  # the origin is in force but where the vehicle is, only a fix says
                pos, vel, pos_std, vel_std = self._resumed_state(t)
                self._continue_from(pos, vel, pos_std, vel_std)
                self.counters_["resumed_from_gps" if r["from_gps"] else "resumed_from_state"] = 1
                if not r["from_gps"]:
                    self._bridge = {"t_start": t, "gap_s": t - r["t"], "pos_std": r["pos_std"],
                                    "v_saved": r["vel"],
                                    "vel_std": r["vel_std"], "start_pos_std": pos_std}
                self._resume = None
            self.started = True
            self.t0_s = self.t_s = t
            self._q_prev = q
            self._emit(t, imu["src_ns"], res)
            return
        if self.t_s is None:  # after a time reset
            self.t_s, self._q_prev = t, q
            return
        dt = t - self.t_s
        if dt > s.max_dt_s:
            # A gap: do not integrate across it; restart the time base here.
            res.drop(f"dt {dt:.3f} s above max_dt_s")
            self.t_s, self._q_prev = t, q
            self._on_gap()
            return
        C_nb = quat_to_dcm(mid_quat(self._q_prev, q))
        f_b = np.asarray(imu["acc"], dtype=float)
        self.t_s, self._q_prev = t, q
        gyr_b = np.asarray(imu["gyr"], dtype=float) - self._gyro_bias
        self._integrate(t, dt, C_nb, f_b, gyr_b, att_std, imu["src_ns"], res)
        self._emit(t, imu["src_ns"], res)

    def _attitude_of(self, imu: dict):
        """(q_nb (4,), std (3,) rad, aligned) for this sample, or None (module docstring)."""
        att = self._att
        if (att is not None and att["seq"] == imu["seq"] and abs(att["t"] - imu["t"]) < 1e-6
                and self._attitude_usable(att, imu["t"])):
            self._coast_since_t = None
            self._coast_std_rad = 0.0
            self._gyro_bias = np.asarray(att["gyro_bias"], dtype=float)
            self._att_std = np.asarray(att["std"], dtype=float)
            q = np.asarray(att["q"], dtype=float)
            return q / np.linalg.norm(q), self._att_std, att.get("aligned", True)
        s = self.settings
        if self._q_prev is None or self.t_s is None or not self.started:
            return None
        if self._coast_since_t is None:
            self._coast_since_t = self.t_s
        if imu["t"] - self._coast_since_t > s.attitude_coast_s:
            return None
        dt = imu["t"] - self.t_s
        w = (np.asarray(imu["gyr"], dtype=float) - self._gyro_bias) * dt
        q = quat_mult(self._q_prev, rotvec_to_quat(w))
        self._coast_std_rad += s.attitude_coast_std_rate_rad_s * max(dt, 0.0)
        self.counters_["attitude_coasted"] += 1
        std = np.hypot(self._att_std, self._coast_std_rad)
        return q / np.linalg.norm(q), std, True

    def _attitude_usable(self, att: dict, t_s: float) -> bool:
        """Take this paired attitude, or coast on (module docstring, attitude per sample)?"""
        if not self.started or self._q_prev is None:
            return True
        aligned = att.get("aligned", True)
        if self._coast_since_t is not None and t_s - self._coast_since_t > \
                self.settings.attitude_coast_s:
            return aligned  # coasted as long as allowed: the attitude at hand, if levelled
        if not aligned:
            return False
        # a restarted attitude service's yaw is not referenced yet where the coasted one is
        coast_yaw_std = float(np.hypot(self._att_std[2], self._coast_std_rad))
        return not (att["std"][2] > UNREFERENCED_YAW_STD_RAD > coast_yaw_std)

    def _on_gap(self):
        """A gap in the IMU stream (subclasses restart what depends on continuity)."""

    # ---- origin and output -------------------------------------------
    def _set_origin(self, origin: tuple[float, float, float]):
        self.origin = tuple(float(v) for v in origin)
        self._frame = LocalFrame(*self.origin)
        self._origin_to_announce = True

    def _origin_from_fix(self, msg: dict, res: Result):
        """First good fix: the vehicle was at the origin at the fix time."""
        self._set_origin((msg["lat"], msg["lon"], msg["alt"]))
        if self.hist:
            shift = self.hist.at(msg["t"]).pos_n_m.copy()
            self._shift(shift)
            self.hist.shift_positions(shift, slice(0, 3))
        if self.t_s is not None:
            self._announce_origin(self.t_s, msg["src_ns"], res)

    def _shift(self, shift_n_m: np.ndarray):
        """Move the current position by ``-shift_n_m`` (subclasses)."""
        raise NotImplementedError

    def _announce_origin(self, t: float, src_ns: int, res: Result):
        lat0, lon0, alt0 = self.origin
        res.emit("nav_origin", {"v": 1, "t": t, "src_ns": src_ns, "lat0": lat0, "lon0": lon0,
                                "alt0": alt0})
        self._origin_to_announce = False

    def _emit(self, t: float, src_ns: int, res: Result):
        if self._origin_to_announce:
            self._announce_origin(t, src_ns, res)
        res.emit("nav", self.nav_message(t, src_ns))

    def nav_message(self, t: float, src_ns: int) -> dict:
        """The ``nav`` message of the current state."""
        return nav_message(t, src_ns, SOURCE, self._frame, self.published_pos_n_m(t),
                           self.vel_n_m_s, self.pos_std_m, self.vel_std_m_s, self._q_prev)

    def published_pos_n_m(self, t: float) -> np.ndarray:
        """The position to publish at ``t`` (the default core holds it at stops)."""
        return self.pos_n_m
