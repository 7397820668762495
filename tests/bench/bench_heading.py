"""Heading benchmark: the deployed compass after calibration, its fallback, cost, and BROAD.

Run: ``.venv/bin/python -m tests.bench.bench_heading [--seeds N] [--quick] [--part sim|broad]``.
Prints the figures and writes ``tests/bench/results/heading.json`` (simulated)
and ``tests/bench/results/broad.json`` (BROAD).

The path (what the deployed system runs)
    Settings, input schedule and limits of the ``default`` profile
    (``shared.profile``, ``tests.helpers.deployed_pipelines``); the heading
    and attitude services run together through ``shared.offline.run_services``
    as the bus routes them: heading takes the attitude service's own output
    (roll, pitch, gyro bias) and the attitude service fuses heading's
    (``heading_aiding = true`` in the profile).  Simulated ``imu`` and
    ``gps`` arrive as the deployed acquisition publishes them
    (``tests.helpers.sim_arrivals``: a fix 0.30 s after its time).  Nothing
    feeds a core directly.

Simulated (services.sim, default sensor errors: hard iron up to +-15 uT per
axis, soft iron 1 +- 0.10 diagonal, +-0.05 off-diagonal, 0.3 uT noise,
75 Hz fresh mag; the declination and the field's strength are the World
Magnetic Model's at the GPS position, as the service finds them), several
seeds; RMS error (deg) of the service's ``heading_true`` against the true
yaw over the scored window:

* bench (tilts and turns, the pattern twice: the first pass calibrates, the
  second is scored); rover (flat turns only, three loops: the first 60 %
  calibrates, the rest is scored);
* ``deployed``: the default profile as is (online automatic calibration);
* changed settings, named in ``VARIANTS`` (and in the JSON, ``deviations``)
  with why: ``uncalibrated`` (``auto_calibrate = false``, no calibration:
  what the compass gives raw); the offline fits held fixed
  (``auto_calibrate = false`` and the fit put in force from the start):
  ``ellipsoid_down`` (our fit, with the attitude's down direction),
  ``ellipsoid_no_down``, and what a user would pick instead: a plain
  least-squares ``sphere`` fit and per-axis ``minmax`` (hard iron only), and
  the thesis's ``planar`` fit.  The fits use the samples the service keeps
  (its ``calib_sample_period_s`` and ``calib_min_step_rad``) before the
  scored window, roll and pitch from the attitude service's output of the
  deployed run, and the local field's strength (the model's, which the
  service also uses);
* rover with no magnetometer at all (``mag`` nil in every ``imu``): the
  GPS-course fallback of the deployed settings, scored while moving faster
  than ``gps_min_speed_m_s`` and over the whole scored window.

Cost: CPU time of this process (``time.process_time``) per IMU sample pushed
through the heading service's pipeline (``shared.offline.run_core`` isolates
it, fed the attitude service's messages of the deployed run), beside the
plain tilt-compensated compass formula of the same messages (what a user
writes first), timed the same way; mean and p99.

BROAD (the ten trials in ``../shared/data/broad``, ``tests.broad``: frames
converted once at the edge, BROAD's own error metrics): the deployed
attitude and heading services (``shared.replay.pipelines`` over the default
profile, routed as on the bus by ``shared.offline.run_services``; dead
reckoning left out, ``BROAD_SERVICES`` says why), each trial's imu in its
order: inclination and heading RMSE of the attitude service's ``q`` (the
system's orientation, its yaw aided by the heading service) and the RMSE of
the heading service's ``heading``, beside the published Madgwick (BROAD's
one parameter set for all trials, ``tests.broad.published``) and ``ahrs``
Madgwick MARG (defaults, raw data, started from the first sample's
accelerometer and compass) fed the same messages.  BROAD has no GPS, so the
heading service knows no declination (``heading_true`` nil) and the
attitude service fuses the magnetic heading, once it is trusted (a
calibrated compass): BROAD's truth is referenced to magnetic north too.
Two configurations (``BROAD_CONFIGS``):

* ``deployed``: the default profile as is (``acc_level_at_rest`` takes the
  start pose as level; the compass is trusted only once the service has
  calibrated it, which needs 80 % of the headings turned through);
* ``rig``: the default profile with what describes BROAD's rig, not tuned
  to it: ``[attitude] acc_level_at_rest = false`` (its trials do not start
  level) and the magnetometer's calibration loaded as a saved one (the data
  set's sensor comes calibrated: no hard or soft iron, the field strength
  it reads at rest in the first 2 s), checked by the service against the
  live field before use, as every saved calibration is.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from ahrs.filters import Madgwick

from services import heading
from services.heading.calib import fit_ellipsoid, fit_minmax, fit_planar, fit_sphere
from services.heading.core import HeadingCore, down_b, tilt_compensated_heading
from services.sim.scenarios import make_truth
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from shared import frames
from shared.offline import merge_by_time, run_core, run_services
from shared.pipeline import Pipeline
from shared.profile import DEFAULT_PROFILE, config_doc, deployed, load_profile
from shared.replay import pipelines
from tests import broad
from tests.conftest import DATA
from tests.helpers import SIM_GPS_ARRIVAL_S, deployed_pipelines, sim_arrivals

REPO = Path(__file__).resolve().parents[2]
RESULTS = Path(__file__).resolve().parent / "results" / "heading.json"
RESULTS_BROAD = RESULTS.parent / "broad.json"
BROAD = DATA / "broad"
DEPLOYED = deployed("heading", heading.SETTINGS)
FLU = np.diag([1.0, -1.0, -1.0])

FITS = ("ellipsoid_down", "ellipsoid_no_down", "sphere", "minmax", "planar")
VARIANTS = {
    "uncalibrated": ({"auto_calibrate": False},
                     "no calibration at all: what the compass gives raw"),
    **{name: ({"auto_calibrate": False},
              f"the offline {name} fit of the samples the service keeps, held fixed from the "
              "start: " + ("our fit" if name.startswith("ellipsoid")
                           else "the thesis's planar fit" if name == "planar"
                           else "what a user would pick instead"))
       for name in FITS},
}
BROAD_CONFIGS = {
    "deployed": ({}, False, "the default profile as is"),
    "rig": ({"attitude": {"acc_level_at_rest": False}}, True,
            "what describes BROAD's rig, not tuned to it: its trials do not start level "
            "(acc_level_at_rest false, the setting's documented use), and its magnetometer "
            "comes calibrated (the data set's sensor): the calibration file of the sensor as "
            "it is (no hard or soft iron) with the field strength it reads at rest in the "
            "trial's first 2 s, loaded as a saved calibration (checked against the live field "
            "before use)"),
}
BROAD_SERVICES = ("attitude", "heading")
"""Dead reckoning, also in the default profile, is left out of the BROAD runs: with
no GPS its ``nav`` changes neither the attitude nor the heading service's output (on
trial 07's first 40 s both are message for message the same with and without it,
``tests/test_live_equals_offline.py`` runs it too) and it costs seven times the two."""


# ---- helpers ------------------------------------------------------------------

def rms_deg(err_rad) -> float:
    err = np.asarray(err_rad)
    return float(np.degrees(np.sqrt(np.mean(err * err)))) if err.size else float("nan")


def heading_errors(headings, truth, t_from, select=None):
    """heading_true minus the true yaw (rad) of the messages from t_from on (a message
    without ``heading_true``, before the first fix, counts as missing)."""
    err = []
    for h in headings:
        if h["t"] < t_from or h["heading_true"] is None:
            continue
        i = int(round((h["t"] - truth.t_s[0]) * truth.imu_rate_hz))
        if select is None or select[i]:
            err.append(frames.wrap_pi(h["heading_true"] - truth.euler_rad[i, 2]))
    return np.array(err)


def kept_samples(arrivals, attitudes, t_end, s):
    """The service's sample decimation (its settings) over t < t_end: raw field, down."""
    att_of = {a["seq"]: a for a in attitudes}
    mag, down, last_t, last_u = [], [], -math.inf, None
    for kind, m in arrivals:
        if kind != "imu" or m["mag"] is None:
            continue
        if m["t"] >= t_end:
            break
        att = att_of.get(m["seq"])
        if att is None or not att["aligned"]:
            continue
        raw = np.array(m["mag"])
        u = raw / np.linalg.norm(raw)
        if m["t"] - last_t < s.calib_sample_period_s or (
                last_u is not None and u @ last_u > math.cos(s.calib_min_step_rad)):
            continue
        mag.append(raw)
        down.append(down_b(att["roll"], att["pitch"]))
        last_t, last_u = m["t"], u
    return np.array(mag), np.array(down)


