"""Scenarios composed from steps, and the random scenario generator.

``compose_truth(vehicle, steps, events)`` turns a list of motion steps (a
ground vehicle's or an air vehicle's) and a list of timed events into a
``Truth`` whose ``segments`` say what happens when::

    truth = compose_truth("ground", [
        stand(1.0), turn_in_place(360.0, 30.0),      # a pivot at start-up
        stand(2.0), drive(4.0, 10.0), brake(0.7),   # hard braking from 4 m/s
        stand(5.0)], [magnet_attached(20.0, (15.0, 0.0, -5.0))], seed=3)

``make_random_truth(seed)`` draws a vehicle, a place on Earth and a few
minutes of random steps and events (turns in place, also at start-up; drives
with turns, gentle stops and hard braking; take-off, circuits, climbs,
hovering, landing; GPS outages and glitches; magnets near and attached; a
magnetometer board swap), every one within what the board's sensors measure.

Ground vehicles stay level with their yaw along the course (a skid-steer
pivots in place; driving obeys the non-holonomic constraint: no sideways or
vertical velocity but for a millimetre-per-second vibration) and vibrate
(4-9 Hz) only while they move.  Air vehicles fly coordinated (body z along
the thrust, yaw along the course, as ``heli``), vibrate (10-30 Hz) while
their rotor runs, and stand on the ground (height 0) before take-off and
after landing.  Motion is built from the septic smoothstep ramps of
``services.sim.motion``: velocity C3, attitude C2, body rates C1, and the
vehicle is exactly still (``Truth.stationary``) when a step stands still.

The earth field is ``shared.geomag`` at the origin on ``UTC_START``; the
named scenarios' Quito constant is not used here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from services.sim.motion import Plan, Vibration, coordinated_roll_pitch, duration_samples
from services.sim.sensors import UTC_START
from services.sim.truth import (
    QUITO_ORIGIN_DEG_M,
    Magnet,
    Segment,
    Truth,
    build_truth,
    euler_to_quat,
    quat_mult,
    rotvec_to_quat,
)
from shared import G0_M_S2
from shared.geomag import decimal_year, earth_field

GROUND, AIR = "ground", "air"
VEHICLES = (GROUND, AIR)

MOTION_KINDS = {
    GROUND: ("stand", "turn_in_place", "drive", "turn", "stop", "brake"),
    AIR: ("stand", "spin_up", "idle", "turn_in_place", "take_off", "hover", "cruise", "turn",
          "circuit", "climb", "stop", "land", "spin_down"),
}
EVENT_KINDS = ("gps_outage", "gps_glitch", "magnet_near", "magnet_attached", "board_swap")

_VIBRATION = {
    # tones (Hz), NED linear amplitude (m/s^2) and body angular amplitude (deg)
    GROUND: ([4.1, 7.3], [[0.0, 0.0, 0.3], [0.05, 0.05, 0.2]],
             [[0.1, 0.1, 0.0], [0.05, 0.05, 0.02]]),
    AIR: ([23.0, 11.5], [[0.1, 0.1, 0.5], [0.3, 0.2, 0.1]],
          [[0.02, 0.02, 0.01], [0.01, 0.02, 0.01]]),
}


# ---- the step language -------------------------------------------------------

def _plain(value):
    """Numbers as plain Python floats (numpy scalars print and serialise badly)."""
    if isinstance(value, (bool, int, str)) or value is None:
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    return float(value)


@dataclass(frozen=True)
class Step:
    """One motion step: ``kind`` and its parameters (units in the names)."""

    kind: str
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "params", {k: _plain(v) for k, v in self.params.items()})


def stand(duration_s: float) -> Step:
    """Stand still on the ground (exactly stationary if nothing runs)."""
    return Step("stand", dict(duration_s=duration_s))


def hold(duration_s: float) -> Step:
    """Keep the current motion: drive or cruise on, hover, or stand."""
    return Step("hold", dict(duration_s=duration_s))


def turn_in_place(angle_deg: float, rate_deg_s: float, ramp_s: float = 1.0) -> Step:
    """Turn about the vertical without moving (a skid-steer pivot, a compass
    turn, a multirotor yawing on the pad or hovering): ``angle_deg`` (sign:
    clockwise from above positive) at a peak ``rate_deg_s``, ramps of ``ramp_s``."""
    return Step("turn_in_place", dict(angle_deg=angle_deg, rate_deg_s=rate_deg_s, ramp_s=ramp_s))


def drive(speed_m_s: float, duration_s: float = 0.0, accel_s: float = 3.0) -> Step:
    """Change speed to ``speed_m_s`` over ``accel_s``, then keep it ``duration_s``
    (an air vehicle cruises: it must be flying)."""
    return Step("drive", dict(speed_m_s=speed_m_s, duration_s=duration_s, accel_s=accel_s))


def turn(angle_deg: float, rate_deg_s: float | None = None, bank_deg: float | None = None,
         ramp_s: float = 2.0) -> Step:
    """Turn the course while moving: at a peak rate (ground) or banked (air,
    coordinated: rate = g tan(bank) / speed)."""
    return Step("turn", dict(angle_deg=angle_deg, rate_deg_s=rate_deg_s, bank_deg=bank_deg,
                             ramp_s=ramp_s))


def stop(duration_s: float = 4.0) -> Step:
    """Slow to a standstill (ground) or a hover (air) over ``duration_s``."""
    return Step("stop", dict(duration_s=duration_s))


def brake(decel_g: float) -> Step:
    """Brake hard to a standstill, peak deceleration ``decel_g`` (ground)."""
    return Step("brake", dict(decel_g=decel_g))


def climb(height_m: float, rate_m_s: float, ramp_s: float = 2.0) -> Step:
    """Change height by ``height_m`` (negative: descend) at ``rate_m_s`` (air,
    at any speed; from the ground it is a take-off, to it a landing)."""
    return Step("climb", dict(height_m=height_m, rate_m_s=rate_m_s, ramp_s=ramp_s))


def land(rate_m_s: float = 1.0, ramp_s: float = 2.0) -> Step:
    """Descend from the hover to the ground (air)."""
    return Step("land", dict(rate_m_s=rate_m_s, ramp_s=ramp_s))


def spin_up(duration_s: float = 4.0) -> Step:
    """Start the rotor on the ground (vibration rises; no longer stationary)."""
    return Step("spin_up", dict(duration_s=duration_s))


def spin_down(duration_s: float = 4.0) -> Step:
    """Stop the rotor on the ground."""
    return Step("spin_down", dict(duration_s=duration_s))


def circuit(bank_deg: float, straight_s: float) -> Step:
    """A racetrack lap at the current speed: two banked half turns with
    straights of ``straight_s`` (air)."""
    return Step("circuit", dict(bank_deg=bank_deg, straight_s=straight_s))


@dataclass(frozen=True)
class Event:
    """A timed event: ``kind`` in EVENT_KINDS, from ``t_s``, with parameters."""

    kind: str
    t_s: float
    params: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "t_s", float(self.t_s))
        object.__setattr__(self, "params", {k: _plain(v) for k, v in self.params.items()})


def gps_outage(t0_s: float, duration_s: float) -> Event:
    """No fix for ``duration_s`` from ``t0_s``."""
    return Event("gps_outage", t0_s, dict(duration_s=duration_s))


def gps_glitch(t0_s: float, duration_s: float, offset_n_m) -> Event:
    """Fixes off by ``offset_n_m`` (3,) m NED for ``duration_s``."""
    return Event("gps_glitch", t0_s, dict(duration_s=duration_s,
                                          offset_n_m=[float(x) for x in offset_n_m]))


def magnet_near(t_s: float, distance_m: float, peak_uT: float, side: int = 1,
                moment_dir_n=(0.0, 0.0, 1.0)) -> Event:
    """A magnet standing beside the path: ``distance_m`` to the side (``side``
    +1 right, -1 left of the course, or of the heading at rest) of where the
    vehicle is at ``t_s``, level with it, its moment along ``moment_dir_n``
    (NED) and as strong as to give ``peak_uT`` there."""
    return Event("magnet_near", t_s, dict(distance_m=distance_m, peak_uT=peak_uT, side=side,
                                          moment_dir_n=[float(x) for x in moment_dir_n]))


def magnet_attached(t0_s: float, field_b_uT) -> Event:
    """A magnet fixed to the vehicle from ``t0_s``: its field (3,) uT in body."""
    return Event("magnet_attached", t0_s, dict(field_b_uT=[float(x) for x in field_b_uT]))


def board_swap(t0_s: float, board: int = 1) -> Event:
    """From ``t0_s`` the magnetometer is board ``board``'s (its own hard and soft iron)."""
    return Event("board_swap", t0_s, dict(board=int(board)))


