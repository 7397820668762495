"""IMU link core: the streaming frame parser on clean, corrupted and hostile streams."""

import math
import random

from hypothesis import given, settings
from hypothesis import strategies as st

from services.acquisition.core_imu import (
    BAD_CRC,
    BAD_LENGTH,
    UNKNOWN_TYPE,
    FrameParser,
    imu_messages,
)
from shared import G0_M_S2, messages
from shared.board import (
    FLAG_MAG_FRESH,
    FRAME_LEN,
    ImuFrame,
    SensorScales,
    crc16_ccitt_false,
    encode_frame,
)


def crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE bit by bit, straight from its definition (the oracle)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def frame(seq: int, t_us: int | None = None, flags: int = FLAG_MAG_FRESH) -> ImuFrame:
    r = random.Random(seq)
    c = lambda: tuple(r.randint(-32768, 32767) for _ in range(3))  # noqa: E731
    return ImuFrame(t_us if t_us is not None else seq * 5000, seq & 0xFFFF, c(), c(), c(), flags)


def feed_all(parser: FrameParser, stream: bytes, chunk: int) -> list[ImuFrame]:
    out = []
    for i in range(0, len(stream), chunk):
        out += parser.feed(stream[i:i + chunk]).frames
    return out


def test_crc_matches_the_bitwise_definition_given_random_bodies():
    assert crc16_ccitt_false(b"123456789") == 0x29B1  # the catalogued check value
    r = random.Random(7)
    for n in list(range(40)) + [27] * 200:
        data = bytes(r.getrandbits(8) for _ in range(n))
        assert crc16_ccitt_false(data) == crc_bitwise(data)


def test_every_frame_is_decoded_given_a_clean_stream_when_fed_in_any_chunks():
    frames = [frame(i) for i in range(500)]
    stream = b"".join(encode_frame(f) for f in frames)
    for chunk in (1, 2, 7, 30, 31, 32, 1000, len(stream)):
        parser = FrameParser()
        assert feed_all(parser, stream, chunk) == frames
        assert parser.missing == 0 and parser.skipped_bytes == 0
        assert sum(parser.rejected.values()) == 0


def test_frame_inside_a_broken_one_is_found_given_a_truncated_frame():
    a, b, c = (encode_frame(frame(i)) for i in range(3))
    # a lost its last 9 bytes: b starts inside the 31 bytes that follow a's sync
    stream = a[:22] + b + c
    parser = FrameParser()
    assert [f.seq for f in feed_all(parser, stream, 5)] == [1, 2]
    assert parser.rejected[BAD_CRC] == 1 and parser.skipped_bytes == 22


def test_frames_are_recovered_and_counted_given_splices_flips_and_garbage():
    r = random.Random(3)
    frames = [frame(i) for i in range(2000)]
    pieces, intact = [], []
    expected_missing = 0
    for f in frames:
        data = bytearray(encode_frame(f))
        what = r.random()
        if what < 0.05:  # a bit flip anywhere but the sync word: CRC or length catches it
            pos = r.randrange(2, FRAME_LEN)
            data[pos] ^= 1 << r.randrange(8)
        elif what < 0.10:  # truncated
            data = data[:r.randrange(1, FRAME_LEN)]
        elif what < 0.15:  # garbage before it
            pieces.append(bytes(r.getrandbits(8) for _ in range(r.randrange(1, 80))))
        elif what < 0.17:  # lost whole
            data = bytearray()
        pieces.append(bytes(data))
        if len(data) == FRAME_LEN and data == encode_frame(f):
            intact.append(f)
    stream = b"".join(pieces)
    parser = FrameParser()
    got = feed_all(parser, stream, 64)
    # every undamaged frame is there, in order; random garbage may (rarely) hold
    # a valid-looking frame by chance, none did with this seed
    assert got == intact
    seqs = [f.seq for f in intact]
    expected_missing = sum(b - a - 1 for a, b in zip(seqs, seqs[1:]))
    assert parser.missing == expected_missing
    assert parser.rejected[BAD_CRC] + parser.rejected[BAD_LENGTH] > 0


