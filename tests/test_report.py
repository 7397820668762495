"""ins report on a recording of the deployed default system: one page, no network needed.

The page is checked as text (no external script or link, every expected
plot with data, RMS against the truth) and in a real headless Chromium with
every network request sent to a dead proxy: each plot must draw.
"""

from __future__ import annotations

import base64
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO

pytestmark = [pytest.mark.timeout(300), pytest.mark.cost_s(55)]

PLOTS = ("plot-attitude", "plot-heading", "plot-track", "plot-mag", "plot-innov-attitude",
         "plot-innov-heading", "plot-innov-dr", "plot-services", "plot-latency", "plot-truth")
CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")


@pytest.fixture(scope="module")
def page(default_recording, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report") / "flight.html"
    run = subprocess.run([sys.executable, "-m", "shared.cli", "report", str(default_recording),
                          "-o", str(out)], cwd=REPO, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stdout + run.stderr
    return out


def test_page_needs_nothing_outside_itself_and_holds_every_plot_given_a_recording(page):
    text = page.read_text(encoding="utf-8")
    assert not re.search(r"""<(script|link|img|iframe)[^>]+(src|href)\s*=\s*["']?(https?:)?//""",
                         text, re.I)
    assert not re.search(r"""@import|url\(\s*["']?(https?:)?//""", text, re.I)
    assert "Plotly.newPlot" in text and len(text) > 3_000_000  # plotly.js itself is inline
    for plot in PLOTS:
        assert f'id="{plot}"' in text, plot
    rms = re.search(r'<table id="truth-rms">(.*?)</table>', text, re.S).group(1)
    values = dict(re.findall(r"<tr><td>([^<]+)</td><td>[^<]*</td><td>\d+</td><td>([^<]+)</td>",
                             rms))
    # the deployed rover, 20 s: a tilt well within a degree, dead reckoning within metres
    assert float(values["attitude roll (aligned)"]) < 1.0
    assert float(values["attitude pitch (aligned)"]) < 1.0
    assert float(values["nav horizontal"]) < 10.0 and float(values["GPS horizontal"]) < 10.0
    services = re.search(r'<table id="services">(.*?)</table>', text, re.S).group(1)
    for service in ("acquisition", "attitude", "heading", "dr", "recorder", "sim"):
        assert f"<td>{service}</td>" in services, service


@pytest.mark.skipif(not (CHROMIUM.is_file() and CHROMEDRIVER.is_file()),
                    reason="Debian chromium and chromium-driver are not installed "
                           "(apt-get install -y chromium chromium-driver)")
def test_every_plot_draws_in_a_browser_with_no_network_given_the_page(page, tmp_path):
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
    from selenium.webdriver.chrome.service import Service as DriverService

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    # Every request that would leave the page goes to a port nothing listens on.
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--window-size=1300,900", "--proxy-server=127.0.0.1:9",
                 "--proxy-bypass-list=<-loopback>", f"--user-data-dir={tmp_path / 'chromium'}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=DriverService(str(CHROMEDRIVER)), options=options)
    try:
        driver.get(page.as_uri())
        drawn = driver.execute_script(
            "return arguments[0].map((id) => { const gd = document.getElementById(id);"
            " return [id, !!gd && gd.classList.contains('js-plotly-plot') && !!gd.data"
            " && gd.data.length, gd ? gd.querySelectorAll('svg.main-svg').length : 0]; });",
            list(PLOTS))
        driver.save_screenshot(str(tmp_path / "report.png"))
        print(f"screenshot: {tmp_path / 'report.png'}")
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
    for plot_id, traces, svgs in drawn:
        assert traces and svgs > 0, (plot_id, traces, svgs)
    assert errors == []


def _figure(text: str, div_id: str) -> list[dict]:
    """The traces of a figure of the page, numpy's typed arrays decoded."""
    start = re.search(r'Plotly\.newPlot\(\s*"' + re.escape(div_id) + '"', text).end()
    traces, _ = json.JSONDecoder().raw_decode(text, text.index("[", start))

    def arrays(v):
        if isinstance(v, dict) and set(v) == {"dtype", "bdata"}:
            return np.frombuffer(base64.b64decode(v["bdata"]), dtype=v["dtype"])
        if isinstance(v, dict):
            return {k: arrays(x) for k, x in v.items()}
        return v
    return [arrays(t) for t in traces]


def test_calibrated_field_is_a_centred_circle_of_flat_magnitude_given_a_calibration(tmp_path):
    """A field on a shifted, stretched ellipse and the calibration that undoes it."""
    from shared import keys, messages
    from shared.recording import RecordingWriter
    from shared.report import render

    hard_uT = np.array([12.0, -7.0, 3.0])
    stretch = np.diag([1.4, 0.8, 1.0])
    soft = np.linalg.inv(stretch)
    path = tmp_path / "mag.mcap"
    with RecordingWriter(path) as w:
        for i in range(720):  # two turns, level, 30 uT horizontal, 20 uT down
            t = 100.0 + i * 0.05
            psi = math.radians(i)
            field = np.array([30.0 * math.cos(psi), -30.0 * math.sin(psi), 20.0])
            m = stretch @ field + hard_uT
            w.write(keys.imu("uav0"), messages.encode("imu", messages.make(
                "imu", t=t, src_ns=int(t * 1e9), seq=i, acc=[0.0, 0.0, -9.80665],
                gyr=[0.0, 0.0, 0.0], mag=m.tolist())), int(t * 1e9) + 1000)
        w.write(keys.calib_mag("uav0"), messages.encode("calib_mag", messages.make(
            "calib_mag", t=140.0, src_ns=0, method="ellipsoid", source="auto",
            hard_iron_uT=hard_uT.tolist(), soft_iron=soft.ravel().tolist(), field_uT=36.06,
            inclination=None, planar_a_uT=None, planar_b_uT=None, planar_h_uT=None,
            planar_k_uT=None, planar_angle=None, coverage=1.0, heading_coverage=1.0,
            residual_rms_uT=0.0, cond=1.0, n_samples=720, note=None,
            sensor_id=None)), int(140e9))
    text = render(path)
    traces = {t["name"]: t for t in _figure(text, "plot-mag")}
    raw, cal = traces["raw |m|"]["y"], traces["calibrated |m|"]["y"]
    assert np.ptp(raw) > 10.0  # the ellipse: the raw magnitude swings
    assert np.allclose(cal, math.hypot(30.0, 20.0), atol=1e-9)  # calibrated: flat
    xy = traces["calibrated (ellipsoid)"]
    assert np.allclose(np.hypot(xy["x"], xy["y"]), 30.0, atol=1e-9)  # a circle about 0
