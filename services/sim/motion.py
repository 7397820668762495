"""Smooth analytic motion: the building blocks of the simulator's scenarios.

``Schedule`` is a channel (speed, course rate, climb rate, vibration
envelope) through knots joined by a septic smoothstep (value, rate,
acceleration and jerk continuous), ``Plan`` builds the knots of several
channels along one timeline, ``Vibration`` is sinusoidal vibration under an
envelope, and ``coordinated_roll_pitch`` the attitude of a vehicle whose
thrust carries its acceleration (a helicopter or multirotor in coordinated
flight).
"""

from __future__ import annotations

import math

import numpy as np

from shared import G0_M_S2


def _smoothstep(u):
    """Septic smoothstep on [0, 1] and its derivative and integral from 0."""
    u = np.clip(u, 0.0, 1.0)
    u2 = u * u
    u4 = u2 * u2
    s = u4 * (35.0 - 84.0 * u + 70.0 * u2 - 20.0 * u2 * u)
    ds = 140.0 * u2 * u * (1.0 - u) ** 3
    integral = u4 * u * (7.0 - 14.0 * u + 10.0 * u2 - 2.5 * u2 * u)
    return s, ds, integral


class Schedule:
    """x(t) through knots (t_i, x_i): a smoothstep between successive knots,
    held constant before the first and after the last.

    ``value``, ``rate`` and ``integral`` (from t = 0) are exact and vectorised.
    """

    def __init__(self, knots: list[tuple[float, float]]):
        knots = sorted(knots) if knots else [(0.0, 0.0)]
        self.t = np.array([k[0] for k in knots], dtype=float)
        self.x = np.array([k[1] for k in knots], dtype=float)
        span = np.diff(self.t)
        # integral from t[0] to each knot (each segment's mean is the knots' mean)
        self._cum = np.concatenate([[0.0], np.cumsum(span * 0.5 * (self.x[:-1] + self.x[1:]))])
        self._offset = self._integral_from_first(np.array([0.0]))[0]

    def _segment(self, t):
        i = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, max(len(self.t) - 2, 0))
        if len(self.t) == 1:
            return i, np.zeros_like(t), np.ones_like(t), np.zeros_like(t)
        span = self.t[i + 1] - self.t[i]
        u = (t - self.t[i]) / span
        return i, u, span, self.x[i + 1] - self.x[i]

    def value(self, t):
        i, u, _, dx = self._segment(t)
        return self.x[i] + dx * _smoothstep(u)[0]

    def rate(self, t):
        i, u, span, dx = self._segment(t)
        return dx * _smoothstep(u)[1] / span

    def _integral_from_first(self, t):
        t = np.asarray(t, dtype=float)
        if len(self.t) == 1:
            return self.x[0] * (t - self.t[0])
        i, u, span, dx = self._segment(t)
        inside = np.clip(u, 0.0, 1.0)
        out = self._cum[i] + span * (self.x[i] * inside + dx * _smoothstep(u)[2])
        before = t < self.t[0]
        after = t > self.t[-1]
        out = np.where(before, self.x[0] * (t - self.t[0]), out)
        return np.where(after, self._cum[-1] + self.x[-1] * (t - self.t[-1]), out)

    def integral(self, t):
        return self._integral_from_first(t) - self._offset


