"""shared.recording: the MCAP layout, a round trip, a file cut short, the old format."""

from __future__ import annotations

import json
import time
import warnings

import msgpack
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from shared import keys, messages, recording
from shared.recording import RecordingWriter, TruncatedRecording, read_recording


def _samples(n: int = 600):
    """(key, payload, receive_ns): imu at 100 Hz, gps at 1 Hz, one key outside the vocabulary."""
    out = []
    for i in range(n):
        t = 1000.0 + i * 0.01
        m = messages.make("imu", t=t, src_ns=int(t * 1e9), seq=i, acc=[0.0, 0.0, -9.8],
                          gyr=[0.01 * i, 0.0, 0.0], mag=None)
        out.append((keys.imu("uav0"), messages.encode("imu", m), int(t * 1e9) + 300_000))
        if i % 100 == 0:
            g = messages.make("gps", t=t, src_ns=int(t * 1e9), utc="120000.00", lat=-0.2,
                              lon=-78.5, alt=2800.0, geoid_sep=None, fix=1, sats=8, hdop=0.9,
                              speed=0.0, course=None)
            out.append((keys.gps("uav0"), messages.encode("gps", g), int(t * 1e9) + 150_000_000))
        if i % 250 == 0:
            out.append(("ins/uav0/custom/thing", b"\x01\x02 not msgpack", int(t * 1e9) + 1))
    return out


def _write(path, samples, **kw):
    with RecordingWriter(path, **kw) as w:
        for key, payload, recv_ns in samples:
            w.write(key, payload, recv_ns)


def test_payloads_and_receive_times_come_back_in_order_given_a_recording_when_read(tmp_path):
    samples = _samples()
    path = tmp_path / "r.mcap"
    _write(path, samples)
    assert list(read_recording(path)) == [(k, r, p) for k, p, r in samples]
    only_gps = list(read_recording(path, only="ins/*/gps"))
    assert [k for k, _, _ in only_gps] == [keys.gps("uav0")] * 6
    assert len(list(read_recording(path, only=["ins/uav0/gps", "ins/uav0/custom/**"]))) == 9


def test_each_key_is_a_msgpack_channel_with_its_kinds_json_schema_given_the_mcap_reader(tmp_path):
    samples = _samples()
    path = tmp_path / "r.mcap"
    _write(path, samples)
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        by_topic = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append((schema, channel, message))
    assert header.library == recording.LIBRARY
    assert int(metadata["ins"]["start_monotonic_ns"]) > 0
    assert summary.statistics.message_count == len(samples)
    assert set(by_topic) == {"ins/uav0/imu", "ins/uav0/gps", "ins/uav0/custom/thing"}
    for topic, rows in by_topic.items():
        schema, channel, _ = rows[0]
        assert channel.message_encoding == "msgpack"
        kind = keys.kind_of(topic)
        if kind is None:
            assert schema is None
            continue
        assert (schema.name, schema.encoding) == (f"ins.{kind}", "jsonschema")
        doc = json.loads(schema.data)
        assert set(doc["required"]) == {"v", "t", "src_ns"} | set(messages.SCHEMAS[kind])
        assert doc["properties"]["acc" if kind == "imu" else "lat"] == (
            {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
            if kind == "imu" else {"anyOf": [{"type": "number"}, {"type": "null"}]})
        for seq, (_, _, message) in enumerate(rows, start=1):
            msg = msgpack.unpackb(message.data)
            # publish_time is the message's own t; log_time the recorder's receipt
            assert message.publish_time == round(msg["t"] * 1e9)
            assert message.log_time > message.publish_time
            assert message.sequence == seq
    custom = by_topic["ins/uav0/custom/thing"][0][2]
    assert custom.publish_time == custom.log_time  # no t of its own


def _chunk_ends(path):
    """(end byte offset, messages in it) of every chunk of a complete file."""
    out = []
    with open(path, "rb") as f:
        for record in StreamReader(f, emit_chunks=True).records:
            if isinstance(record, Chunk):
                n = sum(isinstance(r, Message) for r in breakup_chunk(record))
                out.append((f.tell(), n))
    return out


def test_every_whole_chunk_is_read_given_a_file_cut_anywhere(tmp_path):
    samples = _samples(2000)
    path = tmp_path / "r.mcap"
    _write(path, samples, flush_period_s=0.1)  # a chunk per 0.1 s of receive time
    data = path.read_bytes()
    full = list(read_recording(path))
    chunks = _chunk_ends(path)
    assert len(chunks) > 150 and sum(n for _, n in chunks) == len(full)
    cut = tmp_path / "cut.mcap"
    for size in range(200, len(data), max(1, len(data) // 301)):
        cut.write_bytes(data[:size])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = list(read_recording(cut))
        whole = sum(n for end, n in chunks if end <= size)
        assert got == full[:whole], size  # every whole chunk, nothing else, never a wrong record
        assert any(issubclass(w.category, TruncatedRecording) for w in caught), size


def test_a_chunk_is_in_the_file_within_the_flush_period_given_a_writer_left_open(tmp_path):
    path = tmp_path / "open.mcap"
    w = RecordingWriter(path, flush_period_s=0.2)
    now = time.monotonic_ns()
    w.write(keys.imu("uav0"), b"\x80", now)
    w.poll(now + 100_000_000)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TruncatedRecording)
        assert list(read_recording(path)) == []  # 0.1 s old: still in memory
        w.poll(now + 200_000_000)
        assert list(read_recording(path)) == [(keys.imu("uav0"), now, b"\x80")]
    w.close()


def test_a_clear_error_is_raised_at_once_given_a_file_that_is_not_mcap(tmp_path):
    for content in (b"", b"not mcap at all", b"\x89MCAP0\r"):
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(content)
        with pytest.raises(ValueError, match="is not an MCAP recording"):
            read_recording(bad)


def test_old_insrec_converts_to_the_same_samples_given_the_convert_command(tmp_path):
    samples = _samples(300)
    old = tmp_path / "old.insrec"
    packer = msgpack.Packer(use_bin_type=True)
    with open(old, "wb") as f:
        f.write(packer.pack({"format": "ins-recording", "v": 1}))
        for key, payload, recv_ns in samples:
            f.write(packer.pack([key, recv_ns, payload]))
        f.write(packer.pack([keys.imu("uav0"), 1, b"cut"])[:-2])  # a torn last record
    new = tmp_path / "new.mcap"
    from shared import cli
    assert cli.main(["convert", str(old), str(new)]) == 0
    assert list(read_recording(new)) == [(k, r, p) for k, p, r in samples]
    assert cli.main(["convert", str(new), str(tmp_path / "x.mcap")]) == 1  # not an .insrec
