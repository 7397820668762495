"""The HMI in a real browser: the hmi service as a process, Chromium driven by selenium.

The test is every other service: it publishes imu, imu/raw, attitude,
heading, nav, nav/origin, truth/nav, gps and status messages on a real
router, and declares a real queryable on ``calib/mag`` standing in for the
heading service.  Chromium loads the page and the assertions read what a
person would see.  Screenshots of every tab are written to the test's
temporary folder (their paths are printed).

Needs Debian's chromium and chromium-driver (``deploy/setup --dev``
installs them); skipped with that reason when they are absent.
"""

from __future__ import annotations

import csv
import math
import os
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from shared import keys, messages
from shared.earth import LocalFrame
from shared.frames import euler_to_quat
from tests.conftest import REPO, free_tcp_port, wait_for

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
if not (CHROMIUM.is_file() and CHROMEDRIVER.is_file()):
    pytest.skip("Debian chromium and chromium-driver are not installed "
                "(apt-get install -y chromium chromium-driver)", allow_module_level=True)
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
from selenium.webdriver import ActionChains  # noqa: E402
from selenium.webdriver.chrome.service import Service as DriverService  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.common.keys import Keys  # noqa: E402

pytestmark = [pytest.mark.timeout(120), pytest.mark.cost_s(35)]

VID = "hmitest"
OPERATOR, PASSWORD = "alice", "correct horse battery"
ROLL_RAD, PITCH_RAD = 0.3, -0.1
ORIGIN = (-0.2, -78.5, 2800.0)  # lat0, lon0 deg, alt0 m
# The raw x-y field of a flat turn: an offset, stretched ellipse (seed notes 5.1.3).
ELLIPSE_A_UT, ELLIPSE_B_UT, ELLIPSE_H_UT, ELLIPSE_K_UT = 30.0, 22.0, 12.0, -7.0


class Vehicle:
    """Publishes what the other services would: a vehicle turning on a circle."""

    def __init__(self, session):
        self.session = session
        self.pubs = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.local = LocalFrame(*ORIGIN)
        self.sent = {}

    def put(self, kind: str, key: str, **fields):
        pub = self.pubs.get(key) or self.pubs.setdefault(key, self.session.declare_publisher(key))
        msg = messages.make(kind, t=time.monotonic(), src_ns=time.monotonic_ns(), **fields)
        pub.put(messages.encode(kind, msg))
        self.sent[key] = msg

    def step(self, i: int, t_s: float):
        yaw = (0.3 * t_s) % (2 * math.pi)
        q = euler_to_quat(ROLL_RAD, PITCH_RAD, yaw).tolist()
        mag = [ELLIPSE_H_UT + ELLIPSE_A_UT * math.cos(yaw),
               ELLIPSE_K_UT - ELLIPSE_B_UT * math.sin(yaw), 35.0]
        self.put("imu", keys.imu(VID), seq=i % 65536, acc=[0.1, -0.2, -9.8],
                 gyr=[0.0, 0.0, 0.3], mag=mag if i % 2 == 0 else None)
        self.put("imu_raw", keys.imu_raw(VID), seq=i % 65536, t_us=i * 20000,
                 acc_counts=[3, -5, -256], gyr_counts=[1, 0, 247], mag_counts=[400, -100, 330],
                 flags=1)
        self.put("attitude", keys.attitude(VID), seq=i, roll=ROLL_RAD, pitch=PITCH_RAD, yaw=yaw,
                 q=q, std=[0.01, 0.01, 0.05], gyro_bias=[0.001, -0.002, 0.0])
        self.put("heading", keys.heading(VID), heading=yaw, heading_true=None, calibrated=True,
                 field=26.0)
        pos = [20.0 * math.cos(0.2 * t_s), 20.0 * math.sin(0.2 * t_s), 0.0]
        lat, lon, alt = self.local.to_geodetic(pos)
        self.put("nav", keys.nav(VID), source="dr", pos_ned=pos, vel_ned=[0.0, 0.0, 0.0],
                 lat=lat, lon=lon, alt=alt, pos_std=[0.5, 0.5, 1.0])
        self.put("truth_nav", keys.truth(VID, "nav"), pos_ned=[pos[0] + 1.0, pos[1], 0.0],
                 vel_ned=[0.0, 0.0, 0.0], q=q, roll=ROLL_RAD, pitch=PITCH_RAD, yaw=yaw)
        if i % 25 == 0:
            self.put("gps", keys.gps(VID), utc="2026-12-13T16:00:00Z", lat=lat, lon=lon, alt=alt,
                     geoid_sep=None, fix=1, sats=8, hdop=0.9, speed=4.0, course=None)
            self.put("nav_origin", keys.nav_origin(VID), lat0=ORIGIN[0], lon0=ORIGIN[1],
                     alt0=ORIGIN[2])
            self.put("status", keys.status(VID, "stub"), service="stub", host="bench", pid=4242,
                     uptime_s=t_s, rx=i, tx=3 * i, dropped=2, errors=1, last_error="test error")

    def _run(self):
        t0 = time.monotonic()
        i = 0
        while not self._stop.wait(0.02):  # 50 Hz
            self.step(i, time.monotonic() - t0)
            i += 1

    def start(self):
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=5)


