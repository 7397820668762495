"""Pure shared code: rotations against scipy, earth model, messages, config, keys."""

import math

import msgpack
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from shared import board, config, earth, frames, keys, messages

RNG = np.random.default_rng(7)


def _random_quats(n):
    q = RNG.normal(size=(n, 4))
    return [frames.quat_normalize(x) for x in q]


def _scipy(q):
    # the one place the scipy [x, y, z, w] order appears in the tests
    return Rotation.from_quat([q[1], q[2], q[3], q[0]])


def test_dcm_matches_scipy_and_is_orthonormal_given_random_quaternions():
    for q in _random_quats(50):
        C = frames.quat_to_dcm(q)
        np.testing.assert_allclose(C, _scipy(q).as_matrix(), atol=1e-12)
        np.testing.assert_allclose(C @ C.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(C) == pytest.approx(1.0)
        np.testing.assert_allclose(frames.dcm_to_quat(C), q, atol=1e-12)


def test_euler_round_trips_and_matches_scipy_zyx_given_random_angles():
    for _ in range(50):
        roll, yaw = RNG.uniform(-math.pi, math.pi, 2)
        pitch = RNG.uniform(-1.5, 1.5)
        q = frames.euler_to_quat(roll, pitch, yaw)
        np.testing.assert_allclose(frames.quat_to_dcm(q), frames.euler_to_dcm(roll, pitch, yaw),
                                   atol=1e-12)
        ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
        np.testing.assert_allclose(frames.euler_to_dcm(roll, pitch, yaw), ref, atol=1e-12)
        np.testing.assert_allclose(frames.quat_to_euler(q), (roll, pitch, yaw), atol=1e-9)


def test_product_composes_rotations_given_random_pairs():
    for p, q in zip(_random_quats(20), _random_quats(20)):
        np.testing.assert_allclose(frames.quat_to_dcm(frames.quat_mult(p, q)),
                                   frames.quat_to_dcm(p) @ frames.quat_to_dcm(q), atol=1e-12)


def test_rotation_vector_round_trips_given_small_and_large_angles():
    for angle in (0.0, 1e-9, 1e-5, 0.3, 3.0):
        axis = RNG.normal(size=3)
        phi = angle * axis / np.linalg.norm(axis)
        q = frames.rotvec_to_quat(phi)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(frames.quat_to_rotvec(q), phi, atol=1e-14)
        if angle:
            np.testing.assert_allclose(frames.quat_to_dcm(q),
                                       Rotation.from_rotvec(phi).as_matrix(), atol=1e-12)


def test_wrapping_lands_in_half_open_ranges():
    assert frames.wrap_pi(math.pi) == pytest.approx(math.pi)
    assert frames.wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert frames.wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert frames.wrap_2pi(-0.1) == pytest.approx(2 * math.pi - 0.1)
    assert frames.wrap_2pi(2 * math.pi) == 0.0


def test_local_frame_round_trips_and_points_north_east_down_given_quito():
    lf = earth.LocalFrame(-0.2105, -78.4910, 2800.0)
    for ned in ([0, 0, 0], [1000.0, -2000.0, 30.0], [-5e3, 5e3, -500.0]):
        lat, lon, alt = lf.to_geodetic(ned)
        np.testing.assert_allclose(lf.to_ned(lat, lon, alt), ned, atol=1e-6)
    north = lf.to_ned(-0.2105 + 1e-4, -78.4910, 2800.0)
    assert north[0] == pytest.approx(11.06, abs=0.02) and abs(north[1]) < 1e-6
    east = lf.to_ned(-0.2105, -78.4910 + 1e-4, 2800.0)
    assert east[1] == pytest.approx(11.13, abs=0.02) and abs(east[0]) < 1e-3
    up = lf.to_ned(-0.2105, -78.4910, 2810.0)
    np.testing.assert_allclose(up, [0, 0, -10.0], atol=1e-6)


def test_ecef_round_trips_given_pole_and_equator():
    for lat, lon, alt in ((89.999, 10, 100), (0, 0, 0), (-45, 170, -50), (90, 0, 10)):
        got = earth.ecef_to_geodetic(earth.geodetic_to_ecef(lat, lon, alt))
        assert got[0] == pytest.approx(lat, abs=1e-9) and got[2] == pytest.approx(alt, abs=1e-4)


def _imu(**over):
    return {"v": 1, "t": 1.5, "src_ns": 10, "seq": 3, "acc": [0.0, 0.0, -9.8],
            "gyr": [0.0, 0.0, 0.0], "mag": None} | over


@pytest.mark.parametrize("bad, reason", [
    (_imu(acc=[0.0, float("inf"), 1.0]), "non-finite"),
    (_imu(acc=[0.0, 1.0]), "expected 3"),
    (_imu(seq=1.5), "expected an integer"),
    (_imu(seq=True), "expected an integer"),
    ({k: v for k, v in _imu().items() if k != "gyr"}, "missing"),
    (_imu(v=2), "unsupported version"),
    (_imu(t=None), "required"),
    ([1, 2], "expected a map"),
])
def test_decode_rejects_with_a_reason_given_a_bad_imu_message(bad, reason):
    with pytest.raises(messages.MessageError, match=reason):
        messages.decode("imu", msgpack.packb(bad))


def test_decode_keeps_extra_fields_and_normalises_ints_given_a_valid_message():
    msg = messages.decode("imu", msgpack.packb(_imu(acc=[0, 0, -10], extra="x")))
    assert msg["acc"] == [0.0, 0.0, -10.0] and isinstance(msg["acc"][2], float)
    assert msg["extra"] == "x" and msg["mag"] is None


def test_decode_rejects_garbage_bytes_with_a_reason():
    for junk in (b"", b"\xc1", b"\x92\x01", bytes(range(256))):
        with pytest.raises(messages.MessageError):
            messages.decode("imu", junk)


def test_keys_are_built_once_and_map_back_to_their_kind():
    assert keys.imu("uav0") == "ins/uav0/imu"
    assert keys.kind_of(keys.imu_raw("uav0")) == "imu_raw"
    assert keys.kind_of(keys.diag("uav0", "attitude")) == "diag"
    assert keys.kind_of(keys.status("uav0", "dr")) == "status"
    assert keys.kind_of(keys.nav_origin("uav0")) == "nav_origin"
    assert keys.kind_of("other/x") is None
    with pytest.raises(ValueError):
        keys.imu("a/b")


def test_frame_round_trips_and_crc_matches_the_standard_check_value():
    # CRC-16/CCITT-FALSE check value of "123456789" is 0x29B1.
    assert board.crc16_ccitt_false(b"123456789") == 0x29B1
    f = board.ImuFrame(4294967000, 65535, (0, 1, -256), (-32768, 32767, 5), (100, -200, 300), 3)
    raw = board.encode_frame(f)
    assert len(raw) == board.FRAME_LEN and raw[:2] == board.SYNC
    assert board.decode_frame(raw) == f
    broken = bytearray(raw)
    broken[12] ^= 0x01
    with pytest.raises(board.FrameError, match="CRC"):
        board.decode_frame(bytes(broken))


def test_default_scales_give_minus_one_g_on_body_z_given_seed_axis_map():
    s = board.SensorScales()
    acc = board.counts_to_body((0, 0, -256), s.acc_m_s2_per_count, s.acc_axis_map)
    assert acc == pytest.approx([0.0, 0.0, -9.80665])
    gyr = board.counts_to_body((0, 14375, 0), s.gyr_rad_s_per_count, s.gyr_axis_map)
    assert gyr == pytest.approx([0.0, -math.radians(1000.0), 0.0])
    mag = board.counts_to_body((1055, 0, 950), s.mag_uT_per_count, s.mag_axis_map)
    assert mag == pytest.approx([100.0, 0.0, 100.0])


def test_config_rejects_typos_and_wrong_types_with_the_path(tmp_path):
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class S:
        rate_hz: float = 100.0
        name: str = "a"
        axis: tuple[float, float, float] = (1.0, 0.0, 0.0)

    assert config.from_table(S, {"rate_hz": 50}).rate_hz == 50.0
    with pytest.raises(config.ConfigError, match="unknown setting.*rate_hz_typo"):
        config.from_table(S, {"rate_hz_typo": 1}, "x")
    with pytest.raises(config.ConfigError, match="x.rate_hz: expected a number"):
        config.from_table(S, {"rate_hz": "fast"}, "x")
    with pytest.raises(config.ConfigError, match="expected 3 elements"):
        config.from_table(S, {"axis": [1, 2]}, "x")
    bad = tmp_path / "bad.toml"
    bad.write_text("[x\n")
    with pytest.raises(config.ConfigError, match="bad.toml"):
        config.load_toml(bad)
