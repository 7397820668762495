"""The recorder's files: rotation, flushing, write errors and retention.

Driven with the receive times it is given (host monotonic ns); it reads no
clock.  A write that fails (a full disk, a folder gone or unwritable) never
raises out of here: the file is abandoned as it is (readable up to its last
whole chunk), the error is reported, the samples that cannot be written are
counted as dropped, and a new file is tried every ``retry_s`` until one can
be written again.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from services.recorder.settings import RecorderSettings
from shared.recording import EXTENSION, RecordingWriter, new_recording_path


class RotatingRecorder:
    """Writes samples to a sequence of recordings in ``settings.folder``.

    Parameters
    ----------
    settings : the recorder's settings.
    prefix : start of every file name (``"uav0-"``); retention only ever
        deletes files with this prefix.
    report_error : called with a reason for each failed open, write or close.
    report_dropped : called with a reason and a count of samples not recorded.
    """

    def __init__(self, settings: RecorderSettings, prefix: str,
                 report_error: Callable[[str], None],
                 report_dropped: Callable[[str, int], None]):
        self.settings = settings
        self.prefix = prefix
        self.folder = Path(settings.folder)
        self._report_error = report_error
        self._report_dropped = report_dropped
        self._writer: RecordingWriter | None = None
        self._opened_ns = 0
        self._retry_at_ns: int | None = None  # None: open at the next chance
        self._failure = ""  # why nothing can be written now
        self.files_opened = 0
        self.bytes_closed = 0  # bytes in the files of this run already closed

    # ---- state for status ---------------------------------------------------
    @property
    def current(self) -> Path | None:
        return None if self._writer is None else self._writer.path

    @property
    def bytes_total(self) -> int:
        return self.bytes_closed + (0 if self._writer is None else self._writer.bytes_written)

    # ---- samples and time -----------------------------------------------------
    def write(self, key: str, payload: bytes, receive_ns: int):
        """Record one sample (or count it dropped while nothing can be written)."""
        self._rotate_if_due(receive_ns)
        if self._writer is None and not self._open(receive_ns):
            self._report_dropped(f"not recorded: {self._failure}", 1)
            return
        try:
            self._writer.write(key, payload, receive_ns)
        except OSError as exc:
            self._fail("cannot write", exc, receive_ns, lost=1)

    def poll(self, now_ns: int):
        """Flush a chunk that is due, rotate a file that is old, retry after an error."""
        self._rotate_if_due(now_ns)
        if self._writer is None:
            self._open(now_ns)
            return
        try:
            self._writer.poll(now_ns)
        except OSError as exc:
            self._fail("cannot write", exc, now_ns)

    def close(self):
        if self._writer is not None:
            self._close_current(self._opened_ns)

    # ---- files -------------------------------------------------------------------
    def _rotate_if_due(self, now_ns: int):
        w = self._writer
        if w is None:
            return
        if (w.bytes_written >= self.settings.rotate_bytes
                or now_ns - self._opened_ns >= self.settings.rotate_s * 1e9):
            self._close_current(now_ns)
            self._retry_at_ns = None  # the next file opens at once

    def _open(self, now_ns: int) -> bool:
        if self._retry_at_ns is not None and now_ns < self._retry_at_ns:
            return False
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._apply_retention()
            self._writer = RecordingWriter(
                new_recording_path(self.folder, self.prefix),
                flush_period_s=self.settings.flush_period_s, fsync=self.settings.fsync)
        except OSError as exc:
            self._failure = f"cannot open a recording in {self.folder}: {_reason(exc)}"
            self._report_error(self._failure)
            self._retry_at_ns = now_ns + int(self.settings.retry_s * 1e9)
            return False
        self._opened_ns = now_ns
        self._retry_at_ns = None
        self.files_opened += 1
        return True

    def _close_current(self, now_ns: int):
        w = self._writer
        try:
            w.close()
        except OSError as exc:
            self._fail("cannot finish", exc, now_ns)
            return
        self.bytes_closed += w.path.stat().st_size
        self._writer = None

    def _fail(self, what: str, exc: OSError, now_ns: int, lost: int = 0):
        w = self._writer
        self._failure = f"{what} {w.path.name}: {_reason(exc)}"
        self._report_error(self._failure)
        self._report_dropped(f"not recorded: {self._failure}", w.messages_pending + lost)
        w.abandon()
        try:
            self.bytes_closed += w.path.stat().st_size
        except OSError:
            pass
        self._writer = None
        self._retry_at_ns = now_ns + int(self.settings.retry_s * 1e9)

    def _apply_retention(self):
        """Delete the oldest of this recorder's files while they hold over ``keep_bytes``."""
        if not self.settings.keep_bytes:
            return
        files = sorted(self.folder.glob(f"{self.prefix}*{EXTENSION}"),
                       key=lambda p: p.stat().st_mtime_ns)
        total = sum(p.stat().st_size for p in files)
        while files and total > self.settings.keep_bytes:
            oldest = files.pop(0)
            total -= oldest.stat().st_size
            oldest.unlink()


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)
