"""Robustness benchmark: every estimator over random scenarios, the median AND the worst case.

Run: ``.venv/bin/python -m tests.bench.bench_robust [--seeds N | --quick] [--first S]
[--navigator smoother|dr] [--recordings DIR]``.
Prints a table and writes ``tests/bench/results/robust.json`` (``--quick``:
``robust_quick.json``).

Each seed is one random scenario (``services.sim.compose.make_random_truth``:
a ground or air vehicle anywhere on Earth, turns in place also at start-up,
drives, hard braking, circuits, GPS outages and glitches, magnets near and
attached, board swaps) with the board and receiver drawn across the
datasheets' range (``SensorErrors.draw``).  Its ``imu`` and ``gps`` messages,
as acquisition publishes them, become a recording (``recording``: ``(key,
receive_ns, payload)`` in receive order, the truth keys at 20 Hz included;
``--recordings DIR`` writes each as ``DIR/random_SEED.mcap`` for ``ins
replay``), and ``run_estimators`` runs the estimators on it.

``run_estimators`` is the one place that decides how the estimators see
the messages: the project's offline path (``shared.replay.pipelines`` and
``shared.offline.run_services``: the services' own pipelines built from
the deployed default profile, so attitude with heading aiding and the
profile's declination); dead reckoning is scored with the profile as it
is, the smoother in a second run as after ``deploy/swap nav smoother``
(``--navigator dr``: that run is left out).  The GPS messages come out of
acquisition's own GPS link core, fed the receiver's sentences at 4800 baud.

Figures per seed, then their median and worst over the seeds:

* ``heading_true_rms_deg``: the heading service's true heading against the
  true yaw once it reports calibrated (the deployed profile's declination
  included: it is Quito's, the scenarios are anywhere;
  ``heading_true_rms_all_deg`` over the whole run, whatever the heading
  rests on; ``heading_calibrated_after_s``: when it first says calibrated);
  ``heading_mag_rms_deg``: its magnetic heading against the true yaw less
  the true declination (the calibration alone);
* ``roll_pitch_rms_deg``: attitude's roll and pitch once aligned;
* ``gyro_bias_end_err_deg_s``: |attitude's gyro bias - the true bias| at the end;
* ``smoother_over_gps_rms``: the smoother's horizontal RMS at the fix epochs
  over the raw fixes' own (glitch epochs left out: they flatter the ratio);
* ``outage_worst_m``: the smoother's worst horizontal error in any GPS
  outage, beside ``outage_extrapolation_worst_m`` (the last fix moved on with
  its speed and course: what a user without an IMU gets); ``dr_outage_worst_m``;
* ``dr_stop_err_m``: dead reckoning's worst horizontal error at the end of
  a stop (truth stationary 2 s or more);
* ``standing_motion_dr_cm`` / ``standing_motion_smoother_cm``: the largest
  distance a navigator's published position moves while the truth stands
  still (from the first sample of each stop on; the first second included);
* ``dropped``: inputs the cores dropped.

The worst case counts as much as the median: ``worst_over_median`` is their
ratio for every figure (the issue's target: within 3).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import time
import warnings
from collections import Counter
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from services.acquisition.core_port import GpsPort
from services.acquisition.settings import AcquisitionSettings
from services.sim.nmea import nmea_sentences
from services.sim.player import truth_imu_message, truth_nav_message
from services.sim.scenarios import ALL_SCENARIOS, make_truth
from services.sim.sensors import (
    UTC_START,
    SensorErrors,
    imu_messages,
    simulate_gps,
    simulate_imu,
)
from services.sim.truth import Truth
from shared import keys, messages
from shared.earth import LocalFrame
from shared.frames import wrap_pi
from shared.offline import run_services
from shared.profile import config_doc, load_profile, service_config
from shared.recording import RecordingWriter
from shared.replay import pipelines

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "tests" / "bench" / "results"
VID = "uav0"
GPS_LATENCY_S = 0.05
GPS_BAUD = 4800
TRUTH_RATE_HZ = 20.0


# ---- scenarios and their messages ----------------------------------------------

@dataclass
class Scenario:
    seed: int
    truth: Truth
    errors: SensorErrors
    samples: object  # services.sim.sensors.ImuSamples
    recording: list  # (key, receive_ns, payload) in receive order


def acquired_gps(gps: list[dict], profile: str = "default") -> list[tuple[int, dict]]:
    """``(receive_ns, gps message)`` as acquisition publishes the receiver's
    epochs: its NMEA sentences sent at 4800 baud from ``GPS_LATENCY_S`` after
    each fix, each read when its last byte is in, through acquisition's own
    GPS link core configured from ``profile`` (so ``t`` is what acquisition
    makes of it, and the message leaves with the sentence that completes it)."""
    config = service_config(config_doc(load_profile(profile)), "acquisition",
                            AcquisitionSettings)
    s = config.settings
    port = GpsPort(s.gps_protocol, s.gps_baud, s.gps_uart, s.gps_latency_s,
                   limits=config.limits)
    out, arrival_s, ns = [], 0.0, 0
    for fix in gps:
        arrival_s = max(arrival_s, fix["t"] + GPS_LATENCY_S)
        for line in nmea_sentences(fix):
            data = (line + "\r\n").encode("ascii")
            arrival_s += len(data) * 10.0 / GPS_BAUD
            ns = int(round(arrival_s * 1e9))
            out += [(ns, m) for m in port.feed(data, ns).messages]
    return out + [(ns, m) for m in port.feed(b"", ns, final=True).messages]


def fix_time_s(gps: dict) -> float:
    """Truth time of a ``gps`` message's fix, from its UTC."""
    return (datetime.fromisoformat(gps["utc"]) - UTC_START).total_seconds()


