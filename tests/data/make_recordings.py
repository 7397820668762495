"""Make the committed recordings the determinism tests replay (run once; commit the output).

    .venv/bin/python -m tests.data.make_recordings

Each is what the deployed acquisition publishes from the simulated board and
GPS, recorded by the recorder service from the first sample: ``deploy/up``
starts the router, the recorder and acquisition (ports on the run dir's
ptys), then the simulator starts on those ptys, so the recording begins
with the scenario's rest.  Only ``imu``, ``gps`` and ``truth/*`` are kept.

* ``rover_25s.mcap``: the rover, seed 3, its first 25 s (12 s at rest, the
  first leg);
* ``heli_60s.mcap``: the helicopter, seed 1, its first 60 s (rest, rotor
  spin-up, climb, the first circuit).

These are inputs, not golden outputs: the tests compare the live services
with the offline path on them, so a change of an estimator needs no new
recording.  A change of acquisition or the simulator does not either; make
new ones only when the recorded inputs themselves should change (and say why
in the commit).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from shared.recording import RecordingWriter, read_recording
from tests.conftest import REPO, free_tcp_port

HERE = Path(__file__).resolve().parent
RECORDINGS = {"rover_25s.mcap": ("rover", 3, 25.0), "heli_60s.mcap": ("heli", 1, 60.0)}
KEEP = ("imu", "gps", "truth/nav", "truth/imu")

PROFILE = """
[profile]
description = "acquisition and the recorder only (the simulator starts by hand)"
services = ["router", "recorder", "acquisition"]

[bus]
router = "tcp/127.0.0.1:7447"

[recorder]
keyexprs = ["ins/{vid}/imu", "ins/{vid}/gps", "ins/{vid}/truth/**"]
fsync = false
"""


def make(name: str, scenario: str, seed: int, duration_s: float):
    run = Path(tempfile.mkdtemp(prefix="ins-rec-"))
    profile = run / "rec.toml"
    profile.write_text(PROFILE)
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = os.environ | {"INS_RUN_DIR": str(run / "run")}
    subprocess.run([str(REPO / "deploy" / "up"), str(profile), "--router", router],
                   env=env, cwd=REPO, check=True, timeout=180)
    sim = subprocess.Popen(
        [sys.executable, "-m", "services.sim", "--router", router, "--imu-link",
         str(run / "run" / "imu.pty"), "--gps-link", str(run / "run" / "gps.pty"),
         "--scenario", scenario, "--seed", str(seed), "--no-loop"], cwd=REPO, env=env)
    try:
        time.sleep(duration_s + 3.0)
    finally:
        sim.terminate()
        sim.wait(timeout=20)
        subprocess.run([str(REPO / "deploy" / "down")], env=env, cwd=REPO, timeout=120)
    files = sorted((run / "run" / "recordings").glob("*.mcap"))
    records = [r for f in files for r in read_recording(f)]
    t0 = next(ns for key, ns, _ in records if key.endswith("/imu"))
    with RecordingWriter(HERE / name) as out:
        for key, ns, payload in records:
            if key.split("/", 2)[2] in KEEP and t0 <= ns <= t0 + duration_s * 1e9:
                out.write(key, payload, ns)
    print(f"{name}: {scenario} seed {seed}, {duration_s:g} s", file=sys.stderr)


if __name__ == "__main__":
    for name, spec in RECORDINGS.items():
        make(name, *spec)
