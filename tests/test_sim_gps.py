"""Simulated GPS receiver: fixes, outages, glitches, wandering noise, NMEA."""

import dataclasses
import math
from datetime import datetime

import numpy as np
import pynmea2
import pytest

from services.sim.nmea import checksum, nmea_sentences
from services.sim.scenarios import make_truth
from services.sim.sensors import SensorErrors, simulate_gps
from shared import messages
from shared.earth import LocalFrame


@pytest.fixture(scope="module")
def heli():
    return make_truth("heli")


def ned_of(fixes, truth):
    frame = LocalFrame(*truth.origin_deg_m)
    return np.array([frame.to_ned(m["lat"], m["lon"], m["alt"]) for m in fixes])


def truth_at(fixes, truth, attr):
    idx = np.round(np.array([m["t"] for m in fixes]) * truth.imu_rate_hz).astype(int)
    return getattr(truth, attr)[idx]


def test_outage_epochs_have_no_fix_given_heli_outage(heli):
    fixes = simulate_gps(heli)
    (t0, t1), = heli.gps_outages
    lost = [m for m in fixes if t0 <= m["t"] < t1]
    assert len(lost) == 20
    for m in lost:
        assert m["fix"] == 0 and m["lat"] is None and m["speed"] is None and m["hdop"] is None
        messages.validate("gps", m)
    assert all(m["fix"] == 1 for m in fixes if not t0 <= m["t"] < t1)
    gga = pynmea2.parse(nmea_sentences(lost[0])[0], check=True)
    rmc = pynmea2.parse(nmea_sentences(lost[0])[1], check=True)
    assert gga.gps_qual == 0 and rmc.status == "V"


def test_glitch_epochs_are_offset_given_heli_glitch(heli):
    clean = dataclasses.replace(heli, gps_glitches=[])
    with_glitch, without = ned_of(_fixed(simulate_gps(heli)), heli), \
        ned_of(_fixed(simulate_gps(clean)), heli)
    t = np.array([m["t"] for m in _fixed(simulate_gps(heli))])
    (g0, g1, offset), = heli.gps_glitches
    inside = (t >= g0) & (t < g1)
    assert inside.sum() == 3
    assert np.allclose(with_glitch[inside] - without[inside], offset, atol=1e-6)
    assert np.allclose(with_glitch[~inside], without[~inside], atol=1e-9)


def _fixed(fixes):
    return [m for m in fixes if m["fix"] > 0]


def test_position_error_wanders_slowly_given_gauss_markov_noise():
    long = make_truth("rover", imu_rate_hz=10.0, duration_s=1800.0)
    fixes = simulate_gps(long, seed=1)
    err = ned_of(fixes, long) - truth_at(fixes, long, "pos_n_m")
    std = err.std(axis=0)
    assert 0.8 < std[0] < 2.5 and 0.8 < std[1] < 2.5 and 1.5 < std[2] < 5.0  # m
    e = err[:, 0] - err[:, 0].mean()
    lag10 = np.dot(e[:-10], e[10:]) / np.dot(e, e)
    assert lag10 > 0.75  # tau 100 s: exp(-0.1) = 0.90, less the white part
    jumps = np.abs(np.diff(err[:, 0]))
    assert np.median(jumps) < 0.6  # m per epoch: white 0.3 m dominates


def test_speed_and_course_follow_true_velocity_given_moving_and_nil_course_at_rest(heli):
    fixes = _fixed(simulate_gps(heli, seed=2))
    vel = truth_at(fixes, heli, "vel_n_m_s")
    speed = np.hypot(vel[:, 0], vel[:, 1])
    got = np.array([m["speed"] for m in fixes])
    assert np.abs(got - speed).max() < 0.5 and np.abs(got - speed).std() < 0.15
    for m, v in zip(fixes, vel):
        if np.hypot(v[0], v[1]) > 5.0:
            course = math.atan2(v[1], v[0]) % (2 * math.pi)
            assert abs((m["course"] - course + math.pi) % (2 * math.pi) - math.pi) < 0.05
        if m["speed"] < 0.3:
            assert m["course"] is None
    assert fixes[0]["course"] is None  # at rest at the start


