"""The simulator's scenarios: smooth analytic motion turned into ``Truth``.

``make_truth(name, seed=0, imu_rate_hz=100.0, duration_s=None)`` for
``name`` in ``SCENARIOS``:

bench
    A tilt bench at the origin (position fixed): 12 s at rest and level (the
    thesis's 1000-sample static calibration fits), +-40 deg roll, +-40 deg
    pitch, two full yaw turns level (20 s per turn, for a compass
    calibration), one turn rolled 30 deg and one pitched -30 deg (so a 3-D
    ellipsoid fit is well determined), rests of 2-3 s in between (held
    tilts at rest count as ``stationary``).  147 s; a longer ``duration_s``
    repeats the tilt-and-turn pattern.
rover
    A ground rover on flat ground: 12 s at rest, four legs at 1.5-3 m/s with
    3-4 s accelerations and decelerations, turns of 90-180 deg at 0.3-0.4
    rad/s (yaw follows the course, the rover stays level, so turns show as
    lateral specific force), a full stop of 4-5 s after each leg
    (``stationary`` true exactly then) and a small vibration while moving
    (4.1 and 7.3 Hz: 0.3 and 0.2 m/s^2 vertical, 0.1 deg roll and pitch).
    297 m in 176.5 s; a longer ``duration_s`` repeats the legs.
heli
    A helicopter: 12 s at rest on the ground with the rotor stopped, rotor
    spin-up (vibration: 23 Hz and 11.5 Hz, 0.5 and 0.3 m/s^2, 0.02 deg; on
    the ground with the rotor running it is not ``stationary``), vertical
    climb to 22.5 m, then racetrack circuits at 8-15 m/s with coordinated
    turns banked 20-30 deg (the specific force stays along body z, so an
    accelerometer tilt estimate reads level: the thrust direction is the
    only "down" the accelerometer sees; pitch reaches 27 deg in the
    accelerations), climbs and descents of 3 m on some straights, then a
    stop, descent, landing, spin-down and 8 s at rest.  A 20 s GPS outage
    (150-170 s) and a 40 m, 3 s GPS glitch (225-228 s) in every 300 s block
    (``Truth.gps_outages``, ``gps_glitches``).  300 s; ``duration_s`` (up to
    30 min) flies more circuits.

A ``duration_s`` shorter than the scenario cuts bench and rover off (the
board process refuses such a cut, as it can neither loop nor hold a moving
end); heli flies fewer circuits, never less than take-off and landing.

All motion is built from "septic smoothstep" ramps between knots
(``s(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7``: value, rate, acceleration and jerk
continuous), so positions are C4, attitudes C2 and body rates C1.  The
``seed`` draws the initial heading and the vibration phases.  Vehicles start
at the NED origin at ``QUITO_ORIGIN_DEG_M`` with the field
``QUITO_FIELD_N_UT`` unless told otherwise.
"""

from __future__ import annotations

import math

import numpy as np

from services.sim.motion import Plan, Vibration, coordinated_roll_pitch, duration_samples
from services.sim.truth import (
    QUITO_FIELD_N_UT,
    QUITO_ORIGIN_DEG_M,
    Truth,
    build_truth,
    euler_to_quat,
    quat_mult,
    rotvec_to_quat,
)
from shared import G0_M_S2

SCENARIOS = ("bench", "rover", "heli")
"""The named scenarios (at Quito, 10 s at rest first; tests and goldens rely on them)."""
COMPOSED = ("random", "spin", "brake", "magnets")
"""Composed scenarios (``services.sim.compose``), anywhere on Earth."""
ALL_SCENARIOS = SCENARIOS + COMPOSED
MAX_DURATION_S = 1800.0


# ---- bench -------------------------------------------------------------------

