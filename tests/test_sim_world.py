"""The wider simulated world: composed and random scenarios, magnets, drawn sensor errors."""

import collections
import math

import numpy as np
import pytest

from services.sim import compose as C
from services.sim import truth as T
from services.sim.scenarios import make_truth
from services.sim.sensors import (
    DATASHEET_RANGE,
    MG_M_S2,
    UTC_START,
    SensorErrors,
    simulate_gps,
    simulate_imu,
)
from shared import G0_M_S2
from shared.board import FLAG_SATURATED
from shared.earth import LocalFrame
from shared.geomag import decimal_year, earth_field
from tests.test_sim_truth import attitude_error_deg, strapdown

COVERAGE_SEEDS = range(50)


@pytest.fixture(scope="module")
def random_runs():
    """50 random scenarios at 50 Hz with their drawn boards (the coverage set)."""
    out = []
    for seed in COVERAGE_SEEDS:
        truth = C.make_random_truth(seed, imu_rate_hz=50.0)
        out.append((seed, truth, simulate_imu(truth, SensorErrors.draw(seed), seed)))
    return out


def _strapdown_errors(truth):
    imu = simulate_imu(truth, SensorErrors.ideal())
    q, v, p = strapdown(truth.q_nb[0], truth.vel_n_m_s[0], truth.pos_n_m[0],
                        imu.gyr_b_rad_s, imu.acc_b_m_s2, truth.dt_s)
    every = slice(None, None, 25)
    return (attitude_error_deg(q[every], truth.q_nb[every]).max(),
            np.abs(v - truth.vel_n_m_s).max(), np.abs(p - truth.pos_n_m).max())


@pytest.mark.parametrize("name,seed", [("random", 0), ("random", 2), ("spin", 0), ("spin", 1),
                                       ("brake", 0), ("magnets", 0)])
def test_ideal_strapdown_recovers_truth_given_composed_scenarios_when_integrating_them(name, seed):
    truth = make_truth(name, seed)
    att_deg, vel_m_s, pos_m = _strapdown_errors(truth)
    assert att_deg < 0.01 and vel_m_s < 1e-4 and pos_m < 1e-3


def test_turn_in_place_is_level_with_no_translation_given_start_up_spins_on_both_vehicles():
    for seed in (0, 1):  # a skid-steer pivot after 1 s; a multirotor yawing on the pad
        truth = make_truth("spin", seed)
        spin = next(s for s in truth.segments if s.kind == "turn_in_place")
        assert spin.t0_s < 4.0 and 5.0 <= spin.params["rate_deg_s"] <= 60.0
        during = (truth.t_s > spin.t0_s) & (truth.t_s <= spin.t1_s)
        rate = math.radians(spin.params["rate_deg_s"])
        plateau = (truth.t_s > spin.t0_s + 1.5) & (truth.t_s <= spin.t1_s - 1.5)
        # the turn rate with the motors' or rotor's vibration on top
        assert np.median(np.abs(truth.gyr_b_rad_s[plateau, 2])) == pytest.approx(rate, rel=0.01)
        assert not truth.stationary[during].any()
        # zero translation (but the vibration's sub-millimetre shake), level within it
        assert np.ptp(truth.pos_n_m[during], axis=0).max() < 2e-3  # m
        assert np.degrees(np.abs(truth.euler_rad[during, :2])).max() < 0.2
        turned = np.unwrap(truth.euler_rad[during, 2])
        assert math.degrees(turned[-1] - turned[0]) == pytest.approx(
            spin.params["angle_deg"], abs=0.5)
    assert make_truth("spin", 0).vehicle == "ground" and make_truth("spin", 1).vehicle == "air"


def test_hard_braking_ends_exactly_stationary_given_drawn_decelerations_from_2_to_5_m_s():
    truth = make_truth("brake", 4)
    brakes = [s for s in truth.segments if s.kind == "brake"]
    assert len(brakes) == 5
    assert [round(b.params["from_speed_m_s"]) for b in brakes[:4]] == [2, 3, 4, 5]
    acc = np.diff(truth.vel_n_m_s, axis=0) / truth.dt_s
    for b in brakes:
        during = (truth.t_s[1:] > b.t0_s) & (truth.t_s[1:] <= b.t1_s)
        decel_g = np.linalg.norm(acc[during, :2], axis=1).max() / G0_M_S2
        assert 0.6 <= b.params["decel_g"] <= 0.8
        assert decel_g == pytest.approx(b.params["decel_g"], rel=0.02)
        after = (truth.t_s > b.t1_s + truth.dt_s) & (truth.t_s <= b.t1_s + 5.0)
        assert truth.stationary[after].all()
        assert np.all(truth.vel_n_m_s[after] == 0.0) and np.all(truth.gyr_b_rad_s[after] == 0.0)
        assert np.ptp(truth.pos_n_m[after], axis=0).max() == 0.0


