"""Restarts while moving: every estimator killed with ``kill -9`` in the running system.

Run: ``.venv/bin/python -m tests.bench.bench_restart [--scenario rover|heli]...``.
Prints a table and writes ``tests/bench/results/restart.json``.

One ``deploy/up`` per vehicle (the default profile, the simulator's rover or
heli; ``tests/restarts.py``).  In it, one after the other, each service is
killed with SIGKILL and restarted by supervisord, as on the vehicle:
attitude, heading, dead reckoning, then the smoother after ``deploy/swap
nav smoother``.  The estimators with a state file (attitude, dr, smoother)
are killed twice: once as deployed, once with the state file removed just
before the kill, which is what a restart was before the state files (the
reference beside each figure, in the same run; the attitude's last, as what
it leaves behind would be every later kill's start).  Each kill is scored
up to the next one.

Figures per kill: seconds from the kill to the first message of the new
process (``down_s``); attitude: time from that message until roll and pitch
stay within 1 deg (and ``aligned``) and yaw within 5 deg, their largest
errors from 2 s and 10 s on; navigators: the horizontal error before the
kill and 10 s after the restart, whether the origin stayed, the rate.
Measured on a shared, loaded host: down times include the Python start-up.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from tests.restarts import Deployment, Truth, score_attitude, score_heading, score_nav

RESULTS = Path(__file__).resolve().parent / "results"
HORIZON_S = 12.0
START_S = {"rover": 20.0, "heli": 39.5}


def _settle(dep: Deployment, kill: dict, horizon_s: float = HORIZON_S):
    dep.wait_restarted(kill)
    time.sleep(horizon_s + 2.0)


def _kill(dep: Deployment, service: str, without_state: bool = False) -> dict:
    if without_state:
        path = dep.dir / "run" / "state" / f"{service}-uav0-board.json"
        path.unlink(missing_ok=True)  # written every 0.5 s: the kill follows at once
    kill = dep.kill(service)
    kill["state_file"] = not without_state
    _settle(dep, kill)
    return kill


def run_vehicle(scenario: str) -> list[dict]:
    rows = []
    with Deployment(scenario) as dep:
        dep.wait_sim_time(START_S[scenario])
        # the attitude without its state last: what it leaves (degrees of tilt) would
        # be the starting point of every later kill
        kills = [_kill(dep, "attitude"), _kill(dep, "heading"), _kill(dep, "dr"),
                 _kill(dep, "dr", without_state=True)]
        dep.swap("smoother")
        time.sleep(5.0)
        kills += [_kill(dep, "smoother"), _kill(dep, "smoother", without_state=True),
                  _kill(dep, "attitude", without_state=True)]
        truth = Truth(dep.messages("truth/nav"))
        for k, k_next in zip(kills, kills[1:] + [None]):
            k["t_next"] = None if k_next is None else k_next["t_kill"]
        for k in kills:
            service = k["service"]
            if service == "attitude":
                score = score_attitude(dep, k, truth, HORIZON_S)
            elif service == "heading":
                score = score_heading(dep, k, truth)
            else:
                score = score_nav(dep, k, truth)
            rows.append({"scenario": scenario, "service": service,
                         "state_file": k["state_file"], "sim_t_kill_s": k["sim_t_kill_s"],
                         **score})
    return rows


def _f(v, fmt="{:.2f}"):
    return "-" if v is None else fmt.format(v) if isinstance(v, float) else str(v)


def print_table(rows: list[dict]):
    head = (f"{'vehicle':<6} {'service':<9} {'state':<5} {'kill@':>6} {'down':>5} "
            f"{'tilt<1°':>7} {'yaw<5°':>6} {'tilt≥2s':>7} {'yaw≥10s':>7} "
            f"{'err before':>10} {'err +10s':>8} {'origin':>6} {'rate':>5}")
    print(head)
    for r in rows:
        print(f"{r['scenario']:<6} {r['service']:<9} {'yes' if r['state_file'] else 'no':<5} "
              f"{_f(r['sim_t_kill_s'], '{:.0f}'):>6} {_f(r.get('down_s')):>5} "
              f"{_f(r.get('tilt_within_1_deg_after_s')):>7} "
              f"{_f(r.get('yaw_within_5_deg_after_s')):>6} "
              f"{_f(r.get('tilt_max_deg_from_2_s')):>7} {_f(r.get('yaw_max_deg_from_10_s')):>7} "
              f"{_f(r.get('error_before_m')):>10} {_f(r.get('error_after_10_s_m')):>8} "
              f"{_f(r.get('origin_unchanged')):>6} {_f(r.get('rate_hz'), '{:.0f}'):>5}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", action="append", choices=sorted(START_S))
    args = p.parse_args(argv)
    rows = []
    for scenario in args.scenario or sorted(START_S):
        rows += run_vehicle(scenario)
    print_table(rows)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "restart.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