def _bench(seed, imu_rate_hz, duration_s, mag_n_uT, origin):
    rng = np.random.default_rng(seed)
    yaw0 = rng.uniform(0.0, 2.0 * math.pi)
    p = Plan(roll=0.0, pitch=0.0, yaw=yaw0)
    d40, d30 = math.radians(40.0), math.radians(30.0)
    p.hold(12.0)
    target = duration_s if duration_s is not None else 0.0
    while True:
        for axis in ("roll", "pitch"):
            p.ramp(3.0, **{axis: d40})
            p.hold(2.0)
            p.ramp(5.0, **{axis: -d40})
            p.hold(2.0)
            p.ramp(3.0, **{axis: 0.0})
            p.hold(2.0)
        for _ in range(2):
            p.ramp(20.0, yaw=p.now["yaw"] + 2.0 * math.pi)
            p.hold(2.0)
        p.ramp(3.0, roll=d30)
        p.ramp(20.0, yaw=p.now["yaw"] + 2.0 * math.pi)
        p.ramp(3.0, roll=0.0)
        p.hold(2.0)
        p.ramp(3.0, pitch=-d30)
        p.ramp(20.0, yaw=p.now["yaw"] - 2.0 * math.pi)
        p.ramp(3.0, pitch=0.0)
        p.hold(3.0)
        if p.t_s >= target - 1e-9:
            break
    end_s = p.t_s if duration_s is None else duration_s
    roll, pitch, yaw = (p.schedule(n) for n in ("roll", "pitch", "yaw"))
    zero3 = lambda t: np.zeros((len(t), 3))  # noqa: E731
    return build_truth(
        "bench", imu_rate_hz, duration_samples(end_s, imu_rate_hz),
        vel_smooth=zero3, vibration=lambda t: (zero3(t), zero3(t)),
        q_nb=lambda t: euler_to_quat(roll.value(t), pitch.value(t), yaw.value(t)),
        mag_n_uT=mag_n_uT, origin_deg_m=origin)


# ---- rover -------------------------------------------------------------------

def _rover(seed, imu_rate_hz, duration_s, mag_n_uT, origin):
    rng = np.random.default_rng(seed)
    p = Plan(speed=0.0, turn=0.0, env=0.0)
    p.hold(12.0)

    def go(speed, accel_s=4.0):
        p.ramp(accel_s, speed=speed, env=1.0)

    def stop(decel_s=3.0, rest_s=4.0):
        p.ramp(decel_s, speed=0.0, env=0.0)
        p.hold(rest_s)

    target = duration_s if duration_s is not None else 0.0
    while True:
        go(2.0)
        p.hold(20.0)
        p.turn(math.pi / 2, 0.3)
        p.hold(10.0)
        stop()
        go(3.0)
        p.hold(8.0)
        p.turn(-2.0 * math.pi / 3, 0.35)
        p.hold(6.0)
        p.ramp(3.0, speed=1.5)
        p.turn(math.pi, 0.4)
        p.hold(5.0)
        stop(rest_s=5.0)
        go(2.5)
        p.hold(10.0)
        p.turn(-math.pi / 2, 0.3)
        p.hold(8.0)
        stop(rest_s=4.0)
        go(2.0, accel_s=3.0)
        p.hold(6.0)
        p.turn(math.pi / 2, 0.3)
        p.hold(4.0)
        stop(rest_s=5.0)
        if p.t_s >= target - 1e-9:
            break
    end_s = p.t_s if duration_s is None else duration_s
    speed, turn = p.schedule("speed"), p.schedule("turn")
    yaw0 = rng.uniform(0.0, 2.0 * math.pi)
    vib = Vibration(p.schedule("env"), freqs_hz=[4.1, 7.3],
                    accel_m_s2=[[0.0, 0.0, 0.3], [0.05, 0.05, 0.2]],
                    angle_rad=np.radians([[0.1, 0.1, 0.0], [0.05, 0.05, 0.02]]), rng=rng)

    def course(t):
        return yaw0 + turn.integral(t)

    def vel(t):
        c, v = course(t), speed.value(t)
        return np.stack([v * np.cos(c), v * np.sin(c), np.zeros_like(t)], axis=-1)

    def q_nb(t):
        z = np.zeros_like(t)
        return quat_mult(euler_to_quat(z, z, course(t)), rotvec_to_quat(vib.angular(t)))

    return build_truth("rover", imu_rate_hz, duration_samples(end_s, imu_rate_hz),
                       vel_smooth=vel, q_nb=q_nb, vibration=vib.linear,
                       mag_n_uT=mag_n_uT, origin_deg_m=origin)


