"""The HMI against hostile input and strangers, over its real WebSocket and HTTP.

The hmi service runs as a process on a real router; the test publishes what
the other services would plus what an attacker or a broken sender could
(bytes and NaN in extra fields, a 10 MB field, thousands of fake
``status/<name>`` keys), and connects as a page would (aiohttp's client):
with another site's Origin, a rebound host name, no login, a wrong and a
right password.  A real queryable stands in for the heading service.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
import threading
import time

import aiohttp
import msgpack
import pytest

from services.hmi.login import set_password
from shared import keys, messages
from shared.runtime import BusSettings, open_session
from tests.conftest import REPO, free_tcp_port, wait_for

pytestmark = pytest.mark.timeout(180)

VID = "hmihard"
OPERATOR, PASSWORD = "ops", "a long enough password"


def _attitude(**extra) -> dict:
    return {"v": 1, "t": time.monotonic(), "src_ns": time.monotonic_ns(), "seq": 1, "roll": 0.25,
            "pitch": -0.1, "yaw": 1.0, "q": [1.0, 0.0, 0.0, 0.0], "std": [0.01, 0.01, 0.05],
            "gyro_bias": [0.0, 0.0, 0.0], **extra}


def _status(name: str, **extra) -> dict:
    return {"v": 1, "t": time.monotonic(), "src_ns": time.monotonic_ns(), "service": name,
            "host": "h", "pid": 1, "uptime_s": 1.0, "rx": 0, "tx": 0, "dropped": 0, "errors": 0,
            "last_error": None, **extra}


class Hmi:
    """An hmi process and the calibration queryable it talks to."""

    def __init__(self, router: str, tmp, **settings):
        self.port = free_tcp_port()
        self.origin = f"http://127.0.0.1:{self.port}"
        operators = tmp / "operators.txt"
        set_password(operators, OPERATOR, PASSWORD)
        table = {"panel_rate_hz": 10.0, "operators_file": str(operators), **settings}
        config = tmp / f"hmi-{self.port}.toml"
        config.write_text("[hmi]\n" + "".join(f"{k} = {json.dumps(v)}\n"
                                              for k, v in table.items()))
        self.session = open_session(BusSettings(router=router, vid=VID))
        self.puts: list[dict] = []
        self._q = self.session.declare_queryable(keys.calib_mag(VID), self._on_query)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.hmi", "--config", str(config), "--router", router,
             "--vid", VID, "--http", f"127.0.0.1:{self.port}"], cwd=REPO,
            env=os.environ | {"PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline()
        assert "serving" in line, line + self.proc.stdout.read()

    def _on_query(self, query):
        if query.payload is not None:
            self.puts.append(messages.unpack(query.payload.to_bytes()))
        query.reply(keys.calib_mag(VID), msgpack.packb(messages.make(
            "calib_mag", t=1.0, src_ns=1, method="sphere", source="auto",
            hard_iron_uT=[1.0, 2.0, 3.0], soft_iron=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
            field_uT=25.0, inclination=None, planar_a_uT=None, planar_b_uT=None,
            planar_h_uT=None, planar_k_uT=None, planar_angle=None, coverage=None,
            heading_coverage=None, residual_rms_uT=None, cond=None, n_samples=None)))

    def close(self):
        self.proc.terminate()
        out = self.proc.communicate(timeout=10)[0]
        self._q.undeclare()
        self.session.close()
        assert self.proc.returncode == 0, out[-3000:]


@pytest.fixture
def hmi(router, tmp_path):
    h = Hmi(router, tmp_path)
    yield h
    h.close()


def _strict_json(text: str):
    def no_constant(name):
        raise ValueError(f"{name} is not JSON")
    return json.loads(text, parse_constant=no_constant)


async def _frames(url: str, seconds: float, headers=None, cookies=None) -> list[str]:
    async with aiohttp.ClientSession(cookies=cookies) as client:
        async with client.ws_connect(url, headers=headers or {}) as ws:
            out, deadline = [], time.monotonic() + seconds
            while time.monotonic() < deadline:
                try:
                    m = await ws.receive(timeout=max(0.01, deadline - time.monotonic()))
                except asyncio.TimeoutError:
                    break
                if m.type == aiohttp.WSMsgType.TEXT:
                    out.append(m.data)
            return out


def test_frames_stay_valid_small_and_on_time_given_hostile_messages_when_published(hmi, router):
    pub = open_session(BusSettings(router=router, vid=VID))
    stop = threading.Event()

    def normal():
        while not stop.wait(0.02):
            pub.put(keys.attitude(VID), msgpack.packb(_attitude()))

    thread = threading.Thread(target=normal, daemon=True)
    thread.start()
    ws_url = f"ws://127.0.0.1:{hmi.port}/ws"
    try:
        before = asyncio.run(_frames(ws_url, 2.0, {"Origin": hmi.origin}))
        # Extra fields of any type, NaN among them, on a key the page shows ...
        pub.put(keys.attitude(VID), msgpack.packb(_attitude(blob=b"\x00\xff" * 20,
                                                            junk=math.nan, big=1e308 * 10)))
        pub.put(keys.nav(VID), msgpack.packb({
            "v": 1, "t": 1.0, "src_ns": 1, "source": "x" * 5000, "pos_ned": [1e308, 0.0, 0.0],
            "vel_ned": [0.0, 0.0, 0.0], "lat": None, "lon": None, "alt": None,
            "pos_std": None}))
        # ... a 10 MB field ...
        pub.put(keys.heading(VID), msgpack.packb({"v": 1, "t": 1.0, "src_ns": 1, "heading": 1.0,
                                                  "heading_true": None, "calibrated": True,
                                                  "field": 25.0, "pad": "p" * 10_000_000}))
        # ... and 2,000 services that do not exist.
        for i in range(2000):
            pub.put(keys.status(VID, f"fake{i}"), msgpack.packb(_status(f"fake{i}")))
        time.sleep(1.0)
        t0 = time.monotonic()
        after = asyncio.run(_frames(ws_url, 4.0, {"Origin": hmi.origin}))
        seconds = time.monotonic() - t0
    finally:
        stop.set()
        thread.join()
        pub.close()
    ticks_before = [_strict_json(f) for f in before if '"tick"' in f[:40]]
    ticks = [_strict_json(f) for f in after]  # every frame is strict JSON (no NaN)
    ticks = [f for f in ticks if f["type"] == "tick"]
    rate_hz = len(ticks) / seconds
    sizes = [len(f) for f in after if '"tick"' in f[:40]]
    base = max(len(f) for f in before if '"tick"' in f[:40])
    print(f"page frames: {rate_hz:.1f}/s after the hostile messages; largest frame "
          f"{base} bytes before, {max(sizes)} after ({len(ticks_before)} frames before)")
    assert rate_hz > 6.0, f"the page slowed to {rate_hz:.1f} frames/s"
    assert max(sizes) < base + 20_000, "hostile messages grew the frames"
    last = ticks[-1]
    assert len(last["status"]) <= 64, "the status table is not bounded"
    att = last["latest"]["attitude"]
    assert att["roll"] == 0.25 and "blob" not in att and "junk" not in att
    assert len(last["latest"]["nav"]["source"]) <= 201
    assert last["row"]["pos_n_m"] in (None,) or math.isfinite(last["row"]["pos_n_m"])
    hmi_status = [r for r in last["status"] if r["service"] == "hmi"]
    assert hmi_status and hmi_status[0]["dropped"] > 0, "the drops were not counted"


def _last_tick(hmi: Hmi) -> dict:
    frames = asyncio.run(_frames(f"ws://127.0.0.1:{hmi.port}/ws", 0.5))
    return [json.loads(f) for f in frames if '"tick"' in f[:40]][-1]


def test_status_rows_expire_given_services_gone_quiet_when_time_passes(router, tmp_path):
    hmi = Hmi(router, tmp_path, max_services=8, status_expire_s=2.0)
    pub = open_session(BusSettings(router=router, vid=VID))
    try:
        wait_for(lambda: any(r["service"] == "hmi" for r in _last_tick(hmi)["status"]),
                 timeout_s=20, what="the hmi's own row")
        for i in range(20):
            pub.put(keys.status(VID, f"gone{i}"), msgpack.packb(_status(f"gone{i}")))
        wait_for(lambda: any(r["service"].startswith("gone") for r in _last_tick(hmi)["status"]),
                 what="the new rows")
        assert len(_last_tick(hmi)["status"]) <= 8, "the status table is not bounded"

        def only_live():
            names = {r["service"] for r in _last_tick(hmi)["status"]}
            return "hmi" in names and not any(n.startswith("gone") for n in names)

        wait_for(only_live, timeout_s=20, what="the silent rows gone, the live one back")
    finally:
        pub.close()
        hmi.close()


async def _status_code(url: str, headers: dict) -> int:
    async with aiohttp.ClientSession() as client:
        try:
            async with client.ws_connect(url, headers=headers):
                return 101
        except aiohttp.WSServerHandshakeError as exc:
            return exc.status


async def _get(url: str, headers: dict | None = None) -> int:
    async with aiohttp.ClientSession() as client:
        async with client.get(url, headers=headers or {}) as resp:
            return resp.status


def test_strangers_are_refused_given_other_origin_or_host_when_connecting(hmi):
    ws_url = f"ws://127.0.0.1:{hmi.port}/ws"
    assert asyncio.run(_status_code(ws_url, {"Origin": hmi.origin})) == 101
    assert asyncio.run(_status_code(ws_url, {})) == 101  # not a browser page
    assert asyncio.run(_status_code(ws_url, {"Origin": "http://evil.example"})) == 403
    assert asyncio.run(_status_code(ws_url, {"Origin": "null"})) == 403
    rebound = {"Host": f"evil.example:{hmi.port}"}
    assert asyncio.run(_status_code(ws_url, rebound)) == 403
    csv = f"http://127.0.0.1:{hmi.port}/history.csv"
    assert asyncio.run(_get(csv)) == 200
    assert asyncio.run(_get(csv, rebound)) == 403
    assert asyncio.run(_get(csv, {"Sec-Fetch-Site": "cross-site"})) == 403
    assert asyncio.run(_get(f"http://localhost:{hmi.port}/")) == 200


async def _command_session(hmi: Hmi, login: tuple[str, str] | None) -> dict:
    """Log in (maybe), open the page's WebSocket, put a calibration, log out, put again."""
    base = f"http://127.0.0.1:{hmi.port}"
    out = {}
    # unsafe: keep cookies of an IP address host, as a browser does
    async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as client:
        if login is not None:
            async with client.post(f"{base}/login", json={"user": login[0],
                                                          "password": login[1]},
                                   headers={"Origin": hmi.origin}) as resp:
                out["login"] = resp.status
        async with client.ws_connect(f"{base}/ws", headers={"Origin": hmi.origin}) as ws:
            access = json.loads((await ws.receive(timeout=10)).data)
            out["mode"] = access["mode"]
            await ws.send_str(json.dumps({"type": "calib_put", "planar": {
                "a_uT": 20.0, "b_uT": 21.0, "h_uT": 1.0, "k_uT": 2.0}}))
            out["denied"] = await _denied_within(ws, 2.0)
            async with client.post(f"{base}/logout") as resp:
                out["logout"] = resp.status
            await ws.send_str(json.dumps({"type": "nav_swap", "to": "smoother"}))
            out["denied_after_logout"] = await _denied_within(ws, 2.0)
    return out


