"""The attitude filter's yaw observation from the heading service (``heading_aiding``).

One aid-source unit (pyins ``measurements.py``): given a ``heading``
message and the filter's attitude it returns the innovation, the
observation row and its noise, or why it cannot be used.  The filter does
the update.

* At most one heading per ``heading_period_s``: the heading service's output
  is filtered and correlated from sample to sample; fused at 100 Hz as if
  independent it made the yaw over-confident.
* Compared with the yaw at the heading's own ``t`` (a short history), not
  the yaw now: the vehicle may have turned since (22 deg/s in the heli's
  turns; the heading reaches this service a schedule hold later).
* Trusted only when the heading rests on a calibrated compass or on GPS
  course: an uncalibrated compass is off by the same tens of degrees
  sample after sample.

With ``e' = Rz(yaw)^T eps``: ``d yaw = e'_z + tan(pitch) e'_x``, so the
row on the attitude error is ``h = [tan(pitch) cos(yaw), tan(pitch) sin(yaw), 1]``.
R is the larger of ``heading_std_rad`` and the heading's own ``heading_std``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from shared.frames import wrap_pi

from .settings import AttitudeSettings

HISTORY_S = 1.0  # yaw kept to compare a late heading with its own time (> the schedule's hold)


@dataclass(frozen=True)
class YawObservation:
    """innov (predicted - measured, rad), h (3,) on the NED attitude error, r (rad^2)."""

    innov: float
    h: tuple[float, float, float]
    r: float


class HeadingAid:
    """Turns heading messages into yaw observations (module docstring)."""

    def __init__(self, settings: AttitudeSettings):
        self.settings = settings
        self._tried_t = -math.inf
        self._yaw_hist: deque = deque()  # (t, yaw rad)

    def restart(self):
        """Forget the yaw history (the clock jumped)."""
        self._yaw_hist.clear()
        self._tried_t = -math.inf

    def record_yaw(self, t: float, yaw_rad: float):
        hist = self._yaw_hist
        hist.append((t, yaw_rad))
        while t - hist[0][0] > HISTORY_S:
            hist.popleft()

    def due(self, heading: dict) -> bool:
        """Is this heading one to try (trusted, and a period since the last tried)?"""
        trusted = heading["calibrated"] or heading.get("heading_source") == "gps_course"
        if not trusted or heading["t"] - self._tried_t < self.settings.heading_period_s:
            return False
        self._tried_t = heading["t"]
        return True

    def observe(self, heading: dict, pitch_rad: float, yaw_rad: float
                ) -> YawObservation | str:
        """The observation of ``heading`` given the filter's pitch and yaw now, or a reason."""
        measured = heading["heading_true"]
        if measured is None:
            measured = heading["heading"]
        t = heading["t"]
        yaw_then = next((y for ty, y in reversed(self._yaw_hist) if ty <= t), yaw_rad)
        innov = wrap_pi(yaw_then - measured)
        cp = math.cos(pitch_rad)
        if abs(cp) < 0.1:  # within ~6 deg of pitch +-90 yaw means nothing
            return "yaw undefined near pitch +-90 deg"
        tp = math.sin(pitch_rad) / cp
        reported = heading.get("heading_std")
        std = max(self.settings.heading_std_rad, reported if isinstance(reported, float) else 0.0)
        return YawObservation(innov, (tp * math.cos(yaw_rad), tp * math.sin(yaw_rad), 1.0),
                              std * std)
