"""GPS time benchmark: ``gps.t`` against the fix time the simulator knows.

Run: ``.venv/bin/python -m tests.bench.bench_gps_time [--seconds S]``.
Prints the figures and writes ``tests/bench/results/gps_time.json``.

The simulated receiver (``services.sim.player``) on a real pty pair, its
bytes paced as a UART sends them, the acquisition service process reading
it with the default profile's ``gps_latency_s`` (0.05 s, the simulated
receiver's), a real router (``tests.test_gps_time.play_and_acquire``):
NMEA at 4800 baud, UBX at 38400, both on one link at 38400.  Per run:
``gps.t`` minus the fix's true host time, median and worst over the fixes
from the 4th on (the fit needs a few) and the first three; side by side,
what a user without the mapping gets: the arrival of the fix's first
message (``src_ns``, what ``gps.t`` was before), and the ratio.  Measured
on a shared host: a loaded host delays reads, which the mapping absorbs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from shared.runtime import BusSettings, open_session
from tests.conftest import REPO, free_tcp_port
from tests.test_gps_time import play_and_acquire, truth_time_s

RESULTS = Path(__file__).resolve().parent / "results" / "gps_time.json"
RUNS = (("nmea", 4800), ("ubx", 38400), ("auto", 38400))


def figures(got: list[dict], start_s: float) -> dict:
    true_s = np.array([start_s + truth_time_s(m) for m in got])
    err_ms = (np.array([m["t"] for m in got]) - true_s) * 1e3
    arrival_ms = (np.array([m["src_ns"] * 1e-9 for m in got]) - true_s) * 1e3
    settled = err_ms[3:]
    return {"fixes": len(got),
            "t_minus_fix_ms": {"median": float(np.median(settled)),
                               "worst": float(settled[np.argmax(np.abs(settled))]),
                               "first_three": [float(e) for e in err_ms[:3]]},
            "arrival_minus_fix_ms": {"median": float(np.median(arrival_ms)),
                                     "worst": float(arrival_ms.max())},
            "ratio_median": float(np.median(np.abs(settled)) / np.median(arrival_ms))}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="per protocol")
    args = p.parse_args()
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "services.router", "--router", router],
                            cwd=REPO, stdout=subprocess.PIPE, text=True)
    proc.stdout.readline()
    session = open_session(BusSettings(router=router))
    result = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
              "seconds": args.seconds}
    try:
        for protocol, baud in RUNS:
            with tempfile.TemporaryDirectory() as scratch:
                got, start_s = play_and_acquire(Path(scratch), router, session, protocol, baud,
                                                args.seconds)
            result[f"{protocol}_{baud}"] = figures(got, start_s)
    finally:
        session.close()
        proc.terminate()
        proc.wait(timeout=10)
    print(json.dumps(result, indent=2))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
