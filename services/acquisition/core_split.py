"""Cutting a GPS link's byte stream into NMEA sentences and UBX frames.

Pure code: bytes in, pieces out, each with how many bytes of the stream
have arrived since its first byte (so the link shell can tell when that
byte arrived: ``core_port``).

NMEA.  A sentence runs from ``$`` to the next CR, LF or ``$`` (NMEA
reserves ``$`` as the start delimiter, so a sentence whose line ending was
lost still ends where the next begins).  A piece longer than
``MAX_SENTENCE_LEN`` or cut short by a byte that is not printable ASCII is
counted as garbled and dropped; scanning goes on at that byte.

UBX (unless ``ubx=False``).  A frame starts at the sync ``0xB5 0x62``
(``core_ubx.frame_at``): an unknown class or a length over
``core_ubx.MAX_PAYLOAD`` rejects it at once, a bad checksum once its claimed
length has arrived.  A rejected frame is counted by reason and scanning
resumes one byte after its sync, so the next valid frame is found wherever
it starts (a false sync with a plausible header holds the bytes after it
until its claimed length has arrived, then they are scanned).

Bytes outside any piece are line noise: each run of them that is more than
line endings is counted once as garbage.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from services.acquisition import core_ubx

MAX_SENTENCE_LEN = 120  # NMEA allows 82 characters; some receivers exceed it
_SENTENCE = re.compile(rb"\$[\x20-\x23\x25-\x7e]*")  # printable ASCII except "$"
_LINE_END = b"\r\n$"

GARBLED = "garbled sentence"
GARBAGE = "garbage between messages"


@dataclass(frozen=True)
class Piece:
    """One sentence (``kind`` "nmea", ``data`` str without its line ending)
    or UBX frame (``kind`` "ubx", ``data`` the whole frame's bytes), and the
    bytes that arrived from its first byte to the end of the chunk fed."""

    kind: str
    data: str | bytes
    since_start: int


@dataclass
class SplitCounts:
    """Totals of ``GpsSplitter``: reason -> pieces rejected, garbage runs."""

    rejected: dict[str, int] = field(default_factory=lambda: {
        GARBLED: 0, GARBAGE: 0, core_ubx.BAD_HEADER: 0, core_ubx.BAD_LENGTH: 0,
        core_ubx.BAD_CHECKSUM: 0, core_ubx.TRUNCATED: 0})


class GpsSplitter:
    """Cuts a byte stream into sentences and frames (module docstring).

    ubx: also look for UBX frames (False on an NMEA-only link, where a
        stray sync must not hold the sentences after it).
    """

    def __init__(self, ubx: bool = True):
        self.ubx = ubx
        self.counts = SplitCounts()
        self._buf = bytearray()
        self._noisy = False  # the run since the last piece held more than line endings
        self._counted = False  # ... and was counted already (a rejected piece)

    def reset_stream(self):
        """Forget a partial piece (the link was reopened)."""
        self._buf.clear()
        self._noisy = self._counted = False

    def feed(self, data: bytes, final: bool = False) -> tuple[list[Piece], list[str]]:
        """Pieces completed by ``data``, and one reason per rejected piece or garbage run.

        final: no more bytes will come (end of a recording): a UBX frame
            still short of its claimed length is rejected and the bytes after
            its sync are scanned.
        """
        buf = self._buf
        buf += data
        pieces: list[Piece] = []
        rejected: list[str] = []
        i, n = 0, len(buf)
        while i < n:
            start = self._next_start(buf, i)
            skipped_to = n if start < 0 else start
            if buf[i:skipped_to].strip(b"\r\n"):
                self._noisy = True
            i = skipped_to
            if start < 0:
                break
            if buf[i] == 0x24:  # "$"
                end = _SENTENCE.match(buf, i).end()
                if end == n:  # the rest has not arrived yet
                    if end - i > MAX_SENTENCE_LEN:
                        rejected.append(self._reject(GARBLED))
                        i = n
                    break
                if end - i > MAX_SENTENCE_LEN or buf[end] not in _LINE_END:
                    rejected.append(self._reject(GARBLED))
                else:
                    self._accept(Piece("nmea", buf[i:end].decode("ascii"), n - i), pieces,
                                 rejected)
                i = end
            else:
                verdict = core_ubx.frame_at(buf, i)
                if verdict == core_ubx.INCOMPLETE:
                    if not final:
                        break
                    verdict = core_ubx.TRUNCATED
                if isinstance(verdict, str):
                    rejected.append(self._reject(verdict))
                    i += 1  # the bytes after this sync may hold the next frame
                    continue
                self._accept(Piece("ubx", bytes(buf[i:i + verdict]), n - i), pieces, rejected)
                i += verdict
        del buf[:i]
        return pieces, rejected

    def _next_start(self, buf, i: int) -> int:
        dollar = buf.find(b"$", i)
        if not self.ubx:
            return dollar
        sync = buf.find(core_ubx.SYNC, i)
        if sync < 0 and buf[-1] == core_ubx.SYNC[0]:
            sync = len(buf) - 1  # may be the first half of a sync
        if dollar < 0 or 0 <= sync < dollar:
            return sync
        return dollar

    def _accept(self, piece: Piece, pieces: list[Piece], rejected: list[str]):
        if self._noisy and not self._counted:
            rejected.append(self._reject(GARBAGE))
        self._noisy = self._counted = False
        pieces.append(piece)

    def _reject(self, reason: str) -> str:
        self.counts.rejected[reason] += 1
        self._noisy = self._counted = True
        return reason
