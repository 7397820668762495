"""The HMI's pure model: decimation, staleness, calibration, CSV (no bus, no browser)."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from services.hmi.core import COLUMNS, HmiCore, calib_put_message
from services.hmi.settings import HmiSettings
from shared import messages
from shared.frames import euler_to_quat, quat_to_dcm


def _imu(seq: int, t: float, mag=None) -> dict:
    return messages.make("imu", t=t, src_ns=0, seq=seq, acc=[0.0, 0.0, -9.80665],
                         gyr=[0.0, 0.0, math.radians(seq)], mag=mag)


def _attitude(t: float, roll: float, pitch: float, yaw: float) -> dict:
    return messages.make("attitude", t=t, src_ns=0, seq=0, roll=roll, pitch=pitch, yaw=yaw,
                         q=euler_to_quat(roll, pitch, yaw).tolist(), std=[0.0] * 3,
                         gyro_bias=[0.0] * 3)


def _calib(hard, soft) -> dict:
    return messages.make(
        "calib_mag", t=0.0, src_ns=0, method="manual", source="manual", hard_iron_uT=hard,
        soft_iron=np.asarray(soft, dtype=float).ravel().tolist(), field_uT=40.0,
        inclination=None, planar_a_uT=None, planar_b_uT=None, planar_h_uT=None,
        planar_k_uT=None, planar_angle=None, coverage=None, heading_coverage=None,
        residual_rms_uT=None, cond=None, n_samples=None, note=None, sensor_id=None)


def test_one_row_holds_the_newest_sample_given_1000_hz_imu_when_ticked_at_10_hz():
    core = HmiCore(HmiSettings(panel_rate_hz=10.0), start_s=0.0)
    for i in range(100):  # 0.1 s of a 1000 Hz stream
        core.on_message("imu", _imu(i, i * 1e-3), now_s=i * 1e-3)
    frame = core.tick(now_s=0.1)
    assert len(core.history) == 1
    assert frame["row"]["imu_t_s"] == pytest.approx(0.099)
    assert frame["row"]["gyr_z_deg_s"] == pytest.approx(99.0)
    # Nothing new before the next tick: a gap (empty cells), not a repeated sample.
    assert core.tick(now_s=0.2)["row"]["imu_t_s"] is None


def test_stream_is_stale_given_no_sample_for_stale_after_s_when_ticked():
    core = HmiCore(HmiSettings(stale_after_s=2.0), start_s=0.0)
    assert core.tick(0.0)["stale"]["imu"] is True  # never seen: no data
    core.on_message("imu", _imu(0, 0.0), now_s=1.0)
    assert core.tick(2.5)["stale"]["imu"] is False
    frame = core.tick(3.5)
    assert frame["stale"]["imu"] is True and frame["age_s"]["imu"] == pytest.approx(2.5)


def test_gravity_is_removed_given_tilted_vehicle_at_rest_when_test_mode_row_built():
    core = HmiCore(HmiSettings(), start_s=0.0)
    att = _attitude(0.0, 0.4, -0.3, 1.0)
    core.on_message("attitude", att, now_s=0.0)
    # At rest the accelerometer reads -g along body "up": C_bn @ [0, 0, -g].
    f_b = quat_to_dcm(att["q"]).T @ np.array([0.0, 0.0, -9.80665])
    msg = messages.make("imu", t=0.01, src_ns=0, seq=1, acc=f_b.tolist(), gyr=[0.0] * 3,
                        mag=None)
    core.on_message("imu", msg, now_s=0.01)
    row = core.tick(0.1)["row"]
    lin = [row["lin_acc_n_m_s2"], row["lin_acc_e_m_s2"], row["lin_acc_d_m_s2"]]
    np.testing.assert_allclose(lin, 0.0, atol=1e-9)
    assert row["roll_deg"] == pytest.approx(math.degrees(0.4))


def test_calibrated_field_matches_numpy_given_hard_and_soft_iron_when_mag_arrives():
    core = HmiCore(HmiSettings(), start_s=0.0)
    hard = [10.0, -5.0, 3.0]
    soft = [[1.1, 0.05, 0.0], [0.05, 0.9, 0.01], [0.0, 0.01, 1.0]]
    core.set_calibration(_calib(hard, soft))
    mag = [30.0, 12.0, -40.0]
    core.on_message("imu", _imu(0, 0.0, mag=mag), now_s=0.0)
    frame = core.tick(0.1)
    expected = np.asarray(soft) @ (np.asarray(mag) - hard)
    assert frame["row"]["mag_cal_x_uT"] == pytest.approx(expected[0])
    assert frame["row"]["mag_cal_y_uT"] == pytest.approx(expected[1])
    assert frame["mag_all"]["x_cal"] == [pytest.approx(expected[0])]
    assert frame["calib"]["method"] == "manual"
    # Reading the same calibration again is not a change: no resend of the scatter.
    core.set_calibration(_calib(hard, soft))
    assert "mag_all" not in core.tick(0.2)


def test_no_calibrated_points_given_heading_without_calibration_when_read():
    core = HmiCore(HmiSettings(), start_s=0.0)
    none = _calib([0.0] * 3, np.eye(3)) | {"method": "none", "source": "none"}
    core.set_calibration(none)
    core.on_message("imu", _imu(0, 0.0, mag=[1.0, 2.0, 3.0]), now_s=0.0)
    frame = core.tick(0.1)
    assert frame["row"]["mag_cal_x_uT"] is None and frame["calib"] is None
    assert "no calibration" in frame["error"]


def test_put_map_carries_planar_fields_given_controls_when_valid_and_error_when_not():
    put = calib_put_message({"a_uT": 30, "b_uT": 22.5, "h_uT": -1.0, "k_uT": 4.0})
    assert put == {"planar_a_uT": 30.0, "planar_b_uT": 22.5, "planar_h_uT": -1.0,
                   "planar_k_uT": 4.0}
    assert set(put) <= set(messages.SCHEMAS["calib_mag"])
    for bad in ({"a_uT": 30, "b_uT": 22.5, "h_uT": -1.0}, {"a_uT": 0, "b_uT": 1, "h_uT": 0,
                                                           "k_uT": 0},
                {"a_uT": float("nan"), "b_uT": 1, "h_uT": 0, "k_uT": 0}, None):
        with pytest.raises(ValueError):
            calib_put_message(bad)


def test_csv_has_header_and_bounded_rows_given_more_ticks_than_history_when_written():
    core = HmiCore(HmiSettings(panel_rate_hz=10.0, history_s=1.0), start_s=0.0)
    for i in range(25):
        core.on_message("attitude", _attitude(i * 0.1, 0.1, 0.0, 0.0), now_s=i * 0.1)
        core.tick(i * 0.1)
    rows = list(csv.reader(io.StringIO(core.csv_text())))
    assert tuple(rows[0]) == COLUMNS
    assert len(rows) == 1 + 10  # history_s * panel_rate_hz
    col = {c: i for i, c in enumerate(COLUMNS)}
    assert float(rows[-1][col["roll_deg"]]) == pytest.approx(math.degrees(0.1))
    assert rows[-1][col["pos_n_m"]] == ""  # no nav: blank, never "None" or NaN


def test_settings_refuse_given_bad_port_or_rate_when_built():
    for bad in ({"http_port": 0}, {"panel_rate_hz": 100.0}, {"history_s": 0.0}):
        with pytest.raises(ValueError):
            HmiSettings(**bad)
    assert HmiSettings().url == "http://127.0.0.1:8080/"
