"""Builders and runners the tests share (one of each): IMU samples, taps, core runs.

Cores run through ``shared.offline`` (the services' own input path); these
helpers only turn what a run published into arrays a test can check.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from shared import G0_M_S2, keys, messages
from shared.offline import Run, merge_by_time, run_core
from shared.pipeline import Pipeline
from shared.profile import DEFAULT_PROFILE, config_doc, dump_toml, load_profile
from shared.replay import pipelines

SIM_GPS_ARRIVAL_S = 0.30
"""How long after its fix time ``t`` the deployed acquisition publishes a fix of the
simulated receiver (NMEA at 4800 baud: the receiver's 0.05 s, then GGA and RMC on
the wire): 0.21-0.39 s, median 0.30 s, in the committed recordings of the deployed
acquisition (``tests/data/*.mcap``).  Offline runs of simulated inputs deliver
``gps`` this late (``sim_arrivals``)."""


def imu_msg(t: float, seq: int | None = None, acc=(0.0, 0.0, -G0_M_S2), gyr=(0.0, 0.0, 0.0),
            mag=None, src_ns: int = 0) -> dict:
    """A validated ``imu`` message (level and at rest by default); seq from t at 100 Hz."""
    return messages.make("imu", t=float(t), src_ns=src_ns,
                         seq=round(t * 100) if seq is None else seq,
                         acc=[float(a) for a in acc], gyr=[float(w) for w in gyr],
                         mag=None if mag is None else [float(m) for m in mag])


def step(core, kind: str, msg: dict):
    """One core step: (outputs by kind, each a list; dropped reasons)."""
    res = core.step(kind, msg)
    out: dict = {}
    for k, m in res.out:
        out.setdefault(k, []).append(m)
    return out, res.dropped


@dataclass(frozen=True)
class AttitudeRun:
    """What an attitude core published for each IMU sample it accepted.

    t_s (N,), euler_rad (N, 3) [roll, pitch, yaw], q_nb (N, 4), std_rad
    (N, 3), gyro_bias_rad_s (N, 3), aligned (N,) bool, seq (N,) int, diags
    (list of diag dicts), dropped (list of reasons), counters (dict).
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
    counters: dict


def attitude_arrays(run: Run) -> AttitudeRun:
    out = run.of("attitude")
    return AttitudeRun(
        t_s=np.array([a["t"] for a in out]),
        euler_rad=np.array([[a["roll"], a["pitch"], a["yaw"]] for a in out]).reshape(-1, 3),
        q_nb=np.array([a["q"] for a in out]).reshape(-1, 4),
        std_rad=np.array([a["std"] for a in out]).reshape(-1, 3),
        gyro_bias_rad_s=np.array([a["gyro_bias"] for a in out]).reshape(-1, 3),
        aligned=np.array([a["aligned"] for a in out], dtype=bool),
        seq=np.array([a["seq"] for a in out], dtype=np.int64),
        diags=run.of("diag"), dropped=run.dropped, counters=run.counters)


def replay_attitude(core, imu, gps=(), nav=(), heading=()) -> AttitudeRun:
    """An attitude core over IMU samples and aiding published at their own time,
    through the services' input path (``shared.offline.run_core``)."""
    return attitude_arrays(run_core(core, merge_by_time(imu=imu, gps=gps, nav=nav,
                                                        heading=heading)))


class Tap:
    """Subscribes a key expression on a session and keeps (key, decoded message) pairs.

    ``wait(n, timeout_s)`` waits for at least n; ``messages(kind)`` the decoded
    messages whose key is of that kind.
    """

    def __init__(self, session, keyexpr: str):
        self._lock = threading.Lock()
        self.got: list[tuple[str, bytes]] = []
        self._sub = session.declare_subscriber(keyexpr, self._on)

    def _on(self, sample):
        with self._lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes()))

    def __len__(self):
        with self._lock:
            return len(self.got)

    def wait(self, n: int = 1, timeout_s: float = 10.0) -> "Tap":
        deadline = time.monotonic() + timeout_s
        while len(self) < n:
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s: {len(self)} of {n} samples")
            time.sleep(0.02)
        return self

    def messages(self, kind: str | None = None) -> list[dict]:
        with self._lock:
            got = list(self.got)
        out = []
        for key, payload in got:
            k = keys.kind_of(key)
            if kind is None or k == kind:
                out.append(messages.decode(k, payload))
        return out

    def close(self):
        self._sub.undeclare()


@dataclass(frozen=True)
class NavRun:
    """What a navigator published: t_s (K,), pos_n_m (K, 3) its geodetic position
    converted into ``frame`` (the caller's truth frame, so the navigator's own
    origin is part of what is scored), pos_std_m (K, 3), diags, dropped, counters."""

    t_s: np.ndarray
    pos_n_m: np.ndarray
    pos_std_m: np.ndarray
    diags: list
    dropped: list
    counters: dict


def nav_arrays(run: Run, frame) -> NavRun:
    nav = run.of("nav")
    pos = [frame.to_ned(m["lat"], m["lon"], m["alt"]) for m in nav]
    return NavRun(np.array([m["t"] for m in nav]), np.array(pos).reshape(-1, 3),
                  np.array([m["pos_std"] for m in nav]).reshape(-1, 3),
                  run.of("diag"), run.dropped, run.counters)


def replay_navigator(core, frame, imu, gps=(), heading=(), attitude=(), gps_delay_s=0.0) -> NavRun:
    """A navigator core over IMU samples and aiding (GPS published ``gps_delay_s``
    after its fix), through the services' input path."""
    return nav_arrays(run_core(core, merge_by_time({"gps": gps_delay_s}, imu=imu, gps=gps,
                                                   heading=heading, attitude=attitude)), frame)


def deployed_pipelines(services, navigator: str | None = None, profile: str = DEFAULT_PROFILE,
                       overrides: dict[str, dict] | None = None) -> dict[str, Pipeline]:
    """The pipelines of ``services`` as ``profile`` deploys them (``shared.replay.pipelines``:
    settings, schedule, limits, the navigator in standby), each service's table
    updated with ``overrides[name]`` first (a benchmark names what it changes)."""
    doc = config_doc(load_profile(profile))
    for name, table in (overrides or {}).items():
        doc.setdefault(name, {}).update(table)
    return pipelines(doc, list(services), navigator)


def sim_arrivals(imu, gps=(), odom=()) -> list[tuple[str, dict]]:
    """Simulated source messages in the order the deployed services receive them:
    each at its own ``t``, ``gps`` ``SIM_GPS_ARRIVAL_S`` later."""
    return merge_by_time({"gps": SIM_GPS_ARRIVAL_S}, imu=imu, gps=gps, odom=odom)


def estimators_profile(navigator: str | None) -> str:
    """The default profile's estimators and settings, ``navigator`` the navigator (None:
    attitude and heading only), without the simulator and acquisition (``ins replay``
    is the source), as TOML."""
    prof = load_profile(DEFAULT_PROFILE)
    prof["profile"] = {"description": "the default estimators, fed by ins replay",
                       "services": ["router", "attitude", "heading"]}
    if navigator is not None:
        prof["profile"] |= {"services": ["router", "attitude", "heading", navigator],
                            "navigator": navigator}
    return dump_toml(prof)


def replay_into_deploy(recording, run_dir, navigator: str | None, speed: str,
                       outputs=("attitude", "heading", "nav"), vid: str = keys.DEFAULT_VID
                       ) -> dict[str, list[dict]]:
    """A recording's imu and gps through ``deploy/up`` (the default estimators) and
    ``ins replay --speed SPEED``: what the estimators published, once every output
    has stopped growing, and under ``"status"`` each service's last status by name
    (its counters say what its input schedule had to do: late, unpaired)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from shared.runtime import BusSettings, open_session
    from tests.conftest import REPO, free_tcp_port, wait_for
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    profile = run_dir / "estimators.toml"
    profile.write_text(estimators_profile(navigator))
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = os.environ | {"INS_RUN_DIR": str(run_dir / "run")}
    subprocess.run([str(REPO / "deploy" / "up"), str(profile), "--router", router], env=env,
                   cwd=REPO, check=True, timeout=180, capture_output=True)
    session = open_session(BusSettings(router=router))
    taps = {kind: Tap(session, keys.of_kind(vid, kind)) for kind in outputs}
    status = Tap(session, keys.status(vid, "*"))
    try:
        subprocess.run([sys.executable, "-m", "shared.cli", "replay", str(recording),
                        "--speed", speed, "--router", router, "--only", keys.imu(vid),
                        "--only", keys.gps(vid)],
                       env=env, cwd=REPO, check=True, timeout=600, capture_output=True)
        last = {kind: -1 for kind in outputs}

        def settled():
            now = {kind: len(tap) for kind, tap in taps.items()}
            done = now == last
            last.update(now)
            return done
        wait_for(lambda: (time.sleep(1.0), settled())[1], timeout_s=60, what="outputs settled")
        return ({kind: tap.messages(kind) for kind, tap in taps.items()}
                | {"status": {m["service"]: m for m in status.messages("status")}})
    finally:
        for tap in (*taps.values(), status):
            tap.close()
        session.close()
        subprocess.run([str(REPO / "deploy" / "down")], env=env, cwd=REPO, timeout=120,
                       capture_output=True)