def offline_fit(name, mag, down, field_uT):
    if name == "ellipsoid_down":
        return fit_ellipsoid(mag, down, field_uT)
    if name == "ellipsoid_no_down":
        return fit_ellipsoid(mag, None, field_uT)
    if name == "planar":
        return fit_planar(mag)
    return {"sphere": fit_sphere, "minmax": fit_minmax}[name](mag, field_uT)


def run_pair(arrivals, overrides=None, calibration=None):
    """Attitude and heading as deployed (heading's table updated with ``overrides``,
    ``calibration`` in force from the start); their runs."""
    pipes = deployed_pipelines(("attitude", "heading"), overrides={"heading": overrides or {}})
    if calibration is not None:
        cfg = deployed("heading", heading.SETTINGS, **(overrides or {}))
        pipes["heading"] = Pipeline(HeadingCore(cfg.settings, calibration), cfg.schedule,
                                    cfg.limits)
    return run_services(pipes, arrivals)


# ---- simulated scenarios ----------------------------------------------------------

def sim_case(scenario, seed, duration_s, calib_fraction, gps_fallback=False):
    truth = make_truth(scenario, seed=seed, duration_s=duration_s)
    errors = SensorErrors()
    imu = simulate_imu(truth, errors, seed=seed)
    msgs = imu_messages(imu, truth)
    gps = simulate_gps(truth, errors, seed=seed)
    arrivals = sim_arrivals(msgs, gps)
    t_eval = float(truth.t_s[-1]) * calib_fraction
    res = {"iron": {"hard_iron_uT": imu.mag_hard_iron_b_uT.tolist(),
                    "soft_iron": imu.mag_soft_iron.ravel().tolist()}, "t_eval_s": t_eval}
    runs = run_pair(arrivals)
    heads = runs["heading"].of("heading")
    res["deployed"] = rms_deg(heading_errors(heads, truth, t_eval))
    res["deployed_calibrated_at_s"] = next((h["t"] - truth.t_s[0] for h in heads
                                            if h["calibrated"]), None)
    res["deployed_calibrations"] = [{"t_s": c["t"] - truth.t_s[0], "method": c["method"]}
                                    for c in runs["heading"].of("calib_mag")]
    attitudes = runs["attitude"].of("attitude")
    res["cost_us_per_sample"] = cost(msgs, gps, attitudes)
    res["uncalibrated"] = rms_deg(heading_errors(
        run_pair(arrivals, VARIANTS["uncalibrated"][0])["heading"].of("heading"), truth, t_eval))
    mag, down = kept_samples(arrivals, attitudes, t_eval, DEPLOYED.settings)
    res["kept_samples"] = len(mag)
    for name in FITS:
        cal = offline_fit(name, mag, down, float(np.linalg.norm(truth.mag_n_uT)))
        run = run_pair(arrivals, VARIANTS[name][0], cal)
        res[name] = rms_deg(heading_errors(run["heading"].of("heading"), truth, t_eval))
        if name.startswith("ellipsoid"):
            res[name + "_quality"] = {"coverage": cal.quality.coverage,
                                      "heading_coverage": cal.quality.heading_coverage,
                                      "residual_rms_uT": cal.quality.residual_rms_uT,
                                      "cond": cal.quality.cond}
    if gps_fallback:
        no_mag = sim_arrivals([m | {"mag": None} for m in msgs], gps)
        heads = run_pair(no_mag)["heading"].of("heading")
        speed = np.linalg.norm(truth.vel_n_m_s[:, :2], axis=1)
        res["gps_course_moving"] = rms_deg(heading_errors(
            heads, truth, t_eval, select=speed > DEPLOYED.settings.gps_min_speed_m_s))
        res["gps_course_all"] = rms_deg(heading_errors(heads, truth, t_eval))
        res["gps_course_sources"] = sorted({h["heading_source"] for h in heads})
    return res