class HeadingStandIn:
    """A real queryable on ``calib/mag`` answering as the heading service does.

    A get without payload returns the calibration; a get with a payload
    merges its planar fields and returns the new planar calibration (3D form
    of thesis 5.1.3 with no axis rotation: circle of radius sqrt(A B)).
    """

    def __init__(self, session):
        self.puts: list[dict] = []
        self.gets = 0
        self.planar = {"planar_a_uT": 25.0, "planar_b_uT": 25.0, "planar_h_uT": 0.0,
                       "planar_k_uT": 0.0}
        self._q = session.declare_queryable(keys.calib_mag(VID), self._on_query)

    def message(self) -> dict:
        a, b = self.planar["planar_a_uT"], self.planar["planar_b_uT"]
        r0 = math.sqrt(a * b)
        soft = np.diag([r0 / a, r0 / b, 1.0])
        return messages.make(
            "calib_mag", t=time.monotonic(), src_ns=time.monotonic_ns(), method="planar",
            source="manual", hard_iron_uT=[self.planar["planar_h_uT"],
                                           self.planar["planar_k_uT"], 0.0],
            soft_iron=soft.ravel().tolist(), field_uT=r0, inclination=None, **self.planar,
            planar_angle=0.0, coverage=None, heading_coverage=None, residual_rms_uT=None,
            cond=None, n_samples=None, note=None, sensor_id=None)

    def _on_query(self, query):
        if query.payload is not None:
            update = messages.unpack(query.payload.to_bytes())
            self.puts.append(update)
            self.planar |= {k: v for k, v in update.items() if k in self.planar}
        else:
            self.gets += 1
        query.reply(keys.calib_mag(VID), msgpack.packb(self.message(), use_bin_type=True))

    def close(self):
        self._q.undeclare()


@pytest.fixture(scope="module")
def world(router, tmp_path_factory):
    """The hmi process, a publishing vehicle, the calibration queryable, a browser."""
    from services.hmi.login import set_password
    from shared.runtime import BusSettings, open_session

    tmp = tmp_path_factory.mktemp("hmi")
    operators = tmp / "operators.txt"
    set_password(operators, OPERATOR, PASSWORD)
    config = tmp / "hmi.toml"
    config.write_text("[hmi]\npanel_rate_hz = 10.0\nstale_after_s = 1.5\ncalib_poll_s = 1.0\n"
                      f"operators_file = \"{operators}\"\n")
    port = free_tcp_port()
    session = open_session(BusSettings(router=router, vid=VID))
    heading = HeadingStandIn(session)
    vehicle = Vehicle(session)
    vehicle.start()
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.hmi", "--config", str(config), "--router", router,
         "--vid", VID, "--http", f"127.0.0.1:{port}"],
        cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    assert "serving" in line, line + proc.stdout.read()
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--window-size=1500,1000",
                 f"--user-data-dir={tmp / 'chromium'}"):
        options.add_argument(flag)
    downloads = tmp / "downloads"
    downloads.mkdir()
    options.add_experimental_option("prefs", {"download.default_directory": str(downloads),
                                              "download.prompt_for_download": False})
    driver = webdriver.Chrome(service=DriverService(str(CHROMEDRIVER)), options=options)
    driver.get(f"http://127.0.0.1:{port}/")
    yield {"driver": driver, "vehicle": vehicle, "heading": heading, "proc": proc, "tmp": tmp,
           "downloads": downloads, "url": f"http://127.0.0.1:{port}/"}
    driver.quit()
    vehicle.stop()
    proc.terminate()
    out = proc.communicate(timeout=10)[0]
    heading.close()
    session.close()
    assert proc.returncode == 0, out


