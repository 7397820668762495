"""Dead reckoning's published position at stops: still from the moment the vehicle stops.

The stationary detector (``services.dr.detector``) needs its whole window
at rest before it says so; until then the filter integrates its velocity
error (a few cm/s after hard braking) and a GPS speed fused meanwhile moves
the position by the error it corrects: the published position crept on by
up to 9 cm while the vehicle stood (``tests/bench/bench_stops.py``).

``StopHold`` holds the published position from the first sample whose
newest few samples are quiet (the detector's ``quiet``) while the filter's
speed is low, or that the detector says is at rest whatever the filter's
speed (its zero-velocity updates are refused until the velocity reset), and
nothing says motion (``RestEvidence``):

* the detector confirms the stop with the filter slow: the filter's position is set to the held
  one (the vehicle stood there since the hold began; what the filter
  integrated since was its velocity error) and kept there for as long as
  the stop lasts;
* the hold is not confirmed within ``max_unconfirmed_s``, or the quiet or
  the low speed ends first: the vehicle did not stop (and the same quiet
  stretch starts no new hold).  The published
  position returns to the filter's over ``release_s``, linearly: no step,
  an apparent speed of at most the gap over ``release_s`` on top;
* the stop ends: the filter goes on from the held position; whatever the
  re-integration at the start (``core._roll_back``) changes is released the
  same way.

Only the published position is held: velocity, its std and the filter's
state are the filter's.
"""

from __future__ import annotations

import numpy as np


class StopHold:
    """The published position through stops (module docstring).

    Parameters
    ----------
    max_speed_m_s : float
        A hold starts only while the filter's speed is below this.
    max_unconfirmed_s : float
        A hold the detector has not confirmed after this long is released.
    release_s : float
        Time over which a released hold returns to the filter's position.
    """

    def __init__(self, max_speed_m_s: float, max_unconfirmed_s: float, release_s: float):
        self.max_speed_m_s = max_speed_m_s
        self.max_unconfirmed_s = max_unconfirmed_s
        self.release_s = release_s
        self.clear()

    def clear(self):
        """No hold, nothing to release (a new time base, a handover)."""
        self.pos_n_m: np.ndarray | None = None  # the held position while holding
        self.since_s: float | None = None
        self.confirmed = False
        self._offset_n_m = np.zeros(3)  # published minus filter at the release
        self._release_t_s = -np.inf
        self._armed = True
        self.holds = 0
        self.released_unconfirmed = 0

    @property
    def holding(self) -> bool:
        return self.pos_n_m is not None

    def published(self, t_s: float, pos_n_m: np.ndarray) -> np.ndarray:
        """The position to publish at ``t_s`` given the filter's ``pos_n_m``."""
        if self.pos_n_m is not None:
            return self.pos_n_m.copy()
        left = 1.0 - (t_s - self._release_t_s) / self.release_s
        if left <= 0.0:
            return pos_n_m.copy()
        return pos_n_m + left * self._offset_n_m

    def step(self, t_s: float, pos_n_m: np.ndarray, speed_m_s: float, quiet: bool,
             stationary: bool, moving_why: str | None) -> bool:
        """Advance one sample; True while the filter's position must be kept at
        ``self.pos_n_m`` (the stop is confirmed: the vehicle stands where the
        hold began).

        pos_n_m: the filter's position after this sample's corrections;
        quiet, stationary: the detector's tests; moving_why: evidence of
        motion (``RestEvidence.motion``), None when there is none.
        """
        if not quiet:
            self._armed = True
        slow = speed_m_s < self.max_speed_m_s
        # The detector's stop with a fast filter: its zero-velocity updates are
        # refused until the velocity is reset (``zupt_reset_after_s``); held
        # meanwhile, confirmed once the filter agrees.
        calm = moving_why is None and (stationary or quiet and slow)
        if self.pos_n_m is None:
            if not calm or not (stationary or self._armed):
                return False
            self.pos_n_m = self.published(t_s, pos_n_m)
            self.since_s, self.confirmed = t_s, False
            self.holds += 1
        if stationary and slow and moving_why is None:
            self.confirmed = True
            return True
        if not self.confirmed:
            if calm and t_s - self.since_s <= self.max_unconfirmed_s:
                return False
            self.released_unconfirmed += 1
            self._armed = False  # the same quiet stretch starts no new hold
        self._release(t_s, pos_n_m)
        return False

    def _release(self, t_s: float, pos_n_m: np.ndarray):
        self._offset_n_m = self.pos_n_m - pos_n_m
        self._release_t_s = t_s
        self.pos_n_m = None
        self.since_s = None
        self.confirmed = False

    def shift(self, shift_n_m: np.ndarray):
        """A new origin: the held position moves with the filter's."""
        if self.pos_n_m is not None:
            self.pos_n_m = self.pos_n_m - shift_n_m
