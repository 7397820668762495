"""The sensor board's serial frame and count conversions (interface section 5).

Frame, little-endian, 31 bytes::

    0  2  sync 0xA5 0x5A
    2  1  payload length, 25
    3  1  type, 0x01 = IMU sample
    4  4  t_us   uint32, MCU microseconds, wraps
    8  2  seq    uint16, wraps
    10 6  accelerometer int16 x, y, z (ADXL345 counts)
    16 6  gyroscope     int16 x, y, z (ITG-3200 counts)
    22 6  magnetometer  int16 x, y, z (LSM303DLM counts)
    28 1  flags: bit 0 magnetometer fresh, bit 1 a sensor saturated
    29 2  CRC-16/CCITT-FALSE over bytes 2..28

This module is shared by acquisition (which parses) and the simulated board
(which encodes), so both sides agree byte for byte.
"""

from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass

from shared import G0_M_S2

SYNC = b"\xa5\x5a"
PAYLOAD_LEN = 25
FRAME_LEN = 31
TYPE_IMU = 0x01
FLAG_MAG_FRESH = 0x01
FLAG_SATURATED = 0x02

_BODY = struct.Struct("<BBIH3h3h3hB")  # bytes 2..28
_CRC = struct.Struct("<H")


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no xorout.

    ``binascii.crc_hqx`` is exactly this CRC (the XMODEM/CCITT polynomial,
    unreflected) when seeded with 0xFFFF, computed in C: a table loop in
    Python was the bottleneck of frame parsing.  Check value: ``b"123456789"``
    gives 0x29B1.
    """
    return binascii.crc_hqx(data, 0xFFFF)


@dataclass(frozen=True, slots=True)
class ImuFrame:
    """One decoded IMU frame, in sensor counts."""

    t_us: int
    seq: int
    acc_counts: tuple[int, int, int]
    gyr_counts: tuple[int, int, int]
    mag_counts: tuple[int, int, int]
    flags: int


def encode_frame(f: ImuFrame) -> bytes:
    body = _BODY.pack(PAYLOAD_LEN, TYPE_IMU, f.t_us & 0xFFFFFFFF, f.seq & 0xFFFF,
                      *f.acc_counts, *f.gyr_counts, *f.mag_counts, f.flags & 0xFF)
    return SYNC + body + _CRC.pack(crc16_ccitt_false(body))


class FrameError(ValueError):
    """A 31-byte candidate that is not a valid IMU frame."""


def decode_frame(frame: bytes) -> ImuFrame:
    """Decode exactly one 31-byte frame; raise FrameError with the reason."""
    if len(frame) != FRAME_LEN:
        raise FrameError(f"length {len(frame)} != {FRAME_LEN}")
    if frame[:2] != SYNC:
        raise FrameError("no sync")
    if frame[2] != PAYLOAD_LEN:
        raise FrameError(f"payload length {frame[2]} != {PAYLOAD_LEN}")
    if frame[3] != TYPE_IMU:
        raise FrameError(f"unknown frame type 0x{frame[3]:02x}")
    body = frame[2:29]
    (crc,) = _CRC.unpack_from(frame, 29)
    if crc != crc16_ccitt_false(body):
        raise FrameError("bad CRC")
    _, _, t_us, seq, ax, ay, az, gx, gy, gz, mx, my, mz, flags = _BODY.unpack(body)
    return ImuFrame(t_us, seq, (ax, ay, az), (gx, gy, gz), (mx, my, mz), flags)


# ---- count conversions (defaults of interface section 5) -------------------

SEED_AXIS_MAP = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0))
"""The seed's sensor-to-body map, diag(1, -1, 1), for all three sensors."""

ACC_COUNTS_PER_G = 256.0
GYR_COUNTS_PER_DEG_S = 14.375
MAG_COUNTS_PER_GAUSS_XY = 1055.0
MAG_COUNTS_PER_GAUSS_Z = 950.0
UT_PER_GAUSS = 100.0
INT16_MIN, INT16_MAX = -32768, 32767


@dataclass(frozen=True)
class SensorScales:
    """SI per count for each sensor axis, and the 3x3 sensor-to-body axis maps.

    ``*_si_per_count`` are (x, y, z) in the sensor's own axes; the axis map M
    takes a sensor-axis vector into the body frame: ``v_b = M @ (s * counts)``.
    """

    acc_m_s2_per_count: tuple[float, float, float] = (G0_M_S2 / ACC_COUNTS_PER_G,) * 3
    gyr_rad_s_per_count: tuple[float, float, float] = (
        math.radians(1.0) / GYR_COUNTS_PER_DEG_S,) * 3
    mag_uT_per_count: tuple[float, float, float] = (
        UT_PER_GAUSS / MAG_COUNTS_PER_GAUSS_XY, UT_PER_GAUSS / MAG_COUNTS_PER_GAUSS_XY,
        UT_PER_GAUSS / MAG_COUNTS_PER_GAUSS_Z)
    acc_axis_map: tuple[tuple[float, float, float], ...] = SEED_AXIS_MAP
    gyr_axis_map: tuple[tuple[float, float, float], ...] = SEED_AXIS_MAP
    mag_axis_map: tuple[tuple[float, float, float], ...] = SEED_AXIS_MAP


def counts_to_body(counts, scale, axis_map) -> list[float]:
    """Body-frame SI vector from sensor counts: ``M @ (scale * counts)``."""
    s = [counts[i] * scale[i] for i in range(3)]
    return [axis_map[r][0] * s[0] + axis_map[r][1] * s[1] + axis_map[r][2] * s[2]
            for r in range(3)]
