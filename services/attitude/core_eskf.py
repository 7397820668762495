"""Default attitude core: quaternion error-state (multiplicative) Kalman filter.

Nominal state: ``q_nb`` (body FRD to NED) and the gyro bias ``b_g`` (rad/s).
Error state (6): ``eps`` the attitude error as a small rotation in NED,
``q_true = dq(eps) * q_est`` (the global angular error of Sola,
"Quaternion kinematics for the error-state Kalman filter", 2017), and
``db`` with ``b_true = b_est + db``.  No Euler angles in
the state, so nothing is singular at pitch +-90 deg.

Propagation (rates bias-corrected, integrated with the exact quaternion
exponential per sample)::

    d(eps)/dt = -C_nb (db + n_g),   d(db)/dt = n_b
    Phi = [[I, -sum(C_nb dt)], [0, I]],
    Q = diag((arw^2 T + (scale_std * angle turned)^2) I, bias_rw^2 T I)

The covariance is propagated once per accelerometer window of length T
(``acc_update_period_s``): the transition of the window is exact because
its attitude block is the identity, so the windowed sum of ``C_nb dt`` is
all it needs.

Correction (gravity direction): the accelerometer, minus the centripetal
term ``omega x v`` (thesis eq. 2.20, velocity along body x) and optionally
the along-track acceleration, is rotated into NED and averaged over the window;
its direction ``u`` would be ``[0, 0, -1]`` with no error.  To first order
``u = [eps_y, -eps_x, -1]``, so the measurement is ``z = u[:2]``, predicted
``[0, 0]``, with the constant ``H = [[0, 1, 0, 0, 0, 0], [-1, 0, 0, 0, 0, 0]]``:
yaw error and gyro bias are reached only through their correlations.
``R`` grows smoothly with ``| |f| - g |`` (trust drops in manoeuvres and
vibration) and with the innovation power beyond its prediction (a motion
detector: along-track acceleration tilts the measured gravity but leaves
``|f|`` near g; ``acc_innov_gain``); beyond ``acc_reject_m_s2`` the step is rejected ("|f| far from
g"), and a test ratio above 1 rejects it too ("gate").  After
``gate_reset_s`` of gate failures the tilt is reset to the accelerometer's.
An optional yaw observation (``on_heading``) is a 1-D update.

The hot path is plain Python floats (the 6x6 covariance as a list of rows):
on 3x3 work that is several times faster than numpy.  The update is the
Joseph form, symmetrised; tests check it against ``shared.kalman``.
"""

from __future__ import annotations

import math
from collections import deque

from shared import G0_M_S2

from .core import (
    RestAverage,
    TimeGuard,
    attitude_message,
    diag_message,
    euler_to_quat,
    level_from_acc,
)
from .settings import AttitudeSettings

N_STATES = 6
EPS = slice(0, 3)  # attitude error in NED, rad
BG = slice(3, 6)   # gyro bias error, rad/s
HEADING_LAG_MAX_S = 1.0  # yaw history kept to compare a late heading with its own time
_EPS0 = EPS.start
_BG0 = BG.start

_PI = math.pi


def quat_to_dcm(qw: float, qx: float, qy: float, qz: float) -> tuple:
    """C_nb as a row-major 9-tuple from a unit q_nb."""
    xx, yy, zz = qx * qx, qy * qy, qz * qz
    xy, xz, yz = qx * qy, qx * qz, qy * qz
    wx, wy, wz = qw * qx, qw * qy, qw * qz
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))


