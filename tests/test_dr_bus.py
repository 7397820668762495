"""The dead-reckoning service end to end: a real router, ``python -m services.dr`` as a process."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import msgpack
import pytest

from shared import G0_M_S2, keys, messages
from shared.runtime import open_session
from tests.conftest import REPO, wait_for

ORIGIN = (-0.21, -78.49, 2800.0)
DT_S = 0.01


@pytest.fixture
def start_dr(router, tmp_path):
    procs = []

    def start(vid: str, *flags: str, config: str = "") -> subprocess.Popen:
        cfg = tmp_path / f"{vid}.toml"
        cfg.write_text(config)
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.dr", "--config", str(cfg), "--router", router,
             "--vid", vid, *flags], cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        assert proc.returncode == 0, out  # clean exit on SIGTERM


class Tap:
    """Collects decoded messages of some keys (callbacks only append)."""

    def __init__(self, session, vid: str):
        self.got: dict[str, list] = {}
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber(keys.all_keys(vid), self._on)]

    def _on(self, sample):
        key = str(sample.key_expr)
        kind = keys.kind_of(key)
        if kind is None:
            return
        msg = messages.decode(kind, sample.payload.to_bytes())
        with self.lock:
            self.got.setdefault(key, []).append(msg)

    def of(self, key: str) -> list:
        with self.lock:
            return list(self.got.get(key, []))


def rest_pair(k: int, t0: float = 0.0):
    t = t0 + k * DT_S
    imu = messages.make("imu", t=t, src_ns=k, seq=k, acc=[0.0, 0.0, -G0_M_S2], gyr=[0.0] * 3,
                        mag=None)
    att = messages.make("attitude", t=t, src_ns=k, seq=k, roll=0.0, pitch=0.0, yaw=0.0,
                        q=[1.0, 0.0, 0.0, 0.0], std=[1e-3] * 3, gyro_bias=[0.0] * 3)
    return imu, att


def alive(session, vid: str) -> bool:
    return any(r.ok for r in session.liveliness().get(keys.alive(vid, "dr")))


def test_nav_and_origin_published_given_imu_attitude_and_gps_when_running_as_a_process(
        router, bus, start_dr):
    vid = "drbus1"
    session = open_session(bus)
    tap = Tap(session, vid)
    try:
        start_dr(vid)
        wait_for(lambda: alive(session, vid), timeout_s=20, what="dr liveliness")
        p_imu = session.declare_publisher(keys.imu(vid))
        p_att = session.declare_publisher(keys.attitude(vid))
        p_gps = session.declare_publisher(keys.gps(vid))
        k = 0

        def send(n: int, attitude_first: bool = False):
            nonlocal k
            for _ in range(n):
                imu, att = rest_pair(k)
                pairs = [(p_att, "attitude", att), (p_imu, "imu", imu)]
                for pub, kind, msg in (pairs if attitude_first else pairs[::-1]):
                    pub.put(messages.encode(kind, msg))
                k += 1

        # until the service's subscriptions are matched, samples may be lost
        wait_for(lambda: (send(5), tap.of(keys.nav(vid)))[1], timeout_s=20, what="first nav")
        gps = messages.make("gps", t=k * DT_S, src_ns=0, utc=None, lat=ORIGIN[0], lon=ORIGIN[1],
                            alt=ORIGIN[2], geoid_sep=None, fix=1, sats=8, hdop=0.9, speed=0.02,
                            course=None)
        p_gps.put(messages.encode("gps", gps))
        send(50, attitude_first=True)
        origin = wait_for(lambda: tap.of(keys.nav_origin(vid)), timeout_s=20, what="nav/origin")[-1]
        assert (origin["lat0"], origin["lon0"], origin["alt0"]) == ORIGIN
        send(10)  # keys are not ordered among each other: gps may be handled after the imu
        nav = wait_for(lambda: [m for m in tap.of(keys.nav(vid)) if m["lat"] is not None],
                       timeout_s=20, what="geodetic nav")[-1]
        assert nav["source"] == "dr"
        assert nav["lat"] == pytest.approx(ORIGIN[0], abs=1e-7)
        assert nav["lon"] == pytest.approx(ORIGIN[1], abs=1e-7)
        assert nav["alt"] == pytest.approx(ORIGIN[2], abs=0.01)
        assert max(abs(v) for v in nav["vel_ned"]) < 0.01 and len(nav["pos_std"]) == 3
        zupt = wait_for(lambda: [d for d in tap.of(keys.diag(vid, "dr")) if d["source"] == "zupt"],
                        what="zupt diag")
        assert all(d["fused"] and len(d["innov"]) == 3 for d in zupt)

        # bad input: garbage, a NaN, and an imu older than the last: counted, not fatal
        p_imu.put(b"\xc1\x00garbage")
        bad = messages.make("imu", t=1.0, src_ns=0, seq=1, acc=[0.0, 0.0, -9.8], gyr=[0.0] * 3,
                            mag=None)
        p_imu.put(msgpack.packb(bad | {"acc": [0.0, float("nan"), 1.0]}))
        p_imu.put(messages.encode("imu", bad | {"t": 0.001}))
        n_nav = len(tap.of(keys.nav(vid)))
        send(20)
        wait_for(lambda: len(tap.of(keys.nav(vid))) >= n_nav + 20, what="nav after bad input")
        status = wait_for(lambda: [s for s in tap.of(keys.status(vid, "dr")) if s["dropped"] >= 3],
                          timeout_s=10, what="status counting the drops")[-1]
        assert status["service"] == "dr" and status["errors"] == 0
    finally:
        for sub in tap.subs:
            sub.undeclare()
        session.close()


def test_standby_takes_over_continuing_the_active_navigator_given_it_is_publishing(
        router, bus, start_dr):
    vid = "drbus2"
    session = open_session(bus)
    tap = Tap(session, vid)
    try:
        # constant velocity looks like rest to an IMU: no zero-velocity updates here
        start_dr(vid, "--standby", config="[dr]\nuse_zupt = false\n")
        wait_for(lambda: alive(session, vid), timeout_s=20, what="dr liveliness")
        p_imu = session.declare_publisher(keys.imu(vid))
        p_att = session.declare_publisher(keys.attitude(vid))
        p_nav = session.declare_publisher(keys.nav(vid))
        p_origin = session.declare_publisher(keys.nav_origin(vid))
        # the active navigator (here: the test) moving north at 1 m/s
        k = 0

        def send(n: int, active: bool):
            nonlocal k
            for _ in range(n):
                imu, att = rest_pair(k)
                imu["acc"] = [0.0, 0.0, -G0_M_S2]
                p_imu.put(messages.encode("imu", imu))
                p_att.put(messages.encode("attitude", att))
                if active:
                    nav = messages.make("nav", t=imu["t"], src_ns=k, source="smoother",
                                        pos_ned=[50.0 + imu["t"], 3.0, -1.0],
                                        vel_ned=[1.0, 0.0, 0.0], lat=None, lon=None, alt=None,
                                        pos_std=[0.3, 0.3, 0.5])
                    p_nav.put(messages.encode("nav", nav))
                k += 1

        send(30, active=False)  # no active navigator yet: standby stays silent
        assert not [m for m in tap.of(keys.nav(vid)) if m["source"] == "dr"]
        p_origin.put(messages.encode("nav_origin", messages.make(
            "nav_origin", t=0.3, src_ns=0, lat0=ORIGIN[0], lon0=ORIGIN[1], alt0=ORIGIN[2])))
        claims = wait_for(lambda: (send(5, active=True), tap.of(keys.nav_claim(vid)))[1],
                          timeout_s=10, what="claim")
        assert claims[0]["source"] == "dr" and claims[0]["phase"] == "claim"
        # this "active navigator" never releases (it is the test): after
        # release_timeout_s of data time dead reckoning takes over after the
        # last nav it heard, so t goes on increasing
        dr_nav = wait_for(lambda: (send(5, active=True),
                                   [m for m in tap.of(keys.nav(vid)) if m["source"] == "dr"])[1],
                          what="dr nav")
        assert dr_nav[0]["t"] >= claims[0]["t_cut"] + 1.0 - 0.05  # release_timeout_s later
        assert all(b["t"] > a["t"] for a, b in zip(dr_nav, dr_nav[1:]))
        first = dr_nav[0]
        # continuous with the smoother: same track (50 + t, 3, -1) within a step
        assert first["pos_ned"][0] == pytest.approx(50.0 + first["t"], abs=0.05)
        assert first["pos_ned"][1:] == pytest.approx([3.0, -1.0], abs=1e-6)
        assert first["vel_ned"][0] == pytest.approx(1.0, abs=0.05)
        assert first["lat"] is not None
        origins = wait_for(lambda: [o for o in tap.of(keys.nav_origin(vid)) if o["t"] != 0.3],
                           timeout_s=5, what="origin republished by dr")
        assert (origins[-1]["lat0"], origins[-1]["lon0"]) == ORIGIN[:2]
    finally:
        for sub in tap.subs:
            sub.undeclare()
        session.close()
