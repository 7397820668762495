"""Dead-reckoning benchmark: the deployed navigator on the simulator's rover and heli.

Run: ``.venv/bin/python -m tests.bench.bench_dr`` (prints, writes
``tests/bench/results/dr.json``).

The path (what the deployed system runs)
    Settings, input schedule, limits and the navigator handover of the
    ``default`` profile (``shared.profile``, ``tests.helpers.deployed_pipelines``).
    Attitude ``services``: dead reckoning, the attitude and the heading
    service run together through ``shared.offline.run_services`` as the bus
    routes them, so dead reckoning takes the attitude service's own output
    (whose yaw the heading service's compass references to north once it is
    calibrated).  Attitude ``truth``: dead reckoning alone
    (``shared.offline.run_core``) is given attitude messages carrying the
    true ``q`` (``tests.test_dr_sim.truth_attitude_messages``): this
    deliberately isolates dead reckoning, to separate its error from the
    attitude's.  Simulated ``imu``, ``gps`` and ``odom`` arrive as the
    deployed services receive them (``tests.helpers.sim_arrivals``: a fix
    0.30 s after its time).

Runs, side by side on the same messages (inputs and settings changed from
the deployed system are named in ``RUNS`` and in the JSON, with why):

deployed
    The default profile as is, every input: GPS speed and course as velocity
    observations, zero-velocity updates at stops (GPS positions only set
    the origin).
deployed_nhc (rover)
    The same with ``nhc = true``: the non-holonomic constraint a user sets
    for a ground vehicle.
imu_only
    The deployed settings, the GPS withheld after its first fix (which sets
    the origin) for every service: an outage from the start; zero-velocity
    updates are all dead reckoning has.
imu_only_onset, imu_only_always
    The same with the other ``zupt_position`` choices ("onset": the first
    update of each stop corrects position once; "always": every update does).
seed
    The thesis's conditioning (``mode = "seed"``), the same inputs as
    imu_only: the comparison with the thesis.
odom (rover)
    The deployed settings with an odometer (true body-x speed + 0.05 m/s
    noise, 10 Hz, ``use_odometry`` is on by default) and ``nhc = true``
    (ground vehicle), the GPS withheld after its first fix.
plain
    What a user writes first: ``a_n = C_nb f_b + g_n``, integrated twice
    (trapezoid), no bias removal, no zero-velocity update, no conditioning,
    from the same attitude messages dead reckoning took (the services' or
    the truth's).

Metrics (3-D unless "horiz"), of ``pos_ned`` against the truth's NED
position (the truth frame is the origin's; the vehicle stands at the origin
when the first fix comes, so the origin fix's own error, a shift of the
whole frame that ``bench_live`` reports, is not in these): error at each
stop against the distance driven since the start; the position change over
each stationary interval of the truth (``stop_change_m``: all of it,
including the correction the first zero-velocity updates make;
``stop_hold_m``: from 1 s into the stop to its end); ``onset_jump_m``: the
largest single-step position correction from 1 s before the stop to its end
(a step's position change minus what the previous velocity explains); the
worst error over distance once 10 m and once 50 m are driven, and at the
end; rms(err/sigma) of the horizontal error against ``pos_std``.  Cost: CPU
time (``time.process_time``) per IMU sample pushed through dead reckoning's
pipeline, from the ``truth`` runs (dead reckoning alone).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from services import dr
from services.sim.scenarios import make_truth
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from services.sim.truth import G_N_M_S2, quat_to_dcm, rotate
from shared.frames import wrap_pi
from shared.offline import merge_by_time, run_core, run_services
from shared.profile import DEFAULT_PROFILE, deployed
from tests.helpers import SIM_GPS_ARRIVAL_S, deployed_pipelines, sim_arrivals
from tests.test_dr_sim import nav_arrays, odometry_messages, stop_intervals, truth_attitude_messages

RESULTS = Path(__file__).resolve().parent / "results" / "dr.json"
ROVER_SEEDS = (1, 2, 3)
HELI_SEEDS = (1,)
ROVER_ONLY = ("deployed_nhc", "odom")
# name: ([dr] settings changed, inputs ("all" | "first_fix" | "first_fix_odom"), why)
RUNS = {
    "deployed": ({}, "all", "the default profile as is"),
    "deployed_nhc": ({"nhc": True}, "all",
                     "the non-holonomic constraint a user sets for a ground vehicle"),
    "imu_only": ({}, "first_fix", "GPS withheld after the first fix (the origin): an outage "
                                  "from the start"),
    "imu_only_onset": ({"zupt_position": "onset"}, "first_fix",
                       "the other zupt_position choices, on the imu_only inputs"),
    "imu_only_always": ({"zupt_position": "always"}, "first_fix",
                        "the other zupt_position choices, on the imu_only inputs"),
    "seed": ({"mode": "seed"}, "first_fix", "the thesis's conditioning, to compare with the "
                                            "thesis, on the imu_only inputs"),
    "odom": ({"nhc": True}, "first_fix_odom",
             "an odometer (on by default when one publishes) on a ground vehicle (nhc), GPS "
             "withheld after the first fix"),
}


def plain_strapdown(imu: list[dict], att: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """The baseline: (t (N,), pos_n_m (N, 3)) from imu + attitude, nothing else."""
    by_seq = {m["seq"]: m for m in imu}
    att = [a for a in att if a.get("aligned", True) and a["seq"] in by_seq]
    t = np.array([a["t"] for a in att])
    q = np.array([a["q"] for a in att])
    f_b = np.array([by_seq[a["seq"]]["acc"] for a in att])
    q_mid = q[:-1] + np.where((np.sum(q[:-1] * q[1:], axis=1) < 0)[:, None], -q[1:], q[1:])
    q_mid /= np.linalg.norm(q_mid, axis=1, keepdims=True)
    a_n = rotate(quat_to_dcm(q_mid), f_b[1:]) + G_N_M_S2
    dt = np.diff(t)[:, None]
    vel = np.vstack([np.zeros(3), np.cumsum(a_n * dt, axis=0)])
    pos = np.vstack([np.zeros(3), np.cumsum(0.5 * (vel[:-1] + vel[1:]) * dt, axis=0)])
    return t, pos


def score(truth, k: np.ndarray, pos: np.ndarray, std, vel: np.ndarray | None = None) -> dict:
    """Figures of one run; k (M,) truth indices of the positions pos (M, 3), vel (M, 3)."""
    dist = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(truth.pos_n_m, axis=0), axis=1))]
    e = pos - truth.pos_n_m[k]
    err, err_h, d = np.linalg.norm(e, axis=1), np.linalg.norm(e[:, :2], axis=1), dist[k]
    row = {int(kk): i for i, kk in enumerate(k)}
    out = {"final_err_m": float(err[-1]), "final_err_horiz_m": float(err_h[-1]),
           "distance_m": float(d[-1]), "final_err_over_dist": float(err[-1] / d[-1])}
    for d_min in (10, 50):
        m = d >= d_min
        out[f"max_err_over_dist_after_{d_min}m"] = float(np.max(err[m] / d[m]))
        out[f"max_err_horiz_over_dist_after_{d_min}m"] = float(np.max(err_h[m] / d[m]))
    stops = []
    one_s = int(round(truth.imu_rate_hz))
    jump = None
    if vel is not None:
        dt = np.diff(truth.t_s[k])[:, None]
        jump = np.r_[0.0, np.linalg.norm(np.diff(pos, axis=0) - vel[:-1] * dt, axis=1)]
    for a, b in stop_intervals(truth)[1:]:  # the first one is the start
        if a not in row or b not in row:
            continue
        stops.append({"t_s": float(truth.t_s[a]), "dist_m": float(dist[b]),
                      "err_m": float(err[row[b]]), "err_over_dist": float(err[row[b]] / dist[b]),
                      "stop_change_m": float(np.linalg.norm(pos[row[b]] - pos[row[a]])),
                      "stop_hold_m": float(np.linalg.norm(pos[row[b]] - pos[row[a + one_s]]))})
        if jump is not None:
            stops[-1]["onset_jump_m"] = float(np.max(jump[max(row[a] - one_s, 0):row[b] + 1]))
    out["stops"] = stops
    if stops:
        out["worst_stop_err_over_dist"] = max(s["err_over_dist"] for s in stops)
        out["max_stop_change_m"] = max(s["stop_change_m"] for s in stops)
        out["max_stop_hold_m"] = max(s["stop_hold_m"] for s in stops)
        if jump is not None:
            out["max_onset_jump_m"] = max(s["onset_jump_m"] for s in stops)
    if std is not None:
        moving = k > 13 * truth.imu_rate_hz
        z = e[moving, :2] / np.maximum(std[moving, :2], 1e-9)
        out["rms_err_over_sigma_horiz"] = float(np.sqrt(np.mean(z ** 2)))
    # error against time since integration started, for the t^2 drift
    t_rel = truth.t_s[k] - truth.t_s[k[0]]
    out["err_vs_time"] = {f"{tt:g}s": float(np.interp(tt, t_rel, err)) for tt in
                          (5, 10, 20, 40, 80, 160) if tt < t_rel[-1]}
    return out


def growth_exponent(err_vs_time: dict) -> float:
    """Slope of log(err) over log(t) between 5 s and 40 s of integration."""
    pts = [(float(k[:-1]), v) for k, v in err_vs_time.items() if 5 <= float(k[:-1]) <= 40]
    t, e = np.log([p[0] for p in pts]), np.log([max(p[1], 1e-9) for p in pts])
    return float(np.polyfit(t, e, 1)[0])


def nav_score(truth, run, cpu_s=None) -> dict:
    nav = run.of("nav")
    k, pos, std = nav_arrays(nav, truth)
    out = score(truth, k, pos, std, np.array([m["vel_ned"] for m in nav]))
    out["dropped"] = len(run.dropped)
    out["fused"] = {src: sum(1 for d in run.of("diag") if d["source"] == src and d["fused"])
                    for src in sorted({d["source"] for d in run.of("diag")})}
    out["counters"] = {c: v for c, v in run.counters.items() if c.startswith("schedule_")}
    if cpu_s:
        out["cpu_us_per_imu_sample"] = 1e6 * float(np.mean(cpu_s))
    return out


def attitude_yaw(truth, attitudes) -> dict:
    """When the attitude's yaw got a north reference (aligned, yaw std under 10 deg), and
    its yaw error (deg) over the run: how much of the navigation error is heading."""
    att = [a for a in attitudes if a["aligned"]]
    k = np.round((np.array([a["t"] for a in att]) - truth.t_s[0])
                 * truth.imu_rate_hz).astype(int)
    err = np.degrees(np.abs(wrap_pi(np.array([a["yaw"] for a in att]) - truth.euler_rad[k, 2])))
    referenced = np.array([a["std"][2] for a in att]) < math.radians(10.0)
    first = int(np.argmax(referenced)) if referenced.any() else None
    return {"yaw_referenced_at_s": None if first is None else float(att[first]["t"]),
            "yaw_err_max_before_reference_deg": float(err[:first].max()) if first else None,
            "yaw_err_rms_after_reference_deg": None if first is None
            else float(np.sqrt(np.mean(err[first:] ** 2)))}


def bench_scenario(name: str, seed: int) -> dict:
    truth = make_truth(name, seed=seed)
    rover = name == "rover"
    errors = SensorErrors()
    samples = simulate_imu(truth, errors, seed=seed)
    imu = imu_messages(samples, truth)
    gps = simulate_gps(truth, errors, seed=seed)
    odom = odometry_messages(truth, seed) if rover else []
    inputs = {"all": dict(gps=gps), "first_fix": dict(gps=gps[:1]),
              "first_fix_odom": dict(gps=gps[:1], odom=odom)}
    truth_att = truth_attitude_messages(truth, imu, samples.gyr_bias_b_rad_s)
    out = {"services": {}, "truth": {}}
    for label, (overrides, which, _) in RUNS.items():
        if label in ROVER_ONLY and not rover:
            continue
        arrivals = sim_arrivals(imu, **inputs[which])
        runs = run_services(deployed_pipelines(("attitude", "heading", "dr"), "dr",
                                               overrides={"dr": overrides}), arrivals)
        out["services"][label] = nav_score(truth, runs["dr"]) | attitude_yaw(
            truth, runs["attitude"].of("attitude"))
        if label == "deployed":
            t_plain, pos_plain = plain_strapdown(imu, runs["attitude"].of("attitude"))
            k = np.round((t_plain - truth.t_s[0]) * truth.imu_rate_hz).astype(int)
            out["services"]["plain"] = score(truth, k, pos_plain, None)
        cfg = deployed("dr", dr.SETTINGS, **overrides)
        cpu_s: list = []
        with_truth = merge_by_time({"gps": SIM_GPS_ARRIVAL_S}, imu=imu, attitude=truth_att,
                                   **inputs[which])
        run = run_core(dr.make_core(cfg.settings), with_truth, cfg.schedule, cfg.limits,
                       cpu_s=cpu_s)
        out["truth"][label] = nav_score(truth, run, cpu_s)
    t_plain, pos_plain = plain_strapdown(imu, truth_att)
    k = np.round((t_plain - truth.t_s[0]) * truth.imu_rate_hz).astype(int)
    out["truth"]["plain"] = score(truth, k, pos_plain, None)
    for att in out.values():
        att["plain"]["growth_exponent_5_40s"] = growth_exponent(att["plain"]["err_vs_time"])
    return out


FIGURES = ("worst_stop_err_over_dist", "max_stop_change_m", "max_stop_hold_m",
           "max_onset_jump_m", "max_err_over_dist_after_10m", "max_err_over_dist_after_50m",
           "max_err_horiz_over_dist_after_10m", "max_err_horiz_over_dist_after_50m",
           "final_err_m", "final_err_horiz_m", "rms_err_over_sigma_horiz",
           "growth_exponent_5_40s", "cpu_us_per_imu_sample")


def summarise(results: dict) -> dict:
    """Worst case over seeds of each figure, with ratios to plain and to seed."""
    summary = {}
    for scen, by_seed in results.items():
        for attitude in ("services", "truth"):
            modes: dict = {}
            for seed_runs in by_seed.values():
                for mode, r in seed_runs[attitude].items():
                    modes.setdefault(mode, []).append(r)
            for mode, rs in modes.items():
                summary[f"{scen}/{attitude}/{mode}"] = {
                    key: max(r[key] for r in rs) for key in FIGURES if key in rs[0]}
            base = summary[f"{scen}/{attitude}/plain"]
            seedm = summary[f"{scen}/{attitude}/seed"]
            for mode in modes:
                s = summary[f"{scen}/{attitude}/{mode}"]
                if mode != "plain":
                    s["final_err_ratio_to_plain"] = s["final_err_m"] / base["final_err_m"]
                if "worst_stop_err_over_dist" in seedm and mode not in ("plain", "seed") \
                        and "worst_stop_err_over_dist" in s:
                    s["worst_stop_ratio_to_seed"] = (s["worst_stop_err_over_dist"]
                                                     / seedm["worst_stop_err_over_dist"])
    return summary


def main():
    t0, cpu0 = time.perf_counter(), time.process_time()
    results = {"rover": {str(s): bench_scenario("rover", s) for s in ROVER_SEEDS},
               "heli": {str(s): bench_scenario("heli", s) for s in HELI_SEEDS}}
    summary = summarise(results)
    out = {"profile": DEFAULT_PROFILE,
           "path": "attitude 'services': shared.offline.run_services over the default profile's "
                   "attitude, heading and dr pipelines (tests.helpers.deployed_pipelines); "
                   "'truth': shared.offline.run_core of dr alone with true attitude messages; "
                   f"simulated inputs in arrival order (gps {SIM_GPS_ARRIVAL_S} s after its fix)",
           "deployed_settings": dataclasses.asdict(deployed("dr", dr.SETTINGS).settings),
           "deviations": {label: {"dr": ov, "inputs": which, "why": why}
                          for label, (ov, which, why) in RUNS.items() if label != "deployed"},
           "timing": "cpu_us_per_imu_sample: time.process_time (CPU of this process) per IMU "
                     f"sample; host loaded (1-min load average {os.getloadavg()[0]:.1f} at the "
                     f"end on {os.cpu_count()} CPUs)",
           "summary": summary, "runs": results,
           "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1) + "\n")
    for key, s in summary.items():
        figs = ", ".join(f"{k} {v:.3g}" for k, v in s.items() if not math.isnan(v))
        print(f"{key}: {figs}")
    print(f"written {RESULTS} ({out['wall_s']:.0f} s, {out['cpu_s']:.0f} s CPU)")


if __name__ == "__main__":
    main()