# ---- composing -------------------------------------------------------------------

class _Composer:
    """Runs steps into the knots of a Plan, keeping the vehicle's state."""

    def __init__(self, vehicle: str):
        self.vehicle = vehicle
        self.p = Plan(speed=0.0, turn=0.0, vd=0.0, env=0.0)
        self.height_m = 0.0
        self.segments: list[Segment] = []

    @property
    def speed_m_s(self) -> float:
        return self.p.now["speed"]

    def _need(self, ok: bool, step: Step, why: str):
        if not ok:
            raise ValueError(f"{self.vehicle} step {step.kind}{step.params} at "
                             f"{self.p.t_s:.1f} s: {why}")

    def run(self, step: Step):
        t0 = self.p.t_s
        handler = getattr(self, f"_{step.kind}", None)
        self._need(handler is not None, step, "unknown step")
        kind, params = handler(step, **step.params)
        self.segments.append(Segment(kind, t0, self.p.t_s, params))

    def _still_kind(self) -> str:
        if self.speed_m_s > 0.0:
            return "drive" if self.vehicle == GROUND else "cruise"
        if self.height_m > 0.0:
            return "hover"
        return "idle" if self.vehicle == AIR and self.p.now["env"] > 0.0 else "stand"

    def _stand(self, step, duration_s):
        self._need(self.speed_m_s == 0.0 and self.height_m == 0.0, step,
                   "not at rest on the ground")
        self.p.hold(duration_s)
        return "stand", dict(duration_s=duration_s)

    def _hold(self, step, duration_s):
        kind = self._still_kind()
        self.p.hold(duration_s)
        return kind, dict(duration_s=duration_s, speed_m_s=self.speed_m_s)

    def _turn_in_place(self, step, angle_deg, rate_deg_s, ramp_s):
        self._need(self.speed_m_s == 0.0, step, "turning in place needs speed 0")
        self._need(0.0 < rate_deg_s <= 200.0, step, "rate_deg_s must be in (0, 200]")
        rate = math.copysign(math.radians(rate_deg_s), angle_deg)
        hold_s = abs(math.radians(angle_deg) / rate) - ramp_s
        self._need(hold_s >= 0.0, step, "angle too small for its ramps")
        # A ground vehicle's motors vibrate while it pivots; an air vehicle's
        # vibration is its rotor's, running or not.
        env_on = dict(env=1.0) if self.vehicle == GROUND else {}
        env_off = dict(env=0.0) if self.vehicle == GROUND else {}
        self.p.ramp(ramp_s, turn=rate, **env_on)
        self.p.hold(hold_s)
        self.p.ramp(ramp_s, turn=0.0, **env_off)
        return "turn_in_place", dict(angle_deg=angle_deg, rate_deg_s=rate_deg_s,
                                     airborne=self.height_m > 0.0)

    def _drive(self, step, speed_m_s, duration_s, accel_s):
        self._need(speed_m_s >= 0.0 and accel_s > 0.0, step, "needs speed >= 0, accel_s > 0")
        if self.vehicle == AIR:
            self._need(self.height_m > 0.0, step, "an air vehicle cruises only when flying")
            self.p.ramp(accel_s, speed=speed_m_s)
        else:
            self.p.ramp(accel_s, speed=speed_m_s, env=1.0 if speed_m_s > 0.0 else 0.0)
        self.p.hold(duration_s)
        return ("drive" if self.vehicle == GROUND else "cruise"), dict(
            speed_m_s=speed_m_s, duration_s=duration_s, accel_s=accel_s)

    def _turn(self, step, angle_deg, rate_deg_s, bank_deg, ramp_s):
        v = self.speed_m_s
        self._need(v > 0.0, step, "turning the course needs speed (else turn_in_place)")
        if bank_deg is not None:
            rate = G0_M_S2 * math.tan(math.radians(bank_deg)) / v
        else:
            self._need(rate_deg_s is not None and rate_deg_s > 0.0, step, "give rate_deg_s > 0")
            rate = math.radians(rate_deg_s)
        angle = math.radians(angle_deg)
        self.p.turn(angle, rate, min(ramp_s, abs(angle) / rate))
        return "turn", dict(angle_deg=angle_deg, rate_deg_s=math.degrees(rate),
                            lateral_g=v * rate / G0_M_S2)

    def _stop(self, step, duration_s):
        v0 = self.speed_m_s
        self._need(v0 > 0.0, step, "already stopped")
        self.p.ramp(duration_s, speed=0.0, **(dict(env=0.0) if self.vehicle == GROUND else {}))
        return "stop", dict(from_speed_m_s=v0, duration_s=duration_s)

    def _brake(self, step, decel_g):
        v0 = self.speed_m_s
        self._need(self.vehicle == GROUND and v0 > 0.0, step, "braking is for a moving ground "
                   "vehicle")
        # The smoothstep's peak rate is 35/16 of its mean.
        duration_s = 35.0 / 16.0 * v0 / (decel_g * G0_M_S2)
        self.p.ramp(duration_s, speed=0.0, env=0.0)
        return "brake", dict(from_speed_m_s=v0, decel_g=decel_g, duration_s=duration_s)

    def _climb(self, step, height_m, rate_m_s, ramp_s):
        self._need(self.vehicle == AIR, step, "only an air vehicle climbs")
        self._need(rate_m_s > 0.0 and height_m != 0.0, step, "needs rate_m_s > 0, height_m != 0")
        self._need(self.p.now["env"] == 1.0, step, "the rotor must run")
        self._need(self.height_m + height_m >= -1e-9, step, "would go below the ground")
        hold_s = abs(height_m) / rate_m_s - ramp_s  # the two ramps cover rate * ramp_s
        self._need(hold_s >= 0.0, step, "height too small for its ramps at this rate")
        kind = ("take_off" if self.height_m == 0.0 else
                "land" if abs(self.height_m + height_m) < 1e-9 else "climb")
        self._need(kind != "land" or self.speed_m_s == 0.0, step, "land from a hover")
        self.p.ramp(ramp_s, vd=-math.copysign(rate_m_s, height_m))
        self.p.hold(hold_s)
        self.p.ramp(ramp_s, vd=0.0)
        self.height_m = 0.0 if kind == "land" else self.height_m + height_m
        return kind, dict(height_m=height_m, rate_m_s=rate_m_s)

    def _land(self, step, rate_m_s, ramp_s):
        self._need(self.height_m > 0.0, step, "not flying")
        return self._climb(step, -self.height_m, rate_m_s, ramp_s)

    def _spin_up(self, step, duration_s):
        self._need(self.vehicle == AIR and self.height_m == 0.0, step, "on the ground (air)")
        self.p.ramp(duration_s, env=1.0)
        return "spin_up", dict(duration_s=duration_s)

    def _spin_down(self, step, duration_s):
        self._need(self.vehicle == AIR and self.height_m == 0.0 and self.speed_m_s == 0.0, step,
                   "landed (air)")
        self.p.ramp(duration_s, env=0.0)
        return "spin_down", dict(duration_s=duration_s)

    def _circuit(self, step, bank_deg, straight_s):
        v = self.speed_m_s
        self._need(self.vehicle == AIR and v > 0.0 and self.height_m > 0.0, step, "flying")
        rate = G0_M_S2 * math.tan(math.radians(bank_deg)) / v
        for _ in range(2):
            self.p.turn(math.pi, rate, min(2.0, math.pi / rate))
            self.p.hold(straight_s)
        return "circuit", dict(speed_m_s=v, bank_deg=bank_deg, straight_s=straight_s)


