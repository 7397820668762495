"""The smoother service over a real router: end to end, and the handover from dead reckoning."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import msgpack
import pytest
import zenoh

from services.sim.scenarios import make_truth
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from shared import keys, messages
from tests.conftest import REPO, wait_for


def start(router, vid, *args):
    return subprocess.Popen([sys.executable, "-m", *args, "--router", router, "--vid", vid],
                            cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop(proc):
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out


@pytest.fixture(scope="module")
def heli_start():
    """The heli's first 10 s (at rest on the ground) as bus messages: imu, gps 1 Hz."""
    truth = make_truth("heli", seed=3, duration_s=10.0)
    errors = SensorErrors()
    imu = [m for m in imu_messages(simulate_imu(truth, errors, seed=3), truth) if m["t"] <= 10.0]
    return imu, [m for m in simulate_gps(truth, errors, seed=3) if m["t"] <= 10.0]


class Tap:
    """Collects decoded messages of some keys, in arrival order."""

    def __init__(self, session, vid):
        self.got = {k: [] for k in ("nav", "nav_origin", "nav_claim", "diag", "status")}
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber(key, self._collect(kind)) for key, kind in (
            (keys.nav(vid), "nav"), (keys.nav_origin(vid), "nav_origin"),
            (keys.nav_claim(vid), "nav_claim"), (keys.diag(vid, "smoother"), "diag"),
            (keys.status(vid, "smoother"), "status"))]

    def _collect(self, kind):
        def on_sample(sample):
            with self.lock:
                self.got[kind].append(messages.decode(kind, sample.payload.to_bytes()))
        return on_sample

    def __getitem__(self, kind):
        with self.lock:
            return list(self.got[kind])

    def close(self):
        for s in self.subs:
            s.undeclare()


def play(session, vid, streams, speed_x=2.0, extra=None):
    """Publish (kind, msg) streams merged by t, paced at ``speed_x`` real time; GPS
    arrives 0.15 s after its fix time as NMEA does.  ``extra``: {index: [(kind, payload)]}."""
    pubs = {kind: session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            for kind, key in (("imu", keys.imu(vid)), ("gps", keys.gps(vid)))}
    for kind, pub in pubs.items():
        if kind in streams:
            wait_for(lambda p=pub: p.matching_status.matching, timeout_s=20,
                     what=f"{kind} subscribed")
    items = []
    for kind, msgs in streams.items():
        delay = 0.15 if kind == "gps" else 0.0
        items += [(m["t"] + delay, kind, m) for m in msgs]
    items.sort(key=lambda x: (x[0], x[1] != "imu"))
    start_wall, t0 = time.monotonic(), items[0][0]
    for i, (t, kind, msg) in enumerate(items):
        ahead = (t - t0) / speed_x - (time.monotonic() - start_wall)
        if ahead > 0:
            time.sleep(ahead)
        pubs[kind].put(messages.encode(kind, msg))
        for kind_x, payload in (extra or {}).get(i, []):
            pubs[kind_x].put(payload)
    for p in pubs.values():
        p.undeclare()


