"""Pieces shared by both attitude cores: time guard, start-up at rest, output.

A core is pure (``shared.core``): it takes validated message dicts
(``imu``, and for eskf ``gps``, ``nav`` and ``heading``), never reads a
clock, and fills a ``shared.core.Result``.  A sample it cannot use raises
``SampleRejected`` inside the core, which drops it with the reason.
"""

from __future__ import annotations

import math

from .settings import AttitudeSettings


class SampleRejected(ValueError):
    """An IMU sample the core dropped (out of order, dt out of bounds)."""


class TimeGuard:
    """Rejects out-of-order samples and steps out of ``[dt_min_s, dt_max_s]``.

    After a gap longer than ``dt_max_s`` the sample is dropped but its time
    becomes the new base, so the stream resumes with the next sample instead
    of being rejected forever.
    """

    __slots__ = ("dt_min_s", "dt_max_s", "t_s")

    def __init__(self, settings: AttitudeSettings):
        self.dt_min_s = settings.dt_min_s
        self.dt_max_s = settings.dt_max_s
        self.t_s: float | None = None

    def restart(self):
        """Forget the last sample's time (the clock jumped): the next one starts again."""
        self.t_s = None

    def step(self, t_s: float) -> float | None:
        """dt (s) since the last accepted sample; None for the first one."""
        last = self.t_s
        if last is None:
            self.t_s = t_s
            return None
        dt = t_s - last
        if dt <= 0.0:
            raise SampleRejected(f"imu t not increasing (dt {dt:.6f} s)")
        if dt < self.dt_min_s:
            raise SampleRejected(f"imu dt {dt:.6f} s below {self.dt_min_s} s")
        self.t_s = t_s
        if dt > self.dt_max_s:
            raise SampleRejected(f"imu gap {dt:.3f} s above {self.dt_max_s} s: time base restarted")
        return dt


class RestAverage:
    """Running mean of accelerometer and gyro while the vehicle is at rest.

    A sample whose specific force is farther than ``rest_acc_tol_m_s2`` from
    the running mean shows the vehicle is moving: the average starts again
    from that sample.  (Not ``|f|`` against g: the ADXL345's z offset alone
    may reach 250 mg.)
    """

    __slots__ = ("need", "tol_m_s2", "n", "acc_sum", "gyr_sum")

    def __init__(self, settings: AttitudeSettings):
        self.need = settings.rest_samples
        self.tol_m_s2 = settings.rest_acc_tol_m_s2
        self.n = 0
        self.acc_sum = [0.0, 0.0, 0.0]
        self.gyr_sum = [0.0, 0.0, 0.0]

    def add(self, acc_b_m_s2, gyr_b_rad_s) -> bool:
        """Add a sample; True once ``rest_samples`` are in."""
        if self.n:
            dx, dy, dz = (a - s / self.n for a, s in zip(acc_b_m_s2, self.acc_sum))
            if math.sqrt(dx * dx + dy * dy + dz * dz) > self.tol_m_s2:
                self.n = 0
                self.acc_sum = [0.0, 0.0, 0.0]
                self.gyr_sum = [0.0, 0.0, 0.0]
        self.n += 1
        for i in range(3):
            self.acc_sum[i] += acc_b_m_s2[i]
            self.gyr_sum[i] += gyr_b_rad_s[i]
        return self.n >= self.need

    def acc_mean_b_m_s2(self) -> list[float]:
        return [s / max(self.n, 1) for s in self.acc_sum]

    def gyr_mean_b_rad_s(self) -> list[float]:
        return [s / max(self.n, 1) for s in self.gyr_sum]


def attitude_message(imu: dict, roll: float, pitch: float, yaw: float, q, std, gyro_bias,
                     aligned: bool) -> dict:
    """An ``attitude`` message for the IMU sample ``imu`` (t, src_ns, seq copied).

    ``aligned`` (project extension) is False during start-up at rest.
    """
    return {"v": 1, "t": imu["t"], "src_ns": imu["src_ns"], "seq": imu["seq"],
            "roll": roll, "pitch": pitch, "yaw": yaw, "q": list(q), "std": list(std),
            "gyro_bias": list(gyro_bias), "aligned": aligned}
