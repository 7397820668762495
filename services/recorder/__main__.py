"""Recorder service: ``python -m services.recorder --config F --router EP --vid ID``.

Records ``[recorder] keyexprs`` (default ``ins/{vid}/**``) to rotating MCAP
files (``services.recorder.files``).  Zenoh callbacks stamp the receive time
and enqueue (``Service.post``); the service loop writes, and every
``flush_period_s / 2`` flushes a chunk that is due, so a ``kill -9`` loses at
most ``flush_period_s`` of samples.  Write errors (a full disk) are counted
in ``status/recorder`` (``errors``, ``last_error``, ``dropped``), and the
service keeps running and resumes once it can write again.  Its status
carries ``file``, ``files`` and ``bytes`` (project extension).
"""

from __future__ import annotations

import signal
import time

from services.recorder.files import RotatingRecorder
from services.recorder.settings import RecorderSettings
from shared.runtime import BusSettings, Service, load_service_config, service_args

NAME = "recorder"


class RecorderService(Service):
    """The runtime with the recorder's files, whose state its status carries."""

    def __init__(self, bus: BusSettings, settings: RecorderSettings):
        super().__init__(NAME, bus)
        self.files = RotatingRecorder(settings, f"{self.vid}-", self.count_error,
                                      self.count_dropped)
        self._subscribers = [
            self.session.declare_subscriber(k.format(vid=self.vid), self._on_sample)
            for k in settings.keyexprs]
        self.every(settings.flush_period_s / 2, lambda: self.files.poll(time.monotonic_ns()))
        self.add_status(self._file_status)

    def _file_status(self) -> dict:
        current = self.files.current
        return {"file": None if current is None else current.name,
                "files": self.files.files_opened, "bytes": self.files.bytes_total}

    def _on_sample(self, sample):  # Zenoh thread: stamp and hand over, nothing else
        self.post(self._record, str(sample.key_expr), sample.payload.to_bytes(),
                  time.monotonic_ns())

    def _record(self, key: str, payload: bytes, receive_ns: int):
        self.rx += 1
        self.files.write(key, payload, receive_ns)

    def close(self):
        for s in self._subscribers:
            s.undeclare()
        self._subscribers.clear()
        while self.run_once(0.0):  # what was received before the stop is still recorded
            pass
        self.files.close()
        super().close()


def main(argv=None):
    args = service_args("Recorder: the bus to rotating MCAP files").parse_args(argv)
    bus, settings = load_service_config(args, NAME, RecorderSettings)
    # A file-size limit (RLIMIT_FSIZE) must fail the write (EFBIG), reported
    # like a full disk, not kill the recorder.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    service = RecorderService(bus, settings)
    print(f"recorder: {', '.join(settings.keyexprs)} to {settings.folder}", flush=True)
    service.run()


if __name__ == "__main__":
    main()