def _dipole_uT(pos_n_m, magnet):
    """B = mu0/(4 pi) (3 r (m . r) - m |r|^2) / |r|^5, written apart from truth.Magnet."""
    r = pos_n_m - magnet.pos_n_m
    m = magnet.moment_n_A_m2
    r2 = np.einsum("ij,ij->i", r, r)
    return 1e-7 * 1e6 * (3.0 * r * (r @ m)[:, None] - m * r2[:, None]) / r2[:, None] ** 2.5


def test_magnet_near_field_is_the_dipole_falling_as_inverse_cube_given_the_magnets_scenario():
    truth = make_truth("magnets", 2)
    (magnet,) = truth.magnets
    near = next(s for s in truth.segments if s.kind == "magnet_near")
    assert np.allclose(truth.mag_near_n_uT, _dipole_uT(truth.pos_n_m, magnet), rtol=1e-12,
                       atol=1e-12)
    k = np.searchsorted(truth.t_s, near.t0_s)
    assert np.linalg.norm(truth.mag_near_n_uT[k]) == pytest.approx(near.params["peak_uT"],
                                                                   rel=1e-6)
    # along a ray from the magnet: twice as far, an eighth of the field
    ray = np.array([[1.0, 2.0, -0.5]]) / math.sqrt(5.25)
    b1 = magnet.field_n_uT(magnet.pos_n_m + 1.5 * ray)
    b2 = magnet.field_n_uT(magnet.pos_n_m + 3.0 * ray)
    assert np.allclose(b1, 8.0 * b2, rtol=1e-12)
    # it is strongest as the vehicle passes, and the body sees it rotated
    assert np.argmax(np.linalg.norm(truth.mag_near_n_uT, axis=1)) == pytest.approx(k, abs=20)
    C_bn = np.swapaxes(T.quat_to_dcm(truth.q_nb), 1, 2)
    assert np.allclose(truth.mag_near_b_uT, T.rotate(C_bn, truth.mag_near_n_uT))


def test_magnetometer_reads_outside_fields_through_soft_iron_and_attached_ones_as_hard_iron():
    truth = make_truth("magnets", 1)
    errors = SensorErrors(acc_noise_std_counts=0.0, gyr_arw_rad_rt_s=0.0, mag_noise_std_uT=0.0,
                          quantise=False, saturate=False)
    imu = simulate_imu(truth, errors, seed=5)
    attached = next(s for s in truth.segments if s.kind == "magnet_attached")
    field_b = np.asarray(attached.params["field_b_uT"])
    S, h = imu.mag_soft_iron, imu.mag_hard_iron_b_uT
    fresh = imu.mag_fresh
    model = (truth.mag_b_uT + truth.mag_near_b_uT) @ S.T + h + truth.mag_attached_b_uT
    assert np.allclose(imu.mag_b_uT[fresh], model[fresh], atol=1e-9)
    before = fresh & (truth.t_s < attached.t0_s)
    after = fresh & (truth.t_s >= attached.t0_s)
    assert np.all(truth.mag_attached_b_uT[before] == 0.0)
    assert np.allclose(truth.mag_attached_b_uT[after], field_b)
    k = int(np.flatnonzero(after)[0])
    assert np.allclose(imu.mag_hard_iron_at(k), h + field_b)
    assert np.allclose(imu.mag_hard_iron_at(k - 100), h)


def test_board_swap_changes_hard_and_soft_iron_from_its_time_given_a_swap_event():
    steps = [C.stand(10.0), C.turn_in_place(360.0, 30.0), C.stand(10.0)]
    plain = C.compose_truth("ground", steps, seed=4)
    swapped = C.compose_truth("ground", steps, [C.board_swap(15.0, 1)], seed=4)
    errors = SensorErrors(mag_noise_std_uT=0.0)
    a, b = simulate_imu(plain, errors, seed=9), simulate_imu(swapped, errors, seed=9)
    before, after = swapped.t_s < 15.0, swapped.t_s >= 15.0
    assert np.array_equal(a.mag_counts[before], b.mag_counts[before])
    assert not np.array_equal(a.mag_counts[after], b.mag_counts[after])
    k = int(np.flatnonzero(after)[0])
    assert not np.allclose(b.mag_hard_iron_at(k), b.mag_hard_iron_at(k - 1))
    assert not np.allclose(b.mag_soft_iron_at(k), b.mag_soft_iron_at(k - 1))
    # the same board 1 whenever and wherever it is fitted, within the limits
    again = simulate_imu(C.compose_truth("ground", steps, [C.board_swap(2.0, 1)], seed=0),
                         errors, seed=9)
    assert np.array_equal(again.mag_irons[1][0], b.mag_irons[1][0])
    assert np.all(np.abs(b.mag_irons[1][0]) <= 15.0)


