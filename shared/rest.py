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
    mag_turn_rad: largest angle the field turns through in the body over the window
        (the mean directions of its first and last quarter), or four sigma of
        that angle's noise when more.
    gyr_known_bias_rad_s: largest distance of the gyro mean from a known bias.
    speed_m_s: largest GPS speed.
    """

    window_s: float = 1.0
    acc_std_m_s2: float = 0.3
    gyr_std_rad_s: float = math.radians(1.0)
    mag_turn_rad: float = math.radians(0.5)
    gyr_known_bias_rad_s: float = math.radians(0.5)
    speed_m_s: float = 0.3

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if not value > 0.0:
                raise ValueError(f"{name} must be > 0")


class RestWindow:
    """Running sums over one window of IMU samples (and its field samples);
    ``verdict`` judges the window, ``clear`` starts the next one."""

    __slots__ = ("settings", "t0", "n", "acc", "acc2", "gyr", "gyr2", "mag", "speed_max")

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
        self.mag: list = []  # (t, field (3,)) of the window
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
            self.mag.append((t, mag_b_uT))

    def add_speed(self, speed_m_s: float):
        self.speed_max = speed_m_s if self.speed_max is None else max(self.speed_max, speed_m_s)

    def full(self, t: float) -> bool:
        return self.t0 is not None and t - self.t0 >= self.settings.window_s

    def mean_acc(self) -> tuple[float, float, float]:
        return tuple(a / max(self.n, 1) for a in self.acc)

    def mean_gyr(self) -> tuple[float, float, float]:
        return tuple(w / max(self.n, 1) for w in self.gyr)

    def field_ends(self) -> tuple[tuple, float, tuple, float, float] | None:
        """(mean field of the window's first quarter, its mid time, the same of its
        last quarter, the 1-sigma noise of the angle between the two, rad), or
        None without enough field samples.  The noise comes from the
        sample-to-sample differences, which a turn hardly moves (5 deg/s at
        75 Hz: 0.07 deg a step)."""
        mag = self.mag
        if len(mag) < 8:
            return None
        t0, t1 = mag[0][0], mag[-1][0]
        q = 0.25 * (t1 - t0)
        first = [m for t, m in mag if t <= t0 + q]
        last = [m for t, m in mag if t >= t1 - q]
        u = tuple(sum(c) / len(first) for c in zip(*first))
        v = tuple(sum(c) / len(last) for c in zip(*last))
        diff2 = [sum((a - b) ** 2 for a, b in zip(m1, m0))
                 for (_, m0), (_, m1) in zip(mag, mag[1:])]
        noise_uT = math.sqrt(sum(diff2) / len(diff2) / 6.0)  # per axis: var(d) = 2 var(m)
        norm = math.sqrt(sum(x * x for x in u)) or 1.0
        sigma = noise_uT / norm * math.sqrt(1.0 / len(first) + 1.0 / len(last))
        return u, t0 + 0.5 * q, v, t1 - 0.5 * q, sigma

    def field_turn_rad(self) -> tuple[float, float] | None:
        """(angle the field turned through in the body over the window, the
        largest such angle that is not yet a turn), or None without field."""
        ends = self.field_ends()
        if ends is None:
            return None
        u, _, v, _, sigma = ends
        return _angle(u, v), max(self.settings.mag_turn_rad, 4.0 * sigma)

    def verdict(self, known_bias_rad_s=None) -> tuple[str, str]:
        """(REST, MOTION or AMBIGUOUS, the reason in words)."""
        s, n = self.settings, max(self.n, 1)
        acc_std = max(_spread(a, q, n) for a, q in zip(self.acc, self.acc2))
        if acc_std > s.acc_std_m_s2:
            return MOTION, f"specific force spread {acc_std:.2f} m/s^2"
        gyr_std = max(_spread(w, q, n) for w, q in zip(self.gyr, self.gyr2))
        if gyr_std > s.gyr_std_rad_s:
            return MOTION, f"body rate spread {math.degrees(gyr_std):.2f} deg/s"
        if self.speed_max is not None and self.speed_max > s.speed_m_s:
            return MOTION, f"GPS speed {self.speed_max:.2f} m/s"
        evidence = []
        field = self.field_turn_rad()
        if field is not None:
            turn, limit = field
            if turn > limit:
                return MOTION, f"the field turned {math.degrees(turn):.2f} deg in the body"
            evidence.append("field fixed in the body")
        if known_bias_rad_s is not None:
            off = math.dist(self.mean_gyr(), known_bias_rad_s)
            if off > s.gyr_known_bias_rad_s:
                return MOTION, f"body rate {math.degrees(off):.2f} deg/s off the known bias"
            evidence.append("body rate at the known bias")
        if not evidence:
            return AMBIGUOUS, "quiet, but nothing tells rest from a steady turn"
        return REST, "; ".join(evidence)


def _spread(total: float, total_sq: float, n: int) -> float:
    return math.sqrt(max(total_sq / n - (total / n) ** 2, 0.0))


def _angle(u, v) -> float:
    nu, nv = math.sqrt(sum(x * x for x in u)), math.sqrt(sum(x * x for x in v))
    if nu <= 0.0 or nv <= 0.0:
        return 0.0
    c = sum(a * b for a, b in zip(u, v)) / (nu * nv)
    return math.acos(max(-1.0, min(1.0, c)))


class RestSegment:
    """Consecutive windows at rest, and how slow a turn they could have missed.

    One window's field test cannot see a turn slower than its angle limit
    over the window (0.5 deg in 0.75 s: 0.7 deg/s), so what is learnt from
    one window alone is no better than that.  Over a rest of many windows
    the field is compared from the first window to the latest: the longer
    the rest, the slower the slowest turn it would have shown.
    ``extend`` takes each window judged at rest and returns the 1-sigma bound
    on a body rate the segment cannot tell from rest (its limit taken as
    2 sigma); ``clear`` ends the segment.
    """

    __slots__ = ("settings", "u", "t_u")

    def __init__(self, settings: RestSettings):
        self.settings = settings
        self.clear()

    def clear(self):
        self.u: tuple | None = None  # the field of the segment's first quarter window
        self.t_u = 0.0

    def extend(self, window: RestWindow) -> float:
        s = self.settings
        ends = window.field_ends()
        if ends is None:  # only the gyro against a known bias said rest
            self.clear()
            return 0.5 * s.gyr_known_bias_rad_s
        u, t_u, v, t_v, sigma = ends
        limit = max(s.mag_turn_rad, 4.0 * sigma)
        if self.u is None or _angle(self.u, v) > limit:
            self.u, self.t_u = u, t_u  # a new segment starts with this window
        return 0.5 * limit / max(t_v - self.t_u, 1e-3)