def _text(driver, element_id: str) -> str:
    return driver.find_element(By.ID, element_id).text


def _tab(driver, name: str):
    driver.find_element(By.CSS_SELECTOR, f'#tabs button[data-tab="{name}"]').click()


def _points(driver, plot_id: str, trace: int = 0) -> int:
    """Number of non-null points of one trace of a Plotly plot on the page."""
    return driver.execute_script(
        "const gd = document.getElementById(arguments[0]);"
        "if (!gd.data || !gd.data[arguments[1]]) return 0;"
        "return gd.data[arguments[1]].y.filter((v) => v !== null).length;", plot_id, trace)


def _status_row(driver, service: str) -> str | None:
    """Text of a service's row in the status table (rebuilt every frame: read it at once)."""
    return driver.execute_script(
        "const r = document.querySelector(`#status-table tr[data-service=\"${arguments[0]}\"]`);"
        "return r ? r.innerText : null;", service)


def _badge(driver, panel: str) -> str:
    return driver.find_element(By.CSS_SELECTOR, f'.badge[data-panel="{panel}"]').get_attribute(
        "data-state")


def _shot(world, name: str):
    path = world["tmp"] / f"{name}.png"
    world["driver"].save_screenshot(str(path))
    print(f"screenshot: {path}")


def test_panels_show_published_values_given_live_streams_when_page_loaded(world):
    d = world["driver"]
    wait_for(lambda: _text(d, "link") == "live", what="page connected")
    stub = wait_for(lambda: _status_row(d, "stub"), what="status row of the stub service")
    assert "4242" in stub and "test error" in stub, stub
    wait_for(lambda: _status_row(d, "hmi"), what="the hmi's own status row")
    wait_for(lambda: _points(d, "plot-acc") > 20, what="points in the accelerometer plot")
    wait_for(lambda: _points(d, "plot-gyr") > 20, what="points in the gyro plot")
    # the raw counts come on their own key, whose subscription can match later
    wait_for(lambda: _text(d, "raw-acc").split() == ["3", "-5", "-256"],
             what="raw accelerometer counts")
    assert "mag fresh" in _text(d, "raw-flags")
    assert _badge(d, "acquisition") == "live"
    _shot(world, "acquisition")

    _tab(d, "attitude")
    assert _text(d, "roll-deg") == f"{math.degrees(ROLL_RAD):.2f}"
    assert _text(d, "pitch-deg") == f"{math.degrees(PITCH_RAD):.2f}"
    wait_for(lambda: _points(d, "plot-att") > 20, what="roll history")
    assert d.execute_script("return document.getElementById('plot-3d').data[0].type") == "mesh3d"
    _shot(world, "attitude")
    # A user's model: a binary STL tetrahedron replaces the built-in mesh.
    stl = world["tmp"] / "tetra.stl"
    corners = [(0, 0, 0), (2, 0, 0), (0, 1, 0), (0, 0, 1)]
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    stl.write_bytes(b"tetra".ljust(80) + struct.pack("<I", len(faces)) + b"".join(
        struct.pack("<12fH", 0, 0, 0, *corners[a], *corners[b], *corners[c], 0)
        for a, b, c in faces))
    d.find_element(By.ID, "stl-file").send_keys(str(stl))
    wait_for(lambda: _text(d, "stl-info") == "tetra.stl: 4 triangles", what="STL loaded")
    wait_for(lambda: d.execute_script(
        "return document.getElementById('plot-3d').data[0].i.length") == 4,
        what="the STL mesh drawn")

    _tab(d, "position")
    assert _text(d, "nav-source") == "dr"
    wait_for(lambda: _points(d, "plot-track", 0) > 20, what="nav track")
    wait_for(lambda: _points(d, "plot-track", 1) > 20, what="truth track")
    wait_for(lambda: _points(d, "plot-track", 2) >= 2, what="GPS fixes in N-E")
    _shot(world, "position")

    _tab(d, "gps")
    assert _text(d, "gps-fix") == "GPS" and _text(d, "gps-sats") == "8"
    wait_for(lambda: _points(d, "plot-gps", 0) >= 2, timeout_s=5, what="GPS fixes on the map")
    assert d.execute_script(
        "return document.getElementById('plot-gps').layout.annotations[0].text").endswith("m")
    _shot(world, "gps")

    _tab(d, "test")
    wait_for(lambda: _points(d, "plot-acc-lin") > 20, what="gravity-removed acceleration")
    _shot(world, "test")


