"""Dead-reckoning navigator (source "dr").

Integrates the IMU's specific force, rotated into NED by the attitude
service's ``q``, to velocity and position (thesis section 2.6, eqs.
2.18-2.22), in one of two modes:

* ``default``: a small Kalman filter over position, velocity,
  accelerometer bias and the incoming attitude's tilt error, with
  zero-velocity updates at detected stops (position held at stops; optionally
  the first one of each stop corrects the position the leg left) and, when
  a speed source is present, GPS speed-and-course or odometer speed as
  velocity observations.  GPS positions are used only to set the origin.
* ``seed``: the thesis's own conditioning (section 5.4): static bias
  calibration, low-pass on acceleration, Butterworth high-pass plus a
  hysteresis band that snaps velocity to zero, the 3-sample sign rule and
  rectangle-rule integration.

``core`` (default) and ``core_seed`` are pure cores behind the one core
protocol (``shared.core``), sharing ``base``; ``__main__`` wires them and
the navigator handover (``shared.navigator``) to the generic shell.
"""

from __future__ import annotations

from .settings import DrSettings

NAME = "dr"
SETTINGS = DrSettings


def make_core(settings: DrSettings):
    """The core of ``settings.mode``."""
    if settings.mode == "seed":
        from .core_seed import SeedDrCore
        return SeedDrCore(settings)
    from .core import DrCore
    return DrCore(settings)