def recording(truth: Truth, samples, gps: list[dict], vid: str = VID) -> list:
    """The scenario as a recording: ``(key, receive_ns, payload)`` of its
    ``imu`` and ``gps`` messages as acquisition publishes them (and
    ``truth/nav``, ``truth/imu`` at 20 Hz), sorted by receive time, ready
    for ``ins replay`` or an offline run."""
    out = []
    for msg in imu_messages(samples, truth):
        out.append((keys.imu(vid), msg["src_ns"], messages.encode("imu", msg)))
    for ns, msg in acquired_gps(gps):
        out.append((keys.gps(vid), ns, messages.encode("gps", msg)))
    every = max(1, int(round(truth.imu_rate_hz / TRUTH_RATE_HZ)))
    for k in range(0, len(truth), every):
        t = float(truth.t_s[k])
        ns = int(round(t * 1e9))
        out.append((keys.truth(vid, "nav"), ns,
                    messages.encode("truth_nav", truth_nav_message(truth, k, t))))
        out.append((keys.truth(vid, "imu"), ns,
                    messages.encode("truth_imu", truth_imu_message(truth, samples, k, t))))
    out.sort(key=lambda r: r[1])  # stable: at equal times imu before gps before truth
    return out


def make_scenario(seed: int, name: str = "random") -> Scenario:
    """Seed's random scenario with its drawn board; or a named scenario
    (``bench``, ``rover``, ``heli``, ...) with the default board, as a baseline."""
    truth = make_truth(name, seed)
    errors = SensorErrors.draw(seed) if name == "random" else SensorErrors()
    samples = simulate_imu(truth, errors, seed)
    gps = simulate_gps(truth, errors, seed)
    return Scenario(seed, truth, errors, samples, recording(truth, samples, gps))


def write_recording(path: Path, records: list):
    """The recording as an MCAP file (``ins replay`` reads it)."""
    with RecordingWriter(path) as w:
        for key, ns, payload in records:
            w.write(key, payload, ns)


# ---- the estimators on the messages ---------------------------------------------

def run_estimators(records: list, navigator: str = "smoother", profile: str = "default",
                   vid: str = VID) -> dict[str, list]:
    """Every estimator on a recording, through the project's offline path
    (``shared.replay.pipelines``: each service's pipeline built as ``deploy/up``
    builds it from ``profile``; ``shared.offline.run_services``: the
    recording's ``imu`` and ``gps`` in receive order, outputs routed as the
    bus routes them).

    Each navigator is scored where it navigates: dead reckoning with the
    profile as it is (attitude, heading, dr), the smoother (``navigator``
    "smoother") in a second run as after ``deploy/swap nav smoother``
    (attitude, heading, smoother; the attitude then takes its velocity).
    ``attitude``, ``heading`` and the dropped reasons come from the
    ``navigator``'s run.

    Returns what each published: ``attitude``, ``heading``, ``nav/dr``,
    ``nav/smoother``, ``diag/{service}``, ``counters/{service}`` and
    ``dropped`` (every service's dropped-input reasons).
    """
    doc = config_doc(load_profile(profile))
    kinds = {keys.imu(vid): "imu", keys.gps(vid): "gps"}
    source = [(kinds[key], messages.decode(kinds[key], payload))
              for key, _, payload in records if key in kinds]
    out: dict[str, list] = {"nav/dr": [], "nav/smoother": [], "dropped": []}
    for nav in ("dr", "smoother") if navigator == "smoother" else ("dr",):
        runs = run_services(pipelines(doc, ["attitude", "heading", nav], nav), source)
        out[f"nav/{nav}"] = runs[nav].of("nav")
        for name, run in runs.items():
            if name == nav or nav == navigator:
                out[f"diag/{name}"] = run.of("diag")
                out[f"counters/{name}"] = run.counters
                out["dropped"] += [f"{name}: {reason}" for reason in run.dropped]
        if nav == navigator:
            out["attitude"] = runs["attitude"].of("attitude")
            out["heading"] = runs["heading"].of("heading")
    return out