def _event_segment(ev: Event) -> Segment:
    if ev.kind in ("gps_outage", "gps_glitch"):
        return Segment(ev.kind, ev.t_s, ev.t_s + ev.params["duration_s"], dict(ev.params))
    return Segment(ev.kind, ev.t_s, ev.t_s, dict(ev.params))


def _place_magnet(ev: Event, truth: Truth) -> Magnet:
    """The magnet of a ``magnet_near`` event, beside the vehicle's place at its time."""
    k = int(np.clip(np.searchsorted(truth.t_s, ev.t_s), 0, len(truth) - 1))
    vel = truth.vel_n_m_s[k]
    course = (math.atan2(vel[1], vel[0]) if math.hypot(vel[0], vel[1]) > 0.1
              else float(truth.euler_rad[k, 2]))
    right_n = np.array([-math.sin(course), math.cos(course), 0.0])
    r_n = ev.params["side"] * ev.params["distance_m"] * right_n  # from the vehicle to the magnet
    direction = np.asarray(ev.params["moment_dir_n"], float)
    direction /= np.linalg.norm(direction)
    # |B| at r from a dipole m: mu0/(4 pi) |m| sqrt(1 + 3 cos^2 theta) / r^3
    cos_theta = float(direction @ (-r_n / np.linalg.norm(r_n)))
    r3 = ev.params["distance_m"] ** 3
    moment = ev.params["peak_uT"] * 1e-6 * r3 / (1e-7 * math.sqrt(1.0 + 3.0 * cos_theta ** 2))
    return Magnet(truth.pos_n_m[k] + r_n, moment * direction)


