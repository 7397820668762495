"""Who may write, over real routers: credentials, access control, TLS (shared/security.py).

Each test starts real router processes (``services.router``) with the files
``deploy/up`` would generate, and real client sessions.  A denied put raises
nothing in Zenoh (it is dropped silently), so every check is on the
receiving side: what a subscriber, a queryable or a liveliness query sees.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh

from shared import keys, messages, security
from shared.runtime import BusSettings, open_session
from tests.conftest import REPO, free_tcp_port, wait_for

pytestmark = [pytest.mark.timeout(180), pytest.mark.cost_s(45)]

VID = "sec0"


def _router(tmp: Path, name: str, bus: dict) -> subprocess.Popen:
    """A router process whose [bus] table is ``bus``; returns once it listens."""
    config = tmp / f"{name}.toml"
    lines = ["[bus]"] + [f"{k} = {json.dumps(v)}" for k, v in bus.items()]
    config.write_text("\n".join(lines) + "\n")
    proc = subprocess.Popen([sys.executable, "-m", "services.router", "--config", str(config),
                             "--vid", VID], cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    assert "listening" in line, line + proc.stdout.read()
    return proc


def _stop(proc: subprocess.Popen):
    proc.terminate()
    proc.wait(timeout=10)


@pytest.fixture(scope="module")
def creds(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("creds")
    out = security.make_credentials(folder)
    security.write_acl(folder / "acl.json", VID)
    return out


@pytest.fixture(scope="module")
def secured(tmp_path_factory, creds):
    """A router with users and ACL on plain TCP; yields its endpoint."""
    tmp = tmp_path_factory.mktemp("secured")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    folder = creds["vehicle"].parent
    proc = _router(tmp, "router", {"router": endpoint,
                                   "credentials_file": str(creds["vehicle"]),
                                   "users_file": str(folder / "users.txt"),
                                   "acl_file": str(folder / "acl.json")})
    yield endpoint
    _stop(proc)


def _session(endpoint: str, cred: Path | None, mode: str = "client", **tls) -> zenoh.Session:
    bus = BusSettings(router=endpoint, vid=VID, mode=mode,
                      credentials_file=None if cred is None else str(cred), **tls)
    return open_session(bus, timeout_s=3.0)


class Inbox:
    """Every sample a session receives on ``ins/{VID}/**``."""

    def __init__(self, session: zenoh.Session):
        self.keys: list[str] = []
        self._sub = session.declare_subscriber(
            keys.all_keys(VID), lambda s: self.keys.append(str(s.key_expr)))

    def has(self, key: str) -> bool:
        return key in self.keys


def _imu_payload(seq: int) -> bytes:
    return messages.encode("imu", messages.make("imu", t=1.0, src_ns=1, seq=seq, acc=[0, 0, -9.8],
                                                gyr=[0, 0, 0], mag=None))


def _attempt_writes(session: zenoh.Session, tag: str) -> dict[str, object]:
    """Everything a writer could try; returns what it declared (to undeclare)."""
    session.put(keys.imu(VID), _imu_payload(666))
    session.put(keys.nav_claim(VID), msgpack.packb({"v": 1, "t": 1.0, "src_ns": 1,
                                                    "source": f"forged-{tag}"}))
    replies = list(session.get(keys.calib_mag(VID), payload=msgpack.packb({"planar_a_uT": 1.0}),
                               timeout=1.0))
    token = session.liveliness().declare_token(keys.alive(VID, f"fake-{tag}"))
    queryable = session.declare_queryable(
        keys.nav_origin(VID), lambda q: q.reply(keys.nav_origin(VID), b"forged"))
    return {"calib_replies": [r for r in replies if r.ok is not None], "token": token,
            "queryable": queryable}


def test_laptop_and_operator_writes_never_arrive_given_acl_when_they_try_every_write(
        secured, creds):
    vehicle = _session(secured, creds["vehicle"])
    inbox = Inbox(vehicle)
    calib_writes = []

    def on_calib(query):
        if query.payload is not None:
            calib_writes.append(query.payload.to_bytes())
        query.reply(keys.calib_mag(VID), b"calibration")

    calib = vehicle.declare_queryable(keys.calib_mag(VID), on_calib)
    laptop = _session(secured, creds["laptop"])
    operator = _session(secured, creds["operator"])
    laptop_inbox = Inbox(laptop)
    try:
        # What each may do arrives: the vehicle's put reaches the laptop.
        vehicle.put(keys.gps(VID), b"real")
        wait_for(lambda: laptop_inbox.has(keys.gps(VID)), what="a vehicle put on the laptop")
        assert [r.ok.payload.to_bytes() for r in laptop.get(keys.calib_mag(VID), timeout=2.0)
                if r.ok is not None] == [], "a laptop may not query the calibration"
        tried = {"laptop": _attempt_writes(laptop, "laptop"),
                 "operator": _attempt_writes(operator, "operator")}
        # The operator's calibration write and claim arrive; the laptop's do not.
        wait_for(lambda: calib_writes, what="the operator's calibration put")
        wait_for(lambda: inbox.has(keys.nav_claim(VID)), what="the operator's claim")
        assert len(calib_writes) == 1
        assert [r.ok.payload.to_bytes() for r in tried["operator"]["calib_replies"]] == \
            [b"calibration"]
        assert tried["laptop"]["calib_replies"] == []
        vehicle.put(keys.gps(VID), b"marker")  # after every forged put, in the same order
        wait_for(lambda: inbox.keys.count(keys.gps(VID)) >= 2, what="the marker")
        assert not inbox.has(keys.imu(VID)), "a forged imu reached the vehicle"
        alive = {str(r.ok.key_expr) for r in vehicle.liveliness().get(keys.alive(VID, "*"),
                                                                      timeout=1.0)
                 if r.ok is not None}
        assert not any("fake" in k for k in alive), alive
        origins = [r.ok.payload.to_bytes() for r in vehicle.get(keys.nav_origin(VID),
                                                                 timeout=1.0)
                   if r.ok is not None]
        assert origins == [], "a laptop or operator answered a query"
        claims = [k for k in inbox.keys if k == keys.nav_claim(VID)]
        assert len(claims) == 1, "the laptop's claim arrived too"
        # Outside its vehicle's keys even a service may not publish.
        other = _session(secured, creds["laptop"])
        got_other = []
        other.declare_subscriber("elsewhere/**", lambda s: got_other.append(s))
        vehicle.put("elsewhere/x", b"1")
        time.sleep(0.5)
        assert got_other == []
        other.close()
        for t in tried.values():
            t["token"].undeclare()
            t["queryable"].undeclare()
    finally:
        calib.undeclare()
        for s in (laptop, operator, vehicle):
            s.close()


def test_no_session_given_wrong_or_no_password_when_connecting(secured, creds, tmp_path):
    wrong = tmp_path / "wrong.cred"
    wrong.write_text("laptop:not-the-password\n")
    stranger = tmp_path / "stranger.cred"
    stranger.write_text("mallory:whatever\n")
    for cred in (wrong, stranger, None):
        with pytest.raises(zenoh.ZError):
            _session(secured, cred)
    _session(secured, creds["laptop"]).close()  # the right password does get one


def test_laptop_in_peer_mode_reaches_nothing_given_acl_when_it_listens_and_writes(
        secured, creds):
    """A peer-mode laptop could open direct links to other peers; ours never accept them."""
    vehicle = _session(secured, creds["vehicle"])
    inbox = Inbox(vehicle)
    listen = f"tcp/127.0.0.1:{free_tcp_port()}"
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([secured]))
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    user, password = security.read_credentials(str(creds["laptop"]))
    conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    laptop = zenoh.open(conf)
    try:
        # A service in peer mode (a misconfiguration) still listens nowhere.
        peer_service = _session(secured, creds["vehicle"], mode="peer")
        tried = _attempt_writes(laptop, "peer")
        vehicle.put(keys.gps(VID), b"marker")
        wait_for(lambda: inbox.has(keys.gps(VID)), what="the marker")
        time.sleep(0.5)
        assert not inbox.has(keys.imu(VID)) and not inbox.has(keys.nav_claim(VID))
        assert tried["calib_replies"] == []
        # The laptop's only link is the router: nobody opened a link to its listener.
        assert list(laptop.info.peers_zid()) == []
        assert len(list(laptop.info.routers_zid())) == 1
        assert list(peer_service.info.peers_zid()) == []
        peer_service.close()
        tried["token"].undeclare()
        tried["queryable"].undeclare()
    finally:
        laptop.close()
        vehicle.close()


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> dict[str, str]:
    folder = tmp_path_factory.mktemp("certs")
    security.make_certs(folder, hosts=[])
    return security.tls_files(folder)


@pytest.mark.parametrize("mutual", [False, True], ids=["tls", "mutual-tls"])
def test_only_tls_clients_join_given_tls_router_when_connecting(tmp_path, certs, creds, mutual):
    port = free_tcp_port()
    proc = _router(tmp_path, "tls", {
        "router": f"tls/127.0.0.1:{port}", "tls_ca_file": certs["ca"],
        "tls_listen_cert_file": certs["router"], "tls_listen_key_file": certs["router_key"],
        "tls_mutual": mutual})
    client_tls = {"tls_ca_file": certs["ca"], "tls_mutual": mutual}
    if mutual:
        client_tls |= {"tls_cert_file": certs["client"], "tls_key_file": certs["client_key"]}
    try:
        a = _session(f"tls/127.0.0.1:{port}", None, **client_tls)
        b = _session(f"tls/localhost:{port}", None, **client_tls)
        got = []
        a.declare_subscriber(keys.all_keys(VID), lambda s: got.append(s.payload.to_bytes()))
        time.sleep(0.3)
        b.put(keys.gps(VID), b"over tls")
        wait_for(lambda: got == [b"over tls"], what="a put over TLS")
        with pytest.raises(zenoh.ZError):
            _session(f"tcp/127.0.0.1:{port}", None)  # plain TCP to the TLS port
        with pytest.raises(zenoh.ZError):  # TLS, but not trusting this deployment's CA
            _session(f"tls/127.0.0.1:{port}", None, tls_ca_file=certs["client"])
        if mutual:
            with pytest.raises(zenoh.ZError):  # TLS without a client certificate
                _session(f"tls/127.0.0.1:{port}", None, tls_ca_file=certs["ca"])
        a.close()
        b.close()
    finally:
        _stop(proc)


def test_ground_router_relays_both_ways_given_acl_on_both_and_tls_uplink(tmp_path, certs,
                                                                        creds):
    """The ground's router knows its uplink by the vehicle router's certificate."""
    folder = creds["vehicle"].parent
    security.write_acl(tmp_path / "ground-acl.json", VID, uplink_cert_cn=security.ROUTER_CN)
    tls = {"tls_ca_file": certs["ca"], "tls_listen_cert_file": certs["router"],
           "tls_listen_key_file": certs["router_key"]}
    v_ep, g_ep = f"tls/127.0.0.1:{free_tcp_port()}", f"tls/127.0.0.1:{free_tcp_port()}"
    common = {"users_file": str(folder / "users.txt"), **tls}
    vehicle_router = _router(tmp_path, "vehicle", {
        "router": v_ep, "credentials_file": str(creds["vehicle"]),
        "acl_file": str(folder / "acl.json"), **common})
    ground_router = _router(tmp_path, "ground", {
        "router": g_ep, "uplink": [v_ep], "credentials_file": str(creds["ground"]),
        "acl_file": str(tmp_path / "ground-acl.json"), **common})
    ca = {"tls_ca_file": certs["ca"]}
    try:
        vehicle = _session(v_ep, creds["vehicle"], **ca)
        ground = _session(g_ep, creds["ground"], **ca)
        laptop = _session(g_ep, creds["laptop"], **ca)  # a laptop on the ground's router
        on_vehicle, on_ground, on_laptop = Inbox(vehicle), Inbox(ground), Inbox(laptop)
        deadline = time.monotonic() + 30
        while not (on_ground.has(keys.imu(VID)) and on_laptop.has(keys.imu(VID))) \
                and time.monotonic() < deadline:
            vehicle.put(keys.imu(VID), _imu_payload(1))  # until the routers have linked
            time.sleep(0.2)
        assert on_ground.has(keys.imu(VID)), "vehicle -> ground relay"
        assert on_laptop.has(keys.imu(VID)), "the laptop reading via the ground's router"
        ground.put(keys.nav(VID), b"smoother")
        wait_for(lambda: on_vehicle.has(keys.nav(VID)), what="ground -> vehicle relay")
        laptop.put(keys.attitude(VID), b"forged")
        laptop.put(keys.nav_claim(VID), b"forged")
        ground.put(keys.heading(VID), b"marker")
        wait_for(lambda: on_vehicle.has(keys.heading(VID)), what="the marker on the vehicle")
        time.sleep(0.3)
        for inbox in (on_vehicle, on_ground):
            assert not inbox.has(keys.attitude(VID)) and not inbox.has(keys.nav_claim(VID))
        for s in (laptop, ground, vehicle):
            s.close()
    finally:
        _stop(ground_router)
        _stop(vehicle_router)


def test_tap_and_status_join_given_credentials_when_bus_has_acl(secured, creds, tmp_path):
    vehicle = _session(secured, creds["vehicle"])
    token = vehicle.liveliness().declare_token(keys.alive(VID, "acquisition"))
    stop = threading.Event()

    def publish():
        while not stop.wait(0.05):
            vehicle.put(keys.imu(VID), _imu_payload(1))

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    cli = [sys.executable, "-m", "shared.cli"]
    try:
        tap = subprocess.run(cli + ["tap", keys.imu(VID), "--json", "--count", "3", "--router",
                                    secured, "--credentials", str(creds["laptop"]),
                                    "--duration", "20"],
                             cwd=REPO, capture_output=True, text=True, timeout=60)
        assert tap.returncode == 0, tap.stderr
        lines = [json.loads(x) for x in tap.stdout.splitlines()]
        assert len(lines) == 3 and all(x["error"] is None for x in lines), tap.stdout
        status = subprocess.run(cli + ["status", "--vid", VID, "--router", secured,
                                       "--credentials", str(creds["laptop"])],
                                cwd=REPO, capture_output=True, text=True, timeout=60)
        assert "acquisition" in status.stdout, status.stdout + status.stderr
        refused = subprocess.run(cli + ["tap", keys.imu(VID), "--count", "1", "--router",
                                        secured], cwd=REPO, capture_output=True, text=True,
                                 timeout=60)
        assert refused.returncode == 1 and "ins tap" in refused.stderr
    finally:
        stop.set()
        thread.join()
        token.undeclare()
        vehicle.close()
