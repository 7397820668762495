"""Mapping a device's clock (the MCU counter, a receiver's fix time, a flight
controller's boot time) onto the host monotonic timeline.

The board stamps each frame with ``t_us`` (uint32, wraps every 71.6 min) from
its own oscillator, which drifts by tens of ppm against the host's.  The host
sees each frame only after a delay that is never negative and jitters (UART,
USB polling, the OS scheduler), several frames often arriving in one read.
Using the arrival time as the sample time would put that jitter into every
integration step downstream, so instead we fit

    t_host = x + a + b * x,        x = unwrapped t_us * 1e-6 (since the anchor)

where ``d = arrival - x`` has the line ``a + b * x`` as its lower envelope:
latency only adds, so the smallest delays are the ones closest to the true
send time (the convex-hull / minimum-delay idea of Moon, Skelly and Towsley,
"Estimation and removal of clock skew from network delay measurements",
INFOCOM 1999).  The smallest ``d`` of each block of ``block_s`` MCU seconds is
one envelope point; the line under the last ``window_blocks`` points that
lies closest to them (an edge of their lower convex hull, the linear
programme of that paper) gives offset ``a`` and skew ``b``.  The fit's time
is capped at the arrival time (a sample cannot be sent after it was
received).  Once fitted, the mapped time follows it with a bounded slew:
each step is the device's own step, within ``max_slew`` of it, so a fit
that moves (a new smallest delay lowers the line at a block's end; a
sample that arrived before the line says it was sent) never squeezes
samples together or steps backwards; it is forced strictly increasing.

A wrap of ``t_us`` (at ``wrap_us``) is unwrapped.  A step backwards, a
sample that would have been sent more than ``reanchor_s`` after it arrived
by the fit, or ``reanchor_blocks`` consecutive blocks whose smallest delay
is ``reanchor_s`` beyond the fit, mean the clock jumped (board reset,
reconnect): the fit starts over from that sample (counted in
``reanchors``).  The last rule waits for seconds (10 by default): a host
too busy to read the port for a second or two delays every frame alike,
and that is no jump of the device's clock.  Before the first fit the smallest delay so far stands in
for the envelope; a sample far below it just lowers it.

The same mapping serves every device clock that stamps what it sends: a
GNSS receiver's time of its fix (NMEA's UTC time of day wraps daily, UBX's
GPS time of week weekly; ``services.acquisition.core_port``) and a flight
controller's boot time (``services.mavlink``).  The arrival given is then
the best host estimate of when the message's first byte arrived, less the
device's known output latency, so that the envelope is the transport delay.

Pure code: arrival times are inputs.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

MCU_WRAP_US = 1 << 32  # the board's uint32 microsecond counter
_MIN_STEP_S = 1e-6  # strict increase of the mapped time


@dataclass(frozen=True)
class ClockSettings:
    """Settings of ``ClockMapper``.

    block_s: MCU seconds whose smallest delay makes one envelope point.
    window_blocks: envelope points in the line fit (history of
        ``window_blocks * block_s`` seconds).
    reanchor_s: size of an offset jump taken as an MCU clock jump.
    reanchor_blocks: consecutive blocks late by more than ``reanchor_s``
        taken as an MCU clock jump forwards of less than the elapsed time.
    max_skew: the largest rate difference of the two clocks the fit may
        find (0.01: a ceramic resonator's 1 %); a steeper fit of a few
        noisy blocks is cut to it.
    max_slew: once fitted, a mapped step differs from the device's own step
        by at most this fraction of it while the mapping follows a moving fit.
    """

    block_s: float = 0.5
    window_blocks: int = 40
    reanchor_s: float = 0.5
    reanchor_blocks: int = 20
    max_skew: float = 0.01
    max_slew: float = 0.05

    def __post_init__(self):
        if self.block_s <= 0 or self.reanchor_s <= 0 or self.max_skew < 0:
            raise ValueError("block_s and reanchor_s must be > 0, max_skew >= 0")
        if not 0.0 < self.max_slew < 1.0:
            raise ValueError("max_slew must be in (0, 1)")
        if self.window_blocks < 2 or self.reanchor_blocks < 1:
            raise ValueError("window_blocks must be >= 2 and reanchor_blocks >= 1")


class ClockMapper:
    """Online map from a device's ``t_us`` to host monotonic seconds (module docstring).

    wrap_us: the device counter wraps at this many microseconds.
    """

    def __init__(self, settings: ClockSettings = ClockSettings(), wrap_us: int = MCU_WRAP_US):
        self.settings = settings
        self.wrap_us = wrap_us
        self.reanchors = 0
        self._last_raw_us: int | None = None
        self._last_t_s = -math.inf
        self._last_x_s: float | None = None  # x of the last mapped sample since the anchor
        self._anchor()

    @property
    def skew(self) -> float:
        """Fitted host-minus-MCU rate, dimensionless (5e-5 is 50 ppm)."""
        return self._b

    def _anchor(self):
        self._x_us = 0
        self._points: deque[tuple[float, float]] = deque(maxlen=self.settings.window_blocks)
        self._block_start_s: float | None = None
        self._block_min: tuple[float, float] | None = None
        self._late_blocks = 0
        self._floor_d_s = math.inf  # min delay since the anchor, until the first fit
        self._a = 0.0
        self._b = 0.0
        self._fitted = False

    def _envelope(self, x_s: float) -> float:
        return self._a + self._b * x_s if self._fitted else self._floor_d_s

    def map(self, t_us: int, arrival_s: float) -> float:
        """Host monotonic time, s, at which the sample stamped ``t_us`` was sent.

        t_us: the frame's MCU counter, uint32 microseconds.
        arrival_s: host monotonic time, s, at which the frame was received.
        """
        s = self.settings
        jumped = False
        if self._last_raw_us is not None:
            step_us = (t_us - self._last_raw_us) % self.wrap_us
            jumped = step_us >= self.wrap_us // 2  # a step backwards
            self._x_us += step_us
        self._last_raw_us = t_us
        x_s = self._x_us * 1e-6
        d_s = arrival_s - x_s
        if not jumped and self._block_start_s is not None:
            if x_s - self._block_start_s >= s.block_s:
                jumped = self._close_block()
            # Before the first fit the floor is the smallest delay so far: a
            # much smaller one lowers it (the first samples came late), which
            # is what a re-anchor would do too.
            jumped = jumped or (self._fitted and d_s - self._envelope(x_s) < -s.reanchor_s)
        if jumped:
            self.reanchors += 1
            self._anchor()
            x_s, d_s = 0.0, arrival_s
            self._last_x_s = None
        if self._block_start_s is None:
            self._block_start_s, self._block_min = x_s, (x_s, d_s)
        elif d_s < self._block_min[1]:
            self._block_min = (x_s, d_s)
        self._floor_d_s = min(self._floor_d_s, d_s)
        t_s = x_s + min(self._envelope(x_s), d_s)
        if self._fitted and self._last_x_s is not None:
            step_s = (x_s - self._last_x_s) * (1.0 + self._b)
            predicted_s = self._last_t_s + step_s
            limit_s = s.max_slew * step_s
            t_s = predicted_s + min(limit_s, max(-limit_s, t_s - predicted_s))
        t_s = max(t_s, self._last_t_s + _MIN_STEP_S)
        self._last_t_s, self._last_x_s = t_s, x_s
        return t_s

    def peek(self, t_us: int) -> float | None:
        """Host monotonic time, s, of a stamp of the same clock, without taking
        it into the fit (a stamp older than the latest, such as a flight
        controller's GPS fix time beside its IMU stream); None before the
        first ``map``.  Not capped at any arrival, not forced increasing.
        """
        if self._last_raw_us is None:
            return None
        back_us = (self._last_raw_us - t_us) % self.wrap_us
        if back_us >= self.wrap_us // 2:  # ahead of the latest stamp
            back_us -= self.wrap_us
        x_s = (self._x_us - back_us) * 1e-6
        return x_s + self._envelope(x_s)

    def _close_block(self) -> bool:
        """Fold the finished block into the fit; True when the clock jumped forwards."""
        bx_s, bd_s = self._block_min
        self._block_start_s = None
        if bd_s - self._envelope(bx_s) > self.settings.reanchor_s:
            self._late_blocks += 1
            return self._late_blocks >= self.settings.reanchor_blocks
        self._late_blocks = 0
        self._points.append((bx_s, bd_s))
        if len(self._points) >= 2:
            self._fit()
        return False

    def _fit(self):
        """Line ``d = a + b * x`` under every envelope point that lies closest
        to them in the mean (Moon et al.'s linear programme): the edge of
        their lower convex hull above their mean ``x``.  Latency only adds,
        so the points nearest the true line are the ones that shape it, and
        a few late blocks (a 1 Hz GPS has 4 fixes a block) do not tilt it as
        a least-squares line would.  The skew is cut to ``max_skew``."""
        hull: list[tuple[float, float]] = []
        for p in self._points:  # in x order
            while len(hull) >= 2 and _turn(hull[-2], hull[-1], p) <= 0.0:
                hull.pop()
            hull.append(p)
        mx = sum(p[0] for p in self._points) / len(self._points)
        # two points only give the skew of their noise: level until a third
        b = 0.0 if len(self._points) < 3 else next(
            ((q[1] - p[1]) / (q[0] - p[0]) for p, q in zip(hull, hull[1:])
             if p[0] <= mx <= q[0] and q[0] > p[0]), 0.0)
        skew = self.settings.max_skew
        self._b = min(skew, max(-skew, b))
        self._a = min(p[1] - self._b * p[0] for p in self._points)
        self._fitted = True


def _turn(o, a, b) -> float:
    """> 0 when o, a, b turn left (counter-clockwise)."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


@dataclass(frozen=True)
class GpsClockSettings(ClockSettings):
    """``ClockSettings`` for a GNSS receiver's fix time (fixes come at 1-10
    Hz): an envelope point per 8 s (the smallest of 8 delays at 1 Hz), 200 s
    of history, a clock jump of more than 0.5 s found at once forwards and
    within two blocks (16-24 s) backwards, and GPS time against the host's
    crystal, which NTP slews by at most 500 ppm."""

    block_s: float = 8.0
    window_blocks: int = 25
    reanchor_s: float = 0.5
    reanchor_blocks: int = 2
    max_skew: float = 5e-4
