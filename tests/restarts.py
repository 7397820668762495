"""kill -9 of a service of the real deploy while the simulated vehicle moves, scored on the truth.

One ``Deployment`` per vehicle: ``deploy/up`` of the default profile with the
simulator's scenario set, on free loopback ports in its own run dir
(``INS_RUN_DIR``), and a bus log (every ``attitude``, ``nav``,
``nav/origin``, ``heading``, ``truth/nav`` and ``status`` with its arrival
time).  ``kill(service)`` sends SIGKILL to the pid the service reports in
its own ``status`` (supervisord restarts it, as it would on the vehicle);
``score_attitude`` and ``score_nav`` say how the restarted one did against
the simulator's truth.  ``tests/test_restart_deploy.py`` asserts the
targets, ``tests/bench/bench_restart.py`` prints them.

Times are the host's monotonic clock, the timeline of every ``t``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgpack
import numpy as np

from shared.earth import LocalFrame
from shared.frames import wrap_pi
from shared.runtime import BusSettings, open_session
from tests.bench.bench_live import profile_toml
from tests.conftest import REPO, free_tcp_port

VID = "uav0"
KEPT = ("attitude", "nav", "nav/origin", "heading", "truth/nav", "diag/attitude", "status/attitude",
        "status/dr", "status/smoother", "status/heading")


class Deployment:
    """``deploy/up`` of one scenario, and a log of the bus (module docstring)."""

    def __init__(self, scenario: str, seed: int = 1, navigator: str = "dr",
                 without: tuple[str, ...] = ()):
        self.dir = Path(tempfile.mkdtemp(prefix=f"ins-restart-{scenario}-"))
        self.profile = self.dir / "restart.toml"
        self.profile.write_text(profile_toml(scenario, seed, navigator))
        self.router = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.env = os.environ | {"INS_RUN_DIR": str(self.dir / "run")}
        # services of the profile left out (``deploy/up --without``)
        self.without = [a for name in without for a in ("--without", name)] + (
            [] if "hmi" in without else ["--hmi", f"127.0.0.1:{free_tcp_port()}"])
        self.log: dict[str, list[tuple[float, dict]]] = {k: [] for k in KEPT}
        self._lock = threading.Lock()
        self._session = None
        self._sub = None

    def __enter__(self):
        up = subprocess.run([str(REPO / "deploy" / "up"), str(self.profile), "--router",
                             self.router, *self.without],
                            env=self.env, cwd=REPO, capture_output=True, text=True, timeout=180)
        if up.returncode != 0:
            raise RuntimeError(f"deploy/up failed:\n{up.stdout}\n{up.stderr}")
        self._session = open_session(BusSettings(router=self.router, vid=VID))
        self._sub = self._session.declare_subscriber(f"ins/{VID}/**", self._on)
        return self

    def __exit__(self, *exc):
        if self._sub is not None:
            self._sub.undeclare()
            self._session.close()
        subprocess.run([str(REPO / "deploy" / "down")], env=self.env, cwd=REPO,
                       capture_output=True, timeout=120)

    def _on(self, sample):
        suffix = str(sample.key_expr).split("/", 2)[2]
        if suffix not in self.log:
            return
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        except ValueError:
            return
        with self._lock:
            self.log[suffix].append((time.monotonic(), msg))

    def messages(self, suffix: str) -> list[dict]:
        with self._lock:
            return [m for _, m in self.log[suffix]]

    def arrivals(self, suffix: str) -> list[tuple[float, dict]]:
        """(host monotonic arrival time, s; message) of every message kept."""
        with self._lock:
            return list(self.log[suffix])

    def sim_time(self) -> float | None:
        """Seconds since the simulated scenario began (its truth's first ``t``)."""
        truth = self.messages("truth/nav")
        return None if not truth else truth[-1]["t"] - truth[0]["t"]

    def wait_sim_time(self, t_s: float, timeout_s: float = 120.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            now = self.sim_time()
            if now is not None and now >= t_s:
                return
            time.sleep(0.05)
        raise TimeoutError(f"simulation did not reach {t_s} s")

    def pid(self, service: str) -> int:
        status = self.messages(f"status/{service}")
        if not status:
            raise RuntimeError(f"no status from {service}")
        return int(status[-1]["pid"])

    def kill(self, service: str) -> dict:
        """SIGKILL the service (the pid of its own status); when, and what it was before."""
        pid = self.pid(service)
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        return {"service": service, "pid": pid, "t_kill": t_kill,
                "sim_t_kill_s": self.sim_time()}

    def wait_restarted(self, kill: dict, timeout_s: float = 30.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self.messages(f"status/{kill['service']}")
            if st and st[-1]["pid"] != kill["pid"]:
                return
            time.sleep(0.1)
        raise TimeoutError(f"{kill['service']} did not come back")

    def swap(self, navigator: str):
        out = subprocess.run([str(REPO / "deploy" / "swap"), "nav", navigator], env=self.env,
                             cwd=REPO, capture_output=True, text=True, timeout=120)
        if out.returncode != 0:
            raise RuntimeError(f"deploy/swap failed:\n{out.stdout}\n{out.stderr}")


class Truth:
    """The simulator's truth, interpolated at any ``t``."""

    def __init__(self, truth: list[dict]):
        truth = sorted(truth, key=lambda m: m["t"])
        self.t = np.array([m["t"] for m in truth])
        self.pos = np.array([m["pos_ned"] for m in truth])
        self.roll = np.array([m["roll"] for m in truth])
        self.pitch = np.array([m["pitch"] for m in truth])
        self.yaw = np.unwrap([m["yaw"] for m in truth])
        first = truth[0]
        self.frame = LocalFrame(first["lat0"], first["lon0"], first["alt0"])

    def at(self, t, values):
        t = np.asarray(t, dtype=float)
        if values.ndim == 1:
            return np.interp(t, self.t, values)
        return np.stack([np.interp(t, self.t, values[:, k]) for k in range(values.shape[1])],
                        axis=-1)


def _first_after(msgs: list[dict], t: float) -> int | None:
    return next((i for i, m in enumerate(msgs) if m["t"] > t), None)


def _until(kill: dict, horizon_s: float) -> float:
    """The end of a kill's window: the next kill (``kill["t_next"]``) or its horizon."""
    return kill.get("t_next") or kill["t_kill"] + horizon_s + 15.0


def score_attitude(dep: Deployment, kill: dict, truth: Truth, horizon_s: float) -> dict:
    """How the restarted attitude did (times from its first message after the kill)."""
    t_kill = kill["t_kill"]
    att = sorted((m for m in dep.messages("attitude") if m["t"] <= _until(kill, horizon_s)),
                 key=lambda m: m["t"])
    i = _first_after(att, t_kill)
    if i is None:
        return {"back": False}
    after = att[i:]
    t = np.array([m["t"] for m in after])
    t_back = t[0]
    err_roll = np.degrees(np.abs(wrap_pi(np.array([m["roll"] for m in after])
                                         - truth.at(t, truth.roll))))
    err_pitch = np.degrees(np.abs(wrap_pi(np.array([m["pitch"] for m in after])
                                          - truth.at(t, truth.pitch))))
    err_yaw = np.degrees(np.abs(wrap_pi(np.array([m["yaw"] for m in after])
                                        - truth.at(t, truth.yaw))))
    std = np.degrees(np.array([m["std"] for m in after]))
    aligned = np.array([bool(m.get("aligned")) for m in after])
    tilt = np.maximum(err_roll, err_pitch)
    in_window = t <= t_back + horizon_s
    late = (t >= t_back + 2.0) & in_window
    yaw_late = (t >= t_back + 10.0) & in_window
    tilt_ok = (tilt < 1.0) & aligned
    yaw_ok = err_yaw < 5.0
    return {
        "back": True,
        "down_s": float(t_back - t_kill),
        "ready_to_back_s": _ready_s(dep, kill, t_back),
        "tilt_within_1_deg_after_s": _settled_after(t - t_back, tilt_ok, in_window),
        "yaw_within_5_deg_after_s": _settled_after(t - t_back, yaw_ok, in_window),
        "tilt_max_deg_from_2_s": float(tilt[late].max()) if late.any() else None,
        "yaw_max_deg_from_10_s": float(err_yaw[yaw_late].max()) if yaw_late.any() else None,
        "aligned_after_s": float(t[aligned][0] - t_back) if aligned.any() else None,
        # honest std: among the aligned samples, the share with the tilt error beyond 3 sigma
        "tilt_beyond_3_sigma_share": float(np.mean(
            (tilt > 3.0 * np.maximum(std[:, 0], std[:, 1]))[aligned & in_window]))
        if (aligned & in_window).any() else None,
        "rate_hz": _rate(after, t_back + 1.0, t_back + 6.0),
        "rate_before_hz": _rate_before(att[:i]),
        "t_increasing": bool(np.all(np.diff([m["t"] for m in att]) > 0)),
    }


def _settled_after(dt: np.ndarray, ok: np.ndarray, window: np.ndarray) -> float | None:
    """Time from which ``ok`` holds for the rest of the window (None: never)."""
    ok, dt = ok[window], dt[window]
    if not ok.any() or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return float(dt[bad[-1] + 1]) if bad.size else float(dt[0])


def _rate(msgs: list[dict], t0: float, t1: float) -> float:
    return sum(1 for m in msgs if t0 <= m["t"] < t1) / (t1 - t0)


def _rate_before(msgs: list[dict]) -> float | None:
    """The rate over the last 5 s of data before the kill (the data lags the kill
    by the service's latency, seconds on a loaded host)."""
    if not msgs:
        return None
    t_end = max(m["t"] for m in msgs)
    return _rate(msgs, t_end - 5.0, t_end + 1e-9)


def _ready_s(dep: Deployment, kill: dict, t_back: float) -> float | None:
    """From the restarted service being ready (its session open and subscribed: its
    first status, less its uptime) to ``t_back``: the estimator's own part of the
    downtime, without the interpreter's start-up."""
    new = [m for m in dep.messages(f"status/{kill['service']}") if m["pid"] != kill["pid"]]
    if not new:
        return None
    return float(t_back - (new[0]["t"] - new[0]["uptime_s"]))


def _nav_error(nav: list[dict], origin: dict, truth: Truth) -> tuple[np.ndarray, np.ndarray]:
    own = LocalFrame(origin["lat0"], origin["lon0"], origin["alt0"])
    shift = truth.frame.to_ned(*own.to_geodetic([0.0, 0.0, 0.0]))
    t = np.array([m["t"] for m in nav])
    err = np.array([m["pos_ned"] for m in nav]) + shift - truth.at(t, truth.pos)
    return t, err[:, :2]


def score_nav(dep: Deployment, kill: dict, truth: Truth, horizon_s: float = 10.0) -> dict:
    """How the restarted navigator did (horizontal position error against the truth)."""
    t_kill = kill["t_kill"]
    t_end = _until(kill, horizon_s)  # what later kills did is theirs
    nav = [m for m in dep.messages("nav") if m["t"] <= t_end]
    origins = [m for m in dep.messages("nav/origin") if m["t"] <= t_end]
    i = _first_after(nav, t_kill)
    if i is None or not origins:
        return {"back": False}
    before_origin = [o for o in origins if o["t"] <= t_kill]
    origin0 = (before_origin or origins)[-1]
    after_origins = [o for o in origins if o["t"] > t_kill]
    same = all((o["lat0"], o["lon0"], o["alt0"]) == (origin0["lat0"], origin0["lon0"],
                                                     origin0["alt0"]) for o in after_origins)
    t_b, vec_b = _nav_error(nav[:i], origin0, truth)
    t_a, vec_a = _nav_error(nav[i:], origin0, truth)
    err_b, err_a = np.hypot(*vec_b.T), np.hypot(*vec_a.T)
    t_back = t_a[0]
    at_10 = np.searchsorted(t_a, t_back + horizon_s)
    std = np.array([m["pos_std"] if m.get("pos_std") else [np.nan] * 3 for m in nav[i:]])
    sigma_h = np.hypot(std[:, 0], std[:, 1])
    window = t_a <= t_back + horizon_s
    ts = [m["t"] for m in nav]
    # the origin is republished once a second of wall time: its rate is by arrival
    # (its t is the navigator's data time, which lags the wall on a loaded host)
    origin_times = [a for a, o in dep.arrivals("nav/origin") if t_kill < o["t"] <= t_end]
    return {
        "back": True,
        "source": nav[i]["source"],
        "down_s": float(t_back - t_kill),
        "ready_to_back_s": _ready_s(dep, kill, t_back),
        "error_before_m": float(err_b[-1]),
        "error_back_m": float(err_a[0]),
        "error_after_10_s_m": float(err_a[min(at_10, len(err_a) - 1)]),
        # what the restart itself added: the error's change from before the kill
        "error_change_10_s_m": float(np.hypot(*(vec_a[min(at_10, len(err_a) - 1)]
                                                - vec_b[-1]))),
        "error_change_back_m": float(np.hypot(*(vec_a[0] - vec_b[-1]))),
        "error_max_10_s_m": float(err_a[window].max()),
        "error_over_sigma_max_10_s": float(np.nanmax(err_a[window] / np.where(
            sigma_h[window] > 0, sigma_h[window], np.nan))) if window.any() else None,
        "origin_unchanged": bool(same and after_origins),
        "origins_after": len(after_origins),
        "origin_rate_hz": (len(origin_times) - 1) / (origin_times[-1] - origin_times[0])
        if len(origin_times) > 2 else None,
        "rate_hz": _rate(nav[i:], t_back + 1.0, t_back + 6.0),
        "rate_before_hz": _rate_before(nav[:i]),
        "t_increasing": bool(np.all(np.diff(ts) > 0)),
        "sources_after": sorted({m["source"] for m in nav[i:]}),
    }


def score_heading(dep: Deployment, kill: dict, truth: Truth, horizon_s: float = 10.0) -> dict:
    hd = [m for m in dep.messages("heading")
          if kill["t_kill"] < m["t"] <= _until(kill, horizon_s)]
    if not hd:
        return {"back": False}
    t = np.array([m["t"] for m in hd])
    h = np.array([m["heading_true"] if m.get("heading_true") is not None else m["heading"]
                  for m in hd])
    err = np.degrees(np.abs(wrap_pi(h - truth.at(t, truth.yaw))))
    late = (t >= t[0] + 5.0) & (t <= t[0] + horizon_s)
    return {"back": True, "down_s": float(t[0] - kill["t_kill"]),
            "ready_to_back_s": _ready_s(dep, kill, float(t[0])),
            "error_max_deg_5_to_10_s": float(err[late].max()) if late.any() else None,
            "source": hd[-1].get("heading_source")}


def say(*args):
    print(*args, file=sys.stderr, flush=True)


__all__ = ["Deployment", "Truth", "score_attitude", "score_nav", "score_heading"]
