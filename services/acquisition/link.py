"""Serial links: one reader thread per port, reopening the port when it goes.

The only module of the project that imports pyserial.  A port is any device
path or pyserial URL (``serial.serial_for_url``: ``/dev/ttyUSB0``, a pty
path, ``socket://host:port``, ``loop://``).  The reader thread never touches
Zenoh: it stamps each chunk with ``time.monotonic_ns()`` as soon as ``read``
returns and hands ``(data, src_ns)`` to ``on_bytes``, which posts it to the
service loop.  When the port cannot be opened or fails (cable pulled, device
gone, pty closed) it reports ``on_event(reason)`` once per outage, closes the
port and retries every ``reconnect_period_s`` until it opens again, then
reports ``on_event(None)``.
"""

from __future__ import annotations

import threading
import time
from typing import Callable

import serial

_READ_TIMEOUT_S = 0.1  # bounds how long stop() waits for a blocked read


class SerialLink:
    """A reader thread on one serial port (module docstring)."""

    def __init__(self, name: str, url: str, baud: int, reconnect_period_s: float,
                 on_bytes: Callable[[bytes, int], None],
                 on_event: Callable[[str | None], None]):
        self.name = name
        self.url = url
        self.baud = baud
        self.reconnect_period_s = reconnect_period_s
        self._on_bytes = on_bytes
        self._on_event = on_event
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"serial-{name}", daemon=True)

    def start(self):
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _open(self) -> serial.SerialBase:
        return serial.serial_for_url(self.url, baudrate=self.baud, bytesize=serial.EIGHTBITS,
                                     parity=serial.PARITY_NONE, stopbits=serial.STOPBITS_ONE,
                                     timeout=_READ_TIMEOUT_S)

    def _run(self):
        in_outage = False
        while not self._stop.is_set():
            try:
                port = self._open()
            except (serial.SerialException, OSError, ValueError) as exc:
                if not in_outage:
                    in_outage = True
                    self._on_event(f"{self.name} port {self.url} cannot be opened: {exc}")
                self._stop.wait(self.reconnect_period_s)
                continue
            if in_outage:
                in_outage = False
                self._on_event(None)
            try:
                self._read(port)
            except (serial.SerialException, OSError) as exc:
                in_outage = True
                self._on_event(f"{self.name} port {self.url} lost: {exc}")
            finally:
                port.close()
            self._stop.wait(self.reconnect_period_s)

    def _read(self, port: serial.SerialBase):
        while not self._stop.is_set():
            data = port.read(1)  # blocks until the first byte (or the timeout)
            if not data:
                continue
            waiting = port.in_waiting
            if waiting:
                data += port.read(waiting)
            self._on_bytes(data, time.monotonic_ns())
