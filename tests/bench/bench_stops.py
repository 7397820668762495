"""Stops benchmark: how far dead reckoning's published position moves while the vehicle stands.

Run: ``.venv/bin/python -m tests.bench.bench_stops [--seeds N] [--first S] [--draw-errors]``.
Prints a table and writes ``tests/bench/results/stops.json``.

Each seed is ``services.sim.compose.brake_truth``: a ground vehicle braking
hard (0.6-0.8 g) five times, from 2, 3, 4, 5 m/s and a drawn 2-5 m/s, to a
standstill of 5 s (``Truth.stationary`` exactly then), with the default
board's errors (``--draw-errors``: drawn across the datasheets' range per
seed, ``SensorErrors.draw``) and the receiver's NMEA through
acquisition's own GPS link core (``tests.bench.bench_robust.recording``).
The deployed default profile's attitude, heading and dr run on it through
the project's offline path (``shared.replay.pipelines``,
``shared.offline.run_services``), twice: as deployed (``stop_hold`` on:
``services.dr.hold``) and with ``[dr] stop_hold = false`` (the same
detector and filter, the published position not held: what ran before).

Figures per seed, then their median and worst over the seeds:

* ``standing_cm``: the largest distance the published position moves from
  its first sample in a standstill (truth stationary 2 s or more; the first
  second included), over every standstill;
* ``stop_err_m``: the horizontal error at the end of the worst standstill;
* ``moving_rms_m``: horizontal RMS error while the truth moves (a hold must
  not cost accuracy on the move);
* ``max_unexplained_step_cm``: the largest step of the published position
  beyond what its published velocity explains (``|dp - v dt|``) while the
  vehicle stands (``..._near_cm``: also within 1 s before and after: the
  corrections of the braking and of the start, which no hold changes).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import time
import warnings
from pathlib import Path

import numpy as np

from services.sim.compose import brake_truth
from services.sim.sensors import SensorErrors, simulate_gps, simulate_imu
from services.sim.truth import Truth
from shared import keys, messages
from shared.earth import LocalFrame
from shared.offline import run_services
from shared.profile import config_doc, load_profile
from shared.replay import pipelines
from tests.bench.bench_robust import VID, recording

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "tests" / "bench" / "results"
MIN_STOP_S = 2.0
FIGURES = ("standing_cm", "stop_err_m", "moving_rms_m", "max_unexplained_step_cm",
           "max_unexplained_step_near_cm")


def brake_sources(seed: int, draw_errors: bool = False) -> tuple[Truth, list]:
    """(truth, ``(kind, msg)`` of its ``imu`` and ``gps`` as acquisition publishes them)."""
    truth = brake_truth(seed)
    errors = SensorErrors.draw(seed) if draw_errors else SensorErrors()
    samples = simulate_imu(truth, errors, seed)
    records = recording(truth, samples, simulate_gps(truth, errors, seed))
    kinds = {keys.imu(VID): "imu", keys.gps(VID): "gps"}
    return truth, [(kinds[key], messages.decode(kinds[key], payload))
                   for key, _, payload in records if key in kinds]


def run_dr(sources: list, stop_hold: bool = True) -> list[dict]:
    """dr's ``nav`` under the deployed default profile (``stop_hold`` as given)."""
    doc = config_doc(load_profile("default"))
    doc.setdefault("dr", {})["stop_hold"] = stop_hold
    runs = run_services(pipelines(doc, ["attitude", "heading", "dr"], "dr"), sources)
    return runs["dr"].of("nav")


def standstills(truth: Truth, min_s: float = MIN_STOP_S) -> list[tuple[float, float]]:
    """(first, last) time of each standstill lasting ``min_s`` or more."""
    still = truth.stationary.astype(np.int8)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still, [0]])))
    return [(float(truth.t_s[a]), float(truth.t_s[b - 1])) for a, b in zip(edges[::2], edges[1::2])
            if (b - a) * truth.dt_s >= min_s]


