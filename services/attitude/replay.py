"""Run an attitude core over recorded messages, offline (tests, benchmarks, tools).

Messages are fed in ``t`` order exactly as the shell would feed them live
(IMU, GPS and nav interleaved by time; at equal ``t`` the aiding message goes
first, since a fix stamped ``t`` is known by then).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .core import SampleRejected


@dataclass(frozen=True)
class Replay:
    """What a core published for each IMU sample it accepted.

    t_s (N,), euler_rad (N, 3) [roll, pitch, yaw], q_nb (N, 4),
    std_rad (N, 3), gyro_bias_rad_s (N, 3), aligned (N,) bool,
    seq (N,) int, diags list of diag dicts, dropped list of reasons.
    """

    t_s: np.ndarray
    euler_rad: np.ndarray
    q_nb: np.ndarray
    std_rad: np.ndarray
    gyro_bias_rad_s: np.ndarray
    aligned: np.ndarray
    seq: np.ndarray
    diags: list
    dropped: list


def replay(core, imu: list[dict], gps: list[dict] = (), nav: list[dict] = (),
           heading: list[dict] = ()) -> Replay:
    """Feed ``imu`` (and the optional ``gps`` / ``nav`` / ``heading`` messages)
    through ``core``; diags of every correction (accelerometer, heading) are kept."""
    aiding = sorted([(m["t"], 0, i, "gps") for i, m in enumerate(gps)]
                    + [(m["t"], 0, i, "nav") for i, m in enumerate(nav)]
                    + [(m["t"], 0, i, "heading") for i, m in enumerate(heading)])
    out, diags, dropped = [], [], []
    j = 0
    for msg in imu:
        while j < len(aiding) and aiding[j][0] <= msg["t"]:
            _, _, i, kind = aiding[j]
            if kind == "gps":
                core.on_gps(gps[i])
            elif kind == "nav":
                core.on_nav(nav[i])
            else:
                diag = core.on_heading(heading[i])
                if diag is not None:
                    diags.append(diag)
            j += 1
        try:
            att, diag = core.on_imu(msg)
        except SampleRejected as exc:
            dropped.append(str(exc))
            continue
        out.append(att)
        if diag is not None:
            diags.append(diag)
    return Replay(
        t_s=np.array([a["t"] for a in out]),
        euler_rad=np.array([[a["roll"], a["pitch"], a["yaw"]] for a in out]).reshape(-1, 3),
        q_nb=np.array([a["q"] for a in out]).reshape(-1, 4),
        std_rad=np.array([a["std"] for a in out]).reshape(-1, 3),
        gyro_bias_rad_s=np.array([a["gyro_bias"] for a in out]).reshape(-1, 3),
        aligned=np.array([a["aligned"] for a in out], dtype=bool),
        seq=np.array([a["seq"] for a in out], dtype=np.int64),
        diags=diags, dropped=dropped)