def cost(imu, gps, attitudes) -> dict:
    """CPU us per IMU sample: the heading pipeline alone, and the plain compass formula."""
    arrivals = merge_by_time({"gps": SIM_GPS_ARRIVAL_S}, imu=imu, attitude=attitudes, gps=gps)
    cpu_s = []
    run_core(heading.make_core(DEPLOYED.settings), arrivals, DEPLOYED.schedule, DEPLOYED.limits,
             cpu_s=cpu_s)
    att_of = {a["seq"]: a for a in attitudes}
    plain_s = []
    for m in imu:
        a = att_of.get(m["seq"])
        if m["mag"] is None or a is None:
            continue
        start = time.process_time()
        tilt_compensated_heading(m["mag"], a["roll"], a["pitch"])
        plain_s.append(time.process_time() - start)
    ours, plain = 1e6 * np.array(cpu_s), 1e6 * np.array(plain_s)
    return {"heading_service_mean": float(ours.mean()),
            "heading_service_p99": float(np.percentile(ours, 99)),
            "plain_compass_mean": float(plain.mean()),
            "ratio_service_over_plain": float(ours.mean() / plain.mean())}


# ---- BROAD --------------------------------------------------------------------

def ahrs_madgwick_marg(trial) -> list[dict]:
    """ahrs Madgwick MARG (defaults) on the trial's imu messages, started from the
    first sample's accelerometer and compass; attitude-like dicts with ``t`` and
    ``q`` (body FRD to NED, magnetic north)."""
    first = trial.imu[0]
    roll, pitch = frames.level_from_specific_force(first["acc"])
    yaw = tilt_compensated_heading(first["mag"], roll, pitch)
    q = frames.dcm_to_quat(FLU @ frames.euler_to_dcm(roll, pitch, yaw) @ FLU)
    flt = Madgwick(frequency=trial.fs_hz)
    out = [{"t": first["t"], "q": frames.dcm_to_quat(FLU @ frames.quat_to_dcm(q) @ FLU)}]
    for prev, m in zip(trial.imu, trial.imu[1:]):
        q = flt.updateMARG(q, FLU @ np.array(m["gyr"]), FLU @ np.array(m["acc"]),
                           FLU @ np.array(m["mag"]), dt=m["t"] - prev["t"])
        out.append({"t": m["t"], "q": frames.dcm_to_quat(FLU @ frames.quat_to_dcm(q) @ FLU)})
    return out