def _log_in(d, name: str, password: str):
    d.find_element(By.ID, "login-user").clear()
    d.find_element(By.ID, "login-user").send_keys(name)
    d.find_element(By.ID, "login-password").send_keys(password)
    d.find_element(By.ID, "login").click()


def test_page_is_read_only_and_refuses_writes_given_no_login_when_a_put_is_sent(world):
    d, heading = world["driver"], world["heading"]
    _tab(d, "orientation")
    wait_for(lambda: _text(d, "mode") == "read-only", what="the page saying read-only")
    assert not d.find_element(By.ID, "calib-a-range").is_enabled()
    assert not d.find_element(By.ID, "calib-apply").is_enabled()
    assert d.find_element(By.ID, "calib-who").is_displayed()
    assert not d.find_element(By.ID, "logout").is_displayed()
    assert not d.find_element(By.ID, "swap").is_displayed()  # no swap outside a deployment
    puts = len(heading.puts)
    # What a hand-made page (or the console) could send on this page's WebSocket:
    d.execute_script("send({type: 'calib_put', planar: {a_uT: 9, b_uT: 9, h_uT: 0, k_uT: 0}})")
    wait_for(lambda: "log in as an operator" in _text(d, "login-state"), what="denied shown")
    time.sleep(0.5)
    assert len(heading.puts) == puts, "a read-only page changed the calibration"
    _log_in(d, OPERATOR, "not the password")
    wait_for(lambda: _text(d, "login-state") == "wrong name or password", what="refused login")
    assert _text(d, "mode") == "read-only"
    _shot(world, "read-only")


def test_heading_service_gets_new_planar_calibration_given_page_when_controls_moved(world):
    d, heading = world["driver"], world["heading"]
    _tab(d, "orientation")
    _log_in(d, OPERATOR, PASSWORD)
    wait_for(lambda: _text(d, "mode") == f"operator: {OPERATOR}", what="logged in")
    wait_for(lambda: d.find_element(By.ID, "calib-a-range").is_enabled(), what="controls on")
    wait_for(lambda: heading.gets >= 1, what="a calibration get")
    # the calibration the heading service holds now (a page may have put one already)
    held_a_uT = heading.planar["planar_a_uT"]
    wait_for(lambda: d.find_element(By.ID, "calib-a").get_attribute("value")
             == f"{held_a_uT:.1f}",
             timeout_s=20, what="controls showing the heading service's calibration")
    # Drag the A slider as a person would: the put carries what the page shows.
    slider = d.find_element(By.ID, "calib-a-range")
    ActionChains(d).click_and_hold(slider).move_by_offset(-30, 0).release().perform()
    shown_a_uT = float(d.find_element(By.ID, "calib-a").get_attribute("value"))
    assert shown_a_uT != held_a_uT
    wait_for(lambda: heading.puts and heading.puts[-1]["planar_a_uT"] == shown_a_uT,
             what=f"a put of A = {shown_a_uT}")
    # Type the ellipse's own parameters into the boxes.
    typed = {"calib-a": ELLIPSE_A_UT, "calib-b": ELLIPSE_B_UT, "calib-h": ELLIPSE_H_UT,
             "calib-k": ELLIPSE_K_UT}
    for element_id, value in typed.items():
        d.find_element(By.ID, element_id).send_keys(Keys.CONTROL, "a", Keys.NULL, f"{value}")
    final = {"planar_a_uT": ELLIPSE_A_UT, "planar_b_uT": ELLIPSE_B_UT,
             "planar_h_uT": ELLIPSE_H_UT, "planar_k_uT": ELLIPSE_K_UT}
    wait_for(lambda: heading.puts[-1] == final, what="the put of the typed calibration")
    assert _text(d, "heading-deg") != "–"
    # With the ellipse's own parameters the calibrated field is a circle about 0.
    radius = math.sqrt(ELLIPSE_A_UT * ELLIPSE_B_UT)

    def calibrated_on_circle():
        xy = d.execute_script("const t = document.getElementById('plot-mag').data[1];"
                              "return [t.x.slice(-20), t.y.slice(-20)];")
        r = np.hypot(*np.asarray(xy, dtype=float)) if xy[0] else np.array([0.0])
        return len(xy[0]) == 20 and np.allclose(r, radius, rtol=1e-3)

    wait_for(calibrated_on_circle, what="calibrated points on the circle")
    assert "method planar" in _text(d, "calib-state")
    _shot(world, "orientation")


