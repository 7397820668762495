"""Bad input on every service's input keys, over a real router and real service processes.

Vehicle ``bad`` runs attitude, heading, dead reckoning and the HMI with the
deployed (default profile) settings; vehicle ``badsm`` runs the smoother
alone.  The test is their acquisition: a level board at rest at 100 Hz and
a fix a second, on both vehicles, with every kind of bad message mixed in
(issue "Trusted in the field").  Each one must be counted in ``status``
and said in its ``last_error`` (dropped, and why, or a time reset; the
test reads ``recent_errors``, the last few of them, as a drop that follows
may replace it within the status period),
while every estimate keeps coming, finite, the navigators' positions stay
put and their origin is the first good fix.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time

import msgpack
import pytest

from shared import G0_M_S2, keys, messages
from shared.profile import config_doc, dump_toml, load_profile
from shared.runtime import BusSettings, open_session
from tests.conftest import REPO, free_tcp_port, wait_for

VID, VID_SM = "bad", "badsm"
ORIGIN = (-0.2200, -78.5100, 2800.0)
T0_S, DT_S = 5000.0, 0.01
MAG_B_UT = [24.0, 0.0, -14.0]  # near Quito's field, level and heading north
BIG_PAD = b"\0" * (10 * 1024 * 1024)

# The float field each kind's NaN and inf go into (first element of a vector).
FLOAT_FIELD = {"imu": "acc", "gps": "lat", "attitude": "q", "heading": "field",
               "odom": "speed", "nav": "pos_ned"}
# Which services take each input kind, (vehicle, service).
TAKERS = {
    "imu": [(VID, "attitude"), (VID, "heading"), (VID, "dr"), (VID, "hmi"),
            (VID_SM, "smoother")],
    "gps": [(VID, "attitude"), (VID, "heading"), (VID, "dr"), (VID, "hmi"),
            (VID_SM, "smoother")],
    "attitude": [(VID, "heading"), (VID, "dr"), (VID, "hmi"), (VID_SM, "smoother")],
    "heading": [(VID, "attitude"), (VID, "hmi"), (VID_SM, "smoother")],
    "odom": [(VID, "dr")],
    "nav": [(VID, "attitude"), (VID, "dr"), (VID, "hmi")],
}
ESTIMATORS = {(VID, "attitude"), (VID, "heading"), (VID, "dr"), (VID_SM, "smoother")}


def imu(t: float, k: int, **over) -> dict:
    return messages.make("imu", t=t, src_ns=time.monotonic_ns(), seq=k % 65536,
                         acc=[0.0, 0.0, -G0_M_S2], gyr=[0.0, 0.0, 0.0], mag=MAG_B_UT) | over


def gps(t: float, **over) -> dict:
    return messages.make("gps", t=t, src_ns=time.monotonic_ns(), utc=None, lat=ORIGIN[0],
                         lon=ORIGIN[1], alt=ORIGIN[2], geoid_sep=None, fix=1, sats=9,
                         hdop=0.8, speed=0.0, course=None) | over


def valid(kind: str, t: float) -> dict:
    """A well-formed message of ``kind`` at ``t`` (the template of the broken ones)."""
    if kind == "imu":
        return imu(t, 0)
    if kind == "gps":
        return gps(t)
    fields = {
        "attitude": dict(seq=0, roll=0.0, pitch=0.0, yaw=0.0, q=[1.0, 0.0, 0.0, 0.0],
                         std=[0.01] * 3, gyro_bias=[0.0] * 3),
        "heading": dict(heading=0.1, heading_true=None, calibrated=False, field=28.0),
        "odom": dict(speed=0.0),
        "nav": dict(source="intruder", pos_ned=[0.0] * 3, vel_ned=[0.0] * 3, lat=None,
                    lon=None, alt=None, pos_std=None),
    }[kind]
    return messages.make(kind, t=t, src_ns=0, **fields)


def packed(msg: dict) -> bytes:
    return msgpack.packb(msg, use_bin_type=True)


def broken(case: str, kind: str, t: float) -> bytes:
    """One malformed payload of ``kind`` (``case`` of ``GENERIC``)."""
    msg = valid(kind, t)
    field = FLOAT_FIELD[kind]
    if case == "not msgpack":
        return b"\xc1\xc1 not msgpack \xff"
    if case == "not a map":
        return packed([msg["t"], 1.0, 2.0])
    if case == "missing field":
        return packed({k: v for k, v in msg.items() if k != "t"})
    if case == "wrong type":
        return packed(msg | {"t": "soon"})
    if case in ("nan", "inf"):
        bad = float(case)
        value = msg[field]
        return packed(msg | {field: [bad] + value[1:] if isinstance(value, list) else bad})
    if case == "10 MB":  # a valid message but for its size, of a new t
        return packed(msg | {"t": t + DT_S / 2, "pad": BIG_PAD})
    raise ValueError(case)


GENERIC = {  # case: what last_error must say
    "not msgpack": r"undecodable",
    "not a map": r"expected a map",
    "missing field": r"'t': missing",
    "wrong type": r"'t': expected a number",
    "nan": r"non-finite number nan",
    "inf": r"non-finite number inf",
    "10 MB": r"payload of 1048\d{4} bytes beyond",
}


class Feeder:
    """The vehicles' acquisition: imu at 100 Hz, a fix a second, in real time.

    ``inject(fn)`` runs ``fn(t)`` on the feeder's thread right after the
    sample at ``t`` and puts the ``(key, payload)`` pairs it returns;
    ``jump(dt)`` moves the sensor clock by ``dt`` from the next sample on.
    """

    def __init__(self, session, fixes: bool):
        self.session = session
        self.pubs: dict[str, object] = {}
        self.lock = threading.Lock()
        self.pending: list = []
        self.offset_s = 0.0
        self.k = 0
        self.t = T0_S
        self.fixes = fixes
        self.t_fix = None  # t of the last good fix
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def put(self, key: str, payload: bytes):
        if key not in self.pubs:
            self.pubs[key] = self.session.declare_publisher(key)
        self.pubs[key].put(payload)

    def inject(self, fn):
        with self.lock:
            self.pending.append(fn)

    def jump(self, dt_s: float):
        with self.lock:
            self.offset_s += dt_s

    def _run(self):
        next_s = time.monotonic()
        while not self.stop.is_set():
            with self.lock:
                self.t = t = T0_S + self.k * DT_S + self.offset_s
                todo, self.pending = self.pending, []
            for vid in (VID, VID_SM):
                if self.fixes and self.k % 100 == 0:
                    self.t_fix = t
                    self.put(keys.gps(vid), messages.encode("gps", gps(t)))
                self.put(keys.imu(vid), messages.encode("imu", imu(t, self.k)))
            for fn in todo:
                for key, payload in fn(t):
                    self.put(key, payload)
            self.k += 1
            next_s += DT_S
            time.sleep(max(0.0, next_s - time.monotonic()))

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)


class Bus:
    """Everything the two vehicles publish, with arrival times (callbacks only append)."""

    def __init__(self, session):
        self.lock = threading.Lock()
        self.got: dict[str, list] = {}
        self.subs = [session.declare_subscriber(f"ins/{vid}/**", self._on)
                     for vid in (VID, VID_SM)]

    def _on(self, sample):
        key = str(sample.key_expr)
        kind = keys.kind_of(key)
        if kind is None or kind not in ("attitude", "heading", "nav", "nav_origin", "status"):
            return
        try:
            msg = messages.decode(kind, sample.payload.to_bytes())
        except messages.MessageError:
            return  # one of ours (the injected garbage)
        if kind == "nav" and msg["source"] == "intruder":
            return
        with self.lock:
            self.got.setdefault(key, []).append((time.monotonic(), msg))

    def of(self, key: str) -> list[dict]:
        with self.lock:
            return [m for _, m in self.got.get(key, [])]

    def arrivals(self, key: str) -> list[float]:
        with self.lock:
            return [a for a, _ in self.got.get(key, [])]

    def status(self, vid: str, name: str) -> dict | None:
        got = self.of(keys.status(vid, name))
        return got[-1] if got else None

    def close(self):
        for sub in self.subs:
            sub.undeclare()


@pytest.fixture(scope="module")
def vehicles(router, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad_input")
    doc = config_doc(load_profile("default"))
    doc["bus"] = {"status_period_s": 0.2}
    doc["hmi"] = {"http_port": free_tcp_port()}
    doc["heading"] = {"calib_path": str(tmp / "calib_mag.json")}
    config = tmp / "config.toml"
    config.write_text(dump_toml(doc))
    procs = {}
    for vid, name, *flags in ((VID, "attitude"), (VID, "heading"), (VID, "dr", "--standby"),
                              (VID, "hmi"), (VID_SM, "smoother", "--standby")):
        log = open(tmp / f"{vid}-{name}.log", "w")
        procs[vid, name] = (subprocess.Popen(
            [sys.executable, "-m", f"services.{name}", "--config", str(config), "--router",
             router, "--vid", vid, *flags], cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
            stdout=log, stderr=subprocess.STDOUT), log)
    session = open_session(BusSettings(router=router))
    bus = Bus(session)
    try:
        wait_for(lambda: all(bus.status(*s) for s in procs), timeout_s=60,
                 what="every service's status")
        feeder = Feeder(session, fixes=False)
        yield bus, feeder, procs
        feeder.close()
    finally:
        bus.close()
        session.close()
        for proc, _log in procs.values():
            proc.terminate()
        for (vid, name), (proc, log) in procs.items():
            proc.wait(timeout=15)
            log.close()
            assert proc.returncode == 0, (tmp / f"{vid}-{name}.log").read_text()[-3000:]



class Checker:
    """Injects one kind of bad input and waits until every service it reaches has said so."""

    def __init__(self, bus: Bus, feeder: Feeder):
        self.bus, self.feeder = bus, feeder

    def dropped(self, who) -> int:
        return self.bus.status(*who)["dropped"]

    def expect(self, what: str, make, takers, reason: str, count: str = "dropped",
               resend_s: float | None = None):
        """``make(t)``: the ``(key, payload)`` pairs; ``takers``: {(vid, service): n}, how
        many of them each must count (in ``dropped``, or in the named counter).
        ``resend_s``: send again this often until all have (a router drops what a
        receiver's full link has no room for: a 10 MB sample may never reach one)."""
        before = {who: self._count(who, count) for who in takers}
        n_status = {who: len(self.bus.of(keys.status(*who))) for who in takers}
        self.feeder.inject(make)

        def told(who) -> bool:
            later = self.bus.of(keys.status(*who))[n_status[who]:]
            return any(self._count_in(s, count) >= before[who] + takers[who]
                       and any(re.search(reason, e) for e in s["recent_errors"]) for s in later)

        sent_s = [time.monotonic()]

        def all_told() -> bool:
            if resend_s is not None and time.monotonic() > sent_s[0] + resend_s:
                sent_s[0] = time.monotonic()
                self.feeder.inject(make)
            return all(told(who) for who in takers)

        try:
            wait_for(all_told, timeout_s=10, what=what)
        except AssertionError:
            now = {who: (self._count(who, count) - before[who],
                         self.bus.status(*who)["recent_errors"]) for who in takers}
            raise AssertionError(f"{what}: expected {reason!r}; (counted, recent_errors): {now}"
                                 ) from None

    def _count(self, who, count: str) -> int:
        return self._count_in(self.bus.status(*who), count)

    @staticmethod
    def _count_in(status: dict, count: str) -> int:
        return status[count] if count == "dropped" else status["counters"].get(count, 0)


def takers_of(kinds, only=None) -> dict:
    out: dict = {}
    for kind in kinds:
        for who in TAKERS[kind]:
            if only is None or who in only:
                out[who] = out.get(who, 0) + 1
    return out


def on_both(kind: str, payload_of):
    """A ``make`` for ``Checker.expect``: ``payload_of(t)`` on ``kind``'s key of both vehicles."""
    return lambda t: [(keys.of_kind(vid, kind), payload_of(t)) for vid in (VID, VID_SM)]


def test_every_service_counts_says_and_survives_given_bad_input_on_its_keys(vehicles):
    bus, feeder, procs = vehicles
    check = Checker(bus, feeder)
    imu_takers = takers_of(["imu"], ESTIMATORS)
    gps_takers = takers_of(["gps"], ESTIMATORS)

    # No fix yet: the first ones are absurd, and no origin may come from them.
    check.expect("a fix at latitude 1e9", on_both("gps", lambda t: messages.encode(
        "gps", gps(t, lat=1e9))), gps_takers, r"latitude 1e\+09 deg outside")
    check.expect("a GPS speed of 1e9 m/s", on_both("gps", lambda t: messages.encode(
        "gps", gps(t, speed=1e9))), gps_takers, r"gps speed 1e\+09 m/s beyond")
    feeder.fixes = True
    for vid in (VID, VID_SM):
        wait_for(lambda vid=vid: bus.of(keys.nav(vid)), timeout_s=60, what=f"{vid} nav")

    # Malformed messages on every input key of both vehicles.
    kinds = list(FLOAT_FIELD)
    for case, reason in GENERIC.items():
        sent = ["imu"] if case == "10 MB" else kinds  # 10 MB once per vehicle is enough
        check.expect(case, lambda t, case=case, sent=sent: [
            (keys.of_kind(vid, kind), broken(case, kind, t))
            for vid in (VID, VID_SM) for kind in sent], takers_of(sent), reason,
            resend_s=2.0 if case == "10 MB" else None)

    # Values no sensor or receiver produces, once the navigators are running.
    check.expect("|acc| of 1e9", on_both("imu", lambda t: messages.encode(
        "imu", imu(t + DT_S / 2, 0, acc=[1e9, 0.0, 0.0]))), imu_takers,
        r"imu acc 1e\+09 m/s\^2 beyond the sensor's range")
    check.expect("a GPS speed of 1e9 m/s, running", on_both("gps", lambda t: messages.encode(
        "gps", gps(t + DT_S / 2, speed=1e9))), gps_takers, r"gps speed 1e\+09")
    check.expect("a fix at latitude 1e9, running", on_both("gps", lambda t: messages.encode(
        "gps", gps(t + DT_S / 2, lat=1e9))), gps_takers, r"latitude 1e\+09")

    # The IMU's t: one odd sample costs itself, whichever way it goes.
    check.expect("a duplicated imu t", on_both("imu", lambda t: messages.encode(
        "imu", imu(t, 0))), imu_takers, r"imu t repeated")
    for name, dt_s in (("imu t backwards", -5.0), ("imu t hours ahead", 3 * 3600.0)):
        check.expect(name, on_both("imu", lambda t, dt_s=dt_s: messages.encode(
            "imu", imu(t + dt_s, 0))), imu_takers, r"imu t broke the stream and the next")
    # A fix's t: duplicated, backwards, hours ahead.
    check.expect("a gps t hours ahead", on_both("gps", lambda t: messages.encode(
        "gps", gps(t + 3 * 3600.0))), gps_takers, r"gps t more than max_lead_s ahead")
    check.expect("a duplicated gps t", on_both("gps", lambda t: messages.encode(
        "gps", gps(feeder.t_fix))), gps_takers, r"gps t repeated")
    check.expect("a gps t backwards", on_both("gps", lambda t: messages.encode(
        "gps", gps(feeder.t_fix - 5.0))), gps_takers, r"gps t before")

    # The sensor clock really jumps, forwards and back: one counted reset each.
    resets = {who: 1 for who in ESTIMATORS}
    for name, dt_s in (("imu clock 3 h ahead", 3 * 3600.0), ("imu clock 3 h back", -3 * 3600.0)):
        check.expect(name, lambda t, dt_s=dt_s: feeder.jump(dt_s) or [], resets,
                     rf"time reset: imu t jumped by {dt_s:g} s", count="schedule_time_resets")

    # Claims of nav from what is not a live navigator change nothing.
    for source in ("intruder", "smoother"):  # no smoother lives on this vehicle
        check.expect(f"nav/claim from {source}", lambda t, source=source: [
            (keys.nav_claim(VID), messages.encode("nav_claim", messages.make(
                "nav_claim", t=t, src_ns=0, source=source, phase="claim", t_cut=t)))],
            {(VID, "dr"): 1}, rf"nav/claim from '{source}': not a live navigator")
    n_nav = len(bus.of(keys.nav(VID)))
    wait_for(lambda: len(bus.of(keys.nav(VID))) > n_nav + 100, what="dr nav after the claims")

    # Everything still runs, counted no error, and kept publishing.
    time.sleep(1.0)
    for who, (proc, _log) in procs.items():
        assert proc.poll() is None, f"{who} died"
        assert bus.status(*who)["errors"] == 0, (who, bus.status(*who)["last_error"])
    assert bus.status(VID, "dr")["navigator_role"] == "active"
    assert bus.status(VID_SM, "smoother")["navigator_role"] == "active"
    for key in (keys.attitude(VID), keys.heading(VID), keys.nav(VID), keys.nav(VID_SM)):
        arrivals = bus.arrivals(key)
        gap_s = max(b - a for a, b in zip(arrivals, arrivals[1:]))
        assert gap_s < 3.0 and time.monotonic() - arrivals[-1] < 1.0, (key, gap_s)
    for att in bus.of(keys.attitude(VID))[100:]:  # level all along, once converged
        assert abs(att["roll"]) < 0.05 and abs(att["pitch"]) < 0.05, att
    for vid, source in ((VID, "dr"), (VID_SM, "smoother")):
        navs = bus.of(keys.nav(vid))
        assert {m["source"] for m in navs} == {source}
        # at rest: no sample moved the position (|acc| 1e9 once moved dr by 22 km)
        worst_m = max(max(abs(p) for p in m["pos_ned"]) for m in navs)
        assert worst_m < 5.0, (vid, worst_m)
        # t increases but where the clock really went back
        assert sum(b["t"] <= a["t"] for a, b in zip(navs, navs[1:])) <= 1, vid
        origins = {(o["lat0"], o["lon0"], o["alt0"]) for o in bus.of(keys.nav_origin(vid))}
        assert origins == {ORIGIN}, (vid, origins)
