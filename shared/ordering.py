"""Deterministic input order for services fed by several keys.

Zenoh delivers each key in order, but callbacks of different subscribers
race, so the order in which an IMU sample and a GPS fix reach a service's
loop depends on timing.  Interface section 2 promises that estimates depend
on ``t`` only (a replay at any speed gives the same estimates as live), so
a shell must not hand its core inputs in arrival order.  Two tools:

* ``AidingQueue``: slow aiding inputs (GPS, odometry, the smoother's
  velocity) are applied at a point fixed by time stamps: just before the
  first driving (IMU) sample whose ``t`` is at least ``t_aiding + hold_s``.
  ``hold_s`` covers how late such a message arrives (NMEA at 4800 baud is
  tens of ms behind its fix).  One that comes later still is applied at the
  next driving sample and counted in ``late``.
* ``SeqPairer``: a per-sample stream derived from the IMU by another service
  (attitude) is matched to its IMU sample by ``seq`` and ``t``; an IMU
  sample whose partner does not come within ``max_wait`` samples is released
  alone, so the consumer degrades (say, to accelerometer tilt) instead of
  stalling when that service is absent.
"""

from __future__ import annotations

import heapq
from collections import OrderedDict
from typing import Callable


class AidingQueue:
    """Releases aiding messages in ``t`` order at fixed points of the driving stream."""

    def __init__(self, hold_s: float = 0.3):
        if hold_s < 0:
            raise ValueError("hold_s must be >= 0")
        self.hold_s = hold_s
        self.late = 0
        self._heap: list = []
        self._n = 0
        self._t_drive: float | None = None

    def push(self, msg: dict, handler: Callable[[dict], None]):
        if self._t_drive is not None and self._t_drive >= msg["t"] + self.hold_s:
            self.late += 1
        heapq.heappush(self._heap, (msg["t"], self._n, handler, msg))
        self._n += 1

    def release(self, t_drive: float):
        """Call the handlers of every message due before the driving sample at ``t_drive``."""
        self._t_drive = t_drive
        heap = self._heap
        while heap and heap[0][0] + self.hold_s <= t_drive:
            _, _, handler, msg = heapq.heappop(heap)
            handler(msg)


class SeqPairer:
    """Pairs IMU samples with a derived per-sample stream by ``seq`` and ``t``.

    ``add_imu`` and ``add_derived`` return the list of ``(imu, derived or
    None)`` pairs now ready, in IMU order.
    """

    def __init__(self, max_wait: int = 200):
        self.max_wait = max_wait
        self.unpaired = 0
        self._last_t: float | None = None
        self._imu: OrderedDict = OrderedDict()
        self._derived: dict = {}

    @staticmethod
    def _key(msg: dict):
        return msg["seq"], round(msg["t"], 6)

    def add_imu(self, imu: dict) -> list:
        if self._last_t is not None and imu["t"] <= self._last_t:
            return [(imu, None)]  # out of order: straight to the core, which rejects it
        self._last_t = imu["t"]
        self._imu[self._key(imu)] = imu
        return self._ready()

    def add_derived(self, derived: dict) -> list:
        # It may arrive before its IMU sample (the two keys race): keep it.
        self._derived[self._key(derived)] = derived
        if len(self._derived) > 4 * self.max_wait:  # partners that will never come
            for key in sorted(self._derived, key=lambda k: k[1])[:self.max_wait]:
                del self._derived[key]
        return self._ready()

    def _ready(self) -> list:
        out = []
        while self._imu:
            key, imu = next(iter(self._imu.items()))
            derived = self._derived.pop(key, None)
            if derived is None and len(self._imu) <= self.max_wait:
                break
            del self._imu[key]
            if derived is None:
                self.unpaired += 1
            out.append((imu, derived))
        return out