# ---- heli --------------------------------------------------------------------

HELI_BLOCK_S = 300.0
HELI_OUTAGE_S = (150.0, 170.0)   # within each 300 s block
HELI_GLITCH_S = (225.0, 228.0)
HELI_GLITCH_N_M = (24.0, -32.0, 0.0)  # 40 m


def _heli(seed, imu_rate_hz, duration_s, mag_n_uT, origin):
    rng = np.random.default_rng(seed)
    total_s = HELI_BLOCK_S if duration_s is None else float(duration_s)
    closing_s = 8.0 + 3.0 + 3.0 + 9.0 + 3.0 + 3.0 + 4.0 + 8.0  # stop, descend, land, spin down
    p = Plan(speed=0.0, turn=0.0, vd=0.0, env=0.0)
    p.hold(12.0)
    p.ramp(4.0, env=1.0)            # rotor spin up on the ground
    p.hold(2.0)
    p.ramp(3.0, vd=-2.5)            # climb 22.5 m
    p.hold(6.0)
    p.ramp(3.0, vd=0.0)
    p.hold(3.0)
    height_m = 22.5
    laps = [(12.0, 25.0, 0.0), (15.0, 30.0, -1.5), (8.0, 20.0, 0.0), (12.0, 28.0, 1.5)]
    p.ramp(8.0, speed=laps[0][0])
    lap = 0
    while True:
        speed_m_s, bank_deg, climb_m_s = laps[lap % len(laps)]
        lap_s = 2 * (8.0 + math.pi * speed_m_s / (G0_M_S2 * math.tan(math.radians(bank_deg))))
        if p.t_s + lap_s + 4.0 + closing_s > total_s:
            break
        p.ramp(3.0, speed=speed_m_s)
        rate = G0_M_S2 * math.tan(math.radians(bank_deg)) / speed_m_s  # coordinated turn
        p.turn(math.pi, rate)
        if climb_m_s:
            p.ramp(2.0, vd=climb_m_s)
            p.ramp(2.0, vd=0.0)       # climbs or descends 2 * |climb| m
            height_m -= 2.0 * climb_m_s
            p.hold(4.0)
        else:
            p.hold(8.0)
        p.turn(math.pi, rate)
        p.hold(5.0)
        lap += 1
    p.ramp(8.0, speed=0.0)
    p.hold(3.0)
    descent_hold_s = height_m / 2.0 - 3.0  # ramps at 2 m/s cover 3 m
    p.ramp(3.0, vd=2.0)
    p.hold(descent_hold_s)
    p.ramp(3.0, vd=0.0)
    p.hold(3.0)
    p.ramp(4.0, env=0.0)            # spin down
    end_s = max(p.t_s + 8.0, total_s)

    speed, turn, vd = p.schedule("speed"), p.schedule("turn"), p.schedule("vd")
    yaw0 = rng.uniform(0.0, 2.0 * math.pi)
    vib = Vibration(p.schedule("env"), freqs_hz=[23.0, 11.5],
                    accel_m_s2=[[0.1, 0.1, 0.5], [0.3, 0.2, 0.1]],
                    angle_rad=np.radians([[0.02, 0.02, 0.01], [0.01, 0.02, 0.01]]), rng=rng)

    def course(t):
        return yaw0 + turn.integral(t)

    def vel(t):
        c, v = course(t), speed.value(t)
        return np.stack([v * np.cos(c), v * np.sin(c), vd.value(t)], axis=-1)

    def q_nb(t):
        c = course(t)
        roll, pitch = coordinated_roll_pitch(c, speed.value(t), speed.rate(t), turn.value(t),
                                             vd.rate(t))
        return quat_mult(euler_to_quat(roll, pitch, c), rotvec_to_quat(vib.angular(t)))

    n_blocks = int(math.ceil(end_s / HELI_BLOCK_S))
    outages = [(b * HELI_BLOCK_S + HELI_OUTAGE_S[0], b * HELI_BLOCK_S + HELI_OUTAGE_S[1])
               for b in range(n_blocks) if b * HELI_BLOCK_S + HELI_OUTAGE_S[1] < end_s]
    glitches = [(b * HELI_BLOCK_S + HELI_GLITCH_S[0], b * HELI_BLOCK_S + HELI_GLITCH_S[1],
                 HELI_GLITCH_N_M) for b in range(n_blocks)
                if b * HELI_BLOCK_S + HELI_GLITCH_S[1] < end_s]
    return build_truth("heli", imu_rate_hz, duration_samples(end_s, imu_rate_hz),
                       vel_smooth=vel, q_nb=q_nb, vibration=vib.linear,
                       mag_n_uT=mag_n_uT, origin_deg_m=origin,
                       gps_outages=outages, gps_glitches=glitches)


