"""Replay through the running services: same estimates at any speed, and no change unnoticed.

Interface section 2: services compute from ``t``, never from arrival time,
so a recording replayed faster than real time gives the same estimates.
This test writes a recording of the simulated rover's ``imu`` and ``gps``
(in the order and with the lateness acquisition gives them: a fix arrives
after the IMU samples of its time), replays it with ``ins replay`` into the
attitude, heading and dead-reckoning services over a real router at two
speeds, and checks the outputs agree exactly.  The outputs are then diffed
against the committed golden file ``tests/golden/replay_rover.json``: a
change there is a deliberate act (``INS_UPDATE_GOLDEN=1``, explained in the
commit).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from services.sim.scenarios import make_truth
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from shared import keys, messages
from shared.recording import RecordingWriter
from tests.conftest import REPO, wait_for

pytestmark = pytest.mark.timeout(240)

GOLDEN = REPO / "tests" / "golden" / "replay_rover.json"
DURATION_S = 30.0
GPS_LATENCY_S = 0.15  # NMEA at 4800 baud leaves well after the fix
SERVICES = ("attitude", "heading", "dr")
OUTPUT_KEYS = {"attitude": keys.attitude("uav0"), "heading": keys.heading("uav0"),
               "nav": keys.nav("uav0")}


def write_recording(path: Path):
    truth = make_truth("rover", seed=3, duration_s=DURATION_S)
    errors = SensorErrors()
    imus = imu_messages(simulate_imu(truth, errors, seed=3), truth)
    fixes = simulate_gps(truth, errors, seed=3)
    timed = [(m["t"], keys.imu("uav0"), messages.encode("imu", m)) for m in imus]
    timed += [(m["t"] + GPS_LATENCY_S, keys.gps("uav0"), messages.encode("gps", m))
              for m in fixes]
    timed.sort(key=lambda r: r[0])
    with RecordingWriter(path) as writer:
        for recv_s, key, payload in timed:
            writer.write(key, payload, int(recv_s * 1e9))
    return len(imus)


def run_replay(router: str, session, recording: Path, speed: float, n_imu: int) -> dict:
    """Start the services, replay, collect their outputs; stop them."""
    got = {name: [] for name in OUTPUT_KEYS}
    subs = [session.declare_subscriber(
        key, lambda s, name=name: got[name].append(s.payload.to_bytes()))
        for name, key in OUTPUT_KEYS.items()]
    procs = [subprocess.Popen([sys.executable, "-m", f"services.{name}", "--router", router],
                              cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for name in SERVICES]
    try:
        alive = lambda: {str(r.ok.key_expr).rsplit("/", 1)[-1]  # noqa: E731
                         for r in session.liveliness().get(keys.alive("uav0", "*"))
                         if r.ok is not None}
        wait_for(lambda: set(SERVICES) <= alive(), timeout_s=60, what="services alive")
        time.sleep(0.5)  # their subscriptions have reached the router by then
        subprocess.run([sys.executable, "-m", "shared.cli", "replay", str(recording),
                        "--speed", str(speed), "--router", router], cwd=REPO, check=True,
                       timeout=120, capture_output=True)
        # one attitude per imu sample; nav starts once dead reckoning is initialised
        wait_for(lambda: len(got["attitude"]) >= n_imu, timeout_s=30, what="every attitude")
        last_nav = -1
        while len(got["nav"]) != last_nav:
            last_nav = len(got["nav"])
            time.sleep(0.5)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=15)
        for s in subs:
            s.undeclare()
    kinds = {"attitude": "attitude", "heading": "heading", "nav": "nav"}
    return {name: [messages.decode(kinds[name], b) for b in payloads]
            for name, payloads in got.items()}


def estimates(out: dict) -> dict:
    """The estimates of each output, keyed by their sample time."""
    return {
        "attitude": {round(m["t"], 6): [m["roll"], m["pitch"], m["yaw"]] for m in out["attitude"]},
        "heading": {round(m["t"], 6): [m["heading"]] for m in out["heading"]},
        "nav": {round(m["t"], 6): m["pos_ned"] + m["vel_ned"] for m in out["nav"]},
    }


def test_estimates_are_identical_given_a_recording_when_replayed_at_two_speeds(
        router, session, tmp_path):
    recording = tmp_path / "rover.mcap"
    n_imu = write_recording(recording)
    # Aiding is applied at a point fixed by time stamps as long as it arrives
    # within the services' hold (0.3 s of data): 0.15 s of wall time at 2x,
    # above this host's own stalls (tens of ms, see bench_acquisition; at 3x,
    # 0.1 s, a loaded run of the full suite once saw the attitude service get
    # a heading late: 7e-7 rad apart).
    slow = estimates(run_replay(router, session, recording, 1.0, n_imu))
    fast = estimates(run_replay(router, session, recording, 2.0, n_imu))
    for name in OUTPUT_KEYS:
        assert slow[name].keys() == fast[name].keys(), name
        diff = max(max(abs(a - b) for a, b in zip(slow[name][t], fast[name][t]))
                   for t in slow[name])
        assert diff == 0.0, f"{name} differs between replay speeds by {diff}"

    decimated = {name: {f"{t:.6f}": v for i, (t, v) in enumerate(sorted(slow[name].items()))
                        if i % 50 == 0} for name in OUTPUT_KEYS}
    if os.environ.get("INS_UPDATE_GOLDEN") == "1":
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(decimated, indent=0))
    golden = json.loads(GOLDEN.read_text())
    for name, tol in (("attitude", 1e-9), ("heading", 1e-9), ("nav", 1e-6)):
        assert golden[name].keys() == decimated[name].keys(), name
        g = np.array([golden[name][t] for t in golden[name]])
        d = np.array([decimated[name][t] for t in golden[name]])
        worst = float(np.max(np.abs(g - d)))
        assert worst <= tol, f"{name} moved from the golden output by {worst}"
