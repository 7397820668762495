"""Stationary detector for zero-velocity updates.

A windowed test in the spirit of the SHOE and ARE detectors (Skog et al.,
"Zero-velocity detection - an algorithm evaluation", IEEE TBME 2010): the
vehicle is at rest when, over the last ``stationary_window_s``,

* the std of the specific-force magnitude ``|f|`` is below
  ``stationary_acc_std_m_s2`` (vibration and jolts; needs no calibration),
* the gravity-free acceleration ``a_n`` does not change: its mean over the
  newest ``stationary_acc_mean_window_s`` differs from its mean over the
  window by less than ``stationary_acc_change_m_s2``.  A smooth start has no
  vibration but has acceleration, and it shows first in the newest samples;
  a constant offset (accelerometer bias, or a tilt error of the attitude:
  g times its angle) cancels out of the difference, so a poor attitude does
  not hide the stops,
* the window's mean ``|a_n|`` is below the loose ``stationary_acc_mean_m_s2``
  (about 1.7 deg of tilt error) widened by 3 sigma of the filter's
  accelerometer-bias uncertainty, which catches a steady acceleration (at
  start-up, while the bias is unknown, it is wide open), and
* the rms of the bias-corrected angular rate ``|omega - b_g|`` is below
  ``stationary_gyr_rad_s`` (the gyro bias comes from the attitude service).

Like every IMU-only detector it cannot tell rest from perfectly smooth
straight motion at constant speed; the filter's innovation gate rejects a
zero-velocity observation the velocity estimate strongly contradicts.

The same tests (but the change test) over the newest
``stationary_acc_mean_window_s`` alone say ``quiet``: the vehicle may have
stopped, a window's length before the whole window can say so.  The core
holds its published position from then on (``services.dr.core``).

``RestEvidence`` is what the IMU's quiet cannot tell: a turn in place at a
steady rate is as quiet as rest when the gyro bias is wrong.  The
magnetometer (the field turning in the body, ``shared.rest``) and a GPS fix
inside the window with a speed above the rest speed say motion.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from shared.rest import RestSettings, RestWindow


class StationaryDetector:
    """Sliding-window rest test.

    Parameters
    ----------
    window : int
        Samples in the window.
    acc_std_m_s2 : float
        Threshold on the std of ``|f|``, m/s^2.
    acc_change_m_s2 : float
        Threshold on ``|mean_newest(a_n) - mean_window(a_n)|``, m/s^2.
    acc_mean_m_s2 : float
        Threshold on ``|mean_window(a_n)|``, m/s^2 (before widening).
    mean_window : int
        Newest samples averaged for the change test (at most ``window``).
    gyr_rad_s : float
        Threshold on the rms of ``|omega|``, rad/s.
    """

    def __init__(self, window: int, acc_std_m_s2: float, acc_change_m_s2: float,
                 acc_mean_m_s2: float, mean_window: int, gyr_rad_s: float):
        self.window = max(2, window)
        self.mean_window = min(max(1, mean_window), self.window)
        self.acc_std_m_s2 = acc_std_m_s2
        self.acc_change_m_s2 = acc_change_m_s2
        self.acc_mean_m_s2 = acc_mean_m_s2
        self.gyr_rad_s = gyr_rad_s
        # Windows with running sums: O(1) per sample.
        self._f_norm: deque[float] = deque()
        self._w2: deque[float] = deque()
        self._a_n: deque[np.ndarray] = deque()
        self.quiet = False
        self.reset()

    def step(self, f_b_m_s2: np.ndarray, acc_n_m_s2: np.ndarray, bias_n_m_s2: np.ndarray,
             gyr_b_rad_s: np.ndarray, acc_tol_m_s2: float = 0.0) -> bool:
        """Add one sample; True when the whole window is at rest (``quiet``
        then says whether its newest ``mean_window`` samples are).

        Parameters
        ----------
        f_b_m_s2 : (3,) specific force, body frame, m/s^2 (bias included).
        acc_n_m_s2 : (3,) gravity-free acceleration in NED with the bias
            estimate removed, m/s^2.
        bias_n_m_s2 : (3,) that bias estimate in NED, m/s^2: the change test
            runs on ``acc_n + bias_n``, so that the bias estimate settling
            (at start-up) does not look like motion.
        gyr_b_rad_s : (3,) angular rate with the gyro bias removed, rad/s.
        acc_tol_m_s2 : widening of the mean-acceleration threshold, m/s^2.
        """
        f = math.sqrt(float(f_b_m_s2 @ f_b_m_s2))
        w2 = float(gyr_b_rad_s @ gyr_b_rad_s)
        a = np.asarray(acc_n_m_s2, dtype=float) + bias_n_m_s2
        self._f_norm.append(f)
        self._w2.append(w2)
        self._a_n.append(a)
        self._sum_f += f
        self._sum_f2 += f * f
        self._sum_w2 += w2
        self._sum_a += a
        self._sum_a_new += a
        self._sum_f_new += f
        self._sum_f2_new += f * f
        self._sum_w2_new += w2
        if len(self._a_n) > self.mean_window:
            self._sum_a_new -= self._a_n[-1 - self.mean_window]
            f_old = self._f_norm[-1 - self.mean_window]
            self._sum_f_new -= f_old
            self._sum_f2_new -= f_old * f_old
            self._sum_w2_new -= self._w2[-1 - self.mean_window]
        if len(self._f_norm) > self.window:
            f_old = self._f_norm.popleft()
            self._sum_f -= f_old
            self._sum_f2 -= f_old * f_old
            self._sum_w2 -= self._w2.popleft()
            self._sum_a -= self._a_n.popleft()
        n = len(self._f_norm)
        self.quiet = False
        if len(self._f_norm) >= self.mean_window:
            m = self.mean_window
            mean_f_new = self._sum_f_new / m
            acc_std_new = math.sqrt(max(self._sum_f2_new / m - mean_f_new * mean_f_new, 0.0))
            acc_mean_new = float(np.linalg.norm(self._sum_a_new / m - bias_n_m_s2))
            self.quiet = (acc_std_new < self.acc_std_m_s2
                          and acc_mean_new < self.acc_mean_m_s2 + acc_tol_m_s2
                          and self._sum_w2_new / m < self.gyr_rad_s ** 2)
        if n < self.window:
            return False
        mean_f = self._sum_f / n
        mean_a = self._sum_a / n
        self.acc_std = math.sqrt(max(self._sum_f2 / n - mean_f * mean_f, 0.0))
        self.acc_change = float(np.linalg.norm(self._sum_a_new / self.mean_window - mean_a))
        self.acc_mean = float(np.linalg.norm(mean_a - bias_n_m_s2))
        self.gyr_rms = math.sqrt(max(self._sum_w2 / n, 0.0))
        return (self.acc_std < self.acc_std_m_s2
                and self.acc_change < self.acc_change_m_s2
                and self.acc_mean < self.acc_mean_m_s2 + acc_tol_m_s2
                and self.gyr_rms < self.gyr_rad_s)

    def reset(self):
        self._f_norm.clear()
        self._w2.clear()
        self._a_n.clear()
        self._sum_f = self._sum_f2 = self._sum_w2 = 0.0
        self._sum_a = np.zeros(3)
        self._sum_a_new = np.zeros(3)
        self._sum_f_new = self._sum_f2_new = self._sum_w2_new = 0.0
        self.quiet = False
        self.acc_std = self.acc_change = self.acc_mean = self.gyr_rms = float("nan")


class RestEvidence:
    """What says motion when the IMU is quiet (module docstring).

    Parameters
    ----------
    settings : shared.rest.RestSettings
        ``mag_turn_rad`` and ``speed_m_s`` are used.
    window_s : float
        The detector's window: the field and the fixes inside it are judged.
    """

    def __init__(self, settings: RestSettings, window_s: float):
        self.settings = settings
        self.window_s = window_s
        self._mag: deque[tuple[float, tuple]] = deque()
        self._fix_t_s = -math.inf
        self._fix_speed_m_s = 0.0
        self._field_t_s = -math.inf  # when the field was last judged
        self._field_why: str | None = None

    def add_mag(self, t_s: float, mag_b_uT):
        """A field sample (any units, raw or calibrated: a turn moves both)."""
        self._mag.append((t_s, tuple(mag_b_uT)))
        while self._mag and self._mag[0][0] < t_s - self.window_s:
            self._mag.popleft()

    def add_fix(self, t_s: float, speed_m_s: float):
        """A GPS fix's speed at its own time."""
        if t_s >= self._fix_t_s:
            self._fix_t_s, self._fix_speed_m_s = t_s, speed_m_s

    def motion(self, t_s: float, since_s: float | None = None) -> str | None:
        """Why the vehicle moves within the window ending at ``t_s``, or None
        when nothing says so.  ``since_s``: a fix counts only from then on
        (default: the window's start).  The field is judged at most every
        ``JUDGE_FIELD_EVERY_S``."""
        since_s = t_s - self.window_s if since_s is None else since_s
        if self._fix_t_s >= since_s and self._fix_speed_m_s > self.settings.speed_m_s:
            return f"GPS speed {self._fix_speed_m_s:.2f} m/s"
        if t_s - self._field_t_s >= self.JUDGE_FIELD_EVERY_S:
            self._field_t_s = t_s
            window = RestWindow(self.settings)
            window.mag = [(t, m) for t, m in self._mag if t >= t_s - self.window_s]
            turn = window.field_turn_rad()
            self._field_why = (f"the field turned {math.degrees(turn[0]):.2f} deg in the body"
                               if turn is not None and turn[0] > turn[1] else None)
        return self._field_why

    JUDGE_FIELD_EVERY_S = 0.05

    def clear(self):
        self._mag.clear()
        self._fix_t_s = -math.inf
        self._field_t_s = -math.inf
        self._field_why = None