def sensor_calibration_file(trial, path: Path) -> Path:
    """A saved calibration of the sensor as it is: no hard or soft iron, the field
    strength it reads at rest in the trial's first 2 s."""
    rest = trial.imu[:int(2.0 * trial.fs_hz)]
    field_uT = float(np.median([np.linalg.norm(m["mag"]) for m in rest]))
    path.write_text(json.dumps({"method": "manual", "hard_iron_uT": [0.0, 0.0, 0.0],
                                "soft_iron": np.eye(3).ravel().tolist(), "field_uT": field_uT}))
    return path


def broad_pipelines(overrides: dict, calib_file: Path | None):
    doc = config_doc(load_profile(DEFAULT_PROFILE))
    for name, table in overrides.items():
        doc.setdefault(name, {}).update(table)
    return pipelines(doc, list(BROAD_SERVICES), None,
                     heading_calib=None if calib_file is None else str(calib_file))


def broad_trial(name, configs):
    trial = broad.load(BROAD, name)
    arrivals = [("imu", m) for m in trial.imu]
    res = {"samples": len(trial.imu), "scored": int(trial.scored.sum()), "rate_hz": trial.fs_hz,
           "madgwick_published": broad.published(BROAD)[name]}
    with tempfile.TemporaryDirectory() as tmp:
        calib_file = sensor_calibration_file(trial, Path(tmp) / "calib.json")
        res["sensor_calibration"] = json.loads(calib_file.read_text())
        for label in configs:
            overrides, with_calib, _ = BROAD_CONFIGS[label]
            start = time.process_time()
            runs = run_services(broad_pipelines(overrides, calib_file if with_calib else None),
                                arrivals)
            cpu = time.process_time() - start
            heads = runs["heading"].of("heading")
            res[label] = (broad.errors_deg(trial, runs["attitude"].of("attitude"))
                          | broad.heading_errors_deg(trial, heads))
            res[label]["calibrated_at_s"] = next((h["t"] - broad.T0_S for h in heads
                                                  if h["calibrated"]), None)
            res[label]["calibrations"] = [
                {"t_s": c["t"] - broad.T0_S, "method": c["method"], "note": c.get("note")}
                for c in runs["heading"].of("calib_mag")]
            res[label]["cpu_us_per_sample"] = 1e6 * cpu / len(trial.imu)
    res["ahrs_madgwick_marg"] = broad.errors_deg(trial, ahrs_madgwick_marg(trial))
    return res


