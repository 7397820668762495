"""Fuzz targets: one function per parser, bytes in, an AssertionError when a property fails.

Each target takes one arbitrary ``bytes`` input, builds a stream from it
(valid input around the fuzzer's bytes), runs the real parser on it in
chunks the input also chooses, and checks the properties every parser of
untrusted bytes must have:

* no exception but the parser's own documented error type;
* after garbage, the next valid frame or sentence is accepted;
* nothing valid that was accepted before the garbage is lost or changed.

No hang is checked by the caller (it times every input): the test suite
(``tests/test_fuzz.py``, a short seeded run through hypothesis) and the
fuzzing script (``tests/fuzz/run.py``, atheris, a million inputs or more).

``TARGETS`` names every target; both callers iterate over it, so a new
parser (the UBX parser, once it lands in acquisition) is fuzzed by both as
soon as its target is added here.
"""

from __future__ import annotations

import functools
import math

import msgpack

from services.acquisition.core_gps import GpsMerger, NmeaSplitter
from services.acquisition.core_imu import FrameParser
from shared import messages
from shared.board import (
    FRAME_LEN,
    PAYLOAD_LEN,
    SYNC,
    TYPE_IMU,
    ImuFrame,
    crc16_ccitt_false,
    decode_frame,
    encode_frame,
)

PARAM_BYTES = 8


def _chunks(stream: bytes, params: bytes):
    """Cut ``stream`` into pieces whose sizes (1..64 bytes) cycle through ``params``."""
    sizes = [1 + (b % 64) for b in params] or [64]
    pos = i = 0
    while pos < len(stream):
        n = sizes[i % len(sizes)]
        yield stream[pos:pos + n]
        pos += n
        i += 1


# ---- serial IMU frames (services/acquisition/core_imu.py, shared/board.py) -------------

@functools.lru_cache(maxsize=1 << 17)
def _clean_frame(seq: int, base: int) -> ImuFrame:
    """A valid frame with no 0xA5 byte but its sync, so no candidate starts inside it.

    ``seq`` must not hold 0xA5 itself; the counts and time vary until the CRC does not.
    """
    for k in range(256):
        f = ImuFrame(t_us=(1_000_000 + 5_000 * seq + 3 * k) & 0x7F7F7F7F, seq=seq & 0xFFFF,
                     acc_counts=(3 + k, -5, -256), gyr_counts=(1, base % 300, 247),
                     mag_counts=(400, -100, 330), flags=1)
        if SYNC[0] not in encode_frame(f)[1:]:
            return f
    raise AssertionError("no clean frame")  # never: 256 tries of a 2-byte CRC


def reference_frames(stream: bytes) -> list[tuple[int, ImuFrame]]:
    """The frame format's own reading, byte by byte over the whole stream (spec oracle).

    At each position: a sync word, the payload length and a good CRC make a
    frame (taken when its type is IMU, skipped whole otherwise); anything
    else moves on one byte.  Returns (offset, frame) of every IMU frame.
    """
    out = []
    i = stream.find(SYNC)
    while 0 <= i and i + FRAME_LEN <= len(stream):
        cand = stream[i:i + FRAME_LEN]
        if (cand[:2] == SYNC and cand[2] == PAYLOAD_LEN
                and int.from_bytes(cand[29:31], "little") == crc16_ccitt_false(cand[2:29])):
            if cand[3] == TYPE_IMU:
                out.append((i, decode_frame(cand)))
            i = stream.find(SYNC, i + FRAME_LEN)
        else:
            i = stream.find(SYNC, i + 1)
    return out