# ---- scoring ----------------------------------------------------------------------

def _rms(x) -> float | None:
    x = np.asarray(x, float)
    return float(math.sqrt(np.mean(x * x))) if x.size else None


def _index(truth: Truth, t) -> np.ndarray:
    k = np.round((np.asarray(t, float) - truth.t_s[0]) * truth.imu_rate_hz).astype(np.int64)
    return np.clip(k, 0, len(truth) - 1)


def _still_intervals(truth: Truth, min_s: float) -> list[tuple[int, int]]:
    """(first, last) sample index of each stationary run lasting min_s or more."""
    still = truth.stationary.astype(np.int8)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still, [0]])))
    return [(a, b - 1) for a, b in zip(edges[::2], edges[1::2])
            if (b - a) * truth.dt_s >= min_s]


def _nav_track(truth: Truth, navs: list[dict]):
    """(t (K,), horizontal error (K,) m, pos (K, 3) m in the truth's frame)."""
    navs = [m for m in navs if m.get("lat") is not None]
    if not navs:
        return np.zeros(0), np.zeros(0), np.zeros((0, 3))
    frame = LocalFrame(*truth.origin_deg_m)
    t = np.array([m["t"] for m in navs])
    pos = np.array([frame.to_ned(m["lat"], m["lon"], m["alt"]) for m in navs])
    err = pos - truth.pos_n_m[_index(truth, t)]
    return t, np.hypot(err[:, 0], err[:, 1]), pos


def _in_spans(t, spans) -> np.ndarray:
    t = np.asarray(t, float)
    inside = np.zeros(t.shape, bool)
    for a, b, *_ in spans:
        inside |= (t >= a) & (t < b)
    return inside


