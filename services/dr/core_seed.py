"""The thesis's dead reckoning as a core of its own (seed mode; thesis fig 3.2, section 5.4).

Static calibration first (fig 3.2): for ``seed_calibration_s`` from the
start the accelerometer's reading less what gravity gives at the attitude
is averaged: that is the bias, subtracted from then on.  Then, per NED axis,
on the gravity-free acceleration:

1. a 2nd-order Butterworth low-pass on acceleration (fig 5.15);
2. rectangle-rule integration to velocity (fig 5.16);
3. a 2nd-order Butterworth high-pass on velocity plus a hysteresis band that
   snaps velocity to zero inside +-0.01 m/s (fig 5.17; the thesis writes the
   band in m/s^2, but it is applied to velocity);
4. the sign rule: at the start of a movement the sign of velocity is taken;
   a flip of sign shorter than 3 samples is a braking spike and its sign is
   corrected, a longer one is a reversal of motion (fig 5.18);
5. rectangle-rule integration to position (fig 5.19).

The Butterworth coefficients come from ``butterworth2``, a 2nd-order
bilinear transform of our own: scipy stays a dev-only dependency (it is the
oracle in the tests) and ten lines of textbook algebra are easier to audit
than a heavy runtime import for two biquads.
"""

from __future__ import annotations

import math

import numpy as np

from services.dr.base import DrBase
from services.dr.mechanisation import G_N_M_S2, gravity_free_acc_n
from services.dr.settings import DrSettings
from shared.core import Result