def frames_one(data: bytes) -> None:
    """Frame parser: a valid frame, the input as garbage, three valid frames."""
    params, garbage = data[:PARAM_BYTES], data[PARAM_BYTES:]
    seq0 = int.from_bytes(params[:2].ljust(2, b"\0"), "little")
    while any(SYNC[0] in ((seq0 + k) & 0xFFFF).to_bytes(2, "little") for k in range(4)):
        seq0 += 4  # a sequence number with 0xA5 in it would hold a sync byte
    first = _clean_frame(seq0, 0)
    after = [_clean_frame(seq0 + 1 + k, k + 1) for k in range(3)]
    stream = encode_frame(first) + garbage + b"".join(encode_frame(f) for f in after)
    parser = FrameParser()
    got: list[ImuFrame] = []
    for chunk in _chunks(stream, params):
        result = parser.feed(chunk)
        got.extend(result.frames)
        assert result.missing >= 0 and result.restarts >= 0
        assert all(n > 0 for n in result.rejected.values())
    ref = reference_frames(stream)
    assert got == [f for _, f in ref], "streaming parse differs from the format's reading"
    assert got and got[0] == first, "the frame accepted before the garbage was lost"
    g_end = FRAME_LEN + len(garbage)
    offsets = {off for off, _ in ref}
    # The 2nd and 3rd frames after the garbage are always found; the 1st too,
    # unless a frame that is valid by the format begins in the garbage and overlaps it.
    assert {g_end + FRAME_LEN, g_end + 2 * FRAME_LEN} <= offsets, "frames after garbage lost"
    if g_end not in offsets:
        assert any(g_end - FRAME_LEN < off < g_end for off in offsets), \
            "the first frame after garbage was lost with nothing valid in its place"
    consumed = FRAME_LEN * parser.frames + parser.skipped_bytes
    assert parser.frames == len(ref)
    assert 0 <= len(stream) - consumed < FRAME_LEN, "bytes unaccounted for"


# ---- NMEA (services/acquisition/core_gps.py) ----------------------------------------

def _nmea(body: str) -> bytes:
    x = 0
    for ch in body.encode("ascii"):
        x ^= ch
    return f"${body}*{x:02X}\r\n".encode("ascii")


@functools.cache
def _epoch(second: int, lat_min: float) -> tuple[tuple[bytes, ...], dict]:
    """GGA + RMC of one epoch at 12:00:SS on 2026-03-20, and the fields acquisition gives."""
    tod = f"1200{second:02d}.000"
    sentences = (
        _nmea(f"GPGGA,{tod},00{lat_min:07.4f},S,07829.4000,W,1,08,0.91,2800.0,M,26.0,M,,"),
        _nmea(f"GPRMC,{tod},A,00{lat_min:07.4f},S,07829.4000,W,1.00,90.00,200326,,,A"),
    )
    fields = {"utc": f"2026-03-20T12:00:{second:02d}.000Z", "fix": 1, "sats": 8,
              "lat": -lat_min / 60.0, "lon": -(78 + 29.4 / 60.0), "alt": 2800.0,
              "geoid_sep": 26.0, "hdop": 0.91, "speed": 1852.0 / 3600.0,
              "course": math.radians(90.0)}
    return sentences, fields


def _same_fix(msg: dict, fields: dict) -> bool:
    return all(msg[k] == v if not isinstance(v, float) else abs(msg[k] - v) < 1e-9
               for k, v in fields.items())


def nmea_one(data: bytes) -> None:
    """Splitter and epoch merger: an epoch, the input as garbage, an epoch."""
    params, garbage = data[:PARAM_BYTES], data[PARAM_BYTES:]
    a_sent, a_fields = _epoch(0, 12.6)
    b_sent, b_fields = _epoch(1, 12.7)
    splitter, merger = NmeaSplitter(), GpsMerger()
    sentences: list[str] = []
    published: list[dict] = []
    t_s = 100.0

    def feed(stream: bytes):
        nonlocal t_s
        for chunk in _chunks(stream, params):
            for s in splitter.feed(chunk):
                sentences.append(s)
                t_s += 0.01
                msgs, reason = merger.feed(s, t_s, int(t_s * 1e9))
                assert reason is None or isinstance(reason, str)
                for m in msgs:  # messages.make validated each already
                    assert m["lat"] is None or -90.0 <= m["lat"] <= 90.0
                    assert m["lon"] is None or -180.0 <= m["lon"] <= 180.0
                    published.append(m)

    feed(b"".join(a_sent))
    assert len(published) == 1 and _same_fix(published[0], a_fields)
    used_after_a = merger.counts.used
    feed(garbage)
    n_before = len(published)
    feed(b"".join(b_sent))
    valid_after = [s.decode("ascii").rstrip("\r\n") for s in b_sent]
    assert sentences[-len(valid_after):] == valid_after, "sentences after garbage lost"
    assert _same_fix(published[0], a_fields), "the epoch published before garbage changed"
    # Sentences of the garbage that were valid (one may end only where the next
    # sentence begins, when its line ending was lost) are data, not garbage.
    valid_in_garbage = merger.counts.used - used_after_a - len(b_sent)
    if valid_in_garbage == 0:
        # Nothing in the garbage was a valid sentence: the next epoch comes out exactly.
        assert len(published) == n_before + 1, published[n_before:]
        assert _same_fix(published[-1], b_fields)


