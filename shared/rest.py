"""Is the vehicle at rest?  Decided from all the evidence, never from one sensor's quiet.

What is learnt at rest (gyro bias, level, accelerometer bias, zero-velocity
updates) is wrong by exactly the motion whenever a motion is taken for rest.
A turn in place at a constant rate is the case that matters: level, no
vibration, constant specific force and a constant gyro reading, so an
accelerometer test passes and the gyro's spread is its noise; and the
ITG-3200's zero-rate offset can be tens of deg/s, so its mean alone says
nothing either.  What gives the turn away:

* the magnetometer: at rest the field is fixed in the body; turning, its
  direction in the body turns with the vehicle (whatever the hard and soft
  iron: a rotation moves the raw reading too);
* the gyro mean against a bias already known (from an earlier rest or the
  state file), when there is one;
* GPS speed, when there is a fix.

``RestWindow`` collects a window of samples and says ``REST`` only when the
accelerometer and gyro are quiet and at least one of the first two says so
(and no evidence says motion), ``MOTION`` when anything says so, and
``AMBIGUOUS`` when the quiet sensors are all there is: then nothing learnt
at rest may be tightened.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

REST, MOTION, AMBIGUOUS = "rest", "motion", "ambiguous"


@dataclass(frozen=True)
class RestSettings:
    """Thresholds of the rest test (every estimator that learns at rest uses them).

    window_s: length of the window judged at once (s).
    acc_std_m_s2: largest spread (rms about the mean, per axis) of the specific force.
    gyr_std_rad_s: largest spread of the body rate (the gyro's noise is well below).
    mag_turn_rad: largest angle the field turns through in the body over the window.
    gyr_known_bias_rad_s: largest distance of the gyro mean from a known bias.
    speed_m_s: largest GPS speed.
    """

    window_s: float = 1.0
    acc_std_m_s2: float = 0.3
    gyr_std_rad_s: float = math.radians(1.0)
    mag_turn_rad: float = math.radians(2.0)
    gyr_known_bias_rad_s: float = math.radians(0.5)
    speed_m_s: float = 0.3

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if not value > 0.0:
                raise ValueError(f"{name} must be > 0")


class RestWindow:
    """Running sums over one window of IMU samples (and the magnetometer's first
    and last direction in it); ``verdict`` judges the window, ``clear`` starts
    the next one."""

    __slots__ = ("settings", "t0", "n", "acc", "acc2", "gyr", "gyr2", "mag_first", "mag_last",
                 "speed_max")

    def __init__(self, settings: RestSettings):
        self.settings = settings
        self.clear()

    def clear(self):
        self.t0: float | None = None
        self.n = 0
        self.acc = [0.0, 0.0, 0.0]
        self.acc2 = [0.0, 0.0, 0.0]
        self.gyr = [0.0, 0.0, 0.0]
        self.gyr2 = [0.0, 0.0, 0.0]
        self.mag_first = self.mag_last = None
        self.speed_max: float | None = None

    def add(self, t: float, acc_b_m_s2, gyr_b_rad_s, mag_b_uT=None):
        if self.t0 is None:
            self.t0 = t
        self.n += 1
        for i in range(3):
            a, w = acc_b_m_s2[i], gyr_b_rad_s[i]
            self.acc[i] += a
            self.acc2[i] += a * a
            self.gyr[i] += w
            self.gyr2[i] += w * w
        if mag_b_uT is not None:
            if self.mag_first is None:
                self.mag_first = tuple(mag_b_uT)
            self.mag_last = tuple(mag_b_uT)

    def add_speed(self, speed_m_s: float):
        self.speed_max = speed_m_s if self.speed_max is None else max(self.speed_max, speed_m_s)

    def full(self, t: float) -> bool:
        return self.t0 is not None and t - self.t0 >= self.settings.window_s

    def mean_acc(self) -> tuple[float, float, float]:
        return tuple(a / max(self.n, 1) for a in self.acc)

    def mean_gyr(self) -> tuple[float, float, float]:
        return tuple(w / max(self.n, 1) for w in self.gyr)

    def verdict(self, known_bias_rad_s=None) -> tuple[str, str]:
        """(REST, MOTION or AMBIGUOUS, the reason in words)."""
        s, n = self.settings, max(self.n, 1)
        acc_std = max(math.sqrt(max(q / n - (a / n) ** 2, 0.0)) for a, q in zip(self.acc, self.acc2))
        if acc_std > s.acc_std_m_s2:
            return MOTION, f"specific force spread {acc_std:.2f} m/s^2"
        gyr_std = max(math.sqrt(max(q / n - (w / n) ** 2, 0.0)) for w, q in zip(self.gyr, self.gyr2))
        if gyr_std > s.gyr_std_rad_s:
            return MOTION, f"body rate spread {math.degrees(gyr_std):.2f} deg/s"
        if self.speed_max is not None and self.speed_max > s.speed_m_s:
            return MOTION, f"GPS speed {self.speed_max:.2f} m/s"
        evidence = []
        if self.mag_first is not None and self.mag_last is not None:
            turn = _angle(self.mag_first, self.mag_last)
            if turn > s.mag_turn_rad:
                return MOTION, f"the field turned {math.degrees(turn):.1f} deg in the body"
            evidence.append("field fixed in the body")
        if known_bias_rad_s is not None:
            off = math.dist(self.mean_gyr(), known_bias_rad_s)
            if off > s.gyr_known_bias_rad_s:
                return MOTION, f"body rate {math.degrees(off):.2f} deg/s off the known bias"
            evidence.append("body rate at the known bias")
        if not evidence:
            return AMBIGUOUS, "quiet, but nothing tells rest from a steady turn"
        return REST, "; ".join(evidence)


def _angle(u, v) -> float:
    nu, nv = math.sqrt(sum(x * x for x in u)), math.sqrt(sum(x * x for x in v))
    if nu <= 0.0 or nv <= 0.0:
        return 0.0
    c = sum(a * b for a, b in zip(u, v)) / (nu * nv)
    return math.acos(max(-1.0, min(1.0, c)))
