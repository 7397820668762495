"""IMU link core: a streaming frame parser and the counts-to-SI conversion.

Pure code: bytes in, frames and messages out; no I/O, no clock reads.

The parser resynchronises on the 2-byte sync word (interface section 5).  A
sync candidate whose length byte, CRC or type is wrong is counted under its
reason and the search goes on ONE byte further, not a whole frame further:
a valid frame that begins inside a broken one (a frame cut short by a lost
byte, then the next frame) is then still found.  A sync candidate whose
length and CRC check but whose type is unknown is a genuine frame of another
kind and is skipped whole.  Every byte stream is accepted; no input raises.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field

from shared import messages
from shared.board import (
    FLAG_MAG_FRESH,
    FRAME_LEN,
    PAYLOAD_LEN,
    SYNC,
    TYPE_IMU,
    ImuFrame,
    SensorScales,
    counts_to_body,
)

BAD_LENGTH = "bad length"
BAD_CRC = "bad CRC"
UNKNOWN_TYPE = "unknown type"

_FRAME = struct.Struct("<2xBBIH3h3h3hBH")  # the whole 31-byte frame
_SEQ_MOD = 1 << 16
_SEQ_GAP_MAX = _SEQ_MOD // 2  # larger forward steps are a restart, not a loss


@dataclass
class FeedResult:
    """What one ``FrameParser.feed`` call found.

    frames: valid IMU frames, in stream order.
    rejected: reason (``BAD_LENGTH``, ``BAD_CRC``, ``UNKNOWN_TYPE``) -> count of
        sync candidates rejected for it.
    missing: frames lost according to sequence gaps (uint16 wrap handled).
    restarts: sequence jumps too large (backwards, or more than half the
        uint16 range forwards) to be losses: the board restarted.
    """

    frames: list[ImuFrame] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)
    missing: int = 0
    restarts: int = 0


class FrameParser:
    """Streaming parser of the 31-byte IMU frames.

    ``feed(data)`` any number of bytes, any split; frames that complete are
    returned.  Totals since construction are kept in ``frames``,
    ``rejected``, ``missing``, ``restarts`` and ``skipped_bytes`` (bytes that
    were not part of a valid frame).
    """

    def __init__(self):
        self._buf = bytearray()
        self._last_seq: int | None = None
        self.frames = 0
        self.rejected = {BAD_LENGTH: 0, BAD_CRC: 0, UNKNOWN_TYPE: 0}
        self.missing = 0
        self.restarts = 0
        self.skipped_bytes = 0

    def reset_stream(self):
        """Forget a partial frame (the link was reopened); keep the sequence."""
        self.skipped_bytes += len(self._buf)
        self._buf.clear()

    def feed(self, data: bytes) -> FeedResult:
        buf = self._buf
        buf += data
        out = FeedResult()
        n = len(buf)
        pos = 0  # everything before pos is consumed
        search = 0
        crc_hqx = binascii.crc_hqx
        while True:
            i = buf.find(SYNC, search)
            if i < 0:
                # A trailing 0xA5 may be the first half of the next sync word.
                keep = n - 1 if n > pos and buf[n - 1] == SYNC[0] else n
                self.skipped_bytes += keep - pos
                pos = keep
                break
            if n - i < 3:
                self.skipped_bytes += i - pos
                pos = i
                break
            if buf[i + 2] != PAYLOAD_LEN:
                self._reject(out, BAD_LENGTH)
                search = i + 1
                continue
            if n - i < FRAME_LEN:
                self.skipped_bytes += i - pos
                pos = i
                break
            (_, ftype, t_us, seq, ax, ay, az, gx, gy, gz, mx, my, mz, flags,
             crc) = _FRAME.unpack_from(buf, i)
            if crc != crc_hqx(buf[i + 2:i + 29], 0xFFFF):
                self._reject(out, BAD_CRC)
                search = i + 1
                continue
            self.skipped_bytes += i - pos
            pos = search = i + FRAME_LEN
            if ftype != TYPE_IMU:
                self._reject(out, UNKNOWN_TYPE)
                self.skipped_bytes += FRAME_LEN  # not an IMU frame: skipped whole
                continue
            self._sequence(out, seq)
            out.frames.append(ImuFrame(t_us, seq, (ax, ay, az), (gx, gy, gz), (mx, my, mz),
                                       flags))
        del buf[:pos]
        self.frames += len(out.frames)
        return out

    def _reject(self, out: FeedResult, reason: str):
        out.rejected[reason] = out.rejected.get(reason, 0) + 1
        self.rejected[reason] += 1

    def _sequence(self, out: FeedResult, seq: int):
        if self._last_seq is not None:
            gap = (seq - self._last_seq - 1) % _SEQ_MOD
            if gap >= _SEQ_GAP_MAX:
                out.restarts += 1
                self.restarts += 1
            else:
                out.missing += gap
                self.missing += gap
        self._last_seq = seq


def imu_messages(frame: ImuFrame, t: float, src_ns: int,
                 scales: SensorScales) -> tuple[dict, dict]:
    """The ``imu_raw`` and ``imu`` messages of one frame.

    Parameters
    ----------
    frame : the decoded frame (sensor counts, sensor axes).
    t : sample time, s, host monotonic timeline (from ``ClockMapper``).
    src_ns : ``time.monotonic_ns()`` when the bytes completing the frame arrived.
    scales : SI per count and 3x3 sensor-to-body axis maps.

    Returns
    -------
    (imu_raw, imu) : ``imu`` has ``acc`` (3,) m/s^2, ``gyr`` (3,) rad/s and
        ``mag`` (3,) uT or None when flag bit 0 (fresh) is clear, all in the
        body frame FRD, ``v_b = M @ (scale * counts)``; biases are not removed.
    """
    # Plain dicts: the publisher validates every message it encodes, once.
    raw = {"v": messages.VERSION, "t": t, "src_ns": src_ns, "seq": frame.seq,
           "t_us": frame.t_us, "acc_counts": list(frame.acc_counts),
           "gyr_counts": list(frame.gyr_counts), "mag_counts": list(frame.mag_counts),
           "flags": frame.flags}
    mag_b_uT = (counts_to_body(frame.mag_counts, scales.mag_uT_per_count, scales.mag_axis_map)
                if frame.flags & FLAG_MAG_FRESH else None)
    imu = {"v": messages.VERSION, "t": t, "src_ns": src_ns, "seq": frame.seq,
           "acc": counts_to_body(frame.acc_counts, scales.acc_m_s2_per_count,
                                 scales.acc_axis_map),
           "gyr": counts_to_body(frame.gyr_counts, scales.gyr_rad_s_per_count,
                                 scales.gyr_axis_map),
           "mag": mag_b_uT}
    return raw, imu
