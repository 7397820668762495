"""Recordings: MCAP files of the bus, written and read here and nowhere else.

Layout of a recording (an MCAP file, https://mcap.dev):

* header: profile ``""`` (no well-known profile fits), library
  ``strapdown-ins``;
* one channel per Zenoh key: ``topic`` is the key itself
  (``ins/uav0/imu``), ``message_encoding`` is ``"msgpack"``;
* one schema per message kind: ``name`` is ``ins.<kind>`` (``ins.imu``,
  ``ins.status``; the kinds of ``shared.messages.SCHEMAS``), ``encoding``
  ``"jsonschema"``, ``data`` the JSON Schema of the map that the msgpack
  payload carries (fields, types, vector lengths, nil where allowed).  A key
  outside the bus vocabulary gets a channel without a schema (id 0);
* each message's ``data`` is the payload exactly as it was on the wire, so a
  replay is bit for bit what the services saw;
* ``log_time``: the recorder's ``time.monotonic_ns()`` when the sample
  arrived (CLOCK_MONOTONIC of the recording host, ns since its boot);
  ``publish_time``: the message's own ``t`` in ns (the same host monotonic
  timeline, interface section 2) when it has one, else ``log_time``;
  ``sequence``: the message's number on its channel in this file, from 1;
* a metadata record ``ins`` with the recording host and one
  ``start_unix_ns`` / ``start_monotonic_ns`` pair read together, to put the
  monotonic times onto UTC;
* zstd-compressed chunks, each closed within ``flush_period_s`` of its first
  message (and ``chunk_bytes`` at most), so a recorder killed mid-flight
  loses no more than that: every closed chunk is already in the file, and
  ``read_recording`` reads a file cut short up to its last complete chunk.

``read_recording`` yields only msgpack channels, so the file written by
``ins export --foxglove`` (its raw channels beside Foxglove's own) is still a
recording.
"""

from __future__ import annotations

import functools
import json
import math
import os
import queue
import socket
import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import msgpack
import zenoh
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from shared import keys, messages

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
LIBRARY = "strapdown-ins"
EXTENSION = ".mcap"
# A corrupt length field must not make the reader allocate gigabytes.
_RECORD_SIZE_LIMIT_BYTES = 256 * 2**20


class TruncatedRecording(UserWarning):
    """A recording that ends before its footer (its writer was killed or the disk filled)."""


def schema_name(kind: str) -> str:
    return f"ins.{kind}"


def _json_type(spec: messages.Field) -> dict:
    scalar = {"float": {"type": "number"}, "int": {"type": "integer"},
              "bool": {"type": "boolean"}, "str": {"type": "string"}, "any": {}}[spec.kind]
    out = scalar
    if spec.length is not None:
        out = {"type": "array", "items": scalar}
        if spec.length >= 0:
            out |= {"minItems": spec.length, "maxItems": spec.length}
    return {"anyOf": [out, {"type": "null"}]} if spec.optional else out


def json_schema(kind: str) -> dict:
    """JSON Schema of a message kind of ``shared.messages.SCHEMAS`` (publishers may add fields)."""
    fields = messages.COMMON | messages.SCHEMAS[kind]
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": schema_name(kind), "type": "object",
            "properties": {name: _json_type(spec) for name, spec in fields.items()},
            "required": list(fields), "additionalProperties": True}


@functools.cache
def kind_schema(kind: str | None) -> tuple[str, str, bytes] | None:
    """The MCAP schema ``(name, encoding, data)`` of a message kind; None for unknown kinds."""
    if kind not in messages.SCHEMAS:
        return None
    return schema_name(kind), SCHEMA_ENCODING, json.dumps(json_schema(kind)).encode()


def message_time_ns(payload: bytes) -> int | None:
    """The message's own ``t`` in ns, or None when the payload has no usable ``t``."""
    try:
        msg = msgpack.unpackb(payload, raw=False)
    except Exception:  # noqa: BLE001 - msgpack raises several unrelated types
        return None
    t = msg.get("t") if isinstance(msg, dict) else None
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        return None
    return round(t * 1e9) if 0 <= t < 1.8e10 else None  # uint64 ns


def new_recording_path(folder: str | os.PathLike, prefix: str = "") -> Path:
    """A new file in ``folder`` named by the local time now (never an existing one)."""
    folder = Path(folder)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = folder / f"{prefix}{stamp}{EXTENSION}"
    n = 1
    while path.exists():
        path = folder / f"{prefix}{stamp}-{n}{EXTENSION}"
        n += 1
    return path


