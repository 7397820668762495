"""The smoother's gated aid sources: GPS position, GPS velocity, compass heading.

Each attempt, on the keyframe nearest the measurement once that keyframe
has been optimised, computes the innovation (predicted - measured) from the
keyframe's estimate, its variance (the keyframe's marginal covariance seen
through the measurement, plus the measurement's own), the chi-square test
ratio (NIS over the gate), and the decision with its reason, as a
``Decision`` whose ``diag`` is the record to publish.  The core adds the
factors of what is fused.

"Rejected for T seconds, then fused" (the prediction, not the receiver,
went wrong: an over-confident model; the reset-to-GPS of field filters,
e.g. PX4 ekf2) is ``shared.aiding.RejectionTimer`` (``gps_gate_timeout_s``)
for both GPS sources.  A fix more than ``gps_gate_max_gap_s`` after the
last fused one is not gated at all (Huber only): after a long stretch on
the IMU alone the linearised prediction is not sure enough of itself to
refuse a fix, and refusing it makes the next one worse.

Pure NumPy: the core hands in estimates and marginals as arrays.  Pose3
tangents are GTSAM's [dtheta, dp] in the body frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.smoother.factors import yaw_jacobian, yaw_of
from services.smoother.gnss import Fix
from services.smoother.settings import SmootherSettings
from shared.aiding import RejectionTimer, diag_record
from shared.frames import skew, wrap_pi


@dataclass(frozen=True)
class Decision:
    """One gated attempt.

    innov (m,) predicted - measured; S (m, m) its variance; test_ratio NIS
    over the gate; fused; reason (None: used as is); counters: the core's
    counters it counts in; huber_k: the Huber knee on the factor's whitened
    residual (GPS position only, else None).
    """

    innov: np.ndarray
    S: np.ndarray
    test_ratio: float
    fused: bool
    reason: str | None
    counters: tuple[str, ...]
    huber_k: float | None = None

    def diag(self, t: float, src_ns: int, source: str) -> dict:
        return diag_record(t, src_ns, source, self.innov, np.diag(self.S), self.test_ratio,
                           self.fused, self.reason)


@dataclass(frozen=True)
class PositionPrediction:
    """The antenna position predicted at a fix's time from its keyframe.

    innov (3,) NED m; S (3, 3) its variance; R (3, 3) the fix's own noise
    (white part, plus the keyframe velocity's over the time to the fix);
    pos_kf_n_m (3,) the fix moved to the keyframe's time.
    """

    innov: np.ndarray
    S: np.ndarray
    R: np.ndarray
    pos_kf_n_m: np.ndarray


def predict_position(fix: Fix, dt_s: float, C_nb: np.ndarray, pos_n_m: np.ndarray,
                     vel_n_m_s: np.ndarray, P_pose: np.ndarray, vel_cov: np.ndarray,
                     lever_b_m: np.ndarray, gps_err_n_m: np.ndarray | None = None,
                     P_pose_err: np.ndarray | None = None,
                     P_err: np.ndarray | None = None) -> PositionPrediction:
    """The keyframe's (pose C_nb, pos_n_m, velocity, marginals P_pose (6, 6),
    vel_cov (3, 3)) prediction of ``fix``, ``dt_s`` after it.

    With the receiver's slow error as a state: its estimate gps_err_n_m (3,),
    its joint marginal with the pose P_pose_err (6, 3) and its own P_err (3, 3).
    """
    # antenna position at the fix time: p + C_nb l + v dt (+ g); its Jacobian
    # wrt the Pose3 tangent [dtheta, dp] (body) is [-C_nb [l]x, C_nb].
    pred_n = pos_n_m + C_nb @ lever_b_m + vel_n_m_s * dt_s
    J = np.hstack([-C_nb @ skew(lever_b_m), C_nb])
    R = np.diag(fix.pos_var_n_m2) + vel_cov * dt_s * dt_s
    S = J @ P_pose @ J.T
    if gps_err_n_m is not None:  # plus the receiver's slow error at the keyframe
        JP_xg = J @ P_pose_err
        pred_n = pred_n + gps_err_n_m
        S = S + JP_xg + JP_xg.T + P_err
    S = S + R
    return PositionPrediction(pred_n - fix.pos_n_m, S, R, fix.pos_n_m - vel_n_m_s * dt_s)


class GpsPosition:
    """The GPS position gate: its rejection timer and the time of the last fused fix."""

    def __init__(self, s: SmootherSettings):
        self.settings = s
        self.timer = RejectionTimer(s.gps_gate_timeout_s)
        self.fused_t: float | None = None
        self.ungated_until_t = -math.inf

    def initialised(self, t: float):
        """The fix at ``t`` became the first keyframe's prior."""
        self.fused_t = t

    def restarted(self, t: float):
        """The smoother restarted at ``t`` with a turned yaw and loose tilt: its
        prediction is not sure enough of itself to refuse fixes for
        ``gps_gate_max_gap_s`` (refused, the first fixes after the seed-5
        spin's alignment let it run 29 m off for the gate timeout)."""
        self.ungated_until_t = t + self.settings.gps_gate_max_gap_s

    def decide(self, t: float, pred: PositionPrediction) -> Decision:
        """Gate a fix at ``t`` (module docstring); Huber knee ``gps_huber_k`` sigmas
        of the innovation, expressed on the factor's residual (whitened by R): a
        fix that the prediction explains keeps full weight however small R is."""
        s = self.settings
        innov, S = pred.innov, pred.S
        ratio = float(innov @ np.linalg.solve(S, innov)) / s.gps_gate_chi2
        timed_out = after_gap = restarted = False
        if ratio > 1.0:
            timed_out = self.timer.rejected(t)
            after_gap = self.fused_t is not None and t - self.fused_t > s.gps_gate_max_gap_s
            restarted = t < self.ungated_until_t
            if not timed_out and not after_gap and not restarted:
                return Decision(innov, S, ratio, False, "innovation gate", ("gps_rejected_gate",))
        dist_S = math.sqrt(ratio * s.gps_gate_chi2)
        dist_R = math.sqrt(float(innov @ np.linalg.solve(pred.R, innov)))
        knee = s.gps_huber_k * dist_R / max(dist_S, 1e-9)
        if timed_out:
            reason, knee = "fused after the gate timeout", 1e9
            counters = ("gps_gate_timeouts", "gps_used")
        elif after_gap:
            reason = (f"not gated: {t - self.fused_t:.1f} s since the last fused fix; "
                      f"Huber weight {s.gps_huber_k / dist_S:.2f}")
            counters = ("gps_ungated_after_gap", "gps_down_weighted")
        elif restarted:
            reason = (f"not gated: {self.ungated_until_t - t:.1f} s more after the restart; "
                      f"Huber weight {s.gps_huber_k / dist_S:.2f}")
            counters = ("gps_ungated_after_gap", "gps_down_weighted")
        elif dist_S > s.gps_huber_k:
            reason = f"down-weighted: Huber weight {s.gps_huber_k / dist_S:.2f}"
            counters = ("gps_down_weighted",)
        else:
            reason, counters = None, ("gps_used",)
        self.timer.fused(t)
        self.fused_t = t
        return Decision(innov, S, ratio, True, reason, counters, max(knee, 1e-3))