def test_csv_has_rows_of_the_history_given_live_streams_when_downloaded(world):
    d = world["driver"]
    d.find_element(By.ID, "download").click()
    path = world["downloads"] / f"ins-history-{VID}.csv"
    wait_for(path.is_file, what="the downloaded CSV")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 20
    rolls = [float(r["roll_deg"]) for r in rows if r["roll_deg"]]
    assert rolls and rolls[-1] == pytest.approx(math.degrees(ROLL_RAD))
    assert any(r["gps_lat_deg"] for r in rows) and any(r["pos_n_m"] for r in rows)


def test_panels_say_stale_and_page_keeps_running_given_streams_stop_when_waiting(world):
    d = world["driver"]
    _tab(d, "attitude")
    world["vehicle"].stop()
    wait_for(lambda: _badge(d, "attitude") == "stale", timeout_s=15, what="attitude stale")
    assert "no data for" in d.find_element(By.CSS_SELECTOR,
                                           '.badge[data-panel="attitude"]').text
    assert all(_badge(d, p) == "stale" for p in ("acquisition", "position", "gps"))
    assert _text(d, "link") == "live"  # the HMI itself still runs and sends frames
    assert world["proc"].poll() is None
    _shot(world, "stale")


def _start_router(endpoint: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "services.router", "--router", endpoint],
                            cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert "listening" in proc.stdout.readline()
    return proc


def _start_hmi(endpoint: str, port: int, config: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.hmi", "--config", str(config), "--router", endpoint,
         "--vid", VID, "--http", f"127.0.0.1:{port}"],
        cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    assert "serving" in proc.stdout.readline()
    return proc


def test_page_recovers_given_router_and_hmi_restarted_when_streams_resume(world):
    """Link loss both ways: the bus (router gone) and the page's own link (hmi restarted)."""
    from shared.runtime import BusSettings, open_session

    d, tmp = world["driver"], world["tmp"]
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    port = free_tcp_port()
    config = tmp / "hmi.toml"
    router = _start_router(endpoint)
    hmi = _start_hmi(endpoint, port, config)
    session = open_session(BusSettings(router=endpoint, vid=VID))
    vehicle = Vehicle(session)
    vehicle.start()
    try:
        d.get(f"http://127.0.0.1:{port}/")
        _tab(d, "orientation")  # no heading service on this router: the page says so
        wait_for(lambda: "no reply from the heading service" in _text(d, "calib-state"),
                 what="the missing heading service reported")
        _tab(d, "attitude")
        wait_for(lambda: _badge(d, "attitude") == "live", what="attitude live")
        router.terminate()
        router.wait(timeout=10)
        wait_for(lambda: _badge(d, "attitude") == "stale", timeout_s=5,
                 what="attitude stale without a router")
        assert hmi.poll() is None and _text(d, "link") == "live"
        router = _start_router(endpoint)  # the clients reconnect by themselves
        wait_for(lambda: _badge(d, "attitude") == "live", timeout_s=20,
                 what="attitude live again once the router is back")
        hmi.terminate()
        assert hmi.wait(timeout=10) == 0
        wait_for(lambda: _text(d, "link").startswith("HMI link lost"), timeout_s=5,
                 what="the page saying its link is lost")
        assert _badge(d, "attitude") == "stale"
        _shot(world, "link-lost")
        hmi = _start_hmi(endpoint, port, config)
        wait_for(lambda: _text(d, "link") == "live", timeout_s=15, what="page reconnected")
        wait_for(lambda: _badge(d, "attitude") == "live", what="attitude live after reconnect")
    finally:
        vehicle.stop()
        session.close()
        hmi.terminate()
        hmi.wait(timeout=10)
        router.terminate()
        router.wait(timeout=10)