def score(truth: Truth, navs: list[dict]) -> dict:
    """The figures of one run (module docstring)."""
    navs = [m for m in navs if m["lat"] is not None]
    frame = LocalFrame(*truth.origin_deg_m)
    t = np.array([m["t"] for m in navs])
    pos = np.array([frame.to_ned(m["lat"], m["lon"], m["alt"]) for m in navs])
    vel = np.array([m["vel_ned"] for m in navs])
    k = np.clip(np.round((t - truth.t_s[0]) * truth.imu_rate_hz).astype(int), 0, len(truth) - 1)
    err = np.hypot(*(pos - truth.pos_n_m[k])[:, :2].T)
    standing, stop_err = [], []
    near, still = np.zeros(len(t), bool), np.zeros(len(t), bool)
    for a, b in standstills(truth):
        inside = (t >= a) & (t <= b)
        p = pos[inside]
        standing.append(100.0 * float(np.linalg.norm(p - p[0], axis=1).max()))
        stop_err.append(float(err[inside][-1]))
        near |= (t >= a - 1.0) & (t <= b + 1.0)
        still |= inside
    step = np.diff(pos, axis=0) - 0.5 * (vel[1:] + vel[:-1]) * np.diff(t)[:, None]
    unexplained = np.linalg.norm(step, axis=1)
    moving = ~truth.stationary[k]
    return {"standing_cm": max(standing), "standing_each_cm": standing,
            "stop_err_m": max(stop_err),
            "moving_rms_m": math.sqrt(float(np.mean(err[moving] ** 2))),
            "max_unexplained_step_cm": 100.0 * float(unexplained[still[1:] & still[:-1]].max()),
            "max_unexplained_step_near_cm": 100.0 * float(unexplained[near[1:]].max()),
            "t_increasing": bool(np.all(np.diff(t) > 0))}


def summarise(per_seed: list[dict], key: str) -> dict:
    out = {}
    for name in FIGURES:
        x = np.array([r[key][name] for r in per_seed])
        out[name] = {"median": float(np.median(x)), "worst": float(x.max()),
                     "worst_seed": per_seed[int(np.argmax(x))]["seed"]}
    return out


def run_seed(job: tuple[int, bool]) -> dict:
    """One seed, held and unheld (a worker's job)."""
    warnings.filterwarnings("ignore", message=".*blackout zone")
    seed, draw_errors = job
    truth, sources = brake_sources(seed, draw_errors)
    return {"seed": seed, "held": score(truth, run_dr(sources, True)),
            "unheld": score(truth, run_dr(sources, False))}


def save(per_seed: list[dict], draw_errors: bool, t0: float):
    """The summary so far, written after every seed (a run stopped early keeps it)."""
    held, unheld = summarise(per_seed, "held"), summarise(per_seed, "unheld")
    ratio = {name: {stat: (held[name][stat] / unheld[name][stat] if unheld[name][stat] else None)
                    for stat in ("median", "worst")} for name in FIGURES}
    result = {"scenario": "brake", "profile": "deploy/profiles/default.toml",
              "board": "drawn per seed" if draw_errors else "default",
              "seeds": [r["seed"] for r in per_seed], "held": held,
              "unheld (stop_hold = false)": unheld, "held_over_unheld": ratio,
              "target_standing_cm": 5.0,
              "every_seed_below_target": all(r["held"]["standing_cm"] < 5.0 for r in per_seed),
              "per_seed": per_seed, "wall_s": time.perf_counter() - t0}
    RESULTS.mkdir(parents=True, exist_ok=True)
    name = "stops_drawn_errors.json" if draw_errors else "stops.json"
    (RESULTS / name).write_text(json.dumps(result, indent=1) + "\n")
    return held, unheld, ratio


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--draw-errors", action="store_true", help="board errors drawn per seed")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (the host has 2 cores)")
    args = p.parse_args(argv)
    per_seed, t0 = [], time.perf_counter()
    print(f"{'seed':>4} {'held cm':>8} {'unheld cm':>9} {'held stop m':>11} "
          f"{'unheld stop m':>13} {'held rms m':>10} {'unheld rms m':>12}")
    jobs = [(seed, args.draw_errors) for seed in range(args.first, args.first + args.seeds)]
    with multiprocessing.Pool(args.jobs) as pool:
        for r in pool.imap(run_seed, jobs):
            per_seed.append(r)
            h, u = r["held"], r["unheld"]
            print(f"{r['seed']:4d} {h['standing_cm']:8.2f} {u['standing_cm']:9.2f} "
                  f"{h['stop_err_m']:11.2f} {u['stop_err_m']:13.2f} {h['moving_rms_m']:10.2f} "
                  f"{u['moving_rms_m']:12.2f}", flush=True)
            held, unheld, ratio = save(per_seed, args.draw_errors, t0)
    print()
    for name in FIGURES:
        print(f"{name:28s} held median {held[name]['median']:7.3f} worst "
              f"{held[name]['worst']:7.3f} | unheld median {unheld[name]['median']:7.3f} worst "
              f"{unheld[name]['worst']:7.3f} | ratio {ratio[name]['median']:.3f} / "
              f"{ratio[name]['worst']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
