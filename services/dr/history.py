"""Dead reckoning's short history: the latest integrated steps, for observations
stamped in the past (a GPS fix is valid at its own ``t``, tenths of a second
before it arrives) and for rolling back the zero-velocity updates made while
the vehicle was already creeping off."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Obs:
    """A pending velocity observation: ``source`` "gps_speed" or "odom", its message."""

    t_s: float
    src_ns: int
    source: str
    msg: dict


@dataclass(eq=False)
class Step:
    """One integrated IMU sample.

    ``x0``, ``P0``: filter state before the step (None in seed mode).
    ``pos_n_m``, ``vel_n_m_s``: after its corrections.  ``obs``: the speed
    observations fused at it.
    """

    t_s: float
    dt_s: float
    C_nb: np.ndarray
    f_b_m_s2: np.ndarray
    att_std_rad: list
    x0: np.ndarray | None
    P0: np.ndarray | None
    stationary: bool = False
    obs: list = field(default_factory=list)
    pos_n_m: np.ndarray | None = None
    vel_n_m_s: np.ndarray | None = None


class History:
    """The latest ``maxlen`` steps, oldest first."""

    def __init__(self, maxlen: int):
        self.steps: deque[Step] = deque(maxlen=maxlen)

    def __bool__(self) -> bool:
        return bool(self.steps)

    def __len__(self) -> int:
        return len(self.steps)

    def append(self, step: Step):
        self.steps.append(step)

    def clear(self):
        self.steps.clear()

    def at(self, t_s: float) -> Step:
        """The newest step at or before ``t_s`` (the oldest kept if none is)."""
        return next((st for st in reversed(self.steps) if st.t_s <= t_s), self.steps[0])

    def state_at(self, t_s: float, vel_now_m_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Velocity (3,) and C_nb (3, 3) at a past time; the newest step's velocity is
        the current one (``vel_now_m_s``), not yet written to it."""
        st = self.at(t_s)
        vel = vel_now_m_s if st is self.steps[-1] else st.vel_n_m_s
        return vel, st.C_nb

    def shift_positions(self, shift_n_m: np.ndarray, pos_slice):
        """Move every kept position by ``-shift_n_m`` (a new origin)."""
        for st in self.steps:
            st.pos_n_m = st.pos_n_m - shift_n_m
            if st.x0 is not None:
                st.x0[pos_slice] -= shift_n_m