def test_nav_published_with_source_smoother_given_service_process_when_imu_and_gps_flow(
        router, session, heli_start):
    vid = "sm-e2e"
    imu, gps = heli_start
    proc = start(router, vid, "services.smoother")
    tap = Tap(session, vid)
    try:
        wait_for(lambda: any(r.ok for r in session.liveliness().get(keys.alive(vid, "smoother"))),
                 timeout_s=20, what="smoother alive")
        good = gps[2]
        bad = [messages.encode("gps", good | {"t": good["t"] + 0.5, "lat": 95.0}),
               msgpack.packb({"v": 1, "t": "not a fix"})]
        play(session, vid, {"imu": imu, "gps": gps}, speed_x=4.0, extra={400: [("gps", b)
                                                                               for b in bad]})
        wait_for(lambda: tap["nav"] and tap["nav"][-1]["t"] >= imu[-1]["t"] - 1e-9,
                 timeout_s=20, what="nav up to the last imu sample")
        done_s = time.monotonic()  # (status t is the service's monotonic clock, this host's)
        nav = tap["nav"]
        assert {n["source"] for n in nav} == {"smoother"}
        # at IMU rate from the first fix and the first rest window judged on, every
        # sample, in order
        assert len(nav) >= len(imu) - 150
        assert all(b["t"] > a["t"] for a, b in zip(nav, nav[1:]))
        # at rest: within the GPS error of the origin, which is the first fix
        origin = tap["nav_origin"][0]
        assert (origin["lat0"], origin["lon0"], origin["alt0"]) == (gps[0]["lat"], gps[0]["lon"],
                                                                   gps[0]["alt"])
        assert max(abs(x) for x in nav[-1]["pos_ned"]) < 5.0
        assert max(abs(x) for x in nav[-1]["vel_ned"]) < 0.3
        assert all(0.0 < s < 5.0 for s in nav[-1]["pos_std"])
        diag = tap["diag"]
        assert diag and all(d["source"] in ("start", "gps", "gps_vel") for d in diag)
        assert sum(d["source"] == "gps" and d["fused"] for d in diag) >= 6
        wait_for(lambda: tap["status"] and tap["status"][-1]["t"] > done_s, timeout_s=5,
                 what="a status from after the last nav")
        status = tap["status"][-1]
        assert status["dropped"] == 2
        assert status["counters"]["limits_rejected_gps"] == 1  # lat 95 deg: no receiver's
        assert status["counters"]["keyframes"] > 25
    finally:
        tap.close()
        stop(proc)


def test_smoother_takes_over_without_overlap_given_real_dr_active_when_started_standby(
        router, session, heli_start, tmp_path):
    """The attitude service and dead reckoning run (dr active); the smoother
    service starts in standby, adopts dr's origin and state, initialises and
    claims nav at a data time: dr publishes only before it, the smoother from
    after dr's last (shared.navigator)."""
    vid = "sm-swap"
    imu, gps = heli_start
    cfg = tmp_path / "ins.toml"
    cfg.write_text("[attitude]\nrest_samples = 200\n")
    procs = [start(router, vid, "services.attitude", "--config", str(cfg)),
             start(router, vid, "services.dr", "--config", str(cfg)),
             start(router, vid, "services.smoother", "--standby", "--config", str(cfg))]
    tap = Tap(session, vid)
    try:
        for name in ("attitude", "dr", "smoother"):
            wait_for(lambda n=name: any(r.ok for r in session.liveliness().get(keys.alive(vid, n))),
                     timeout_s=20, what=f"{name} alive")
        play(session, vid, {"imu": imu, "gps": gps}, speed_x=2.0)
        wait_for(lambda: tap["nav"] and tap["nav"][-1]["source"] == "smoother"
                 and tap["nav"][-1]["t"] >= imu[-1]["t"] - 1e-9,
                 timeout_s=20, what="smoother nav up to the last imu sample")
        nav = tap["nav"]
        sources = [n["source"] for n in nav]
        assert sources[0] == "dr" and sources[-1] == "smoother"
        switch = sources.index("smoother")
        assert sources[:switch] == ["dr"] * switch and set(sources[switch:]) == {"smoother"}
        assert all(b["t"] > a["t"] for a, b in zip(nav, nav[1:]))  # no overlap, in order
        assert nav[switch]["t"] - nav[switch - 1]["t"] <= 0.011  # no gap
        assert {frozenset(n) for n in nav} == {frozenset(nav[0])}  # the same fields
        claims = tap["nav_claim"]
        assert [(c["source"], c["phase"]) for c in claims] == [("smoother", "claim"),
                                                               ("dr", "release")]
        assert claims[1]["t_last"] == nav[switch - 1]["t"]
        # the origin was adopted: every origin on the bus is the same one
        origins = {(o["lat0"], o["lon0"], o["alt0"]) for o in tap["nav_origin"]}
        assert len(origins) == 1
        # continuity of the frame: the first smoother position is near dr's last
        last_dr = nav[switch - 1]["pos_ned"]
        assert max(abs(a - b) for a, b in zip(last_dr, nav[switch]["pos_ned"])) < 5.0
    finally:
        tap.close()
        for p in procs:
            stop(p)
