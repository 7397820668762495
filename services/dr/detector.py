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
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np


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
        self.reset()

    def step(self, f_b_m_s2: np.ndarray, acc_n_m_s2: np.ndarray, bias_n_m_s2: np.ndarray,
             gyr_b_rad_s: np.ndarray, acc_tol_m_s2: float = 0.0) -> bool:
        """Add one sample; True when the whole window is at rest.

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
        if len(self._a_n) > self.mean_window:
            self._sum_a_new -= self._a_n[-1 - self.mean_window]
        if len(self._f_norm) > self.window:
            f_old = self._f_norm.popleft()
            self._sum_f -= f_old
            self._sum_f2 -= f_old * f_old
            self._sum_w2 -= self._w2.popleft()
            self._sum_a -= self._a_n.popleft()
        n = len(self._f_norm)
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
        self.acc_std = self.acc_change = self.acc_mean = self.gyr_rms = float("nan")