def broad_table(results, configs):
    lines = [f"{'trial':46s} " + "  ".join(f"{c + ' incl/head/hsvc':>24s}" for c in configs)
             + f"  {'ahrs MARG incl/head':>20s}  {'published incl/head':>20s}"]
    for name, r in results.items():
        pub = r["madgwick_published"]
        cols = [f"{r[c]['inclination_deg']:7.2f} {r[c]['heading_deg']:7.2f} "
                f"{r[c]['heading_service_deg']:7.2f}" for c in configs]
        a = r["ahrs_madgwick_marg"]
        lines.append(f"{name:46s} " + "  ".join(f"{c:>24s}" for c in cols)
                     + f"  {a['inclination_deg']:9.2f} {a['heading_deg']:9.2f}"
                     + f"  {pub['inclination_rmse_deg']:9.2f} {pub['heading_rmse_deg']:9.2f}")
    return "\n".join(lines)


def broad_summary(results, configs):
    out = {}
    for c in configs:
        rows = list(results.values())
        out[c] = {
            "inclination_no_worse_than_published": sum(
                r[c]["inclination_deg"] <= r["madgwick_published"]["inclination_rmse_deg"]
                for r in rows),
            "heading_no_worse_than_published": sum(
                r[c]["heading_deg"] <= r["madgwick_published"]["heading_rmse_deg"]
                for r in rows),
            "trials": len(rows),
            "inclination_ratio_to_published": {
                n: r[c]["inclination_deg"] / r["madgwick_published"]["inclination_rmse_deg"]
                for n, r in results.items()},
            "heading_ratio_to_published": {
                n: r[c]["heading_deg"] / r["madgwick_published"]["heading_rmse_deg"]
                for n, r in results.items()},
        }
    return out


# ---- main ---------------------------------------------------------------------------

def summarise(cases, keys_):
    return {k: {"mean": float(np.mean([c[k] for c in cases])),
                "max": float(np.max([c[k] for c in cases]))} for k in keys_}


def header() -> dict:
    return {"profile": DEFAULT_PROFILE,
            "timing": "cost: time.process_time (CPU of this process) per IMU sample; host "
                      f"loaded (1-min load average {os.getloadavg()[0]:.1f} at start on "
                      f"{os.cpu_count()} CPUs)",
            "deployed_settings": dataclasses.asdict(DEPLOYED.settings)}


def write(path: Path, out: dict, t0: float, cpu0: float):
    out["wall_s"] = time.perf_counter() - t0
    out["cpu_s"] = time.process_time() - cpu0
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {path.relative_to(REPO)} ({out['wall_s']:.0f} s, {out['cpu_s']:.0f} s CPU)")