class Plan:
    """Builds knots for named channels along one timeline.

    ``ramp(duration_s, **targets)`` moves the named channels to their
    targets over the duration (the others hold); ``hold(duration_s)``.
    """

    def __init__(self, **initial: float):
        self.t_s = 0.0
        self.now = dict(initial)
        self.knots = {name: [] for name in initial}

    def hold(self, duration_s: float):
        self.t_s += duration_s

    def ramp(self, duration_s: float, **targets: float):
        for name, target in targets.items():
            if target != self.now[name]:
                self.knots[name] += [(self.t_s, self.now[name]), (self.t_s + duration_s, target)]
                self.now[name] = target
        self.t_s += duration_s

    def turn(self, angle_rad: float, rate_rad_s: float, ramp_s: float = 2.0):
        """Change the ``turn`` channel (course rate) so the course turns by
        ``angle_rad`` at a peak ``rate_rad_s``: ramp in, hold, ramp out."""
        rate = math.copysign(abs(rate_rad_s), angle_rad)
        hold_s = abs(angle_rad) / abs(rate_rad_s) - ramp_s  # each ramp turns rate * ramp_s / 2
        if hold_s < 0:
            raise ValueError("turn too small for its ramps")
        self.ramp(ramp_s, turn=rate)
        self.hold(hold_s)
        self.ramp(ramp_s, turn=0.0)

    def schedule(self, name: str) -> Schedule:
        knots = self.knots[name] or [(0.0, self.now[name])]
        # drop duplicate knots where one ramp ends as the next begins
        unique = {}
        for t, x in knots:
            unique[t] = x
        return Schedule(sorted(unique.items()))


class Vibration:
    """Sinusoidal vibration scaled by an envelope schedule in [0, 1].

    accel_m_s2 / angle_rad: (3,) amplitude vectors per tone (NED linear,
    body angular); freqs_hz per tone; phases drawn from ``rng``.
    """

    def __init__(self, envelope: Schedule, freqs_hz, accel_m_s2, angle_rad, rng):
        self.env = envelope
        self.w = 2.0 * math.pi * np.asarray(freqs_hz, dtype=float)
        self.disp_m = np.asarray(accel_m_s2, dtype=float) / (self.w ** 2)[:, None]
        self.angle_rad = np.asarray(angle_rad, dtype=float)
        self.phase = rng.uniform(0.0, 2.0 * math.pi, size=(len(self.w), 3))

    def _tones(self, t, amp):
        arg = self.w[None, :, None] * t[:, None, None] + self.phase[None]
        return (amp[None] * np.sin(arg)).sum(axis=1), (amp[None] * self.w[None, :, None]
                                                       * np.cos(arg)).sum(axis=1)

    def linear(self, t):
        """(displacement (M, 3) m, velocity (M, 3) m/s) in NED."""
        e, de = self.env.value(t)[:, None], self.env.rate(t)[:, None]
        s, ds = self._tones(t, self.disp_m)
        return e * s, de * s + e * ds

    def angular(self, t):
        """Body rotation vectors (M, 3) rad."""
        return self.env.value(t)[:, None] * self._tones(t, self.angle_rad)[0]


def duration_samples(plan_end_s: float, imu_rate_hz: float) -> int:
    return int(math.floor(plan_end_s * imu_rate_hz + 1e-9)) + 1


def coordinated_roll_pitch(course_rad, speed_m_s, speed_rate_m_s2, course_rate_rad_s,
                           climb_rate_m_s2):
    """Roll and pitch (M,) rad of coordinated flight: body z along -(a - g),
    yaw = course (Z-Y-X Euler), for a horizontal speed along the course and
    a down velocity whose rate is ``climb_rate_m_s2``; all (M,) arrays."""
    c, v, dv, dc = course_rad, speed_m_s, speed_rate_m_s2, course_rate_rad_s
    acc = np.stack([dv * np.cos(c) - v * dc * np.sin(c), dv * np.sin(c) + v * dc * np.cos(c),
                    climb_rate_m_s2], axis=-1)
    z_n = -(acc - np.array([0.0, 0.0, G0_M_S2]))
    z_n /= np.linalg.norm(z_n, axis=-1, keepdims=True)
    # u = Rz(-yaw) z_n = [cos(roll) sin(pitch), -sin(roll), cos(roll) cos(pitch)]
    ux = np.cos(c) * z_n[:, 0] + np.sin(c) * z_n[:, 1]
    uy = -np.sin(c) * z_n[:, 0] + np.cos(c) * z_n[:, 1]
    return np.arcsin(-uy), np.arctan2(ux, z_n[:, 2])