def test_epochs_follow_rate_given_1_5_and_10_hz(heli):
    for rate in (1.0, 5.0, 10.0):
        t = np.array([m["t"] for m in simulate_gps(heli, rate_hz=rate)])
        assert np.allclose(np.diff(t), 1.0 / rate)
        assert len(t) == pytest.approx(heli.t_s[-1] * rate + 1, abs=1)
    with pytest.raises(ValueError):
        simulate_gps(heli, rate_hz=20.0)


def test_nmea_round_trips_through_pynmea2_given_every_epoch(heli):
    fixes = simulate_gps(heli, seed=3)
    for m in fixes[::3]:
        sentences = nmea_sentences(m)
        parsed = [pynmea2.parse(s, check=True) for s in sentences]
        gga, rmc, vtg, gsa = parsed
        assert [p.sentence_type for p in parsed] == ["GGA", "RMC", "VTG", "GSA"]
        utc = datetime.fromisoformat(m["utc"])
        assert gga.timestamp == utc.timetz() and rmc.datestamp == utc.date()
        if m["fix"] == 0:
            continue
        assert gga.latitude == pytest.approx(m["lat"], abs=0.6e-4 / 60)   # 1e-4 arc minute
        assert gga.longitude == pytest.approx(m["lon"], abs=0.6e-4 / 60)
        assert rmc.latitude == gga.latitude and rmc.longitude == gga.longitude
        assert gga.altitude == pytest.approx(m["alt"], abs=0.051)
        assert float(gga.geo_sep) == pytest.approx(m["geoid_sep"])
        assert int(gga.num_sats) == m["sats"] and float(gga.horizontal_dil) == m["hdop"]
        assert gga.gps_qual == 1 and rmc.status == "A" and int(gsa.mode_fix_type) == 3
        assert rmc.spd_over_grnd * 1852 / 3600 == pytest.approx(m["speed"], abs=0.006)
        assert float(vtg.spd_over_grnd_kmph) / 3.6 == pytest.approx(m["speed"], abs=0.006)
        if m["course"] is None:
            assert rmc.true_course is None and vtg.true_track is None
        else:
            assert math.radians(rmc.true_course) == pytest.approx(m["course"], abs=1e-4)
        assert float(gsa.hdop) == m["hdop"]
        assert sum(1 for i in range(1, 13) if getattr(gsa, f"sv_id{i:02d}")) == m["sats"]


def test_nmea_formats_like_a_receiver_given_southern_western_fix():
    m = messages.make("gps", t=1.0, src_ns=1, utc="2026-03-20T15:00:01.250Z", lat=-0.21,
                      lon=-78.49, alt=2800.04, geoid_sep=26.0, fix=1, sats=8, hdop=0.91,
                      speed=1.0, course=math.radians(90.0))
    gga, rmc, vtg, gsa = nmea_sentences(m)
    assert gga.startswith("$GPGGA,150001.250,0012.6000,S,07829.4000,W,1,08,0.91,2800.0,M,26.0,M,,*")
    assert rmc.startswith("$GPRMC,150001.250,A,0012.6000,S,07829.4000,W,1.94,90.00,200326,,,A*")
    assert vtg.startswith("$GPVTG,90.00,T,,M,1.94,N,3.60,K,A*")
    assert gsa.startswith("$GPGSA,A,3,02,05,06,09,12,13,17,19,,,,,")
    body = gga[1:gga.index("*")]
    assert gga[-2:] == checksum(body) == f"{pynmea2.NMEASentence.checksum(body):02X}"
    # minutes that round up to 60 carry into the degrees
    carry = nmea_sentences(m | {"lat": 10.999999999, "lon": 9.9999999999})[0]
    assert ",1100.0000,N,01000.0000,E," in carry


def test_fixes_are_interface_messages_and_repeatable_given_a_seed(heli):
    a, b = simulate_gps(heli, seed=7), simulate_gps(heli, seed=7)
    assert a == b
    assert a != simulate_gps(heli, seed=8)
    for m in a[:5]:
        assert messages.validate("gps", m) == m and m["alt"] > 2790  # MSL, Quito
    clean = dataclasses.replace(heli, gps_glitches=[])
    ideal = _fixed(simulate_gps(clean, SensorErrors.ideal()))
    err = ned_of(ideal, heli) - truth_at(ideal, heli, "pos_n_m")
    assert np.abs(err).max() < 1e-6  # m: no noise, the truth