def rotvec_quat(rx: float, ry: float, rz: float) -> tuple:
    """Quaternion of the rotation vector (rad), exact (series below 1e-4 rad)."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-4:
        k = 0.5 - angle * angle / 48.0
        return (1.0 - angle * angle / 8.0, k * rx, k * ry, k * rz)
    k = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), k * rx, k * ry, k * rz)


def euler_std(P: list, pitch: float, yaw: float) -> tuple[float, float, float]:
    """1 sigma of (roll, pitch, yaw) from the NED attitude-error block of P.

    With ``e' = Rz(yaw)^T eps``: ``d roll = e'_x / cos(pitch)``,
    ``d pitch = e'_y``, ``d yaw = e'_z + tan(pitch) e'_x`` (perturbing
    ``C_nb = Rz Ry Rx``).  Roll and yaw lose their meaning at pitch +-90 deg:
    their sigma is capped at pi there.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    P0, P1, P2 = P[_EPS0], P[_EPS0 + 1], P[_EPS0 + 2]
    pxx, pxy, pxz = P0[_EPS0], P0[_EPS0 + 1], P0[_EPS0 + 2]
    pyy, pyz, pzz = P1[_EPS0 + 1], P1[_EPS0 + 2], P2[_EPS0 + 2]
    exx = c * c * pxx + 2.0 * c * s * pxy + s * s * pyy
    eyy = s * s * pxx - 2.0 * c * s * pxy + c * c * pyy
    exz = c * pxz + s * pyz
    cp = math.cos(pitch)
    cp2 = max(cp * cp, 1e-12)
    tp = math.sin(pitch) / math.sqrt(cp2)
    roll_var = exx / cp2
    yaw_var = pzz + 2.0 * tp * exz + tp * tp * exx
    return (min(math.sqrt(max(roll_var, 0.0)), _PI), math.sqrt(max(eyy, 0.0)),
            min(math.sqrt(max(yaw_var, 0.0)), _PI))


class VelocityInput:
    """Best velocity at hand for the centripetal and along-track terms.

    The smoother's ``nav`` (source "smoother") wins while it is fresh; else
    GPS speed.  Dead reckoning's ``nav`` (source "dr") drifts too fast to help
    and is ignored.  A sample older than ``velocity_stale_s`` is not used.
    """

    __slots__ = ("stale_s", "min_speed_m_s", "source", "t_s", "speed_m_s", "rate_m_s2",
                 "_smoother_t_s")

    def __init__(self, settings: AttitudeSettings):
        self.stale_s = settings.velocity_stale_s
        self.min_speed_m_s = settings.min_speed_m_s
        self.source: str | None = None
        self.t_s = -math.inf
        self.speed_m_s = 0.0
        self.rate_m_s2 = 0.0
        self._smoother_t_s = -math.inf

    def on_gps(self, gps: dict):
        if gps["fix"] <= 0 or gps["speed"] is None:
            return
        if gps["t"] - self._smoother_t_s <= self.stale_s:
            return
        self._set("gps", gps["t"], gps["speed"])

    def on_nav(self, nav: dict):
        if nav["source"] != "smoother":
            return
        vn, ve, vd = nav["vel_ned"]
        self._smoother_t_s = nav["t"]
        self._set("smoother", nav["t"], math.sqrt(vn * vn + ve * ve + vd * vd))

    def _set(self, source: str, t_s: float, speed_m_s: float):
        if speed_m_s < self.min_speed_m_s:
            speed_m_s = 0.0
        if source == self.source:
            dt = t_s - self.t_s
            if dt <= 0.0:
                return
            moving = speed_m_s > 0.0 and self.speed_m_s > 0.0
            self.rate_m_s2 = ((speed_m_s - self.speed_m_s) / dt
                              if moving and dt <= self.stale_s else 0.0)
        else:
            self.rate_m_s2 = 0.0
        self.source = source
        self.t_s = t_s
        self.speed_m_s = speed_m_s


