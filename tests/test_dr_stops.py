"""Dead reckoning at stops: the published position holds still from the first samples of a
standstill (``services.dr.hold``), and a turn in place is no stop (``RestEvidence``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.dr import make_core
from services.dr.hold import StopHold
from services.dr.settings import DrSettings
from shared import G0_M_S2, messages
from shared.core import Result
from shared.frames import euler_to_quat
from tests.bench.bench_stops import brake_sources, run_dr, score

pytestmark = pytest.mark.cost_s(30)

RATE_HZ = 100.0
FIELD_N_UT = np.array([20.0, 1.0, 35.0])


@pytest.fixture(scope="module")
def braking():
    """One seed's hard braking from 2-5 m/s (the default board) through the deployed
    profile (``tests/bench/bench_stops.py`` scores ten)."""
    truth, sources = brake_sources(1)
    return truth, score(truth, run_dr(sources))


def test_published_position_moves_under_5_cm_while_standing_given_hard_braking(braking):
    _, figures = braking
    assert len(figures["standing_each_cm"]) == 6  # the start and five stops
    assert figures["standing_cm"] < 5.0, figures["standing_each_cm"]


def test_nav_has_t_increasing_and_no_unexplained_step_given_hard_braking(braking):
    _, figures = braking
    assert figures["t_increasing"]
    assert figures["max_unexplained_step_cm"] < 2.0


def test_released_hold_returns_to_the_filter_without_a_step_given_no_confirmation():
    hold = StopHold(max_speed_m_s=0.5, max_unconfirmed_s=1.0, release_s=0.5)
    pos, published = np.zeros(3), []
    for k in range(200):  # creeping at 0.2 m/s, quiet: a hold that is never confirmed
        t = k / RATE_HZ
        pos = np.array([0.2 * t, 0.0, 0.0])
        assert not hold.step(t, pos, 0.2, quiet=True, stationary=False, moving_why=None)
        published.append(hold.published(t, pos))
    published = np.array(published)
    steps_m = np.linalg.norm(np.diff(published, axis=0), axis=1)
    assert hold.released_unconfirmed == 1
    assert np.allclose(published[:100], 0.0)  # held for max_unconfirmed_s
    # no step: the speed plus the gap (0.2 m/s for 1.01 s) over release_s
    assert steps_m.max() < 0.2 / RATE_HZ * (1.0 + 1.02 / 0.5)
    assert np.allclose(published[-1], pos)  # back on the filter's position


def test_confirmed_stop_keeps_the_filter_at_the_held_position_given_stationary():
    hold = StopHold(max_speed_m_s=0.5, max_unconfirmed_s=1.0, release_s=0.5)
    assert not hold.step(0.0, np.array([1.0, 2.0, 0.0]), 0.1, True, False, None)
    assert hold.step(0.2, np.array([1.03, 2.0, 0.0]), 0.05, True, True, None)
    assert np.allclose(hold.pos_n_m, [1.0, 2.0, 0.0])
    assert not hold.step(0.3, np.array([1.0, 2.0, 0.0]), 0.0, True, False, "GPS speed 1.00 m/s")
    assert not hold.holding


def _turn_in_place(core, rate_rad_s: float, seconds: float, with_field: bool,
                   gps_speed_m_s: float | None = None) -> list[dict]:
    """A level vehicle turning in place while its attitude takes the turn for gyro
    bias (so the bias-corrected rate is zero); the field turns in the body."""
    diag = []
    for k in range(int(seconds * RATE_HZ)):
        t = k / RATE_HZ
        yaw = rate_rad_s * t
        q = euler_to_quat(0.0, 0.0, yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        mag_b = [c * FIELD_N_UT[0] + s * FIELD_N_UT[1], -s * FIELD_N_UT[0] + c * FIELD_N_UT[1],
                 FIELD_N_UT[2]]
        att = messages.make("attitude", t=t, src_ns=k, seq=k, roll=0.0, pitch=0.0, yaw=yaw,
                            q=list(q), std=[1e-3] * 3, gyro_bias=[0.0, 0.0, rate_rad_s])
        imu = messages.make("imu", t=t, src_ns=k, seq=k, acc=[0.0, 0.0, -G0_M_S2],
                            gyr=[0.0, 0.0, rate_rad_s], mag=mag_b if with_field else None)
        res = core.step("attitude", att)
        res.extend(core.step("imu", imu))
        if gps_speed_m_s is not None and k % 20 == 10:
            res.extend(core.step("gps", messages.make(
                "gps", t=t, src_ns=k, utc=None, lat=-0.2, lon=-78.5, alt=2800.0,
                geoid_sep=None, fix=1, sats=8, hdop=1.0, speed=gps_speed_m_s, course=0.3)))
        diag += [m for kind, m in res.out if kind == "diag"]
    return diag


def _zupts(diag: list[dict]) -> int:
    return sum(d["source"] == "zupt" and d["fused"] for d in diag)


@pytest.mark.parametrize("rate_deg_s", [5.0, 30.0])
def test_turn_in_place_is_no_stop_given_the_field_turning_in_the_body(rate_deg_s):
    rate = math.radians(rate_deg_s)
    blind = make_core(DrSettings())
    blind.permit_own_origin(Result())
    # Without the field the IMU alone cannot tell: the turn taken for bias is rest.
    assert _zupts(_turn_in_place(blind, rate, 4.0, with_field=False)) > 100
    core = make_core(DrSettings())
    core.permit_own_origin(Result())
    diag = _turn_in_place(core, rate, 4.0, with_field=True)
    assert _zupts(diag) == 0
    # a hold may start in the first samples, before the field has turned far
    # enough to tell; none is ever confirmed
    assert core.hold.holds == core.hold.released_unconfirmed


def test_quiet_imu_is_no_stop_given_a_gps_speed_inside_the_window():
    core = make_core(DrSettings(use_gps_speed=False))
    core.permit_own_origin(Result())
    diag = _turn_in_place(core, 0.0, 4.0, with_field=False, gps_speed_m_s=1.0)
    assert _zupts(diag) < 0.1 * 4.0 * RATE_HZ