async def _denied_within(ws, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            m = await ws.receive(timeout=max(0.01, deadline - time.monotonic()))
        except asyncio.TimeoutError:
            return False
        if m.type == aiohttp.WSMsgType.TEXT and json.loads(m.data)["type"] == "denied":
            return True
    return False


def test_calibration_write_needs_an_operator_given_logins_when_a_put_is_sent(hmi):
    anonymous = asyncio.run(_command_session(hmi, None))
    assert anonymous["mode"] == "read-only" and anonymous["denied"]
    time.sleep(0.5)
    assert hmi.puts == []
    wrong = asyncio.run(_command_session(hmi, (OPERATOR, "wrong password")))
    assert wrong["login"] == 403 and wrong["denied"] and hmi.puts == []
    operator = asyncio.run(_command_session(hmi, (OPERATOR, PASSWORD)))
    assert operator["login"] == 200 and operator["mode"] == "operator"
    assert not operator["denied"]
    wait_for(lambda: hmi.puts, what="the operator's put at the heading service")
    assert hmi.puts == [{"planar_a_uT": 20.0, "planar_b_uT": 21.0, "planar_h_uT": 1.0,
                         "planar_k_uT": 2.0}]
    assert operator["denied_after_logout"], "a logged-out page could still write"


async def _login_status(hmi: Hmi, headers: dict) -> int:
    async with aiohttp.ClientSession() as client:
        async with client.post(f"http://127.0.0.1:{hmi.port}/login", headers=headers,
                               json={"user": OPERATOR, "password": PASSWORD}) as resp:
            return resp.status


def test_login_refused_given_another_sites_form_when_posted(hmi):
    assert asyncio.run(_login_status(hmi, {"Origin": "http://evil.example"})) == 403
    assert asyncio.run(_login_status(hmi, {"Origin": hmi.origin})) == 200


def test_watching_needs_a_login_given_public_read_off_when_connecting(router, tmp_path):
    hmi = Hmi(router, tmp_path, public_read=False)
    base = f"http://127.0.0.1:{hmi.port}"

    async def probe():
        async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as client:
            async with client.get(f"{base}/history.csv") as resp:
                csv_anonymous = resp.status
            async with client.post(f"{base}/login", json={"user": OPERATOR,
                                                          "password": PASSWORD}) as resp:
                assert resp.status == 200
            async with client.get(f"{base}/history.csv") as resp:
                csv_operator = resp.status
            async with client.ws_connect(f"{base}/ws") as ws:
                first = json.loads((await ws.receive(timeout=10)).data)
            return csv_anonymous, csv_operator, first["mode"]

    try:
        assert asyncio.run(_status_code(f"ws://127.0.0.1:{hmi.port}/ws", {})) == 401
        assert asyncio.run(probe()) == (401, 200, "operator")
    finally:
        hmi.close()
