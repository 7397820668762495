"""The robustness benchmark's pieces: a scenario's recording is what acquisition publishes,
and the estimators run on it publish what the services would."""

import math

import numpy as np
import pytest

from services.sim import compose as C
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from shared import keys, messages
from tests.bench import bench_robust as B


@pytest.fixture(scope="module")
def short_run():
    truth = C.compose_truth("ground", [C.stand(12.0), C.drive(3.0, 15.0), C.brake(0.7),
                                       C.stand(5.0)], [C.gps_outage(20.0, 5.0)], seed=2)
    errors = SensorErrors()
    samples = simulate_imu(truth, errors, 2)
    gps = simulate_gps(truth, errors, 2)
    return truth, samples, gps, B.recording(truth, samples, gps)


def test_recording_holds_imu_and_gps_as_acquisition_publishes_them_given_a_scenario(short_run):
    truth, samples, gps, rec = short_run
    assert [r[1] for r in rec] == sorted(r[1] for r in rec)  # in receive order
    imu = [messages.decode("imu", p) for k, _, p in rec if k == keys.imu(B.VID)]
    assert imu == imu_messages(samples, truth)
    acquired = [(ns, messages.decode("gps", p)) for k, ns, p in rec if k == keys.gps(B.VID)]
    assert len(acquired) == len(gps)
    for (ns, got), sent in zip(acquired, gps):
        assert B.fix_time_s(got) == pytest.approx(sent["t"], abs=1e-3)
        # published once GGA and a velocity sentence are in: a few tenths after the fix
        assert 0.2 < ns * 1e-9 - sent["t"] < 0.6
        assert got["fix"] == sent["fix"]
        if sent["fix"]:
            assert got["lat"] == pytest.approx(sent["lat"], abs=2e-6)  # NMEA's 1e-4 arc minute
            assert got["speed"] == pytest.approx(sent["speed"], abs=0.01)
    assert {k for k, _, _ in rec} == {keys.imu(B.VID), keys.gps(B.VID), keys.truth(B.VID, "nav"),
                                      keys.truth(B.VID, "imu")}


def test_estimators_publish_and_score_given_the_recording_of_a_short_drive(short_run):
    truth, samples, _, rec = short_run
    est = B.run_estimators(rec, navigator="dr")
    assert len(est["attitude"]) == len(truth) and est["heading"] and est["nav/dr"]
    assert est["nav/smoother"] == []  # no smoother in the dr profile
    sc = B.Scenario(2, truth, SensorErrors(), samples, rec)
    r = B.score(sc, est)
    assert r["roll_pitch_rms_deg"] < 1.0 and r["gyro_bias_end_err_deg_s"] < 0.5
    assert r["dr_published"] and r["dr_stop_err_m"] is not None
    assert math.isfinite(r["standing_motion_dr_cm"])
    summary = B.summarise([r, dict(r, seed=3, roll_pitch_rms_deg=2 * r["roll_pitch_rms_deg"])])
    s = summary["roll_pitch_rms_deg"]
    assert s["worst_seed"] == 3 and s["worst_over_median"] == pytest.approx(4.0 / 3.0)
    assert np.isclose(s["median"], 1.5 * r["roll_pitch_rms_deg"])
