"""Run the dead-reckoning core over a recorded message stream (no bus).

The same core as the service, fed in time order: for replaying recordings,
the benchmarks and the tests.
"""

from __future__ import annotations

from services.dr.core import DrCore
from services.dr.settings import DrSettings


def run(settings: DrSettings, stream: list[tuple[str, dict]]) -> tuple[list[dict], list[dict],
                                                                       list[str]]:
    """Feed ``(kind, message)`` pairs (kind: imu, attitude, gps, odom) to a fresh core.

    Returns
    -------
    nav : list of nav messages, one per integrated IMU sample.
    diag : list of diag messages.
    dropped : reasons of dropped inputs.
    """
    core = DrCore(settings)
    handlers = {"imu": core.on_imu, "attitude": core.on_attitude, "gps": core.on_gps,
                "odom": core.on_odom}
    nav, diag, dropped = [], [], []
    for kind, msg in stream:
        res = handlers[kind](msg)
        dropped += res.dropped
        for out_kind, out in res.out:
            if out_kind == "nav":
                nav.append(out)
            elif out_kind == "diag":
                diag.append(out)
    return nav, diag, dropped
