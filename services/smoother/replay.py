"""Run recorded or simulated message streams through the core (tests, benchmarks).

No bus, no clock: the streams are merged by ``t`` and fed in that order,
exactly as the service loop would feed them if they arrived in time order.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from services.smoother.core import SmootherCore
from shared.earth import LocalFrame


def merged(imu: list[dict], gps: list[dict]) -> list[tuple[str, dict]]:
    """Both streams in time order as ``(kind, msg)``; a fix follows the IMU sample at its time."""
    items = [("imu", m) for m in imu] + [("gps", m) for m in gps]
    items.sort(key=lambda item: (item[1]["t"], item[0] == "gps"))
    return items


@dataclass
class Run:
    """What a run produced.

    t_s (K,): times of the nav messages; pos_n_m (K, 3): their geodetic
    position converted into ``frame`` (the caller's truth frame, so the core's
    own origin choice is part of what is scored); pos_std_m (K, 3);
    diag: every diag message; step_s: wall time of each IMU step after
    initialisation; keyframe_step_s: those steps that added a keyframe.
    """

    t_s: np.ndarray
    pos_n_m: np.ndarray
    pos_std_m: np.ndarray
    diag: list[dict] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    step_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    keyframe_step_s: np.ndarray = field(default_factory=lambda: np.zeros(0))


def run(core: SmootherCore, items: list[tuple[str, dict]], frame: LocalFrame) -> Run:
    t, pos, std, diag, dropped, steps, kf_steps = [], [], [], [], [], [], []
    for kind, msg in items:
        keyframes = core.counters["keyframes"]
        start = time.perf_counter()
        out = core.on_imu(msg) if kind == "imu" else core.on_gps(msg)
        elapsed = time.perf_counter() - start
        if kind == "imu" and out.nav is not None:
            steps.append(elapsed)
            if core.counters["keyframes"] != keyframes:
                kf_steps.append(elapsed)
        diag += out.diag
        dropped += out.dropped
        if out.nav is not None:
            nav = out.nav
            t.append(nav["t"])
            pos.append(frame.to_ned(nav["lat"], nav["lon"], nav["alt"]))
            std.append(nav["pos_std"])
    return Run(np.array(t), np.array(pos).reshape(-1, 3), np.array(std).reshape(-1, 3), diag,
               dropped, np.array(steps), np.array(kf_steps))