def score(sc: Scenario, est: dict) -> dict:
    truth, samples = sc.truth, sc.samples
    yaw = truth.euler_rad[:, 2]
    res: dict = {"seed": sc.seed, "vehicle": truth.vehicle, "duration_s": float(truth.t_s[-1]),
                 "origin_deg_m": list(truth.origin_deg_m),
                 "declination_deg": math.degrees(truth.mag_declination_rad),
                 "dropped": len(est["dropped"]),
                 "dropped_reasons": Counter(r.split(" (")[0][:80]
                                            for r in est["dropped"]).most_common(5)}

    every = [m for m in est["heading"] if m["heading_true"] is not None]
    if every:
        k = _index(truth, [m["t"] for m in every])
        res["heading_true_rms_all_deg"] = math.degrees(_rms(wrap_pi(
            np.array([m["heading_true"] for m in every]) - yaw[k])))
    hdg = [m for m in est["heading"] if m["calibrated"]]
    res["heading_calibrated_after_s"] = hdg[0]["t"] if hdg else None
    if hdg:
        k = _index(truth, [m["t"] for m in hdg])
        true_h = [m["heading_true"] for m in hdg]
        res["heading_true_rms_deg"] = (math.degrees(_rms(wrap_pi(np.array(true_h) - yaw[k])))
                                       if None not in true_h else None)
        mag = np.array([m["heading"] for m in hdg])
        res["heading_mag_rms_deg"] = math.degrees(
            _rms(wrap_pi(mag - (yaw[k] - truth.mag_declination_rad))))
    else:
        res["heading_true_rms_deg"] = res["heading_mag_rms_deg"] = None

    att = [m for m in est["attitude"] if m.get("aligned", True)]
    if att:
        k = _index(truth, [m["t"] for m in att])
        d_roll = wrap_pi(np.array([m["roll"] for m in att]) - truth.euler_rad[k, 0])
        d_pitch = wrap_pi(np.array([m["pitch"] for m in att]) - truth.euler_rad[k, 1])
        res["roll_pitch_rms_deg"] = math.degrees(_rms(np.concatenate([d_roll, d_pitch])))
        last = att[-1]
        true_bias = samples.gyr_bias_b_rad_s + samples.gyr_bias_walk_b_rad_s[_index(truth,
                                                                                   last["t"])]
        res["gyro_bias_end_err_deg_s"] = math.degrees(float(np.linalg.norm(
            np.asarray(last["gyro_bias"]) - true_bias)))
    else:
        res["roll_pitch_rms_deg"] = res["gyro_bias_end_err_deg_s"] = None

    # raw GPS at its fix epochs (and as extrapolated through outages)
    gps = [messages.decode("gps", p) for key, _, p in sc.recording if key == keys.gps(VID)]
    fixes = [m for m in gps if m["fix"] and m["lat"] is not None]
    frame = LocalFrame(*truth.origin_deg_m)
    t_fix = np.array([fix_time_s(m) for m in fixes])
    p_fix = np.array([frame.to_ned(m["lat"], m["lon"], m["alt"]) for m in fixes])
    e_fix = np.hypot(*(p_fix - truth.pos_n_m[_index(truth, t_fix)])[:, :2].T)
    clean = ~_in_spans(t_fix, truth.gps_glitches)

    for name in ("smoother", "dr"):
        t_nav, e_nav, p_nav = _nav_track(truth, est[f"nav/{name}"])
        if not len(t_nav):
            res[f"{name}_published"] = False
            continue
        res[f"{name}_published"] = True
        # at the fix epochs: the nav at the fix's own time (before the fix is used)
        j = np.searchsorted(t_nav, t_fix, side="right") - 1
        ok = clean & (j >= 0)
        if name == "smoother":
            res["smoother_over_gps_rms"] = (_rms(e_nav[j[ok]]) / _rms(e_fix[ok])
                                            if ok.any() else None)
            res["smoother_rms_m"], res["gps_rms_m"] = _rms(e_nav[j[ok]]), _rms(e_fix[ok])
        worst = None
        for a, b in truth.gps_outages:
            inside = (t_nav >= a) & (t_nav < b)
            if inside.any():
                worst = max(worst or 0.0, float(e_nav[inside].max()))
        res[f"{'outage' if name == 'smoother' else 'dr_outage'}_worst_m"] = worst
        stops, moved = [], []
        for a, b in _still_intervals(truth, 2.0 if name == "dr" else 1.0):
            inside = (t_nav >= truth.t_s[a]) & (t_nav <= truth.t_s[b])
            if inside.sum() < 2:
                continue
            stops.append(float(e_nav[inside][-1]))
            p = p_nav[inside]
            moved.append(float(np.linalg.norm(p - p[0], axis=1).max()))
        if name == "dr":
            res["dr_stop_err_m"] = max(stops) if stops else None
        res[f"standing_motion_{name}_cm"] = 100.0 * max(moved) if moved else None

    worst = None  # the last fix moved on with its speed and course, through each outage
    for a, b in truth.gps_outages:
        before = [m for m in fixes if fix_time_s(m) < a]
        if not before:
            continue
        last = before[-1]
        p0 = frame.to_ned(last["lat"], last["lon"], last["alt"])
        v = (last["speed"] or 0.0) * np.array([math.cos(last["course"] or 0.0),
                                               math.sin(last["course"] or 0.0)])
        k = np.flatnonzero((truth.t_s >= a) & (truth.t_s < b))
        guess = p0[:2] + np.outer(truth.t_s[k] - fix_time_s(last), v)
        worst = max(worst or 0.0, float(np.hypot(*(guess - truth.pos_n_m[k, :2]).T).max()))
    res["outage_extrapolation_worst_m"] = worst
    res["outages"] = len(truth.gps_outages)
    return res


FIGURES = ("heading_true_rms_all_deg", "heading_true_rms_deg", "heading_mag_rms_deg",
           "heading_calibrated_after_s", "roll_pitch_rms_deg",
           "gyro_bias_end_err_deg_s", "smoother_over_gps_rms", "outage_worst_m",
           "outage_extrapolation_worst_m", "dr_outage_worst_m", "dr_stop_err_m",
           "standing_motion_dr_cm", "standing_motion_smoother_cm", "dropped")


