"""ins report on a recording of the deployed default system: one page, no network needed.

The page is checked as text (no external script or link, every expected
plot with data, RMS against the truth) and in a real headless Chromium with
every network request sent to a dead proxy: each plot must draw.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

pytestmark = pytest.mark.timeout(300)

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
