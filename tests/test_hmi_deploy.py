"""The deployed HMI in a real browser: an operator logs in and swaps the navigator.

``deploy/up`` (default profile, free ports, its own run dir) names the
operator and makes its password; Chromium opens the page, is read-only,
logs in with that password and presses "Swap to smoother", which runs
``deploy/swap nav smoother`` of that deployment: the page's nav source
becomes "smoother" and supervisord's smoother runs while dr is stopped.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from tests.conftest import REPO, free_tcp_port, wait_for

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
if not (CHROMIUM.is_file() and CHROMEDRIVER.is_file()):
    pytest.skip("Debian chromium and chromium-driver are not installed "
                "(apt-get install -y chromium chromium-driver)", allow_module_level=True)
webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
from selenium.webdriver.chrome.service import Service as DriverService  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402

pytestmark = [pytest.mark.timeout(300), pytest.mark.cost_s(26)]


def _deploy(env, *args, timeout=180):
    return subprocess.run([str(REPO / "deploy" / args[0]), *args[1:]], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def test_operator_swaps_to_smoother_given_deployed_hmi_when_button_pressed(tmp_path):
    run_dir = tmp_path / "run"
    env = os.environ | {"INS_RUN_DIR": str(run_dir)}
    hmi = f"127.0.0.1:{free_tcp_port()}"
    # the recorder plays no part here (one process less on a loaded host)
    up = _deploy(env, "up", "--router", f"tcp/127.0.0.1:{free_tcp_port()}", "--hmi", hmi,
                 "--without", "recorder")
    assert up.returncode == 0, up.stdout + up.stderr
    password_file = run_dir / "credentials" / "hmi-operator.password"
    assert f"hmi operator operator: password in {password_file}" in up.stdout
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                 "--disable-background-networking", "--window-size=1400,900",
                 f"--user-data-dir={tmp_path / 'chromium'}"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=DriverService(str(CHROMEDRIVER)), options=options)
    try:
        driver.get(f"http://{hmi}/")
        text = lambda i: driver.find_element(By.ID, i).text  # noqa: E731
        driver.find_element(By.CSS_SELECTOR, '#tabs button[data-tab="position"]').click()
        wait_for(lambda: text("nav-source") == "dr", timeout_s=60, what="nav from dr")
        swap_button = driver.find_element(By.CSS_SELECTOR, 'button.swap[data-to="smoother"]')
        assert text("mode") == "read-only" and not swap_button.is_enabled()
        driver.find_element(By.ID, "login-user").send_keys("operator")
        driver.find_element(By.ID, "login-password").send_keys(
            password_file.read_text().strip())
        driver.find_element(By.ID, "login").click()
        wait_for(lambda: text("mode") == "operator: operator", what="logged in")
        assert not driver.find_element(By.ID, "login-form").is_displayed()
        assert driver.find_element(By.ID, "logout").is_displayed()
        swap_button = driver.find_element(By.CSS_SELECTOR, 'button.swap[data-to="smoother"]')
        wait_for(swap_button.is_enabled, what="the swap button enabled")
        swap_button.click()
        # on a loaded host a frame may come only once the swap is over
        wait_for(lambda: text("swap-state").startswith(("swapping", "nav swapped")),
                 timeout_s=60, what="swap running")
        wait_for(lambda: text("swap-state") == "nav swapped to smoother", timeout_s=120,
                 what="the swap done")
        wait_for(lambda: text("nav-source") == "smoother", what="nav from the smoother")
        driver.save_screenshot(str(tmp_path / "swapped.png"))
        status = subprocess.run([str(REPO / ".venv" / "bin" / "supervisorctl"), "-c",
                                 str(run_dir / "supervisord.conf"), "status", "dr", "smoother"],
                                capture_output=True, text=True, timeout=60).stdout
        states = {w[0]: w[1] for w in map(str.split, status.splitlines()) if len(w) > 1}
        assert states == {"dr": "STOPPED", "smoother": "RUNNING"}, status
    finally:
        driver.quit()
        _deploy(env, "down")