class RecordingWriter:
    """Writes one recording (see the module docstring for the layout).

    Parameters
    ----------
    path : the file to create (replaced if it exists).
    flush_period_s : a chunk is closed and handed to the OS once its first
        message is this old, on ``write`` or ``poll``; at most this much is
        lost when the writing process is killed.
    chunk_bytes : a chunk is closed once it holds this many bytes.
    fsync : also ``os.fsync`` at each chunk, so a power cut (not only a
        killed process) loses no more than ``flush_period_s``.

    ``write`` and ``close`` raise ``OSError`` as the file system does (a full
    disk: ``ENOSPC``); what was flushed before stays readable.
    """

    def __init__(self, path: str | os.PathLike, flush_period_s: float = 0.5,
                 chunk_bytes: int = 1024 * 1024, fsync: bool = False):
        if flush_period_s <= 0:
            raise ValueError("flush_period_s must be > 0")
        self.path = Path(path)
        self._flush_period_ns = int(flush_period_s * 1e9)
        self._fsync = fsync
        self._file = open(self.path, "wb")
        try:
            self._writer = Writer(self._file, chunk_size=chunk_bytes,
                                  compression=CompressionType.ZSTD)
            self._writer.start(profile="", library=LIBRARY)
            self._writer.add_metadata("ins", {
                "host": socket.gethostname(), "clock": "host monotonic ns",
                "start_unix_ns": str(time.time_ns()),
                "start_monotonic_ns": str(time.monotonic_ns())})
            self._file.flush()  # a file killed before its first chunk still opens
        except BaseException:
            self.abandon()
            self.path.unlink(missing_ok=True)  # nothing in it: leave no file that is not MCAP
            raise
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._pending_since_ns: int | None = None
        self.messages_written = 0
        self.messages_pending = 0  # written since the last flush: what a crash now loses

    def _channel(self, topic: str, message_encoding: str,
                 schema: tuple[str, str, bytes] | None) -> int:
        channel_id = self._channels.get(topic)
        if channel_id is None:
            schema_id = 0
            if schema is not None:
                schema_id = self._schemas.get(schema[:2], 0)
                if not schema_id:
                    schema_id = self._schemas[schema[:2]] = self._writer.register_schema(*schema)
            channel_id = self._channels[topic] = self._writer.register_channel(
                topic, message_encoding, schema_id)
            self._sequence[channel_id] = 0
        return channel_id

    def _add(self, channel_id: int, data: bytes, log_ns: int, publish_ns: int):
        self._sequence[channel_id] += 1
        self._writer.add_message(channel_id, log_time=log_ns, data=data, publish_time=publish_ns,
                                 sequence=self._sequence[channel_id])
        self.messages_written += 1
        self.messages_pending += 1
        if self._pending_since_ns is None:
            self._pending_since_ns = log_ns
        self.poll(log_ns)

    def write(self, key: str, payload: bytes, receive_ns: int):
        """Add one sample as it arrived on ``key`` at ``receive_ns`` (host monotonic ns)."""
        channel_id = self._channels.get(key)
        if channel_id is None:
            channel_id = self._channel(key, MESSAGE_ENCODING, kind_schema(keys.kind_of(key)))
        publish_ns = message_time_ns(payload)
        self._add(channel_id, bytes(payload), receive_ns,
                  receive_ns if publish_ns is None else publish_ns)

    def write_other(self, topic: str, message_encoding: str,
                    schema: tuple[str, str, bytes] | None, data: bytes, log_ns: int,
                    publish_ns: int):
        """Add a message of another encoding (an export's Foxglove or JSON channels).

        ``schema`` is ``(name, encoding, data)``, registered once per name and
        encoding; ``read_recording`` does not yield these channels.
        """
        self._add(self._channel(topic, message_encoding, schema), data, log_ns, publish_ns)

    def poll(self, now_ns: int):
        """Close the chunk in progress if its first message is ``flush_period_s`` old."""
        if (self._pending_since_ns is not None
                and now_ns - self._pending_since_ns >= self._flush_period_ns):
            self.flush()

    def flush(self):
        """Close the chunk in progress and hand everything to the OS (and disk, with fsync)."""
        self._pending_since_ns = None
        self._writer.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self.messages_pending = 0

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far (the chunk in progress not counted)."""
        return self._file.tell()

    def close(self):
        """Write the summary and close the file (the file is closed even if that fails)."""
        if self._file.closed:
            return
        try:
            self._writer.finish()
            self._file.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def abandon(self):
        """Close the file as it is, without a summary (its file system failed).

        What was flushed before stays readable; the chunk in progress is lost.
        """
        try:
            self._file.close()
        except OSError:
            pass  # the buffer cannot be written either; the descriptor is closed

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc):
        self.close()


def _key_filter(only: str | Sequence[str] | None):
    if only is None:
        return None
    exprs = [zenoh.KeyExpr(only)] if isinstance(only, str) else [zenoh.KeyExpr(k) for k in only]
    if not exprs:
        return None
    return lambda key: any(e.intersects(zenoh.KeyExpr(key)) for e in exprs)


def read_recording(path: str | os.PathLike, only: str | Sequence[str] | None = None
                   ) -> Iterator[tuple[str, int, bytes]]:
    """``(key, receive_ns, payload)`` of every msgpack message, in file order.

    Parameters
    ----------
    path : an MCAP recording.
    only : a key expression (or several): yield only keys that intersect it.

    Raises ``ValueError`` at once if the file is not MCAP.  A file cut short
    (its writer killed, the disk full) is read up to its last complete chunk
    and a ``TruncatedRecording`` warning says so; it never raises there.
    """
    f = open(path, "rb")
    records = StreamReader(f, validate_crcs=True,
                           record_size_limit=_RECORD_SIZE_LIMIT_BYTES).records
    try:
        header = next(records)
    except Exception:  # noqa: BLE001 - bad magic, empty file, torn header: not a recording
        header = None
    if not isinstance(header, Header):
        f.close()
        raise ValueError(f"{path} is not an MCAP recording")
    wanted = _key_filter(only)

    def messages_of_file():
        channels: dict[int, str | None] = {}  # id -> key, None when not yielded
        with f:
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    return
                except Exception as exc:  # noqa: BLE001 - any torn or cut record ends the file
                    warnings.warn(TruncatedRecording(
                        f"{path}: cut short at byte {f.tell()} ({type(exc).__name__}: {exc}); "
                        "read up to the last complete chunk"), stacklevel=2)
                    return
                if isinstance(record, Message):
                    key = channels.get(record.channel_id)
                    if key is not None:
                        yield key, record.log_time, record.data
                elif isinstance(record, Channel) and record.id not in channels:
                    ok = record.message_encoding == MESSAGE_ENCODING and (
                        wanted is None or wanted(record.topic))
                    channels[record.id] = record.topic if ok else None

    return messages_of_file()


def read_metadata(path: str | os.PathLike) -> dict[str, str]:
    """The ``ins`` metadata record of a recording ({} when it has none)."""
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, record_size_limit=_RECORD_SIZE_LIMIT_BYTES).records:
                if isinstance(record, Metadata) and record.name == "ins":
                    return dict(record.metadata)
                if isinstance(record, (Message, Schema)):
                    break  # written right after the header, before any message
        except Exception:  # noqa: BLE001 - a cut file has what it has
            pass
    return {}


def record(session: zenoh.Session, keyexprs: Sequence[str], path: str | os.PathLike,
           stop: threading.Event, duration_s: float | None = None) -> tuple[Path, int]:
    """Record samples of ``keyexprs`` until ``stop`` is set or ``duration_s`` passes.

    ``path`` is a file, or a folder for a new file named by the start time.
    Zenoh callbacks only enqueue with their receive time; this thread writes.
    Returns the file and the number of samples recorded.
    """
    path = Path(path)
    if path.is_dir():
        path = new_recording_path(path)
    inbox: queue.Queue = queue.Queue()
    n = 0
    with RecordingWriter(path) as writer:
        subs = [session.declare_subscriber(
            k, lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes(), time.monotonic_ns())))
            for k in keyexprs]
        deadline = None if duration_s is None else time.monotonic() + duration_s
        try:
            while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                try:
                    writer.write(*inbox.get(timeout=0.1))
                    n += 1
                except queue.Empty:
                    writer.poll(time.monotonic_ns())
        finally:
            for s in subs:
                s.undeclare()
            while not inbox.empty():
                writer.write(*inbox.get_nowait())
                n += 1
    return path, n


def convert_insrec(src: str | os.PathLike, dst: str | os.PathLike) -> int:
    """Convert a recording of the old ``.insrec`` format into MCAP; returns the sample count.

    ``.insrec`` was a msgpack header ``{"format": "ins-recording", "v": 1}``
    followed by records ``[key, recv_ns, payload]``.  A file cut short is
    converted up to its last whole record.
    """
    with open(src, "rb") as f:
        unpacker = msgpack.Unpacker(f, raw=False)
        try:
            header = next(unpacker, None)
        except (ValueError, msgpack.UnpackException):
            header = None
        if header != {"format": "ins-recording", "v": 1}:
            raise ValueError(f"{src} is not an .insrec recording")
        n = 0
        with RecordingWriter(dst) as writer:
            try:
                for rec in unpacker:
                    if (not isinstance(rec, list) or len(rec) != 3 or not isinstance(rec[0], str)
                            or not isinstance(rec[1], int) or not isinstance(rec[2], bytes)):
                        raise ValueError(f"{src}: malformed record {rec!r:.80}")
                    writer.write(rec[0], rec[2], rec[1])
                    n += 1
            except (msgpack.UnpackException, msgpack.OutOfData):
                pass  # a cut tail: everything before it is converted
    return n