_BUILDERS = {"bench": _bench, "rover": _rover, "heli": _heli}


def make_truth(name: str, seed: int = 0, imu_rate_hz: float = 100.0,
               duration_s: float | None = None, mag_n_uT=None, origin_deg_m=None) -> Truth:
    """Ground truth of scenario ``name`` (see the module docstring).

    Parameters
    ----------
    name : one of ALL_SCENARIOS
    seed : int
        Named scenarios: draws the initial heading and vibration phases.
        Composed ones: draws everything (see ``services.sim.compose``).
    imu_rate_hz : float
        Sample rate of the truth (and of the IMU made from it).
    duration_s : float or None
        None: the scenario's own length.  Longer: the pattern repeats
        (heli: more circuits), at most ``MAX_DURATION_S``.  Shorter: bench
        and rover are cut off; heli flies fewer circuits.  ``random``: about
        how long it runs; the other composed scenarios have their own length.
    mag_n_uT : (3,) uT or None
        Earth field in NED; None: ``QUITO_FIELD_N_UT`` for the named
        scenarios, ``shared.geomag`` at the origin for the composed ones.
    origin_deg_m : (lat0_deg, lon0_deg, alt0_m MSL) or None
        None: ``QUITO_ORIGIN_DEG_M`` for the named scenarios, drawn from the
        seed for the composed ones.
    """
    if name not in ALL_SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(ALL_SCENARIOS)}")
    if not 10.0 <= imu_rate_hz <= 2000.0:
        raise ValueError(f"imu_rate_hz must be in [10, 2000], not {imu_rate_hz}")
    if duration_s is not None and not 0 < duration_s <= MAX_DURATION_S:
        raise ValueError(f"duration_s must be in (0, {MAX_DURATION_S}], not {duration_s}")
    if name in COMPOSED:
        return _composed(name, seed, float(imu_rate_hz), duration_s, mag_n_uT, origin_deg_m)
    return _BUILDERS[name](seed, float(imu_rate_hz), duration_s,
                           QUITO_FIELD_N_UT if mag_n_uT is None else mag_n_uT,
                           QUITO_ORIGIN_DEG_M if origin_deg_m is None else origin_deg_m)


def _composed(name, seed, imu_rate_hz, duration_s, mag_n_uT, origin_deg_m) -> Truth:
    # Imported here: the world magnetic model's geoid takes a while to load,
    # and the named scenarios do not need it.
    from services.sim import compose

    if mag_n_uT is not None:
        raise ValueError("composed scenarios take their field from shared.geomag at the origin")
    if name == "random":
        truth = compose.make_random_truth(seed, imu_rate_hz, duration_s, origin_deg_m=origin_deg_m)
    elif duration_s is not None:
        raise ValueError(f"the {name} scenario has its own length: give no duration_s")
    else:
        build = {"spin": compose.spin_truth, "brake": compose.brake_truth,
                 "magnets": compose.magnets_truth}[name]
        truth = build(seed, imu_rate_hz, origin_deg_m)
    return truth
