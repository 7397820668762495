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
parser is fuzzed by both as soon as its target is added here.
"""

from __future__ import annotations

import functools
import math

import msgpack

from services.acquisition.core_imu import FrameParser
from services.acquisition.core_port import GpsPort
from services.sim.nmea import nmea_sentences
from services.sim.ubx import ubx_frames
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


# ---- the GPS link: NMEA and UBX (services/acquisition/core_port.py) ---------------------

def _fix(second: int, lat_deg: float) -> dict:
    """A fix as the simulated receiver has it (``services.sim``'s encoders take it)."""
    return {"utc": f"2026-03-20T12:00:{second:02d}.000+00:00", "fix": 1, "sats": 8,
            "lat": lat_deg, "lon": -78.49, "alt": 2800.0, "geoid_sep": 26.0, "hdop": 0.91,
            "speed": 1.0, "course": math.radians(90.0), "vel_ned": [0.0, 1.0, 0.0],
            "h_acc_m": 1.5, "v_acc_m": 3.0, "speed_acc_m_s": 0.3, "course_acc_rad": 0.1}


@functools.cache
def _epoch_bytes(protocol: str, second: int, lat_deg: float) -> tuple[bytes, int]:
    """The bytes of one epoch on the wire, and how many sentences or frames they hold."""
    fix = _fix(second, lat_deg)
    if protocol == "nmea":
        pieces = [(s + "\r\n").encode("ascii") for s in nmea_sentences(fix)]
    else:
        pieces = ubx_frames(fix)
    return b"".join(pieces), len(pieces)


def _gps_one(protocol: str, data: bytes) -> None:
    """GPS link core: an epoch, the input as garbage, an epoch (the last two in chunks)."""
    params, garbage = data[:PARAM_BYTES], data[PARAM_BYTES:]
    a, n_a = _epoch_bytes(protocol, 0, -0.21)
    b, n_b = _epoch_bytes(protocol, 1, -0.2101)
    port = GpsPort(protocol, uart=False)
    published: list[dict] = []
    arrival_ns = 100_000_000_000

    def feed(stream: bytes, chunked: bool = True) -> int:
        nonlocal arrival_ns
        used = 0
        for chunk in _chunks(stream, params) if chunked else [stream]:
            arrival_ns += 10_000_000
            result = port.feed(chunk, arrival_ns)
            assert all(isinstance(e, str) for e in result.errors)
            used += result.used
            for m in result.messages:
                messages.validate("gps", m)
                assert m["lat"] is None or -90.0 <= m["lat"] <= 90.0
                assert m["lon"] is None or -180.0 <= m["lon"] <= 180.0
                assert not published or m["t"] > published[-1]["t"], "time went back"
                published.append(m)
        return used

    assert feed(a, chunked=False) == n_a
    assert [m["lat"] for m in published] == [-0.21], "the first epoch was not published"
    first = dict(published[0])
    used = feed(garbage) + feed(b)
    # A false UBX sync with a plausible header in the garbage holds the bytes after it
    # until its claimed length has arrived (then they are scanned); the end of the
    # stream releases them.
    arrival_ns += 10_000_000
    end = port.feed(b"", arrival_ns, final=True)
    used += end.used
    published.extend(end.messages)
    assert published[0] == first, "the epoch published before garbage changed"
    # A valid piece in the garbage is data (an NMEA sentence whose line ending was
    # lost ends where the next begins); with none, the next epoch comes out exactly.
    if used == n_b:
        assert [m["lat"] for m in published[1:]] == [-0.2101], published[1:]
        assert published[-1]["utc"].startswith("2026-03-20T12:00:01")


def nmea_one(data: bytes) -> None:
    """NMEA link: splitter, sentence merger, fix checks, time mapping."""
    _gps_one("nmea", data)


def ubx_one(data: bytes) -> None:
    """UBX link: frame splitter (sync, class, length, checksum), NAV-PVT epochs, checks."""
    _gps_one("ubx", data)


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


TARGETS = {"frames": frames_one, "nmea": nmea_one, "ubx": ubx_one, "messages": messages_one}