def test_acquisition_parser_recovers_the_fixes_given_our_nmea(heli):
    """Our sentences through acquisition's own NMEA merger give our messages back."""
    from services.acquisition.core_gps import GpsMerger

    fixes = simulate_gps(heli, seed=4)
    merger, parsed = GpsMerger(), []
    for m in fixes:
        for s in nmea_sentences(m):
            result = merger.feed(s, m["t"], m["src_ns"])
            assert result.reason is None
            parsed += result.fixes
    parsed += merger.flush()
    assert len(parsed) == len(fixes)
    tolerance = {"lat": 1e-6, "lon": 1e-6, "alt": 0.051, "speed": 0.003, "course": 1e-4,
                 "hdop": 0.0, "geoid_sep": 0.051}
    for a, fix in zip(fixes, parsed):
        b = fix.fields
        assert (a["fix"], a["sats"], a["utc"]) == (b["fix"], b["sats"], b["utc"])
        assert fix.sent_s == a["t"]
        for name, tol in tolerance.items():
            if a[name] is None:
                assert b[name] is None
            else:
                assert b[name] == pytest.approx(a[name], abs=tol)


def test_acquisition_port_recovers_the_fixes_given_our_ubx(heli):
    """Our NAV-DOP and NAV-PVT through acquisition's UBX path give our
    messages back, the receiver's own figures included, to the wire's
    resolution (mm, mm/s, 1e-7 deg, 1e-5 deg, 0.01 DOP)."""
    from services.acquisition.core_port import GpsPort
    from services.sim.ubx import ubx_frames

    fixes = simulate_gps(heli, seed=4)
    port, parsed = GpsPort("ubx", uart=False), []
    for m in fixes:
        result = port.feed(b"".join(ubx_frames(m)), m["src_ns"])
        assert result.errors == [] and result.used == 2
        parsed += result.messages
    assert len(parsed) == len(fixes)
    tolerance = {"lat": 1e-7, "lon": 1e-7, "alt": 5e-4, "geoid_sep": 1e-3, "speed": 5e-4,
                 "course": 1e-6, "hdop": 0.0, "h_acc_m": 5e-4, "v_acc_m": 5e-4,
                 "speed_acc_m_s": 5e-4, "course_acc_rad": 1e-6}
    for a, b in zip(fixes, parsed):
        assert (a["fix"], a["sats"], a["utc"], b["protocol"]) == (b["fix"], b["sats"], b["utc"],
                                                                 "ubx")
        if a["fix"] == 0:
            assert all(b[k] is None for k in ("lat", "alt", "vel_ned", "h_acc_m", "hdop"))
            continue
        assert b["vel_ned"] == pytest.approx(a["vel_ned"], abs=5e-4)
        for name, tol in tolerance.items():
            if a[name] is None:
                assert b[name] is None, name
            else:
                assert b[name] == pytest.approx(a[name], abs=tol), name


def test_fixes_fall_on_whole_seconds_given_a_continued_run():
    from services.sim.truth import continued

    lap1 = make_truth("rover")
    lap2 = continued(lap1, lap1)  # starts 176.55 s in
    t = np.array([m["t"] for m in simulate_gps(lap1) + simulate_gps(lap2)])
    assert np.allclose(t, np.arange(len(t)), rtol=0, atol=1e-9)


def test_receiver_noise_depends_on_the_epoch_only_given_a_run_that_starts_later(heli):
    """So a continued run carries the wandering error on without a jump."""
    per_sample = ("t_s", "pos_n_m", "vel_n_m_s", "q_nb", "gyr_b_rad_s", "f_b_m_s2",
                  "mag_b_uT", "stationary")
    later = dataclasses.replace(heli, **{f: getattr(heli, f)[12345:] for f in per_sample})
    whole, part = simulate_gps(heli, seed=5), simulate_gps(later, seed=5)
    assert part[0]["t"] == 124.0 and part == whole[124:]
