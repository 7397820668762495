"""Seed attitude core: the thesis's method, to compare with and reproduce it.

Thesis (2013) sec. 3.1 and 1.4, mapped onto the project's frames (FRD body,
NED, ``f_b = [0, 0, -g]`` level at rest, exactly the thesis's "z reads -1 g"):

1. Static calibration (fig. 3.2): the mean of the first ``rest_samples``
   samples at rest is each axis's bias and is subtracted; the accelerometer's
   z axis keeps its -1 g (bias_z = mean_z + g).
2. LWMA (eq. 3.1), N = ``lwma_samples``, newest weighted most
   (weights N, N-1, ..., 1), on each calibrated accelerometer axis, in g.
3. Euler kinematics (eq. 2.14) integrated with classic RK4 (eqs. 3.2-3.7),
   the gyro rate held over the sample interval.
4. EKF (eqs. 3.8-3.13): state ``x = [roll, pitch, yaw]``, input ``u = [p, q, r]``,
   ``F = df/dx`` (3.9), ``G = df/du`` (3.10), ``Q = diag(gyro biases^2)``
   (3.12), ``R = diag(accelerometer biases^2)`` in g^2 (3.13).

Readings of the thesis that its text leaves open, stated here once:

* The observation.  The text names the LWMA angles as ``z``, but its ``H``
  (3.11) is the Jacobian of ``h(x) = [sin(pitch), sin(roll),
  cos(pitch) cos(roll)]`` and its ``R`` has the three accelerometer axes: the
  observation is the LWMA accelerometer in g, ``z = [a_x, -a_y, -a_z]`` in our
  FRD (level: ``[0, 0, 1]``).  Its first two rows are what "pitch and roll
  from asin of the averaged x and y" inverts (thesis sec. 3.1.1; note the
  thesis's roll model ignores cos(pitch)).
* The printed ``F`` (3.9) has a typo in row 2 (``-q + sin(roll)``); the
  Jacobian of eq. 2.14 is ``-q sin(roll) - r cos(roll)``, used here.
* Discretisation (the thesis gives none): ``Phi = I + F dt`` and the input
  noise enters as ``G Q G^T dt^2`` (one sample of gyro error ``sqrt(Q)``).
* Start: the static calibration makes the platform level by definition, so
  the state starts at zero with ``P = 0``.  Yaw has no observation (H's third
  column is zero) and drifts with the gyro, as in the thesis.

Singular at pitch +-90 deg (tan, sec): the thesis's own limit (chapter 6).
The EKF here uses numpy and ``shared.kalman`` (Joseph form).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from shared import G0_M_S2, kalman
from shared.aiding import diag_record
from shared.core import Core, Result
from shared.frames import wrap_pi
from shared.schedule import Inputs

from .common import RestAverage, SampleRejected, TimeGuard, attitude_message
from .rotations import euler_quat
from .settings import AttitudeSettings


def euler_rates(x, u) -> np.ndarray:
    """Eq. 2.14: d[roll, pitch, yaw]/dt from body rates u = [p, q, r] (rad/s)."""
    phi, theta = x[0], x[1]
    p, q, r = u
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([p + (q * sf + r * cf) * tt, q * cf - r * sf, (q * sf + r * cf) / ct])


def rk4_step(x, u, h: float) -> np.ndarray:
    """Eqs. 3.2-3.7: classic RK4 of eq. 2.14 over one sample, input held."""
    k1 = euler_rates(x, u)
    k2 = euler_rates(x + 0.5 * h * k1, u)
    k3 = euler_rates(x + 0.5 * h * k2, u)
    k4 = euler_rates(x + h * k3, u)
    return x + (k1 + 2.0 * k2 + 2.0 * k3 + k4) * (h / 6.0)


def jacobian_F(x, u) -> np.ndarray:
    """Eq. 3.9 (row 2 corrected, see module docstring): d(eq. 2.14)/dx, (3, 3)."""
    phi, theta = x[0], x[1]
    _, q, r = u
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([
        [(q * cf - r * sf) * tt, (q * sf + r * cf) / ct ** 2, 0.0],
        [-q * sf - r * cf, 0.0, 0.0],
        [(q * cf - r * sf) / ct, (q * sf + r * cf) * math.sin(theta) / ct ** 2, 0.0],
    ])


def jacobian_G(x) -> np.ndarray:
    """Eq. 3.10: d(eq. 2.14)/du, (3, 3)."""
    phi, theta = x[0], x[1]
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def observation(x) -> np.ndarray:
    """h(x) whose Jacobian is eq. 3.11: accelerometer in g, thesis signs."""
    phi, theta = x[0], x[1]
    return np.array([math.sin(theta), math.sin(phi), math.cos(theta) * math.cos(phi)])


def jacobian_H(x) -> np.ndarray:
    """Eq. 3.11, (3, 3)."""
    phi, theta = x[0], x[1]
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return np.array([[0.0, ct, 0.0], [cf, 0.0, 0.0], [-sf * ct, -cf * st, 0.0]])


def lwma(buf) -> float:
    """Eq. 3.1 over ``buf`` (newest first): weights N, N-1, ..., 1."""
    n = len(buf)
    return sum(z * (n - i) for i, z in enumerate(buf)) / (n * (n + 1) / 2)


class SeedCore(Core):
    """The thesis's attitude method (see the module docstring): ``imu`` in,
    ``attitude`` and a ``diag`` per correction out."""

    inputs = Inputs(drive="imu")
    outputs = ("attitude", "diag")

    def __init__(self, settings: AttitudeSettings):
        self.settings = settings
        self._time = TimeGuard(settings)
        self._rest = RestAverage(settings)
        self.aligned = False
        self.gyr_bias_b_rad_s = np.zeros(3)
        self.acc_bias_b_m_s2 = np.zeros(3)
        self._bufs = tuple(deque(maxlen=settings.lwma_samples) for _ in range(3))
        self.x = np.zeros(3)
        self.P = np.zeros((3, 3))
        self.Q = np.zeros((3, 3))
        self.R = np.zeros((3, 3))

    def on_time_reset(self, msg: dict, res: Result):
        self._time.restart()

    def on_imu(self, imu: dict, res: Result):
        try:
            dt = self._time.step(imu["t"])
        except SampleRejected as exc:
            res.drop(str(exc))
            return
        acc = imu["acc"]
        gyr = imu["gyr"]
        if not self.aligned:
            res.emit("attitude", self._calibrate(imu, acc, gyr))
            return
        if dt is None:  # the first sample after a time reset: nothing to integrate over
            dt = 0.0
        # Thesis fig. 3.3: subtract the bias, accelerometer in g; map FRD
        # specific force onto the thesis's observation signs.
        a_g = (np.asarray(acc) - self.acc_bias_b_m_s2) / G0_M_S2
        for buf, value in zip(self._bufs, (a_g[0], -a_g[1], -a_g[2])):
            buf.appendleft(value)
        z = np.array([lwma(b) for b in self._bufs])
        u = np.asarray(gyr) - self.gyr_bias_b_rad_s
        # Prediction (thesis fig. 3.7): RK4 for the state, Jacobians for P.
        Phi = np.eye(3) + jacobian_F(self.x, u) * dt
        Gd = jacobian_G(self.x) * dt
        self.x = rk4_step(self.x, u, dt)
        self.P = kalman.symmetrise(Phi @ self.P @ Phi.T + Gd @ self.Q @ Gd.T)
        # Correction with the LWMA accelerometer (eqs. 1.4, 1.5, 3.11, 3.13).
        H = jacobian_H(self.x)
        innov = observation(self.x) - z
        S = kalman.innovation_covariance(self.P, H, self.R)
        K = kalman.gain(self.P, H, S)
        ratio = kalman.test_ratio(innov, S, self.settings.gate_chi2)
        self.x = self.x - K @ innov
        self.P = kalman.joseph_update(self.P, K, H, self.R)
        self.x[0] = wrap_pi(self.x[0])
        self.x[2] = wrap_pi(self.x[2])
        roll, pitch, yaw = (float(v) for v in self.x)
        std = np.sqrt(np.maximum(np.diag(self.P), 0.0))
        res.emit("attitude", attitude_message(imu, roll, pitch, yaw, euler_quat(roll, pitch, yaw),
                                              std.tolist(), self.gyr_bias_b_rad_s.tolist(), True))
        res.emit("diag", diag_record(imu["t"], imu["src_ns"], "acc", innov.tolist(),
                                     np.diag(S).tolist(), ratio, True, None))

    def _calibrate(self, imu: dict, acc, gyr) -> dict:
        """Fig. 3.2: average the samples at rest; publish level until done."""
        if self._rest.add(acc, gyr):
            s = self.settings
            self.aligned = True
            self.gyr_bias_b_rad_s = np.array(self._rest.gyr_mean_b_rad_s())
            acc_mean = np.array(self._rest.acc_mean_b_m_s2())
            self.acc_bias_b_m_s2 = acc_mean - np.array([0.0, 0.0, -G0_M_S2])
            gb = np.maximum(np.abs(self.gyr_bias_b_rad_s), s.seed_gyr_bias_floor_rad_s)
            ab = np.maximum(np.abs(self.acc_bias_b_m_s2) / G0_M_S2, s.seed_acc_bias_floor_g)
            self.Q = np.diag(gb ** 2)  # eq. 3.12
            self.R = np.diag(ab ** 2)  # eq. 3.13, g^2
        std = 0.0 if self.aligned else math.pi  # level by definition once calibrated
        return attitude_message(imu, 0.0, 0.0, 0.0, (1.0, 0.0, 0.0, 0.0), (std, std, std),
                                self.gyr_bias_b_rad_s.tolist(), self.aligned)