def butterworth2(cutoff_hz: float, rate_hz: float, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """2nd-order Butterworth biquad by the bilinear transform with pre-warping.

    H(s) = wc^2 / (s^2 + sqrt(2) wc s + wc^2) (low-pass) or s^2 / (...)
    (high-pass), s = 2 fs (1 - z^-1) / (1 + z^-1), wc pre-warped so that the
    digital -3 dB point is exactly ``cutoff_hz`` (Oppenheim & Schafer 7.1.2).

    Returns
    -------
    b, a : (3,) arrays
        Numerator and denominator in z^-1, ``a[0] == 1``.
    """
    if not 0 < cutoff_hz < 0.5 * rate_hz:
        raise ValueError("cutoff must be between 0 and half the sample rate")
    k = math.tan(math.pi * cutoff_hz / rate_hz)
    a0 = 1.0 + math.sqrt(2.0) * k + k * k
    a = np.array([1.0, 2.0 * (k * k - 1.0) / a0, (1.0 - math.sqrt(2.0) * k + k * k) / a0])
    if kind == "lowpass":
        b = np.array([k * k, 2.0 * k * k, k * k]) / a0
    elif kind == "highpass":
        b = np.array([1.0, -2.0, 1.0]) / a0
    else:
        raise ValueError(f"kind must be lowpass or highpass, not {kind!r}")
    return b, a


class Biquad:
    """Direct form II transposed biquad over a vector of independent channels."""

    def __init__(self, b: np.ndarray, a: np.ndarray, channels: int = 3):
        self.b, self.a = b, a
        self.z = np.zeros((2, channels))

    def step(self, x: np.ndarray) -> np.ndarray:
        y = self.b[0] * x + self.z[0]
        self.z[0] = self.b[1] * x - self.a[1] * y + self.z[1]
        self.z[1] = self.b[2] * x - self.a[2] * y
        return y


class HysteresisBand:
    """Thesis fig 5.17: snap velocity to zero near zero, with hysteresis.

    An axis snaps to zero once inside +-``band``; a snapped axis is released
    only above +-``release`` (>= band), so noise around the edge does not
    make the output chatter.  Starts snapped (at rest).
    """

    def __init__(self, band: float, release: float, channels: int = 3):
        self.band, self.release = band, release
        self.snapped = np.ones(channels, dtype=bool)

    def step(self, v: np.ndarray) -> np.ndarray:
        limit = np.where(self.snapped, self.release, self.band)
        self.snapped = np.abs(v) <= limit
        return np.where(self.snapped, 0.0, v)


class SignRule:
    """Thesis fig 5.18: undo sign flips shorter than ``samples`` samples.

    ``ref`` is the sign taken when a movement starts (velocity leaves zero);
    a flip against it lasting fewer than ``samples`` samples is a braking
    spike and is returned with its sign corrected; at the ``samples``-th
    consecutive flipped sample it is a reversal and becomes the new ``ref``.
    """

    def __init__(self, samples: int, channels: int = 3):
        self.samples = samples
        self.ref = np.zeros(channels)
        self.flipped = np.zeros(channels, dtype=int)

    def step(self, v: np.ndarray) -> np.ndarray:
        out = v.copy()
        for i, vi in enumerate(v):
            s = float(np.sign(vi))
            if s == 0.0:  # at rest: the next movement takes a new sign
                self.ref[i], self.flipped[i] = 0.0, 0
            elif self.ref[i] == 0.0 or s == self.ref[i]:
                self.ref[i], self.flipped[i] = s, 0
            else:
                self.flipped[i] += 1
                if self.flipped[i] >= self.samples:
                    self.ref[i], self.flipped[i] = s, 0
                else:
                    out[i] = -vi
        return out


class SeedConditioner:
    """Thesis section 5.4 from gravity-free NED acceleration to velocity and position.

    Parameters
    ----------
    settings : DrSettings
        ``seed_*`` settings.
    """

    def __init__(self, settings: DrSettings):
        s = settings
        self.lowpass = Biquad(*butterworth2(s.seed_lowpass_hz, s.imu_rate_hz, "lowpass"))
        self.highpass = Biquad(*butterworth2(s.seed_highpass_hz, s.imu_rate_hz, "highpass"))
        self.sign_rule = SignRule(s.seed_sign_samples)
        self.band = HysteresisBand(s.seed_band_m_s, s.seed_release_m_s)
        self.vel_int_n_m_s = np.zeros(3)   # rectangle-rule integral of acceleration
        self.vel_n_m_s = np.zeros(3)
        self.pos_n_m = np.zeros(3)

    def step(self, acc_n_m_s2: np.ndarray, dt_s: float):
        """Advance one sample.

        Parameters
        ----------
        acc_n_m_s2 : (3,) gravity-free acceleration in NED, m/s^2.
        dt_s : sample interval, s.
        """
        acc = self.lowpass.step(acc_n_m_s2)
        self.vel_int_n_m_s = self.vel_int_n_m_s + acc * dt_s
        # The high-pass removes the slow offset the integrated acceleration
        # bias leaves (a 2nd-order high-pass takes a ramp to zero); the band
        # then zeroes what is left at rest (fig 5.17).
        vel = self.band.step(self.highpass.step(self.vel_int_n_m_s))
        self.vel_n_m_s = self.sign_rule.step(vel)
        self.pos_n_m = self.pos_n_m + self.vel_n_m_s * dt_s

    def seed(self, pos_n_m: np.ndarray, vel_n_m_s: np.ndarray):
        """Continue from a given state (handover); the filters restart."""
        self.pos_n_m = np.array(pos_n_m, dtype=float)
        self.vel_n_m_s = np.array(vel_n_m_s, dtype=float)
        self.vel_int_n_m_s = self.vel_n_m_s.copy()
        self.highpass.z[:] = 0.0
        self.band.snapped = np.abs(self.vel_n_m_s) <= self.band.band


class SeedDrCore(DrBase):
    """The thesis's dead reckoning (module docstring); no covariance (``pos_std`` nil),
    no aiding: GPS only sets the origin."""

    def __init__(self, settings: DrSettings):
        super().__init__(settings)
        self.seed = SeedConditioner(settings)
        self._calib_sum_b = np.zeros(3)
        self._calib_n = 0
        self.acc_bias_b_m_s2: np.ndarray | None = None

    @property
    def pos_n_m(self) -> np.ndarray:
        return self.seed.pos_n_m

    @property
    def vel_n_m_s(self) -> np.ndarray:
        return self.seed.vel_n_m_s

    pos_std_m = None
    vel_std_m_s = None

    def _shift(self, shift_n_m: np.ndarray):
        self.seed.pos_n_m = self.seed.pos_n_m - shift_n_m

    def _continue_from(self, pos_n_m, vel_n_m_s, pos_std_m, vel_std_m_s=None):
        self.seed.seed(pos_n_m, vel_n_m_s)

    def _gps_speed(self, msg: dict, res: Result):
        """The thesis uses GPS for the map only."""

    def _odom(self, msg: dict, res: Result):
        """The thesis has no odometer."""

    def _integrate(self, t, dt, C_nb, f_b, gyr_b, att_std, src_ns, res):
        if self.acc_bias_b_m_s2 is None:
            if t - self.t0_s < self.settings.seed_calibration_s:
                # At rest the accelerometer should read -g resolved in body.
                self._calib_sum_b += f_b + C_nb.T @ G_N_M_S2
                self._calib_n += 1
                return
            self.acc_bias_b_m_s2 = self._calib_sum_b / max(1, self._calib_n)
        self.seed.step(gravity_free_acc_n(C_nb, f_b - self.acc_bias_b_m_s2), dt)