def _unit_product(p: tuple, q: tuple) -> tuple:
    """Hamilton product p * q of [w, x, y, z] tuples, renormalised (plain floats: hot path)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    nw = pw * qw - px * qx - py * qy - pz * qz
    nx = pw * qx + px * qw + py * qz - pz * qy
    ny = pw * qy - px * qz + py * qw + pz * qx
    nz = pw * qz + px * qy - py * qx + pz * qw
    k = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return (nw * k, nx * k, ny * k, nz * k)


class EskfCore:
    """Quaternion ESKF attitude core (see the module docstring).

    ``on_imu(imu) -> (attitude, diag or None)``; raises ``SampleRejected``.
    ``on_gps(gps)``, ``on_nav(nav)`` feed the velocity used for compensation;
    ``on_heading(heading) -> diag or None`` the optional yaw observation.
    """

    def __init__(self, settings: AttitudeSettings):
        self.settings = settings
        self._time = TimeGuard(settings)
        self._rest = RestAverage(settings)
        self.velocity = VelocityInput(settings)
        self.aligned = False
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.bias_b_rad_s = (0.0, 0.0, 0.0)
        self.acc_bias_b_m_s2 = (0.0, 0.0, 0.0)
        self.P = [[0.0] * N_STATES for _ in range(N_STATES)]
        self.std = (settings.tilt_init_std_rad, settings.tilt_init_std_rad, 0.0)
        self._qa = settings.gyr_arw_rad_rt_s ** 2
        self._qb = settings.gyr_bias_rw_rad_s_rt_s ** 2
        self._acc_noise2 = settings.acc_noise_m_s2_rt_hz ** 2
        self._acc_dyn2 = settings.acc_dyn_std_m_s2 ** 2
        self._dev_gain2 = settings.acc_dev_gain ** 2
        self._period_s = settings.acc_update_period_s
        self._gate_failed_s = 0.0  # time since the last fused correction, all gated
        self._innov_excess_var = 0.0  # running mean of the innovation power beyond S, rad^2
        self._innov_mean = [0.0, 0.0]  # slow running mean of the innovation, rad
        self._heading_tried_t = -math.inf  # time of the last heading considered
        self._yaw_hist: deque = deque()  # (t, yaw rad) of the last HEADING_LAG_MAX_S
        self._heading_rejected_since_t: float | None = None
        self._reset_window()

    # ---- inputs -------------------------------------------------------
    def on_gps(self, gps: dict):
        self.velocity.on_gps(gps)

    def on_nav(self, nav: dict):
        self.velocity.on_nav(nav)

    def on_heading(self, heading: dict) -> dict | None:
        """Yaw observation from the heading service (``heading_aiding``).

        Returns its diag record, or None when aiding is off, the core is not
        aligned yet, or the heading rests on an uncalibrated compass (a
        heading from GPS course is used before the compass is calibrated).
        R is the larger of ``heading_std_rad`` and the heading's own
        ``heading_std`` when it reports one.  With
        ``e' = Rz(yaw)^T eps``: ``d yaw = e'_z + tan(pitch) e'_x``, so
        ``H = [tan(pitch) cos(yaw), tan(pitch) sin(yaw), 1, 0, 0, 0]``.  The
        covariance is that of the last accelerometer window (at most
        ``acc_update_period_s`` old).
        """
        s = self.settings
        trusted = heading["calibrated"] or heading.get("heading_source") == "gps_course"
        if not (s.heading_aiding and self.aligned and trusted):
            return None
        t = heading["t"]
        if t - self._heading_tried_t < s.heading_period_s:
            return None
        self._heading_tried_t = t
        measured = heading["heading_true"]
        if measured is None:
            measured = heading["heading"]
        qw, qx, qy, qz = self.q
        sp = 2.0 * (qw * qy - qz * qx)
        pitch = math.asin(1.0 if sp > 1.0 else -1.0 if sp < -1.0 else sp)
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        # The heading is of its own t; the vehicle may have turned since (the
        # heli's turns are 22 deg/s, the heading arrives tens of ms later).
        yaw_then = next((y for ty, y in reversed(self._yaw_hist) if ty <= t), yaw)
        innov = math.remainder(yaw_then - measured, 2.0 * _PI)
        cp = math.cos(pitch)
        if abs(cp) < 0.1:  # within ~6 deg of pitch +-90 yaw means nothing
            return diag_message(heading, (innov,), (0.0,), 0.0, False,
                                "yaw undefined near pitch +-90 deg", source="heading")
        tp = math.sin(pitch) / cp
        h = (tp * math.cos(yaw), tp * math.sin(yaw), 1.0)
        P = self.P
        PH = [row[0] * h[0] + row[1] * h[1] + row[2] for row in P]
        reported_std = heading.get("heading_std")
        r = max(s.heading_std_rad, reported_std if isinstance(reported_std, float) else 0.0) ** 2
        S = PH[0] * h[0] + PH[1] * h[1] + PH[2] + r
        ratio = innov * innov / S / s.heading_gate_chi2
        if ratio > 1.0:
            since = self._heading_rejected_since_t
            if since is None:
                self._heading_rejected_since_t = t
            elif t - since >= s.heading_reset_s:
                self._reset_yaw(innov, r)
                return diag_message(heading, (innov,), (S,), ratio, True,
                                    f"reset: rejected for {s.heading_reset_s:g} s",
                                    source="heading")
            return diag_message(heading, (innov,), (S,), ratio, False, "gate", source="heading")
        self._heading_rejected_since_t = None
        K = [v / S for v in PH]
        # Joseph form with L = I - K h^T: M = P - K PH^T, N = M - (M h) K^T + r K K^T.
        M = [[p - k * ph for p, ph in zip(row, PH)] for row, k in zip(P, K)]
        Mh = [row[0] * h[0] + row[1] * h[1] + row[2] for row in M]
        N = [[m - mh * kj + r * ki * kj for m, kj in zip(row, K)]
             for row, mh, ki in zip(M, Mh, K)]
        self.P = [[0.5 * (a + b) for a, b in zip(row, col)] for row, col in zip(N, zip(*N))]
        self._inject([-k * innov for k in K])
        self._refresh_std()
        return diag_message(heading, (innov,), (S,), ratio, True, None, source="heading")

    def on_imu(self, imu: dict):
        dt = self._time.step(imu["t"])
        acc = imu["acc"]
        gyr = imu["gyr"]
        if not self.aligned:
            return self._align(imu, acc, gyr), None
        bx, by, bz = self.bias_b_rad_s
        wx = gyr[0] - bx
        wy = gyr[1] - by
        wz = gyr[2] - bz
        # q <- q * exp(w dt): body rates, exact over the sample (rate held constant).
        self.q = qw, qx, qy, qz = _unit_product(self.q, rotvec_quat(wx * dt, wy * dt, wz * dt))
        C = quat_to_dcm(qw, qx, qy, qz)
        A = self._A
        for i in range(9):
            A[i] += C[i] * dt
        self._T += dt
        self._angle_rad += math.sqrt(wx * wx + wy * wy + wz * wz) * dt
        # Specific force minus the kinematic acceleration a_b = dv/dt + omega x v
        # (thesis eq. 2.20, v_b = [V, 0, 0]): a_b = [dV/dt, wz V, -wy V].
        ab = self.acc_bias_b_m_s2
        fx, fy, fz = acc[0] - ab[0], acc[1] - ab[1], acc[2] - ab[2]
        vel = self.velocity
        if imu["t"] - vel.t_s <= vel.stale_s:
            speed = vel.speed_m_s
            if self.settings.centripetal:
                fy -= wz * speed
                fz += wy * speed
            if self.settings.along_track:
                fx -= vel.rate_m_s2
        fn = self._fn
        fn[0] += C[0] * fx + C[1] * fy + C[2] * fz
        fn[1] += C[3] * fx + C[4] * fy + C[5] * fz
        fn[2] += C[6] * fx + C[7] * fy + C[8] * fz
        self._n += 1
        diag = None
        if self._T + 0.5 * dt >= self._period_s:
            diag = self._correct(imu)
            qw, qx, qy, qz = self.q
        roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
        sp = 2.0 * (qw * qy - qz * qx)
        pitch = math.asin(1.0 if sp > 1.0 else -1.0 if sp < -1.0 else sp)
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        if self.settings.heading_aiding:
            hist = self._yaw_hist
            hist.append((imu["t"], yaw))
            while imu["t"] - hist[0][0] > HEADING_LAG_MAX_S:
                hist.popleft()
        q_out = (qw, qx, qy, qz) if qw >= 0.0 else (-qw, -qx, -qy, -qz)
        return attitude_message(imu, roll, pitch, yaw, q_out, self.std, self.bias_b_rad_s,
                                True), diag

    # ---- start-up -----------------------------------------------------
    def _align(self, imu: dict, acc, gyr) -> dict:
        done = self._rest.add(acc, gyr)
        roll, pitch = level_from_acc(self._rest.acc_mean_b_m_s2() if self._rest.n else acc)
        self.bias_b_rad_s = tuple(self._rest.gyr_mean_b_rad_s())
        self.q = euler_to_quat(roll, pitch, 0.0)
        if done:
            self.aligned = True
            s = self.settings
            if s.acc_level_at_rest:
                fx, fy, fz = self._rest.acc_mean_b_m_s2()
                self.acc_bias_b_m_s2 = (fx, fy, fz + G0_M_S2)
                roll = pitch = 0.0
                self.q = (1.0, 0.0, 0.0, 0.0)
            P = [[0.0] * N_STATES for _ in range(N_STATES)]
            for i in range(2):
                P[_EPS0 + i][_EPS0 + i] = s.tilt_init_std_rad ** 2
            if s.heading_aiding:  # yaw starts at 0 but is unknown until the compass speaks
                P[_EPS0 + 2][_EPS0 + 2] = math.pi ** 2
            for i in range(3):
                P[_BG0 + i][_BG0 + i] = s.gyr_bias_init_std_rad_s ** 2
            self.P = P
            self.std = euler_std(P, pitch, 0.0)
            self._reset_window()
        return attitude_message(imu, roll, pitch, 0.0, self.q, self.std, self.bias_b_rad_s,
                                self.aligned)

    # ---- correction ---------------------------------------------------
    def _reset_window(self):
        self._A = [0.0] * 9  # sum of C_nb dt over the window
        self._T = 0.0
        self._angle_rad = 0.0  # angle turned over the window
        self._fn = [0.0, 0.0, 0.0]  # sum of C_nb f_b
        self._n = 0

    def _propagate(self):
        """P <- Phi P Phi^T + Q for the window; Phi = [[I, B], [0, I]], B = -sum(C_nb dt).

        In blocks: ``Z = Ptb + B Pbb`` is the new ``Ptb``; the new ``Ptt`` is
        ``Ptt + Z B^T + (Ptb B^T)^T`` (symmetric: upper triangle mirrored).
        """
        P, T = self.P, self._T
        b00, b01, b02, b10, b11, b12, b20, b21, b22 = (-x for x in self._A)
        e = _EPS0
        t0, t1, t2 = P[e][_BG0:], P[e + 1][_BG0:], P[e + 2][_BG0:]      # Ptb rows
        p0, p1, p2 = P[_BG0][_BG0:], P[_BG0 + 1][_BG0:], P[_BG0 + 2][_BG0:]  # Pbb rows
        z = []
        for bi0, bi1, bi2, ti in ((b00, b01, b02, t0), (b10, b11, b12, t1), (b20, b21, b22, t2)):
            z.append([t + bi0 * x + bi1 * y + bi2 * w for t, x, y, w in zip(ti, p0, p1, p2)])
        # W[i][j] = Ptb_i . B_j ; V[i][j] = Z_i . B_j
        Bs = ((b00, b01, b02), (b10, b11, b12), (b20, b21, b22))
        W = [[ti[0] * c0 + ti[1] * c1 + ti[2] * c2 for c0, c1, c2 in Bs] for ti in (t0, t1, t2)]
        V = [[zi[0] * c0 + zi[1] * c1 + zi[2] * c2 for c0, c1, c2 in Bs] for zi in z]
        # Gyro scale-factor and misalignment error: attitude error in
        # proportion to the angle turned (Groves 2013 ch. 4, gyro errors).
        qa = self._qa * T + (self.settings.gyr_scale_std * self._angle_rad) ** 2
        qb = self._qb * T
        for i in range(3):
            Pi = P[e + i]
            for j in range(i, 3):
                v = Pi[e + j] + V[i][j] + W[j][i]
                if i == j:
                    v += qa
                Pi[e + j] = P[e + j][e + i] = v
            zi = z[i]
            for j in range(3):
                Pi[_BG0 + j] = P[_BG0 + j][e + i] = zi[j]
            P[_BG0 + i][_BG0 + i] += qb

    def _correct(self, imu: dict) -> dict:
        self._propagate()
        s = self.settings
        P = self.P
        nrm = 1.0 / self._n
        mx, my, mz = self._fn[0] * nrm, self._fn[1] * nrm, self._fn[2] * nrm
        T = self._T
        self._reset_window()
        f_m_s2 = math.sqrt(mx * mx + my * my + mz * mz)
        dev_m_s2 = abs(f_m_s2 - G0_M_S2)
        # Direction noise (rad^2): white noise averaged over T, unmodelled
        # acceleration, and a term growing with | |f| - g |.
        r = (self._acc_noise2 / T + self._acc_dyn2 + self._dev_gain2 * dev_m_s2 * dev_m_s2) / (
            G0_M_S2 * G0_M_S2)
        # Innovation predicted - measured: h(0) = [0, 0], z = u[:2].
        inv_f = 1.0 / f_m_s2 if f_m_s2 > 0.0 else 0.0
        v0, v1 = -mx * inv_f, -my * inv_f
        P0, P1 = P[0], P[1]
        # Motion detector on the innovation: a calibrated gyro keeps the tilt
        # within sqrt(P) over seconds, so innovation power persistently above
        # its prediction S is acceleration the accelerometer cannot tell from
        # gravity (along-track acceleration leaves | |f| - g | at a^2 / 2g).
        # Its running mean (time constant acc_innov_time_s) joins R.
        m = self._innov_mean
        b = min(T / s.acc_innov_mean_time_s, 1.0)
        m[0] += b * (v0 - m[0])
        m[1] += b * (v1 - m[1])
        d0, d1 = v0 - m[0], v1 - m[1]
        excess = max(0.5 * (d0 * d0 + d1 * d1) - 0.5 * (P0[0] + P1[1]) - r, 0.0)
        a = min(T / s.acc_innov_time_s, 1.0)
        self._innov_excess_var += a * (excess - self._innov_excess_var)
        # The gate tests the innovation against the model's S (base R); the
        # detected motion only lowers the gain of what passes it.
        s00 = P1[1] + r
        s01 = -P1[0]
        s11 = P0[0] + r
        det = s00 * s11 - s01 * s01
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        ratio = (v0 * (i00 * v0 + i01 * v1) + v1 * (i01 * v0 + i11 * v1)) / s.gate_chi2
        r_motion = s.acc_innov_gain * self._innov_excess_var
        if r_motion > 0.0:
            r += r_motion
            s00 += r_motion
            s11 += r_motion
            det = s00 * s11 - s01 * s01
            i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        if dev_m_s2 > s.acc_reject_m_s2:
            self._refresh_std()
            return diag_message(imu, (v0, v1), (s00, s11), ratio, False, "|f| far from g")
        if ratio > 1.0 or mz >= 0.0:  # mz >= 0: gravity seen upwards, a gross error
            self._gate_failed_s += T
            reason = "gate"
            if self._gate_failed_s >= s.gate_reset_s:
                self._reset_tilt(-mx * inv_f, -my * inv_f, -mz * inv_f)  # measured down
                reason = "gate: tilt reset to the accelerometer"
            self._refresh_std()
            return diag_message(imu, (v0, v1), (s00, s11), ratio, False, reason)
        self._gate_failed_s = 0.0
        # K = P H^T S^-1 with P H^T = [P[:, 1], -P[:, 0]].
        K0 = [a * i00 - b * i01 for a, b in zip(P1, P0)]
        K1 = [a * i01 - b * i11 for a, b in zip(P1, P0)]
        # Joseph form: M = (I - K H) P, N = M (I - K H)^T + r K K^T, with
        # (K H)[:, 0] = -K1 and (K H)[:, 1] = K0; then symmetrised.
        N = []
        for Pi, k0i, k1i in zip(P, K0, K1):
            Mi = [p + k1i * p0 - k0i * p1 for p, p0, p1 in zip(Pi, P0, P1)]
            mi0, mi1 = Mi[0], Mi[1]
            rk0, rk1 = r * k0i, r * k1i
            N.append([m + (mi0 + rk1) * k1 + (rk0 - mi1) * k0 for m, k0, k1 in zip(Mi, K0, K1)])
        self.P = P = [[0.5 * (a + b) for a, b in zip(row, col)] for row, col in zip(N, zip(*N))]
        # Correction dx = -K innov, injected into the nominal state.
        self._inject([-(k0 * v0 + k1 * v1) for k0, k1 in zip(K0, K1)])
        self._refresh_std()
        return diag_message(imu, (v0, v1), (s00, s11), ratio, True, None)

    def _inject(self, dx: list):
        """Error-state correction into the nominal state: q <- dq(eps) q, b <- b + db."""
        self._rotate_in_nav(rotvec_quat(dx[_EPS0], dx[_EPS0 + 1], dx[_EPS0 + 2]))
        b = self.bias_b_rad_s
        self.bias_b_rad_s = (b[0] + dx[_BG0], b[1] + dx[_BG0 + 1], b[2] + dx[_BG0 + 2])

    def _reset_yaw(self, innov_rad: float, var_rad2: float):
        """Turn q about NED down by -innov (yaw becomes the heading); yaw variance var."""
        self._rotate_in_nav(rotvec_quat(0.0, 0.0, -innov_rad))
        k = _EPS0 + 2
        for row in self.P:
            row[k] = 0.0
        self.P[k] = [0.0] * N_STATES
        self.P[k][k] = var_rad2
        self._heading_rejected_since_t = None
        self._refresh_std()

    def _rotate_in_nav(self, e: tuple):
        """q <- e * q, renormalised: a rotation e expressed in the NED frame."""
        self.q = _unit_product(e, self.q)

    def _reset_tilt(self, dx: float, dy: float, dz: float):
        """Rotate q about a horizontal NED axis (yaw kept) so that gravity points
        where the accelerometer says: ``d`` is the measured down direction in
        the estimated NED frame, ``R(eps) d = [0, 0, 1]`` defines the error.

        A reset instead of a huge linearised step: after ``gate_reset_s`` of
        rejections the estimate, not the accelerometer, is taken as wrong.
        """
        ax, ay = dy, -dx  # d x [0, 0, 1]
        s_ang = math.hypot(ax, ay)
        angle = math.atan2(s_ang, dz)
        if s_ang > 0.0:
            ax, ay = ax / s_ang, ay / s_ang
        else:
            ax, ay = 1.0, 0.0
        self._rotate_in_nav(rotvec_quat(angle * ax, angle * ay, 0.0))
        var = self.settings.tilt_init_std_rad ** 2
        for i in (_EPS0, _EPS0 + 1):
            for j in range(N_STATES):
                self.P[i][j] = self.P[j][i] = 0.0
            self.P[i][i] = var
        self._gate_failed_s = 0.0
        self._innov_excess_var = 0.0
        self._innov_mean = [0.0, 0.0]

    def _refresh_std(self):
        qw, qx, qy, qz = self.q
        sp = 2.0 * (qw * qy - qz * qx)
        pitch = math.asin(1.0 if sp > 1.0 else -1.0 if sp < -1.0 else sp)
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        self.std = euler_std(self.P, pitch, yaw)
