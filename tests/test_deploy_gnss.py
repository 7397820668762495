"""``deploy/up ubx``: a u-blox receiver end to end with no hardware.

The ubx profile on free ports in its own run dir: the simulator speaks UBX
(NAV-DOP, NAV-PVT at 38400 baud) over a pty, acquisition reads UBX, and the
estimators run on it; a tap in another process sees the receiver's own
figures on ``gps`` and dead reckoning navigating from its fixes.
"""

from __future__ import annotations

import os

import pytest

from tests.conftest import free_tcp_port
from tests.test_deploy import _deploy, _tap

pytestmark = [pytest.mark.timeout(240), pytest.mark.cost_s(30)]


def test_ubx_receiver_runs_end_to_end_given_the_ubx_profile(tmp_path):
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = os.environ | {"INS_RUN_DIR": str(tmp_path / "run")}
    # the HMI and the recorder are not under test here
    up = _deploy(env, "up", "ubx", "--router", router, "--without", "hmi", "--without", "recorder")
    assert up.returncode == 0, up.stdout + up.stderr
    try:
        samples = _tap(env, router, "ins/uav0/**", duration_s=12.0)
    finally:
        _deploy(env, "down")
    gps = [s["msg"] for s in samples if s["key"] == "ins/uav0/gps"]
    nav = [s["msg"] for s in samples if s["key"] == "ins/uav0/nav"]
    assert len(gps) >= 9, len(gps)
    fixed = [g for g in gps if g["fix"] > 0]
    assert fixed and all(g["protocol"] == "ubx" for g in gps)
    for g in fixed:  # the simulated receiver's own error model, as NAV-PVT carries it
        assert (g["h_acc_m"], g["v_acc_m"], g["speed_acc_m_s"]) == (1.53, 3.059, 0.1)
        assert g["hdop"] is not None and g["vdop"] is not None and len(g["vel_ned"]) == 3
    assert nav and {m["source"] for m in nav} == {"dr"}
    # nothing rejected: at most the two links' outage while the simulator made its ptys
    status = {s["key"].rsplit("/", 1)[-1]: s["msg"] for s in samples
              if "/status/" in s["key"]}
    acq = status["acquisition"]
    assert acq["errors"] == 0 or (acq["errors"] <= 2 and "cannot be opened" in acq["last_error"])
