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
Start
    Integration starts once the attitude is aligned and its roll and pitch
    std are below ``start_max_tilt_std_rad``.
Origin
    The configured one, the one adopted from the active navigator, or (once
    the handover permits it: this navigator is alone) the first good fix:
    the vehicle was at the origin at that fix's time, so the positions kept
    in the history shift by where it was then.
"""

from __future__ import annotations

import numpy as np

from services.dr.history import History
from services.dr.settings import DrSettings
from shared.core import Result
from shared.earth import LocalFrame
from shared.frames import quat_mult, quat_to_dcm, rotvec_to_quat
from shared.navigator import NavigatorCore, nav_message
from shared.schedule import Inputs

from .mechanisation import mid_quat

SOURCE = "dr"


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
        if s.configured_origin is not None:
            self._set_origin(s.configured_origin)
        keep_s = max(s.max_obs_lag_s, s.zupt_rollback_s)
        self.hist = History(int(keep_s * s.imu_rate_hz * 1.5) + 8)

    def counters(self) -> dict:
        return dict(self.counters_)

    # ---- inputs -------------------------------------------------------
    def on_attitude(self, msg: dict, res: Result):
        self._att = msg

    def on_gps(self, msg: dict, res: Result):
        """A GPS fix: the origin (first good fix, once permitted) and speed and course."""
        s = self.settings
        if msg["fix"] < 1:
            return
        if (self.origin is None and self._may_pick_origin and good_for_origin(msg, s)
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
        att = self._attitude_of(imu)
        if att is None:
            self.counters_["imu_without_attitude"] += 1
            res.drop("imu without its attitude")
            return
        q, att_std, aligned = att
        if not self.started:
            if not aligned or max(att_std[0], att_std[1]) > s.start_max_tilt_std_rad:
                return  # attitude not yet levelled: integrating it would only add error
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
        if att is not None and att["seq"] == imu["seq"] and abs(att["t"] - imu["t"]) < 1e-6:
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