def compose_truth(vehicle: str, steps, events=(), *, seed: int = 0, imu_rate_hz: float = 100.0,
                  yaw0_rad: float | None = None, origin_deg_m=QUITO_ORIGIN_DEG_M,
                  mag_n_uT=None, scenario: str = "composed") -> Truth:
    """Truth of ``steps`` (Step list) and ``events`` (Event list) for ``vehicle``.

    Parameters
    ----------
    vehicle : "ground" or "air"
    steps : list of Step
        Run one after the other from rest on the ground at the origin.  A
        step that does not fit the vehicle's state (a brake at rest, a
        landing while cruising...) is a ``ValueError`` saying so.
    events : list of Event
        GPS outages and glitches, magnets near and attached, board swaps.
    seed : int
        Draws the vibration (phases, amplitude 0.5-1.5 times, tones 0.8-1.25
        times the base) and, unless ``yaw0_rad`` is given, the initial heading.
    origin_deg_m : (lat0_deg, lon0_deg, alt0_m MSL)
    mag_n_uT : (3,) uT or None
        Earth field; None: ``shared.geomag`` at the origin on ``UTC_START``.
    """
    if vehicle not in VEHICLES:
        raise ValueError(f"vehicle must be one of {VEHICLES}, not {vehicle!r}")
    rng = np.random.default_rng([int(seed), 2001])
    yaw0 = float(rng.uniform(0.0, 2.0 * math.pi)) if yaw0_rad is None else float(yaw0_rad)
    comp = _Composer(vehicle)
    for step in steps:
        comp.run(step)
    p = comp.p
    speed, turn_rate, vd, env = (p.schedule(n) for n in ("speed", "turn", "vd", "env"))
    tones_hz, accel, angle_deg = _VIBRATION[vehicle]
    amp = rng.uniform(0.5, 1.5)
    vib = Vibration(env, freqs_hz=np.asarray(tones_hz) * rng.uniform(0.8, 1.25, len(tones_hz)),
                    accel_m_s2=amp * np.asarray(accel), angle_rad=amp * np.radians(angle_deg),
                    rng=rng)

    def course(t):
        return yaw0 + turn_rate.integral(t)

    def vel(t):
        c, v = course(t), speed.value(t)
        return np.stack([v * np.cos(c), v * np.sin(c), vd.value(t)], axis=-1)

    def q_nb(t):
        c = course(t)
        if vehicle == GROUND:
            z = np.zeros_like(t)
            level = euler_to_quat(z, z, c)
        else:
            roll, pitch = coordinated_roll_pitch(c, speed.value(t), speed.rate(t),
                                                 turn_rate.value(t), vd.rate(t))
            level = euler_to_quat(roll, pitch, c)
        return quat_mult(level, rotvec_to_quat(vib.angular(t)))

    if mag_n_uT is None:
        mag_n_uT = earth_field(*origin_deg_m, decimal_year(UTC_START)).field_n_uT
    by_kind = {kind: [e for e in events if e.kind == kind] for kind in EVENT_KINDS}
    unknown = [e.kind for e in events if e.kind not in EVENT_KINDS]
    if unknown:
        raise ValueError(f"unknown event kind(s) {unknown}; choose from {EVENT_KINDS}")
    truth = build_truth(
        scenario, imu_rate_hz, duration_samples(p.t_s, imu_rate_hz), vel_smooth=vel, q_nb=q_nb,
        vibration=vib.linear, mag_n_uT=mag_n_uT, origin_deg_m=origin_deg_m,
        gps_outages=[(e.t_s, e.t_s + e.params["duration_s"]) for e in by_kind["gps_outage"]],
        gps_glitches=[(e.t_s, e.t_s + e.params["duration_s"], e.params["offset_n_m"])
                      for e in by_kind["gps_glitch"]],
        mag_attached=[(e.t_s, np.asarray(e.params["field_b_uT"], float))
                      for e in by_kind["magnet_attached"]],
        mag_boards=[(e.t_s, e.params["board"]) for e in by_kind["board_swap"]],
        vehicle=vehicle)
    magnets = [_place_magnet(e, truth) for e in by_kind["magnet_near"]]
    segments = comp.segments + sorted((_event_segment(e) for e in events),
                                      key=lambda s: s.t0_s)
    return replace(truth, magnets=magnets, segments=segments)


