"""Attitude service: roll, pitch, yaw of the body (FRD) in NED from the IMU.

Publishes ``ins/{vid}/attitude`` once per accepted IMU sample (interface
fields ``seq, roll, pitch, yaw, q, std, gyro_bias``, plus the extension field
``aligned``: False while the start-up average at rest is still being taken)
and one ``ins/{vid}/diag/attitude`` record per accelerometer correction
(source "acc"; reasons "|f| far from g" and "gate" when rejected).

Modes (``[attitude] mode``):

``eskf`` (default)
    Quaternion error-state Kalman filter with the gyro bias in the state,
    gravity-direction correction whose trust drops with ``| |f| - g |``, a
    chi-square gate, a tilt reset after a long run of gate failures, and
    compensation of the centripetal term ``omega x v`` with the best velocity
    at hand (the smoother's ``nav``, else GPS speed; the along-track term is
    an option, off by default: measured not to help with 1 Hz GPS speed).  Corrections run once per
    ``acc_update_period_s`` (default 10 Hz), so diagnostics come at that rate
    whatever the IMU rate, fused and rejected alike: none is decimated.
    Yaw integrates the gyro from 0 at start-up (heading comes from the heading
    service); its ``std`` is the drift since start-up.
``seed``
    The 2013 thesis's method exactly (static calibration, LWMA tilt, RK4 of
    the Euler kinematics, the thesis's EKF), singular at pitch +-90 deg, one
    correction (and one diagnostic) per IMU sample.

``core_eskf.py`` and ``core_seed.py`` are pure cores behind the one core
protocol (``shared.core``); ``__main__.py`` wires them to the generic shell
(``shared.shell``).  Offline, ``shared.offline`` runs them through the same
pipeline.
"""

from __future__ import annotations

from .settings import AttitudeSettings

NAME = "attitude"
SETTINGS = AttitudeSettings


def make_core(settings: AttitudeSettings, args=None):
    """The core of ``settings.mode``."""
    if settings.mode == "seed":
        from .core_seed import SeedCore
        return SeedCore(settings)
    from .core_eskf import EskfCore
    return EskfCore(settings)