def test_sequence_gap_across_the_uint16_wrap_is_counted_as_dropped():
    seqs = [65533, 65534, 1, 2]  # 65535 and 0 are lost
    stream = b"".join(encode_frame(frame(s)) for s in seqs)
    parser = FrameParser()
    result = parser.feed(stream)
    assert [f.seq for f in result.frames] == seqs
    assert result.missing == 2 and result.restarts == 0
    # a board restart (sequence back to 0 from far away) is not 60000 losses
    assert parser.feed(encode_frame(frame(0))).restarts == 1 and parser.missing == 2


def test_unknown_type_is_skipped_whole_and_counted_given_a_valid_foreign_frame():
    data = bytearray(encode_frame(frame(1)))
    data[3] = 0x7F
    data[29:31] = crc16_ccitt_false(bytes(data[2:29])).to_bytes(2, "little")
    parser = FrameParser()
    result = parser.feed(bytes(data) + encode_frame(frame(2)))
    assert [f.seq for f in result.frames] == [2]
    assert result.rejected == {UNKNOWN_TYPE: 1}


def test_parser_survives_and_finds_frames_given_hostile_streams():
    good = encode_frame(frame(42))
    r = random.Random(11)
    wrong_crc = bytearray(good)
    wrong_crc[29] ^= 0xFF
    hostile = [
        b"\xa5\x5a" * 5000,  # sync words only
        b"\xa5" * 5000 + b"\x5a" * 5000,
        bytes(wrong_crc) * 300,  # length byte right, CRC wrong
        (b"\xa5\x5a\x19\x01" + b"\x00" * 27) * 300,
        bytes(r.getrandbits(8) for _ in range(1 << 20)),  # 1 MB random
    ]
    for junk in hostile:
        parser = FrameParser()
        got = feed_all(parser, junk + good + junk[:100] + good, 4096)
        assert [f for f in got if f == frame(42)] == [frame(42), frame(42)]
        assert len(parser._buf) < FRAME_LEN  # nothing piles up


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.integers(1, 64))
def test_parser_never_raises_and_keeps_frames_given_arbitrary_bytes_between_frames(junk, chunk):
    a, b = encode_frame(frame(1)), encode_frame(frame(2))
    parser = FrameParser()
    got = feed_all(parser, a + junk + b, chunk)
    # junk cannot hide a whole valid frame that follows it, nor eat the one before
    assert got[0] == frame(1) and got[-1] == frame(2)


def test_messages_carry_si_body_values_given_default_scales_and_seed_axis_map():
    f = ImuFrame(123, 7, (0, 0, -256), (14375, -14375, 0), (1055, 1055, 950), FLAG_MAG_FRESH)
    raw, imu = imu_messages(f, t=1.5, src_ns=99, scales=SensorScales())
    messages.validate("imu_raw", raw)
    messages.validate("imu", imu)
    assert raw["acc_counts"] == [0, 0, -256] and raw["t_us"] == 123 and raw["flags"] == 1
    assert imu["acc"] == [0.0, 0.0, -G0_M_S2]  # level, at rest: z reads -1 g
    # 14375 counts = 1000 deg/s; the seed map flips y
    assert all(abs(g - want) < 1e-12 for g, want in
               zip(imu["gyr"], [math.radians(1000.0), math.radians(1000.0), 0.0]))
    assert imu["mag"] == [100.0, -100.0, 100.0]  # 1 gauss per axis, y flipped by the map
    assert (imu["t"], imu["src_ns"], imu["seq"]) == (1.5, 99, 7)
    _, stale = imu_messages(f.__class__(123, 8, f.acc_counts, f.gyr_counts, f.mag_counts, 0),
                            t=1.6, src_ns=100, scales=SensorScales())
    assert stale["mag"] is None