class GpsVelocity:
    """The GPS velocity gate (horizontal, 2 dof) and its rejection timer."""

    def __init__(self, s: SmootherSettings):
        self.settings = s
        self.timer = RejectionTimer(s.gps_gate_timeout_s)
        self.ungated_until_t = -math.inf

    def restarted(self, t: float):
        """As ``GpsPosition.restarted``."""
        self.ungated_until_t = t + self.settings.gps_gate_max_gap_s

    def decide(self, t: float, fix: Fix, dt_s: float, vel_n_m_s: np.ndarray,
               vel_cov: np.ndarray, acc_n_m_s2: np.ndarray) -> tuple[Decision, np.ndarray]:
        """Gate the fix's velocity against the keyframe's (vel_n_m_s (3,), vel_cov
        (3, 3)), the fix moved to the keyframe's time with the acceleration of
        the neighbouring keyframes acc_n_m_s2 (3,) (in a turn the velocity turns
        by degrees within half a keyframe interval).  Returns the decision and
        that moved horizontal velocity (2,).  Rejected for longer than the
        timeout, the prediction is what went wrong (e.g. an accelerometer bias
        taken for tilt at rest, found out in the first turns): fused."""
        meas = fix.vel_ne_m_s - acc_n_m_s2[:2] * dt_s
        innov = vel_n_m_s[:2] - meas
        S = vel_cov[:2, :2] + fix.vel_cov_ne
        ratio = float(innov @ np.linalg.solve(S, innov)) / self.settings.gps_vel_gate_chi2
        if ratio <= 1.0:
            self.timer.fused(t)
            return Decision(innov, S, ratio, True, None, ("vel_used",)), meas
        if self.timer.rejected(t):
            return Decision(innov, S, ratio, True, "fused after the gate timeout",
                            ("vel_gate_timeouts", "vel_used")), meas
        if t < self.ungated_until_t:
            return Decision(innov, S, ratio, True, "not gated: after the restart",
                            ("vel_used",)), meas
        return Decision(innov, S, ratio, False, "innovation gate", ("vel_rejected_gate",)), meas


def compass_heading(heading_true_rad: float, dt_s: float, yaw_rate_rad_s: float,
                    C_nb: np.ndarray, P_pose: np.ndarray,
                    s: SmootherSettings) -> tuple[Decision, float]:
    """Gate a calibrated true heading against the keyframe's yaw (C_nb, P_pose
    (6, 6)), the heading moved to the keyframe's time (``dt_s`` after it) with
    the keyframe's yaw rate (in a 22 deg/s turn 0.1 s is 2 deg).  Returns the
    decision and that moved heading (rad)."""
    yaw_kf = heading_true_rad - yaw_rate_rad_s * dt_s
    J = yaw_jacobian(C_nb)
    S = J @ P_pose @ J.T + s.heading_factor_std_rad ** 2
    innov = np.array([wrap_pi(yaw_of(C_nb) - yaw_kf)])
    ratio = float(innov[0] * innov[0] / S[0, 0]) / s.heading_gate_chi2
    if ratio <= 1.0:
        return Decision(innov, S, ratio, True, None, ("heading_used",)), yaw_kf
    return Decision(innov, S, ratio, False, "innovation gate",
                    ("heading_rejected_gate",)), yaw_kf