def main_sim(seeds):
    t0, cpu0 = time.perf_counter(), time.process_time()
    out = header() | {
        "seeds": list(seeds),
        "path": "shared.offline.run_services over the default profile's attitude and heading "
                "pipelines (tests.helpers.deployed_pipelines); simulated imu and gps in "
                f"arrival order (tests.helpers.sim_arrivals: gps {SIM_GPS_ARRIVAL_S} s after "
                "its fix)",
        "deviations": {k: {"heading": ov, "why": why} for k, (ov, why) in VARIANTS.items()},
        "sim": {}}
    plans = {
        "bench": dict(duration_s=280.0, calib_fraction=0.5),
        "rover": dict(duration_s=570.0, calib_fraction=0.6, gps_fallback=True),
    }
    for scenario, plan in plans.items():
        per_seed = [sim_case(scenario, s, **plan) for s in seeds]
        names = ["deployed", "uncalibrated", *FITS]
        if plan.get("gps_fallback"):
            names += ["gps_course_moving", "gps_course_all"]
        summ = summarise(per_seed, names)
        summ["ratio_to_deployed"] = {k: summ[k]["mean"] / summ["deployed"]["mean"]
                                     for k in ("uncalibrated", *FITS)}
        summ["cost_us_per_sample"] = {k: float(np.mean([c["cost_us_per_sample"][k]
                                                        for c in per_seed]))
                                      for k in per_seed[0]["cost_us_per_sample"]}
        out["sim"][scenario] = {"per_seed": per_seed, "summary": summ}
        line = ", ".join(f"{k} {summ[k]['mean']:.2f} ({summ[k]['max']:.2f})" for k in names)
        print(f"{scenario}: heading RMS deg, mean (worst) over seeds {list(seeds)}: {line}")
        print("  ratio to deployed: " + ", ".join(
            f"{k} x{v:.1f}" for k, v in summ["ratio_to_deployed"].items()))
        c = summ["cost_us_per_sample"]
        print(f"  CPU us/sample: heading service {c['heading_service_mean']:.0f} (p99 "
              f"{c['heading_service_p99']:.0f}), plain compass {c['plain_compass_mean']:.1f}",
              flush=True)
    write(RESULTS, out, t0, cpu0)


def _broad_trial(args):
    return broad_trial(*args)


def main_broad(configs=tuple(BROAD_CONFIGS), jobs: int = 1, trials=broad.TRIALS):
    if not BROAD.is_dir():
        print("BROAD data not present beside this checkout: skipped")
        return
    t0, cpu0 = time.perf_counter(), time.process_time()
    out = header() | {
        "path": "shared.offline.run_services over the default profile's attitude and heading "
                "pipelines (shared.replay.pipelines), each trial's imu in its order; metrics "
                "tests.broad (BROAD's own)",
        "services": list(BROAD_SERVICES),
        "configs": list(configs),
        "deviations": {k: {"settings": ov, "sensor_calibration_file": cal, "why": why}
                       for k, (ov, cal, why) in BROAD_CONFIGS.items() if ov or cal},
        "trials": {}}
    with multiprocessing.Pool(jobs) as pool:
        done = pool.imap(_broad_trial, [(name, configs) for name in trials])
        for name, r in zip(trials, done):
            out["trials"][name] = r
            print(f"BROAD {name}: " + "; ".join(
                f"{c} incl {r[c]['inclination_deg']:.2f} head {r[c]['heading_deg']:.2f} "
                f"heading svc {r[c]['heading_service_deg']:.2f}" for c in configs)
                + f"; ahrs MARG {r['ahrs_madgwick_marg']['inclination_deg']:.2f} / "
                f"{r['ahrs_madgwick_marg']['heading_deg']:.2f}; published "
                f"{r['madgwick_published']['inclination_rmse_deg']:.2f} / "
                f"{r['madgwick_published']['heading_rmse_deg']:.2f}", flush=True)
    out["summary"] = broad_summary(out["trials"], configs)
    print(broad_table(out["trials"], configs))
    for c, s in out["summary"].items():
        print(f"{c}: no worse than published on {s['inclination_no_worse_than_published']}/"
              f"{s['trials']} (inclination), {s['heading_no_worse_than_published']}/"
              f"{s['trials']} (heading)")
    write(RESULTS_BROAD if tuple(trials) == broad.TRIALS
          else RESULTS_BROAD.with_name("broad_some_trials.json"), out, t0, cpu0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--quick", action="store_true", help="one seed, no BROAD")
    ap.add_argument("--part", choices=("sim", "broad", "all"), default="all")
    ap.add_argument("--configs", default=",".join(BROAD_CONFIGS),
                    help="BROAD configurations, comma-separated")
    ap.add_argument("--jobs", type=int, default=1, help="BROAD worker processes (2 cores)")
    ap.add_argument("--trials", default=",".join(broad.TRIALS),
                    help="BROAD trials, comma-separated (not all: broad_some_trials.json)")
    args = ap.parse_args()
    if args.part in ("sim", "all"):
        main_sim(range(1 if args.quick else args.seeds))
    if args.part in ("broad", "all") and not args.quick:
        main_broad(tuple(args.configs.split(",")), args.jobs, tuple(args.trials.split(",")))


if __name__ == "__main__":
    main()