def test_truth_carries_the_wmm_field_of_its_place_given_random_origins():
    for seed in (3, 4):
        truth = make_truth("random", seed)
        expected = earth_field(*truth.origin_deg_m, decimal_year(UTC_START))
        assert np.array_equal(truth.mag_n_uT, expected.field_n_uT)
        assert truth.mag_declination_rad == pytest.approx(expected.declination_rad, abs=1e-12)
        assert truth.mag_inclination_rad == pytest.approx(expected.inclination_rad, abs=1e-12)
        assert truth.mag_total_uT == pytest.approx(expected.total_uT)
        C_bn = np.swapaxes(T.quat_to_dcm(truth.q_nb), 1, 2)
        assert np.allclose(truth.mag_b_uT, T.rotate(C_bn, truth.mag_n_uT))
        # and the receiver reports positions there
        gps = [m for m in simulate_gps(truth, SensorErrors(), seed) if m["fix"]]
        frame = LocalFrame(*truth.origin_deg_m)
        k = np.searchsorted(truth.t_s, gps[0]["t"])
        assert np.linalg.norm(frame.to_ned(gps[0]["lat"], gps[0]["lon"], gps[0]["alt"])
                              - truth.pos_n_m[k]) < 15.0


def test_random_scenario_is_reproducible_given_a_seed_and_differs_given_another():
    a, b, c = (C.make_random_truth(s, imu_rate_hz=50.0) for s in (7, 7, 8))
    for f in ("t_s", "pos_n_m", "q_nb", "gyr_b_rad_s", "f_b_m_s2", "stationary", "mag_n_uT",
              "mag_near_b_uT", "mag_attached_b_uT", "mag_board"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.segments == b.segments and a.origin_deg_m == b.origin_deg_m
    assert a.gps_outages == b.gps_outages
    assert a.origin_deg_m != c.origin_deg_m
    assert [s.kind for s in a.segments] != [s.kind for s in c.segments] or len(a) != len(c)


def test_every_kind_of_segment_appears_given_50_random_seeds(random_runs):
    seen = collections.Counter()
    for _, truth, _ in random_runs:
        seen.update({s.kind for s in truth.segments})
        if any(s.kind == "turn_in_place" and s.t0_s < 5.0 for s in truth.segments):
            seen["start_up_spin"] += 1
        seen[truth.vehicle] += 1
    wanted = (set(C.MOTION_KINDS["ground"]) | set(C.MOTION_KINDS["air"]) | set(C.EVENT_KINDS)
              | {"start_up_spin", "ground", "air"})
    missing = wanted - set(seen)
    assert not missing, f"never generated: {missing}"
    assert seen["start_up_spin"] >= 10 and seen["brake"] >= 10 and seen["gps_outage"] >= 20


def test_random_scenarios_stay_physical_and_within_the_sensors_ranges_given_50_seeds(random_runs):
    for seed, truth, imu in random_runs:
        assert truth.stationary[0] and truth.stationary[-1], seed  # from rest to rest
        assert 100.0 < truth.t_s[-1] < 400.0, seed
        # continuous velocity and attitude: no step bigger than a C2 motion gives
        dv = np.abs(np.diff(truth.vel_n_m_s, axis=0)).max()
        assert dv < 1.0 * G0_M_S2 * truth.dt_s, seed
        dq = np.degrees(np.linalg.norm(T.quat_to_rotvec(T.quat_mult(
            T.quat_conj(truth.q_nb[:-1]), truth.q_nb[1:])), axis=1)).max()
        assert dq < 70.0 * truth.dt_s, seed  # deg per sample: under 70 deg/s everywhere
        f_g = np.abs(truth.f_b_m_s2).max() / G0_M_S2
        assert f_g < 1.6, seed  # ADXL345 +-2 g with up to 0.25 g of bias
        assert not np.any(imu.flags & FLAG_SATURATED), f"seed {seed} saturates a sensor"
        if truth.vehicle == "ground":  # level, along the course: no sideways velocity
            C_bn = np.swapaxes(T.quat_to_dcm(truth.q_nb), 1, 2)
            v_b = T.rotate(C_bn, truth.vel_n_m_s)
            # m/s: the vibration's shake only (its vertical tone is the largest)
            assert np.abs(v_b[:, 1]).max() < 0.01 and np.abs(v_b[:, 2]).max() < 0.05, seed
            assert np.degrees(np.abs(truth.euler_rad[:, :2])).max() < 0.5, seed
        else:
            assert abs(truth.pos_n_m[-1, 2]) < 1e-6 and truth.pos_n_m[:, 2].max() < 0.01, seed


def test_drawn_errors_span_the_datasheets_range_given_50_seeds(random_runs):
    acc = np.array([imu.acc_bias_b_m_s2 for _, _, imu in random_runs]) / MG_M_S2
    gyr = np.degrees([imu.gyr_bias_b_rad_s for _, _, imu in random_runs])
    for axis, limit_mg in enumerate(DATASHEET_RANGE["acc_bias_mg"]):
        assert acc[:, axis].max() > 0.8 * limit_mg and acc[:, axis].min() < -0.8 * limit_mg
        assert np.abs(acc[:, axis]).max() <= limit_mg
    assert gyr.max() > 32.0 and gyr.min() < -32.0 and np.abs(gyr).max() <= 40.0
    scale = np.array([imu.gyr_scale_error for _, _, imu in random_runs])
    assert np.abs(scale).max() > 0.048 and np.abs(scale).max() <= 0.06
    drawn = [SensorErrors.draw(s) for s in COVERAGE_SEEDS]
    assert drawn[3] == SensorErrors.draw(3) and drawn[3] != drawn[4]
    arw = np.degrees([e.gyr_arw_rad_rt_s for e in drawn])
    assert arw.min() < 0.025 and arw.max() > 0.04
    assert min(e.gps_sats_range[0] for e in drawn) == 4
    assert SensorErrors().gps_error_scales_with_hdop is False  # the defaults stay as they were


def test_gps_error_grows_with_hdop_given_few_satellites():
    truth = make_truth("rover", duration_s=170.0)
    few = SensorErrors(gps_sats_range=(4, 4), gps_sats_start=4, gps_hdop_exponent=2.5,
                       gps_error_scales_with_hdop=True)
    many = SensorErrors(gps_sats_range=(8, 8), gps_sats_start=8, gps_hdop_exponent=2.5,
                        gps_error_scales_with_hdop=True)
    frame = LocalFrame(*truth.origin_deg_m)

    def errors_m(errors):
        msgs = simulate_gps(truth, errors, seed=2)
        k = np.searchsorted(truth.t_s, [m["t"] for m in msgs])
        pos = np.array([frame.to_ned(m["lat"], m["lon"], m["alt"]) for m in msgs])
        return pos - truth.pos_n_m[k], np.array([m["hdop"] for m in msgs])

    e_few, hdop_few = errors_m(few)
    e_many, hdop_many = errors_m(many)
    ratio = 2.0 ** 2.5  # (8 / 4) ^ 2.5
    assert np.median(hdop_few) / np.median(hdop_many) == pytest.approx(ratio, rel=0.02)
    assert np.allclose(e_few[:, :2], ratio * e_many[:, :2], rtol=1e-6, atol=0.05)  # 1e-4' NMEA


def test_composed_run_continues_without_a_jump_given_magnets_when_looping_or_holding():
    truth = make_truth("magnets", 0)
    lap2 = T.continued(truth, truth)
    assert np.allclose(lap2.mag_near_b_uT, truth.mag_near_b_uT)  # the magnet moved with the path
    held = T.at_rest(truth, 3.0)
    assert np.allclose(held.mag_near_b_uT, truth.mag_near_b_uT[-1])
    assert np.allclose(held.mag_attached_b_uT, truth.mag_attached_b_uT[-1])
    assert held.stationary.all()


def test_composer_refuses_steps_that_do_not_fit_given_impossible_sequences():
    with pytest.raises(ValueError, match="brake"):
        C.compose_truth("ground", [C.stand(1.0), C.brake(0.5)])
    with pytest.raises(ValueError, match="rotor"):
        C.compose_truth("air", [C.stand(1.0), C.climb(10.0, 2.0)])
    with pytest.raises(ValueError, match="speed 0"):
        C.compose_truth("ground", [C.drive(2.0, 1.0), C.turn_in_place(90.0, 30.0)])
    with pytest.raises(ValueError, match="vehicle"):
        C.compose_truth("boat", [C.stand(1.0)])
    with pytest.raises(ValueError, match="own length"):
        make_truth("spin", duration_s=60.0)
