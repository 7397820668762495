"""MAVLink input benchmark: a 200 Hz flight controller through the deployed system.

Run: ``.venv/bin/python -m tests.bench.bench_mavlink [--seconds S] [--rate-hz HZ]``.
Prints the figures and writes ``tests/bench/results/mavlink.json``.

``deploy/up mavlink`` on free ports in a temporary run dir; this process
plays the flight controller, sending HIGHRES_IMU at the rate (and
GPS_RAW_INT at 5 Hz) from pymavlink's encoder over UDP loopback, and taps
``imu``, ``attitude`` and ``gps`` in the same process
(``tests.test_mavlink.deployed_200hz``).  Figures: samples sent and
received per key, imu seqs missing on the bus, imu samples whose attitude
never came, every service's ``dropped``, and the ``imu`` latency from the
packet's arrival at the service to the tap (ms), on the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
from pathlib import Path

from tests.test_mavlink import deployed_200hz

RESULTS = Path(__file__).resolve().parent / "results" / "mavlink.json"


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--rate-hz", type=float, default=200.0)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        run = deployed_200hz(Path(scratch) / "run", args.seconds, args.rate_hz)
    result = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
              "deployed_highres_imu": run}
    print(json.dumps(result, indent=2))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
