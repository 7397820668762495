"""The simulated sensor board and GPS receiver: truth in, what the hardware says out.

Error model (``SensorErrors``; every limit is drawn uniformly in +-limit per
axis from the seed, once per board, and returned in ``ImuSamples`` as the
true value):

accelerometer (ADXL345, +-2 g full resolution, 256 counts/g)
    bias in body axes, default limits +-60 mg x, y and +-100 mg z: 40 % of the
    datasheet's 0 g offsets (+-150 mg x, y, +-250 mg z, which
    ``acc_bias_limit_m_s2`` accepts), since parts sit well inside their
    worst case; white noise 1 count rms per axis; quantised to counts and
    clipped to the 10-bit range [-512, 511] (+-2 g), which sets the saturated
    flag; optional scale error per axis (default off; the datasheet's
    sensitivity is 232-286 counts/g).
gyroscope (ITG-3200, 14.375 counts/(deg/s))
    zero-rate offset, default limit +-2 deg/s (the datasheet allows +-40
    deg/s, set ``gyr_bias_limit_rad_s`` for that); angle random walk
    0.03 deg/s/rt(Hz) (0.3 deg/s rms per sample at 100 Hz); optional bias
    random walk and scale error per axis (default off; the datasheet's
    tolerance is +-6 %); quantised, clipped to int16.
magnetometer (LSM303DLM at +-1.3 gauss: 1055 counts/gauss x, y, 950 z)
    ``m = S @ (m_earth + m_near) + h + m_attached + noise`` in body axes:
    hard iron h up to +-15 uT per axis, soft iron S symmetric, diagonal
    1 +- 0.10, off-diagonal +-0.05; ``m_near`` the field of magnets standing
    near the path and ``m_attached`` that of magnets fixed to the vehicle
    (``Truth.magnets``, ``Truth.mag_attached``); from a ``Truth.mag_boards``
    swap on, h and S are another board's draw; 0.3 uT rms noise; quantised,
    clipped to its 12-bit range [-2048, 2047].  A fresh reading arrives at
    75 Hz (an LSM303 output rate); frames in between repeat the last one
    with flag bit 0 clear.
MCU clock
    ``t_us`` uint32 with a start offset drawn uniformly over the whole range
    (or set ``clock_start_us``, e.g. ``2**32 - 10_000_000`` to wrap after
    10 s) and a drift drawn within +-50 ppm.
GPS (LS20031 class, 1 Hz default)
    position error per NED axis = first-order Gauss-Markov (1.5, 1.5, 3 m
    sigma, tau 100 s: the slow wander of a real fix) + white (0.3, 0.3,
    0.6 m); no fix (fix 0, nil position) in ``Truth.gps_outages``, the offset
    added in ``Truth.gps_glitches``; speed and course from the true
    horizontal velocity plus 0.1 m/s white noise per axis, course nil below
    0.3 m/s; 6-11 satellites (8 at first) changing by one now and then,
    HDOP = 0.9 (8 / sats)^0.5; optionally (``gps_error_scales_with_hdop``)
    the position error (and the receiver's ``h_acc_m``, ``v_acc_m`` below)
    grows with HDOP / 0.9 (its value at 8 satellites); alt above mean sea
    level (the datum of the origin's alt0) and a constant geoid separation
    (26 m by default: a rough figure for Quito, not taken from a geoid
    model).  The receiver's own figures (``gps`` extension fields, what a
    u-blox reports in NAV-PVT) are its error model's: NED
    velocity (north and east as above, down with the same noise), ``h_acc_m``
    and ``v_acc_m`` the 1-sigma of the position error per horizontal axis
    and vertically (Gauss-Markov and white together: 1.53 m and 3.06 m by
    default), ``speed_acc_m_s`` the velocity noise, ``course_acc_rad`` what
    that noise does to the course at the fix's speed (pi below
    ``gps_course_min_speed_m_s``); a glitch is not known to the receiver.

Counts are in SENSOR axes; body = M @ (scale * counts) with the axis maps and
scales of ``shared.board.SensorScales`` (seed map diag(1, -1, 1)).
``ImuSamples.acc_b_m_s2`` etc. are computed from the counts exactly as
``shared.board.counts_to_body`` does (same operations, same order), so they
equal what acquisition publishes bit for bit.  ``SensorErrors.ideal()`` turns
every error off, quantisation and saturation included: its SI outputs are
the truth itself (the counts are then the nearest counts, for frames only).

``SensorErrors()`` is one typical board; ``SensorErrors.draw(seed)`` is a
board and receiver anywhere in the datasheets' range (``DATASHEET_RANGE``):
the error limits at the datasheet's extremes (so the biases, drawn uniformly
within them, span the whole range over seeds) and the noise levels and the
receiver's quality drawn per seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from datetime import datetime, timedelta, timezone

import numpy as np

from services.sim.truth import Truth
from shared import G0_M_S2, messages
from shared.board import FLAG_MAG_FRESH, FLAG_SATURATED, ImuFrame, SensorScales
from shared.earth import LocalFrame
from shared.frames import wrap_2pi

MG_M_S2 = G0_M_S2 / 1000.0
ACC_COUNTS_RANGE = (-512, 511)       # ADXL345 full resolution at +-2 g
GYR_COUNTS_RANGE = (-32768, 32767)   # ITG-3200 int16
MAG_COUNTS_RANGE = (-2048, 2047)     # LSM303DLM 12 bit
UTC_START = datetime(2026, 3, 20, 15, 0, 0, tzinfo=timezone.utc)
"""UTC of truth time 0 (a fixed, arbitrary date)."""
DEFAULT_SCALES = SensorScales()


@dataclass(frozen=True)
class SensorErrors:
    """Error settings of the board and the GPS receiver (module docstring).

    Limits are per axis (x, y, z body or N, E, D); draws are uniform in
    +-limit.  Override any of them from the ``[sim.errors]`` config table.
    """

    acc_bias_limit_m_s2: tuple[float, float, float] = (60 * MG_M_S2, 60 * MG_M_S2,
                                                       100 * MG_M_S2)
    acc_noise_std_counts: float = 1.0
    gyr_bias_limit_rad_s: tuple[float, float, float] = (math.radians(2.0),) * 3
    gyr_arw_rad_rt_s: float = math.radians(0.03)
    gyr_bias_rw_rad_s_rt_s: float = 0.0
    mag_hard_iron_limit_uT: tuple[float, float, float] = (15.0, 15.0, 15.0)
    mag_soft_iron_diag_limit: float = 0.10
    mag_soft_iron_cross_limit: float = 0.05
    mag_noise_std_uT: float = 0.3
    mag_rate_hz: float = 75.0
    quantise: bool = True
    saturate: bool = True
    clock_start_us: int | None = None
    clock_drift_limit_ppm: float = 50.0
    gps_gm_std_m: tuple[float, float, float] = (1.5, 1.5, 3.0)
    gps_gm_tau_s: float = 100.0
    gps_white_std_m: tuple[float, float, float] = (0.3, 0.3, 0.6)
    gps_vel_std_m_s: float = 0.1
    gps_course_min_speed_m_s: float = 0.3
    gps_geoid_sep_m: float = 26.0
    acc_scale_error_limit: float = 0.0
    gyr_scale_error_limit: float = 0.0
    gps_sats_range: tuple[int, int] = (6, 11)
    gps_sats_start: int = 8
    gps_sats_change_per_s: float = 0.02
    gps_hdop_exponent: float = 0.5
    gps_error_scales_with_hdop: bool = False

    def __post_init__(self):
        for name in ("acc_noise_std_counts", "gyr_arw_rad_rt_s", "gyr_bias_rw_rad_s_rt_s",
                     "mag_soft_iron_diag_limit", "mag_soft_iron_cross_limit", "mag_noise_std_uT",
                     "clock_drift_limit_ppm", "gps_vel_std_m_s", "gps_course_min_speed_m_s",
                     "acc_scale_error_limit", "gyr_scale_error_limit", "gps_sats_change_per_s",
                     "gps_hdop_exponent"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        for name in ("acc_bias_limit_m_s2", "gyr_bias_limit_rad_s", "mag_hard_iron_limit_uT",
                     "gps_gm_std_m", "gps_white_std_m"):
            if min(getattr(self, name)) < 0:
                raise ValueError(f"{name} must be >= 0")
        if self.mag_rate_hz <= 0 or self.gps_gm_tau_s <= 0:
            raise ValueError("mag_rate_hz and gps_gm_tau_s must be > 0")
        if self.clock_start_us is not None and not 0 <= self.clock_start_us < 2 ** 32:
            raise ValueError("clock_start_us must be in [0, 2**32)")
        lo, hi = self.gps_sats_range
        if not 4 <= lo <= self.gps_sats_start <= hi <= 12:
            raise ValueError("gps_sats_range (lo, hi) needs 4 <= lo <= gps_sats_start <= hi <= 12")

    @classmethod
    def draw(cls, seed: int, **overrides) -> "SensorErrors":
        """A board and receiver drawn from ``seed`` across ``DATASHEET_RANGE``.

        Bias, hard-iron and scale limits are the range's extremes (the values
        themselves are drawn within them by ``simulate_imu``); noise levels,
        soft iron limits and the receiver's error sizes, time constant and
        satellite counts are drawn uniformly in their ranges here.  The same
        seed gives the same errors; ``overrides`` replace any of them.
        """
        rng = np.random.default_rng([int(seed), 7])
        r = DATASHEET_RANGE

        def u(name):
            lo, hi = r[name]
            return float(rng.uniform(lo, hi))

        gps_h_m, gps_white_h_m = u("gps_gm_std_m"), u("gps_white_std_m")
        sats_lo = int(rng.integers(r["gps_sats_min"][0], r["gps_sats_min"][1] + 1))
        sats_hi = int(rng.integers(r["gps_sats_max"][0], r["gps_sats_max"][1] + 1))
        drawn = dict(
            acc_bias_limit_m_s2=tuple(mg * MG_M_S2 for mg in r["acc_bias_mg"]),
            acc_noise_std_counts=u("acc_noise_std_counts"),
            gyr_bias_limit_rad_s=(math.radians(r["gyr_bias_deg_s"]),) * 3,
            gyr_arw_rad_rt_s=math.radians(u("gyr_arw_deg_rt_s")),
            gyr_bias_rw_rad_s_rt_s=math.radians(u("gyr_bias_rw_deg_s_rt_s")),
            gyr_scale_error_limit=r["gyr_scale_error"],
            mag_hard_iron_limit_uT=(r["mag_hard_iron_uT"],) * 3,
            mag_soft_iron_diag_limit=u("mag_soft_iron_diag"),
            mag_soft_iron_cross_limit=u("mag_soft_iron_cross"),
            mag_noise_std_uT=u("mag_noise_std_uT"),
            gps_gm_std_m=(gps_h_m, gps_h_m, 2.0 * gps_h_m),
            gps_gm_tau_s=u("gps_gm_tau_s"),
            gps_white_std_m=(gps_white_h_m, gps_white_h_m, 2.0 * gps_white_h_m),
            gps_vel_std_m_s=u("gps_vel_std_m_s"),
            gps_sats_range=(sats_lo, sats_hi), gps_sats_start=min(max(8, sats_lo), sats_hi),
            gps_sats_change_per_s=u("gps_sats_change_per_s"),
            gps_hdop_exponent=r["gps_hdop_exponent"], gps_error_scales_with_hdop=True)
        return cls(**(drawn | overrides))

    @classmethod
    def ideal(cls, **overrides) -> "SensorErrors":
        """Every error zero, no quantisation, no saturation, no clock drift."""
        zero3 = (0.0, 0.0, 0.0)
        return replace(cls(
            acc_bias_limit_m_s2=zero3, acc_noise_std_counts=0.0, gyr_bias_limit_rad_s=zero3,
            gyr_arw_rad_rt_s=0.0, mag_hard_iron_limit_uT=zero3, mag_soft_iron_diag_limit=0.0,
            mag_soft_iron_cross_limit=0.0, mag_noise_std_uT=0.0, quantise=False, saturate=False,
            clock_drift_limit_ppm=0.0, gps_gm_std_m=zero3, gps_white_std_m=zero3,
            gps_vel_std_m_s=0.0), **overrides)


DATASHEET_RANGE = {
    # ADXL345 (thesis annex B): 0 g output +-150 mg x, y, +-250 mg z; noise
    # < 1.0 count rms x, y and < 1.5 z at 100 Hz.
    "acc_bias_mg": (150.0, 150.0, 250.0),
    "acc_noise_std_counts": (0.5, 1.5),
    # ITG-3200: initial zero-rate offset +-40 deg/s; rate noise 0.03
    # deg/s/rt(Hz) typical (0.38 deg/s rms total at 100 Hz is 0.038);
    # sensitivity tolerance +-6 %; the bias wanders with temperature (+-40
    # deg/s over -40..85 C): a slow random walk over a few minutes.
    "gyr_bias_deg_s": 40.0,
    "gyr_arw_deg_rt_s": (0.02, 0.045),
    "gyr_bias_rw_deg_s_rt_s": (0.0, 0.005),
    "gyr_scale_error": 0.06,
    # LSM303DLM on a vehicle: hard iron of the installation up to +-30 uT
    # per axis, soft iron up to 15 % on the diagonal and 8 % across, 1-5
    # counts (0.1-0.5 uT) of noise.
    "mag_hard_iron_uT": 30.0,
    "mag_soft_iron_diag": (0.02, 0.15),
    "mag_soft_iron_cross": (0.01, 0.08),
    "mag_noise_std_uT": (0.15, 0.5),
    # LS20031: 2.5 m with 8 satellites, up to 15 m with few (thesis 1.3.4.2):
    # the slow wander (1-sigma per horizontal axis, vertical twice) and the
    # white part at 8 satellites, scaled by HDOP / 0.9 with HDOP = 0.9 (8 /
    # sats)^2.5 (4 satellites: 5.7 times the error at 8).
    "gps_gm_std_m": (0.8, 2.2),
    "gps_gm_tau_s": (30.0, 300.0),
    "gps_white_std_m": (0.2, 1.0),
    "gps_vel_std_m_s": (0.05, 0.3),
    "gps_sats_min": (4, 7),
    "gps_sats_max": (9, 12),
    "gps_sats_change_per_s": (0.01, 0.05),
    "gps_hdop_exponent": 2.5,
}
"""The ranges ``SensorErrors.draw`` spans (a pair: drawn uniformly in it; a
number: the limit values are drawn within by ``simulate_imu``)."""


def _mag_iron(draw: np.random.Generator, errors: SensorErrors) -> tuple[np.ndarray, np.ndarray]:
    """(hard iron (3,) uT, soft iron (3, 3)) of one board."""
    hard = draw.uniform(-1, 1, 3) * np.asarray(errors.mag_hard_iron_limit_uT)
    cross = draw.uniform(-1, 1, 3) * errors.mag_soft_iron_cross_limit
    soft = np.diag(1.0 + draw.uniform(-1, 1, 3) * errors.mag_soft_iron_diag_limit)
    soft[0, 1] = soft[1, 0] = cross[0]
    soft[0, 2] = soft[2, 0] = cross[1]
    soft[1, 2] = soft[2, 1] = cross[2]
    return hard, soft


@dataclass(frozen=True, eq=False)
class ImuSamples:
    """What the board measured, one row per truth sample.

    Attributes
    ----------
    seq : (N,) int
        Frame counter, uint16 (wraps).
    t_us : (N,) int
        MCU clock, uint32 microseconds (wraps).
    acc_counts, gyr_counts, mag_counts : (N, 3) int
        Sensor-axis counts as sent in the frame.
    flags : (N,) int
        Bit 0 magnetometer fresh, bit 1 a sensor saturated.
    acc_b_m_s2, gyr_b_rad_s, mag_b_uT : (N, 3)
        Body frame SI values computed from the counts (exactly acquisition's
        conversion), biases not removed.  ``mag_b_uT`` holds the last reading
        on frames that are not fresh.
    mag_fresh : (N,) bool
    acc_bias_b_m_s2, gyr_bias_b_rad_s, mag_hard_iron_b_uT : (3,)
        True constant errors (body frame, m/s^2, rad/s, uT).
    gyr_bias_walk_b_rad_s : (N, 3) rad/s
        Bias random walk on top of ``gyr_bias_b_rad_s`` (zeros by default).
    mag_soft_iron : (3, 3)
        True soft-iron matrix S (body frame).
    clock_drift_ppm : float
        True MCU clock rate error (+ runs fast).
    scales : SensorScales
    acc_scale_error, gyr_scale_error : (3,)
        True scale errors per body axis (measured = (1 + e) true + ...).
    mag_irons : dict board -> (hard (3,) uT, soft (3, 3))
        Hard and soft iron of each board fitted during the run (board 0 is
        ``mag_hard_iron_b_uT``, ``mag_soft_iron``).
    mag_board : (N,) int
        Board fitted at each sample (``Truth.mag_board``).
    mag_attached_b_uT : (N, 3) uT
        Field of the magnets attached to the vehicle (``Truth.mag_attached_b_uT``).
    """

    seq: np.ndarray
    t_us: np.ndarray
    acc_counts: np.ndarray
    gyr_counts: np.ndarray
    mag_counts: np.ndarray
    flags: np.ndarray
    acc_b_m_s2: np.ndarray
    gyr_b_rad_s: np.ndarray
    mag_b_uT: np.ndarray
    mag_fresh: np.ndarray
    acc_bias_b_m_s2: np.ndarray
    gyr_bias_b_rad_s: np.ndarray
    gyr_bias_walk_b_rad_s: np.ndarray
    mag_hard_iron_b_uT: np.ndarray
    mag_soft_iron: np.ndarray
    clock_drift_ppm: float
    scales: SensorScales
    acc_scale_error: np.ndarray
    gyr_scale_error: np.ndarray
    mag_irons: dict
    mag_board: np.ndarray
    mag_attached_b_uT: np.ndarray

    def __len__(self) -> int:
        return len(self.seq)

    def mag_hard_iron_at(self, k: int) -> np.ndarray:
        """(3,) uT: the hard iron in force at sample k (the board's plus what
        is attached): what a calibration should find then."""
        return self.mag_irons[int(self.mag_board[k])][0] + self.mag_attached_b_uT[k]

    def mag_soft_iron_at(self, k: int) -> np.ndarray:
        """(3, 3): the soft iron in force at sample k."""
        return self.mag_irons[int(self.mag_board[k])][1]

    def frame(self, k: int) -> ImuFrame:
        """Frame k, ready for ``shared.board.encode_frame``."""
        return ImuFrame(int(self.t_us[k]), int(self.seq[k]),
                        tuple(int(c) for c in self.acc_counts[k]),
                        tuple(int(c) for c in self.gyr_counts[k]),
                        tuple(int(c) for c in self.mag_counts[k]), int(self.flags[k]))


def counts_to_body_array(counts: np.ndarray, scale, axis_map) -> np.ndarray:
    """``shared.board.counts_to_body`` for (N, 3) counts, with the same
    floating-point operations in the same order (so results are identical)."""
    s = np.asarray(counts, dtype=float) * np.asarray(scale, dtype=float)
    M = axis_map
    return np.stack([M[r][0] * s[:, 0] + M[r][1] * s[:, 1] + M[r][2] * s[:, 2]
                     for r in range(3)], axis=-1)


def mcu_clock_us(t_s: np.ndarray, start_us: int, drift_ppm: float) -> np.ndarray:
    """uint32 MCU microsecond counter at host times t_s (N,) s."""
    ticks = np.round(np.asarray(t_s) * 1e6 * (1.0 + drift_ppm * 1e-6)).astype(np.int64)
    return (start_us + ticks) % (2 ** 32)


def _rng(seed: int, *stream: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), *stream])


def _measure(body: np.ndarray, scale, axis_map, noise_counts: np.ndarray, limits,
             errors: SensorErrors):
    """Counts (N, 3) and SI body values (N, 3) of a body-frame vector stream
    plus white noise in counts (N, 3) per sensor axis, with a saturation mask (N,)."""
    M = np.asarray(axis_map, dtype=float)
    sensor = body @ np.linalg.inv(M).T
    counts_f = sensor / np.asarray(scale) + noise_counts
    lo, hi = limits
    saturated = ((counts_f < lo - 0.5) | (counts_f > hi + 0.5)).any(axis=1) & errors.saturate
    if errors.saturate:
        counts_f = np.clip(counts_f, lo, hi)
    counts = np.clip(np.round(counts_f), lo, hi).astype(np.int64)
    if errors.quantise:
        return counts, counts_to_body_array(counts, scale, axis_map), saturated
    return counts, counts_to_body_array(counts_f, scale, axis_map), saturated


def simulate_imu(truth: Truth, errors: SensorErrors = SensorErrors(), seed: int = 0,
                 scales: SensorScales = DEFAULT_SCALES) -> ImuSamples:
    """Board output for ``truth`` (module docstring has the error model).

    The same ``seed`` gives the same board (error draws); the noise is drawn
    from the seed and the number of the first sample (``t_s[0] * rate``), so
    a continued run (``truth.continued``) has the same board with fresh noise
    (a gyro bias random walk starts again from zero there).
    """
    n = len(truth)
    draw = _rng(seed, 1)
    acc_bias = draw.uniform(-1, 1, 3) * np.asarray(errors.acc_bias_limit_m_s2)
    gyr_bias = draw.uniform(-1, 1, 3) * np.asarray(errors.gyr_bias_limit_rad_s)
    irons = {0: _mag_iron(draw, errors)}
    hard, soft = irons[0]
    start_us = (int(draw.integers(0, 2 ** 32)) if errors.clock_start_us is None
                else errors.clock_start_us)
    drift_ppm = float(draw.uniform(-1, 1) * errors.clock_drift_limit_ppm)
    mag_phase = float(draw.uniform(0.0, 1.0))
    # Draws added later come from streams of their own, so the ones above
    # (and so every board made before they existed) stay what they were.
    scale_draw = _rng(seed, 5)
    acc_scale = scale_draw.uniform(-1, 1, 3) * errors.acc_scale_error_limit
    gyr_scale = scale_draw.uniform(-1, 1, 3) * errors.gyr_scale_error_limit
    for board in sorted(set(truth.mag_board.tolist()) - {0}):
        irons[board] = _mag_iron(_rng(seed, 6, board), errors)

    noise = _rng(seed, 2, int(round(truth.t_s[0] * truth.imu_rate_hz)))
    dt = truth.dt_s
    walk = np.cumsum(noise.normal(0.0, errors.gyr_bias_rw_rad_s_rt_s * math.sqrt(dt), (n, 3)),
                     axis=0)
    gyr_meas = (truth.gyr_b_rad_s * (1.0 + gyr_scale) + gyr_bias + walk
                + noise.normal(0.0, errors.gyr_arw_rad_rt_s / math.sqrt(dt), (n, 3)))
    acc_noise_counts = noise.normal(0.0, errors.acc_noise_std_counts, (n, 3))
    # Soft iron bends every outside field (earth and magnets standing near);
    # an attached magnet is a field fixed in body, as hard iron is.
    outside_b = truth.mag_b_uT + truth.mag_near_b_uT
    mag_ironed = np.empty((n, 3))
    for board, (h_b, s_b) in irons.items():
        rows = truth.mag_board == board
        mag_ironed[rows] = outside_b[rows] @ s_b.T + h_b
    mag_meas = (mag_ironed + truth.mag_attached_b_uT
                + noise.normal(0.0, errors.mag_noise_std_uT, (n, 3)))
    no_noise = np.zeros((n, 3))

    acc_counts, acc_b, acc_sat = _measure(truth.f_b_m_s2 * (1.0 + acc_scale) + acc_bias,
                                          scales.acc_m_s2_per_count,
                                          scales.acc_axis_map, acc_noise_counts,
                                          ACC_COUNTS_RANGE, errors)
    gyr_counts, gyr_b, gyr_sat = _measure(gyr_meas, scales.gyr_rad_s_per_count,
                                          scales.gyr_axis_map, no_noise,
                                          GYR_COUNTS_RANGE, errors)
    mag_counts, mag_b, mag_sat = _measure(mag_meas, scales.mag_uT_per_count, scales.mag_axis_map,
                                          no_noise, MAG_COUNTS_RANGE, errors)

    # A fresh magnetometer reading when its own sample clock ticked within
    # the interval; in between the board repeats the last one.
    ticks = np.floor(truth.t_s * errors.mag_rate_hz + mag_phase)
    fresh = np.concatenate([[True], np.diff(ticks) > 0])
    last = np.maximum.accumulate(np.where(fresh, np.arange(n), 0))
    mag_counts, mag_b, mag_sat = mag_counts[last], mag_b[last], mag_sat[last]

    flags = (np.where(fresh, FLAG_MAG_FRESH, 0)
             | np.where(acc_sat | gyr_sat | (mag_sat & fresh), FLAG_SATURATED, 0))
    seq = np.round(truth.t_s * truth.imu_rate_hz).astype(np.int64) % 65536
    return ImuSamples(
        seq=seq, t_us=mcu_clock_us(truth.t_s, start_us, drift_ppm), acc_counts=acc_counts,
        gyr_counts=gyr_counts, mag_counts=mag_counts, flags=flags.astype(np.int64),
        acc_b_m_s2=acc_b, gyr_b_rad_s=gyr_b, mag_b_uT=mag_b, mag_fresh=fresh,
        acc_bias_b_m_s2=acc_bias, gyr_bias_b_rad_s=gyr_bias, gyr_bias_walk_b_rad_s=walk,
        mag_hard_iron_b_uT=hard, mag_soft_iron=soft, clock_drift_ppm=drift_ppm, scales=scales,
        acc_scale_error=acc_scale, gyr_scale_error=gyr_scale, mag_irons=irons,
        mag_board=truth.mag_board, mag_attached_b_uT=truth.mag_attached_b_uT)


def imu_messages(samples: ImuSamples, truth: Truth) -> list[dict]:
    """Interface ``imu`` messages (what acquisition publishes), t = truth.t_s,
    src_ns = the same instant in ns; ``mag`` nil when not fresh."""
    out = []
    acc, gyr, mag = samples.acc_b_m_s2.tolist(), samples.gyr_b_rad_s.tolist(), \
        samples.mag_b_uT.tolist()
    for k, t in enumerate(truth.t_s.tolist()):
        out.append(messages.make("imu", t=t, src_ns=int(round(t * 1e9)), seq=int(samples.seq[k]),
                                 acc=acc[k], gyr=gyr[k],
                                 mag=mag[k] if samples.mag_fresh[k] else None))
    return out


# ---- GPS ----------------------------------------------------------------------

def gps_epochs(truth: Truth, rate_hz: float) -> np.ndarray:
    """Indices (M,) of the truth samples at which the receiver fixes: the
    samples nearest to whole multiples of ``1 / rate_hz`` s of truth time (so
    fixes fall on whole UTC seconds at 1 Hz, in a continued run too)."""
    if not 0 < rate_hz <= min(10.0, truth.imu_rate_hz):
        raise ValueError(f"gps rate_hz must be in (0, min(10, imu rate)], not {rate_hz}")
    half_s = 0.5 * truth.dt_s
    first = math.ceil((truth.t_s[0] - half_s) * rate_hz)
    last = math.floor((truth.t_s[-1] + half_s) * rate_hz)
    t_fix = np.arange(first, last + 1) / rate_hz
    idx = np.round((t_fix - truth.t_s[0]) * truth.imu_rate_hz).astype(np.int64)
    return np.unique(np.clip(idx, 0, len(truth) - 1))


def utc_iso(t_s: float) -> str:
    """ISO 8601 UTC of truth time t_s (``UTC_START`` + t_s), millisecond resolution."""
    utc = UTC_START + timedelta(seconds=round(t_s, 3))
    return utc.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def simulate_gps(truth: Truth, errors: SensorErrors = SensorErrors(), seed: int = 0,
                 rate_hz: float = 1.0) -> list[dict]:
    """Interface ``gps`` messages of the receiver, one per epoch, t = fix time.

    Epochs fall on truth samples every ``1 / rate_hz`` s.  Outages give fix 0
    with nil position, HDOP, speed and course; glitches offset the position.
    The receiver's noise is a function of the epoch number ``t / period``
    counted from truth time 0 (each error has its own random stream, drawn
    from epoch 0 on), so a continued run (``truth.continued``) carries the
    slowly wandering error on without a jump.
    """
    idx = gps_epochs(truth, rate_hz)
    if len(idx) == 0:
        return []
    epoch = np.round(truth.t_s[idx] * rate_hz).astype(np.int64)
    total = int(epoch[-1]) + 1
    dt = 1.0 / rate_hz
    a = math.exp(-dt / errors.gps_gm_tau_s)
    gm_std = np.asarray(errors.gps_gm_std_m)
    # Gauss-Markov, stationary from epoch 0 on: x[n] = a x[n-1] + sqrt(1 - a^2) sigma w[n]
    drive = _rng(seed, 30).normal(0.0, 1.0, (total, 3)) * gm_std * math.sqrt(1.0 - a * a)
    drive[0] = _rng(seed, 31).normal(0.0, 1.0, 3) * gm_std
    gm = np.empty((total, 3))
    gm[0] = drive[0]
    for n in range(1, total):
        gm[n] = a * gm[n - 1] + drive[n]
    white = _rng(seed, 32).normal(0.0, 1.0, (total, 3)) * np.asarray(errors.gps_white_std_m)
    vel_noise = _rng(seed, 33).normal(0.0, errors.gps_vel_std_m_s, (total, 2))
    vel_d_noise = _rng(seed, 37).normal(0.0, errors.gps_vel_std_m_s, total)
    pos_var = gm_std ** 2 + np.asarray(errors.gps_white_std_m) ** 2
    h_acc_m = np.full(total, float(np.sqrt(pos_var[:2].mean())))
    v_acc_m = np.full(total, float(np.sqrt(pos_var[2])))
    # satellites in use: a step of one now and then, within their range
    change = _rng(seed, 34).uniform(0.0, 1.0, total) < errors.gps_sats_change_per_s * dt
    step = _rng(seed, 35).choice([-1, 1], total)
    sats_lo, sats_hi = errors.gps_sats_range
    sats = np.empty(total, dtype=np.int64)
    sats[0] = errors.gps_sats_start
    for n in range(1, total):
        sats[n] = min(sats_hi, max(sats_lo, sats[n - 1] + (step[n] if change[n] else 0)))
    hdop_clean = 0.9 * (8.0 / sats) ** errors.gps_hdop_exponent
    hdop = np.round(hdop_clean + _rng(seed, 36).uniform(-0.03, 0.03, total), 2)
    if errors.gps_error_scales_with_hdop:  # position error = UERE x HDOP, and so its sigma
        gm, white = gm * (hdop_clean / 0.9)[:, None], white * (hdop_clean / 0.9)[:, None]
        h_acc_m, v_acc_m = h_acc_m * hdop_clean / 0.9, v_acc_m * hdop_clean / 0.9

    pos = truth.pos_n_m[idx] + gm[epoch] + white[epoch]
    vel_h = truth.vel_n_m_s[idx, :2] + vel_noise[epoch]
    vel_d = truth.vel_n_m_s[idx, 2] + vel_d_noise[epoch]
    sats, hdop = sats[epoch], hdop[epoch]
    frame = LocalFrame(*truth.origin_deg_m)
    out = []
    for j, k in enumerate(idx.tolist()):
        t = float(truth.t_s[k])
        common = dict(t=t, src_ns=int(round(t * 1e9)), utc=utc_iso(t))
        if any(t0 <= t < t1 for t0, t1 in truth.gps_outages):
            out.append(messages.make("gps", **common, lat=None, lon=None, alt=None,
                                     geoid_sep=None, fix=0, sats=0, hdop=None, speed=None,
                                     course=None))
            continue
        p = pos[j].copy()
        for t0, t1, offset in truth.gps_glitches:
            if t0 <= t < t1:
                p += offset
        lat, lon, alt = frame.to_geodetic(p)
        speed = float(np.hypot(*vel_h[j]))
        moving = speed >= errors.gps_course_min_speed_m_s
        course = float(wrap_2pi(math.atan2(vel_h[j, 1], vel_h[j, 0]))) if moving else None
        out.append(messages.make(
            "gps", **common, lat=lat, lon=lon, alt=alt, geoid_sep=errors.gps_geoid_sep_m, fix=1,
            sats=int(sats[j]), hdop=float(hdop[j]), speed=speed, course=course,
            vel_ned=[float(vel_h[j, 0]), float(vel_h[j, 1]), float(vel_d[j])],
            h_acc_m=float(h_acc_m[epoch[j]]), v_acc_m=float(v_acc_m[epoch[j]]),
            speed_acc_m_s=errors.gps_vel_std_m_s,
            course_acc_rad=min(math.pi, errors.gps_vel_std_m_s / speed) if moving else math.pi))
    return out