# ---- bus messages (shared/messages.py) ------------------------------------------------

KINDS = sorted(messages.SCHEMAS)


class _Reader:
    """Draws small decisions from the fuzzer's bytes (zeros once they run out)."""

    def __init__(self, data: bytes):
        self.data, self.pos = data, 0

    def byte(self) -> int:
        b = self.data[self.pos] if self.pos < len(self.data) else 0
        self.pos += 1
        return b

    def take(self, n: int) -> bytes:
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def value(self, depth: int = 0):
        """Any msgpack value: the odd types a sender may put in a field."""
        k = self.byte() % 14
        raw = self.take(8).ljust(8, b"\0")
        if k == 0:
            return None
        if k == 1:
            return bool(raw[0] & 1)
        if k == 2:
            return int.from_bytes(raw, "little", signed=True)
        if k == 3:
            return int.from_bytes(raw, "little")  # up to 2**64 - 1
        if k == 4:
            return float.fromhex(f"0x1.{raw[:6].hex()}p{raw[6] - 128}") * (-1 if raw[7] & 1
                                                                             else 1)
        if k == 5:
            return (math.nan, math.inf, -math.inf, 1e308, -0.0, 5e-324)[raw[0] % 6]
        if k == 6:
            return raw[:raw[0] % 9].decode("latin-1")
        if k == 7:
            return bytes(raw[:raw[0] % 9])
        if k == 8 and depth < 4:
            return [self.value(depth + 1) for _ in range(raw[0] % 5)]
        if k == 9 and depth < 4:
            return {f"k{i}": self.value(depth + 1) for i in range(raw[0] % 4)}
        if k == 10:
            return msgpack.ExtType(raw[0] % 128, raw[1:])
        if k == 11:
            return [float(raw[i]) for i in range(raw[0] % 5)]
        if k == 12:
            return "x" * (raw[0] * 64)
        return raw[0] - 128


def _base_message(kind: str) -> dict:
    """A map with every field of ``kind``, each of a plausible type (maybe still wrong)."""
    out = {"v": 1, "t": 1.0, "src_ns": 1}
    for name, spec in messages.SCHEMAS[kind].items():
        scalar = {"float": 0.5, "int": 1, "bool": True, "str": "s", "any": 0}[spec.kind]
        out[name] = scalar if spec.length is None else [scalar] * max(spec.length, 1)
    return out


def _check_decoded(kind: str, msg: dict) -> None:
    schema = messages.COMMON | messages.SCHEMAS[kind]
    for name, spec in schema.items():
        value = msg[name]
        if value is None:
            assert spec.optional, name
            continue
        items = value if spec.length is not None else [value]
        if spec.length is not None:
            assert isinstance(value, list) and (spec.length < 0 or len(value) == spec.length)
        for x in items:
            if spec.kind == "float":
                assert type(x) is float and math.isfinite(x), (name, x)
            elif spec.kind == "int":
                assert type(x) is int, (name, x)
            elif spec.kind == "bool":
                assert type(x) is bool, (name, x)
            elif spec.kind == "str":
                assert type(x) is str, (name, x)
    assert msg["v"] == messages.VERSION


def messages_one(data: bytes) -> None:
    """Decoder: the input as a payload, and as a map whose fields the input chooses."""
    r = _Reader(data)
    kind = KINDS[r.byte() % len(KINDS)]
    if r.byte() & 1:
        payload = data[r.pos:]
    else:
        msg = _base_message(kind)
        for _ in range(1 + r.byte() % 4):
            names = sorted(msg) + ["extra"]
            msg[names[r.byte() % len(names)]] = r.value()
        if r.byte() % 8 == 0:
            msg.pop(sorted(msg)[r.byte() % len(msg)])
        try:
            payload = msgpack.packb(msg, use_bin_type=True)
        except (OverflowError, ValueError, TypeError):
            return  # not representable in msgpack: no sender can send it
    try:
        decoded = messages.decode(kind, payload)
    except messages.MessageError:
        return
    assert isinstance(decoded, dict)
    _check_decoded(kind, decoded)
    again = messages.encode(kind, decoded)  # a decoded message re-encodes ...
    assert messages.encode(kind, messages.decode(kind, again)) == again  # ... stably


TARGETS = {"frames": frames_one, "nmea": nmea_one, "messages": messages_one}
