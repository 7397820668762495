"""kill -9 of attitude and of dead reckoning while the simulated rover drives and the heli flies.

The real deploy (``deploy/up``, supervisord restarting what dies, free
loopback ports, its own run dir and state files): one deploy per vehicle,
the attitude service killed first, then the navigator, each scored against
the simulator's truth (``tests/restarts.py``).  Targets (issue 11):
roll/pitch within 1 deg 2 s after the restarted attitude's first message and
yaw within 5 deg after 10 s, ``aligned`` only within 3 sigma; ``nav`` back
within 3 s of the restarted service being ready (its session open: the
interpreter's start-up, seconds on a loaded host, is the bench's figure) in
the same origin, its error 10 s later within twice
the error before the kill; rates unchanged, ``t`` strictly increasing, one
source.  The HMI and the recorder are left out: not under test here, they are a
third of the deploy's CPU on a 2-core host (``bench_restart`` runs everything).
"""

from __future__ import annotations

import time

import pytest

from tests.restarts import Deployment, Truth, score_attitude, score_nav

pytestmark = [pytest.mark.timeout(420), pytest.mark.cost_s(165)]

# (scenario, sim time of the attitude kill): rover straight at 2 m/s before
# its first turn (36-41 s) which the navigator's restart then meets; heli at
# the end of its acceleration to 12 m/s (33-41 s), back before its first
# banked turn (44-52 s), the navigator killed in the second one.
CASES = {"rover": 20.0, "heli": 39.5}
ATTITUDE_HORIZON_S = 12.0
NAV_HORIZON_S = 10.0


def _after_back(dep: Deployment, kill: dict, horizon_s: float):
    dep.wait_restarted(kill)
    deadline = time.monotonic() + horizon_s + 2.0
    while time.monotonic() < deadline:
        time.sleep(0.2)


@pytest.mark.parametrize("scenario", sorted(CASES))
def test_back_in_seconds_with_estimates_given_kill_9_of_attitude_then_dr_when_moving(scenario):
    with Deployment(scenario, without=("hmi", "recorder")) as dep:
        dep.wait_sim_time(CASES[scenario])
        att_kill = dep.kill("attitude")
        _after_back(dep, att_kill, ATTITUDE_HORIZON_S)
        nav_kill = dep.kill("dr")
        _after_back(dep, nav_kill, NAV_HORIZON_S)
        truth = Truth(dep.messages("truth/nav"))
        att = score_attitude(dep, att_kill, truth, ATTITUDE_HORIZON_S)
        nav = score_nav(dep, nav_kill, truth, NAV_HORIZON_S)
        counters = {s: dep.messages(f"status/{s}")[-1].get("counters", {})
                    for s in ("attitude", "dr")}
    print(scenario, att, nav)
    assert counters["attitude"].get("state_restored") == 1, counters
    assert counters["dr"].get("state_restored") == 1, counters
    assert att["back"] and nav["back"]
    assert att["tilt_max_deg_from_2_s"] < 1.0, att
    assert att["yaw_max_deg_from_10_s"] < 5.0, att
    assert att["tilt_beyond_3_sigma_share"] <= 0.01, att
    assert att["rate_hz"] == pytest.approx(att["rate_before_hz"], rel=0.15), att
    assert att["t_increasing"]
    # back within 3 s (the interpreter's start-up aside: seconds on a loaded host)
    assert nav["ready_to_back_s"] < 3.0, nav
    assert nav["origin_unchanged"] and nav["origin_rate_hz"] == pytest.approx(1.0, abs=0.3), nav
    assert nav["error_after_10_s_m"] <= 2.0 * nav["error_before_m"], nav
    assert nav["rate_hz"] == pytest.approx(nav["rate_before_hz"], rel=0.15), nav
    assert nav["t_increasing"] and nav["sources_after"] == ["dr"], nav