# ---- the random generator -------------------------------------------------------

RANDOM_DURATION_S = (150.0, 300.0)
RANDOM_LAT_DEG = (-60.0, 60.0)
"""Random origins stay within these latitudes (uniform over the sphere's
area between them): beyond them the horizontal field gets weak in places."""


def random_origin(rng: np.random.Generator) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m MSL) anywhere between ``RANDOM_LAT_DEG``, 0-3000 m."""
    lo, hi = (math.sin(math.radians(x)) for x in RANDOM_LAT_DEG)
    lat = math.degrees(math.asin(rng.uniform(lo, hi)))
    return lat, float(rng.uniform(-180.0, 180.0)), float(rng.uniform(0.0, 3000.0))


def _start_up_spin(rng, steps, rotor_running: bool):
    """A turn in place in the first seconds: 5-60 deg/s for 4-25 s."""
    rate = rng.uniform(5.0, 60.0)
    angle = math.copysign(rate * rng.uniform(4.0, 25.0), rng.uniform(-1, 1))
    steps.append(stand(rng.uniform(0.3, 3.0)))
    if rotor_running:
        steps.append(spin_up(rng.uniform(2.0, 4.0)))
    steps.append(turn_in_place(angle, rate, ramp_s=min(1.0, abs(angle) / rate / 3.0)))


def _ground_steps(rng, target_s):
    steps = []
    if rng.uniform() < 0.5:
        _start_up_spin(rng, steps, rotor_running=False)
        steps.append(stand(rng.uniform(2.0, 6.0)))
    else:
        steps.append(stand(rng.uniform(5.0, 15.0)))
    elapsed = lambda: sum(_step_duration_s(s) for s in steps)  # noqa: E731
    while not steps or elapsed() < target_s - 40.0:
        v = rng.uniform(1.5, 5.0)
        steps.append(drive(v, rng.uniform(3.0, 12.0), accel_s=rng.uniform(2.0, 5.0)))
        for _ in range(int(rng.integers(0, 3))):
            rate_deg_s = min(rng.uniform(10.0, 30.0), math.degrees(0.3 * G0_M_S2 / v))
            steps.append(turn(rng.choice([-1, 1]) * rng.uniform(30.0, 180.0), rate_deg_s))
            steps.append(hold(rng.uniform(2.0, 10.0)))
            if rng.uniform() < 0.3:
                v = rng.uniform(1.5, 5.0)
                steps.append(drive(v, rng.uniform(2.0, 6.0), accel_s=rng.uniform(2.0, 4.0)))
        if v < 2.0 or rng.uniform() < 0.5:
            if v < 2.0 and rng.uniform() < 0.5:
                v = rng.uniform(2.0, 5.0)
                steps.append(drive(v, rng.uniform(2.0, 6.0), accel_s=rng.uniform(2.0, 4.0)))
            if v >= 2.0:
                steps.append(brake(rng.uniform(0.3, 0.8)))
            else:
                steps.append(stop(rng.uniform(2.0, 4.0)))
        else:
            steps.append(stop(rng.uniform(2.0, 4.0)))
        steps.append(stand(rng.uniform(2.0, 10.0)))
        if rng.uniform() < 0.35:
            rate = rng.uniform(5.0, 60.0)
            steps.append(turn_in_place(math.copysign(rate * rng.uniform(3.0, 15.0),
                                                     rng.uniform(-1, 1)), rate))
            steps.append(stand(rng.uniform(1.0, 5.0)))
    steps.append(stand(rng.uniform(5.0, 10.0)))
    return steps


def _air_steps(rng, target_s):
    steps = []
    if rng.uniform() < 0.5:  # a compass turn with the rotor off, or the pad yaw with it on
        _start_up_spin(rng, steps, rotor_running=rng.uniform() < 0.5)
    else:
        steps.append(stand(rng.uniform(5.0, 15.0)))
    if not any(s.kind == "spin_up" for s in steps):
        steps.append(spin_up(rng.uniform(3.0, 5.0)))
    steps.append(hold(rng.uniform(1.0, 4.0)))
    height = rng.uniform(10.0, 40.0)
    steps.append(climb(height, rng.uniform(1.5, 3.0)))
    steps.append(hold(rng.uniform(2.0, 5.0)))
    elapsed = lambda: sum(_step_duration_s(s) for s in steps)  # noqa: E731
    while True:  # at least one flight
        v = rng.uniform(5.0, 15.0)
        steps.append(drive(v, rng.uniform(2.0, 8.0), accel_s=rng.uniform(4.0, 8.0)))
        for _ in range(int(rng.integers(1, 3))):
            steps.append(circuit(rng.uniform(15.0, 30.0), rng.uniform(3.0, 10.0)))
            if rng.uniform() < 0.5:
                dh = rng.choice([-1, 1]) * rng.uniform(2.0, 8.0)
                if height + dh < 8.0:
                    dh = abs(dh)
                steps.append(climb(dh, min(rng.uniform(1.0, 2.0), abs(dh) / 2.0)))
                height += dh
            if rng.uniform() < 0.4:
                steps.append(turn(rng.choice([-1, 1]) * rng.uniform(45.0, 180.0),
                                  bank_deg=rng.uniform(15.0, 30.0)))
        steps.append(stop(rng.uniform(5.0, 9.0)))
        steps.append(hold(rng.uniform(2.0, 6.0)))
        if rng.uniform() < 0.4:
            rate = rng.uniform(10.0, 60.0)
            steps.append(turn_in_place(math.copysign(rate * rng.uniform(3.0, 8.0),
                                                     rng.uniform(-1, 1)), rate))
            steps.append(hold(rng.uniform(1.0, 3.0)))
        if elapsed() >= target_s - height / 1.5 - 60.0:  # what landing and after take
            break
    steps.append(land(rng.uniform(1.0, 2.0)))
    steps.append(hold(rng.uniform(1.0, 3.0)))
    steps.append(spin_down(rng.uniform(3.0, 5.0)))
    steps.append(stand(rng.uniform(5.0, 10.0)))
    return steps


def _step_duration_s(step: Step) -> float:
    """Rough length of a step (to plan a run's length; the composer has the exact one)."""
    p = step.params
    if "duration_s" in p:
        return p["duration_s"] + p.get("accel_s", 0.0)
    if step.kind == "turn_in_place":
        return abs(p["angle_deg"]) / p["rate_deg_s"] + p["ramp_s"]
    if step.kind == "climb":
        return abs(p["height_m"]) / p["rate_m_s"] + p["ramp_s"]
    if step.kind == "circuit":
        return 2.0 * p["straight_s"] + 30.0
    return 8.0


def _random_events(rng, truth: Truth, vehicle: str) -> list[Event]:
    """GPS outages and glitches, magnets and a board swap at random, within the run."""
    end_s = float(truth.t_s[-1])
    taken: list[tuple[float, float]] = []

    def free_slot(length_s, lo_s, hi_s):
        for _ in range(50):
            t0 = rng.uniform(lo_s, max(lo_s, hi_s - length_s))
            if all(t0 + length_s + 5.0 < a or t0 > b + 5.0 for a, b in taken):
                taken.append((t0, t0 + length_s))
                return t0
        return None

    events = []
    for _ in range(int(rng.choice([0, 1, 1, 2]))):
        length = rng.uniform(8.0, 25.0)
        t0 = free_slot(length, 20.0, end_s - 20.0)
        if t0 is not None:
            events.append(gps_outage(t0, length))
    for _ in range(int(rng.choice([0, 1, 1, 2]))):
        length = rng.uniform(1.0, 5.0)
        t0 = free_slot(length, 20.0, end_s - 20.0)
        if t0 is not None:
            bearing = rng.uniform(0.0, 2.0 * math.pi)
            size = rng.uniform(10.0, 50.0)
            events.append(gps_glitch(t0, length, (size * math.cos(bearing),
                                                  size * math.sin(bearing),
                                                  rng.uniform(-5.0, 5.0))))
    moving = [s for s in truth.segments if s.kind in ("drive", "cruise") and s.t1_s - s.t0_s > 2]
    if rng.uniform() < 0.4:
        # ground: beside the road while driving; air: beside the pad before take-off
        if vehicle == GROUND and moving:
            seg = moving[int(rng.integers(len(moving)))]
            t_s = rng.uniform(seg.t0_s + 1.0, seg.t1_s - 1.0)
            distance = rng.uniform(0.7, 3.0)
        else:
            t_s = 0.0
            distance = rng.uniform(0.8, 2.5)
        direction = rng.normal(size=3)
        events.append(magnet_near(t_s, distance, rng.uniform(5.0, 30.0),
                                  side=int(rng.choice([-1, 1])), moment_dir_n=direction))
    if rng.uniform() < 0.3:
        direction = rng.normal(size=3)
        events.append(magnet_attached(rng.uniform(0.4, 0.8) * end_s,
                                      rng.uniform(5.0, 30.0) * direction
                                      / np.linalg.norm(direction)))
    stands = [s for s in truth.segments if s.kind == "stand" and s.t0_s > 30.0
              and s.t1_s - s.t0_s > 2.0]
    if stands and rng.uniform() < 0.2:
        seg = stands[int(rng.integers(len(stands)))]
        events.append(board_swap(rng.uniform(seg.t0_s + 0.5, seg.t1_s - 0.5), 1))
    return events


def make_random_truth(seed: int, imu_rate_hz: float = 100.0, duration_s: float | None = None,
                      vehicle: str | None = None, origin_deg_m=None) -> Truth:
    """A random scenario: vehicle, place, motion and events drawn from ``seed``.

    Parameters
    ----------
    seed : int
        The same seed gives the same scenario (bit for bit).
    imu_rate_hz : float
    duration_s : float or None
        About how long (the run ends at rest after the last step that fits);
        None: drawn in ``RANDOM_DURATION_S``.
    vehicle : "ground", "air" or None (drawn)
    origin_deg_m : (lat0_deg, lon0_deg, alt0_m MSL) or None (``random_origin``)

    Returns
    -------
    Truth
        ``scenario`` "random", ``segments`` listing every step and event
        with its times (``Segment.describe`` for reports).
    """
    rng = np.random.default_rng([int(seed), 1001])
    vehicle = vehicle or (GROUND if rng.uniform() < 0.5 else AIR)
    if vehicle not in VEHICLES:
        raise ValueError(f"vehicle must be one of {VEHICLES}, not {vehicle!r}")
    target_s = float(rng.uniform(*RANDOM_DURATION_S) if duration_s is None else duration_s)
    origin = random_origin(rng) if origin_deg_m is None else tuple(origin_deg_m)
    steps = (_ground_steps if vehicle == GROUND else _air_steps)(rng, target_s)
    truth = compose_truth(vehicle, steps, seed=seed, imu_rate_hz=imu_rate_hz,
                          origin_deg_m=origin, scenario="random")
    events = _random_events(rng, truth, vehicle)
    return compose_truth(vehicle, steps, events, seed=seed, imu_rate_hz=imu_rate_hz,
                         origin_deg_m=origin, scenario="random")


# ---- named composed scenarios -------------------------------------------------------

def spin_truth(seed: int, imu_rate_hz: float = 100.0, origin_deg_m=None) -> Truth:
    """A level turn in place at start-up (even seeds: a skid-steer pivot after
    1 s; odd: an air vehicle yawing on the pad with its rotor running), at a
    rate drawn in 5-60 deg/s for 8-20 s, then a short drive or flight with
    a second turn in place at rest."""
    rng = np.random.default_rng([int(seed), 3001])
    origin = random_origin(rng) if origin_deg_m is None else tuple(origin_deg_m)
    rate = rng.uniform(5.0, 60.0)
    angle = math.copysign(rate * rng.uniform(8.0, 20.0), rng.uniform(-1, 1))
    if seed % 2 == 0:
        vehicle = GROUND
        steps = [stand(1.0), turn_in_place(angle, rate), stand(3.0), drive(3.0, 15.0),
                 turn(90.0, 20.0), hold(8.0), stop(3.0), stand(4.0),
                 turn_in_place(-angle, rate), stand(8.0)]
    else:
        vehicle = AIR
        steps = [stand(1.0), spin_up(2.0), turn_in_place(angle, rate), hold(3.0),
                 climb(15.0, 2.0), hold(3.0), drive(10.0, 5.0, 6.0), circuit(25.0, 5.0),
                 stop(6.0), hold(3.0), turn_in_place(-angle, rate), hold(2.0), land(1.5),
                 hold(2.0), spin_down(3.0), stand(8.0)]
    return compose_truth(vehicle, steps, seed=seed, imu_rate_hz=imu_rate_hz, origin_deg_m=origin,
                         scenario="spin")


def brake_truth(seed: int, imu_rate_hz: float = 100.0, origin_deg_m=None) -> Truth:
    """A ground vehicle braking hard five times: from 2, 3, 4, 5 m/s and a
    drawn 2-5 m/s, each at a peak deceleration drawn in 0.6-0.8 g, to a
    standstill of 5 s (``Truth.stationary`` exactly then)."""
    rng = np.random.default_rng([int(seed), 3002])
    origin = random_origin(rng) if origin_deg_m is None else tuple(origin_deg_m)
    steps = [stand(10.0)]
    for v in (2.0, 3.0, 4.0, 5.0, rng.uniform(2.0, 5.0)):
        steps += [drive(v, rng.uniform(5.0, 10.0), accel_s=rng.uniform(2.0, 4.0)),
                  turn(rng.choice([-1, 1]) * rng.uniform(30.0, 90.0), 20.0), hold(2.0),
                  brake(rng.uniform(0.6, 0.8)), stand(5.0)]
    return compose_truth(GROUND, steps, seed=seed, imu_rate_hz=imu_rate_hz, origin_deg_m=origin,
                         scenario="brake")


def magnets_truth(seed: int, imu_rate_hz: float = 100.0, origin_deg_m=None) -> Truth:
    """A ground vehicle that turns twice in place at rest (a compass
    calibration), drives past a magnet standing 1-2 m beside the road (15-30
    uT there), stops, and from then on carries a magnet attached to it (10-25
    uT in body) while it drives on with turns."""
    rng = np.random.default_rng([int(seed), 3003])
    origin = random_origin(rng) if origin_deg_m is None else tuple(origin_deg_m)
    steps = [stand(10.0), turn_in_place(720.0, 30.0), stand(3.0), drive(3.0, 20.0),
             stop(3.0), stand(5.0), drive(3.0, 10.0), turn(120.0, 20.0), hold(10.0),
             turn(-90.0, 20.0), hold(10.0), stop(3.0), stand(5.0)]
    direction = rng.normal(size=3)
    field_b = rng.uniform(10.0, 25.0) * direction / np.linalg.norm(direction)
    events = [magnet_near(49.0, rng.uniform(1.0, 2.0), rng.uniform(15.0, 30.0),
                          side=int(rng.choice([-1, 1])), moment_dir_n=rng.normal(size=3)),
              magnet_attached(70.0, field_b)]
    return compose_truth(GROUND, steps, events, seed=seed, imu_rate_hz=imu_rate_hz,
                         origin_deg_m=origin, scenario="magnets")