def summarise(per_seed: list[dict]) -> dict:
    out = {}
    for name in FIGURES:
        vals = [(r[name], r["seed"]) for r in per_seed if r.get(name) is not None]
        if not vals:
            continue
        x = np.array([v for v, _ in vals], float)
        worst_i = int(np.argmax(x))
        med = float(np.median(x))
        out[name] = {"median": med, "worst": float(x[worst_i]), "worst_seed": vals[worst_i][1],
                     "worst_over_median": float(x[worst_i] / med) if med > 0 else None,
                     "seeds": len(vals)}
    for name in ("smoother", "dr"):
        out[f"{name}_published_nothing_seeds"] = [r["seed"] for r in per_seed
                                                  if not r.get(f"{name}_published", True)]
    return out


def run_seed(seed: int, name: str, navigator: str, recordings: Path | None) -> dict:
    """One scenario generated, estimated and scored (a worker's job)."""
    warnings.filterwarnings("ignore", message=".*blackout zone")
    t0 = time.perf_counter()
    sc = make_scenario(seed, name)
    if recordings:
        write_recording(recordings / f"{name}_{seed}.mcap", sc.recording)
    t1 = time.perf_counter()
    est = run_estimators(sc.recording, navigator)
    r = score(sc, est)
    r["segments"] = [s.describe() for s in sc.truth.segments]
    r["generate_s"], r["estimate_s"] = t1 - t0, time.perf_counter() - t1
    return r


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=50)
    p.add_argument("--first", type=int, default=0, help="first seed")
    p.add_argument("--quick", action="store_true", help="5 seeds")
    p.add_argument("--navigator", choices=("smoother", "dr"), default="smoother")
    p.add_argument("--recordings", type=Path, help="write each scenario's recording here")
    p.add_argument("--scenario", choices=ALL_SCENARIOS, default="random",
                   help="another scenario as a baseline (named ones with the default board)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (the host has 2 cores)")
    args = p.parse_args(argv)
    n = 5 if args.quick else args.seeds
    if args.recordings:
        args.recordings.mkdir(parents=True, exist_ok=True)
    seeds = range(args.first, args.first + n)
    jobs = [(seed, args.scenario, args.navigator, args.recordings) for seed in seeds]
    per_seed, t_start = [], time.perf_counter()
    RESULTS.mkdir(parents=True, exist_ok=True)
    name = (f"robust_{args.scenario}_quick.json" if args.quick
            else f"robust_{args.scenario}_{args.navigator}.json")

    def save():  # after every seed: a run stopped early keeps what it measured
        result = {"scenario": args.scenario, "navigator": args.navigator,
                  "seeds": [r["seed"] for r in per_seed],
                  "profile": "deploy/profiles/default.toml", "summary": summarise(per_seed),
                  "per_seed": per_seed, "wall_s": time.perf_counter() - t_start,
                  "load_average_1_min": os.getloadavg()[0], "cpus": os.cpu_count()}
        (RESULTS / name).write_text(json.dumps(result, indent=1) + "\n")

    pool = multiprocessing.get_context("spawn").Pool(args.jobs) if args.jobs > 1 else None
    results = pool.imap(_run_seed_job, jobs) if pool else map(_run_seed_job, jobs)
    for seed, r in zip(seeds, results):
        per_seed.append(r)
        show = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()
                if k in FIGURES or k == "vehicle"}
        print(f"seed {seed}: {show}", flush=True)
        save()
    if pool:
        pool.close()
    summary = summarise(per_seed)
    print(f"\n{'figure':32s} {'median':>10s} {'worst':>10s} {'worst/median':>13s}  worst seed")
    for name in FIGURES:
        if name in summary:
            s = summary[name]
            ratio = "-" if s["worst_over_median"] is None else f"{s['worst_over_median']:.1f}"
            print(f"{name:32s} {s['median']:10.3f} {s['worst']:10.3f} {ratio:>13s}  "
                  f"{s['worst_seed']}")
    for name in ("smoother", "dr"):
        if summary[f"{name}_published_nothing_seeds"]:
            print(f"{name} published no nav on seeds {summary[f'{name}_published_nothing_seeds']}")
    return 0


def _run_seed_job(job) -> dict:
    return run_seed(*job)


if __name__ == "__main__":
    sys.exit(main())
