"""Dead-reckoning benchmark on the simulator's rover and heli, board errors included.

Run: ``.venv/bin/python -m tests.bench.bench_dr`` (prints, writes
``tests/bench/results/dr.json``).

Compared side by side on the same messages:

plain
    What a user writes first: ``a_n = C_nb f_b + g_n``, integrated twice
    (trapezoid), no bias removal, no zero-velocity update, no conditioning.
seed
    The thesis's conditioning (``[dr] mode = "seed"``).
zupt
    Default mode from the IMU alone: stationary detector + zero-velocity
    updates, accelerometer bias and attitude tilt error in an 11-state
    filter; position held at stops (``zupt_position = "hold"``).
zupt_onset
    The same with ``zupt_position = "onset"``: the first update of each stop
    corrects position once (a jump at stop detection), then it is held.
zupt_always
    The same with ``zupt_position = "always"``: every update corrects
    position (it creeps during the stop).
gps_speed
    Default mode with GPS speed and course as velocity observations (no GPS
    positions; the first fix only sets the origin).  Rover: with the ground
    vehicle's non-holonomic constraint (``nhc = true``) too.
odom
    Default mode with an odometer (true body-x speed + 0.05 m/s noise,
    10 Hz) and the non-holonomic constraint (rover only).

Attitude: "truth" feeds the true q (separates DR error from attitude error);
"core" feeds the attitude service's default core run on the same imu
messages.  That core has no absolute heading (its yaw starts at 0, the
heading service is separate), so "core" runs are scored in its heading
frame: the truth is rotated by the core's initial yaw error.  GPS course is
a true-north measurement and cannot be fused against a relative yaw, so
gps_speed runs use the true attitude only.

Metrics (3-D unless "horiz"): error at each stop against the distance driven
since the start; the position change over each stationary interval of the
truth (``stop_change_m``: all of it, including the correction the first
zero-velocity updates make; ``stop_hold_m``: from 1 s into the stop to its
end); ``onset_jump_m``: the largest single-step position correction from
1 s before the stop to its end (a step's position change minus what the
previous velocity explains: the onset correction itself, which may fall
just before the truth's stationary interval starts); the worst error over
distance once 10 m and once 50 m are driven, and at the end; rms(err/sigma)
of the horizontal error against the reported ``pos_std``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from services.dr.offline import run
from services.dr.settings import DrSettings
from services.sim.scenarios import make_truth
from services.sim.truth import G_N_M_S2, quat_to_dcm, quat_to_euler, rotate
from tests.test_dr_sim import nav_arrays, sim_stream, stop_intervals

RESULTS = Path(__file__).resolve().parent / "results" / "dr.json"
ROVER_SEEDS = (1, 2, 3)
HELI_SEEDS = (1,)
MODES = {
    "seed": dict(mode="seed"),
    "zupt": dict(use_gps_speed=False, use_odometry=False),
    "zupt_onset": dict(use_gps_speed=False, use_odometry=False, zupt_position="onset"),
    "zupt_always": dict(use_gps_speed=False, use_odometry=False, zupt_position="always"),
    "gps_speed": dict(use_odometry=False),
    "odom": dict(use_gps_speed=False, nhc=True),
}


def plain_strapdown(stream: list[tuple[str, dict]]) -> tuple[np.ndarray, np.ndarray]:
    """The baseline: (t (N,), pos_n_m (N, 3)) from imu + attitude, nothing else."""
    imu = {m["seq"]: m for kind, m in stream if kind == "imu"}
    att = [m for kind, m in stream if kind == "attitude"]
    t = np.array([a["t"] for a in att])
    q = np.array([a["q"] for a in att])
    f_b = np.array([imu[a["seq"]]["acc"] for a in att])
    q_mid = q[:-1] + np.where((np.sum(q[:-1] * q[1:], axis=1) < 0)[:, None], -q[1:], q[1:])
    q_mid /= np.linalg.norm(q_mid, axis=1, keepdims=True)
    a_n = rotate(quat_to_dcm(q_mid), f_b[1:]) + G_N_M_S2
    dt = np.diff(t)[:, None]
    vel = np.vstack([np.zeros(3), np.cumsum(a_n * dt, axis=0)])
    pos = np.vstack([np.zeros(3), np.cumsum(0.5 * (vel[:-1] + vel[1:]) * dt, axis=0)])
    return t, pos


def heading_frame(truth, stream) -> np.ndarray:
    """C (3, 3) rotating truth NED into the attitude messages' heading frame."""
    att = next(m for kind, m in stream if kind == "attitude" and m.get("aligned", True))
    k = int(round((att["t"] - truth.t_s[0]) * truth.imu_rate_hz))
    dpsi = att["yaw"] - float(quat_to_euler(truth.q_nb[k])[2])
    c, s = math.cos(dpsi), math.sin(dpsi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def score(truth, k: np.ndarray, pos: np.ndarray, std, C_frame: np.ndarray,
          vel: np.ndarray | None = None) -> dict:
    """Figures of one run; k (M,) truth indices of the positions pos (M, 3), vel (M, 3)."""
    true_pos = truth.pos_n_m @ C_frame.T
    dist = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(truth.pos_n_m, axis=0), axis=1))]
    e = pos - true_pos[k]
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


def bench_scenario(name: str, seed: int) -> dict:
    truth = make_truth(name, seed=seed)
    rover = name == "rover"
    out = {}
    for attitude in ("truth", "core"):
        stream, _ = sim_stream(truth, seed, attitude=attitude, odom=rover)
        C_frame = np.eye(3) if attitude == "truth" else heading_frame(truth, stream)
        t0 = time.perf_counter()
        t_plain, pos_plain = plain_strapdown(stream)
        k = np.round((t_plain - truth.t_s[0]) * truth.imu_rate_hz).astype(int)
        runs = {"plain": score(truth, k, pos_plain, None, C_frame)}
        runs["plain"]["run_s"] = time.perf_counter() - t0
        for mode, kw in MODES.items():
            if (mode == "odom" and not rover) or (mode == "gps_speed" and attitude == "core"):
                continue
            if mode == "gps_speed" and rover:
                kw = kw | {"nhc": True}
            t0 = time.perf_counter()
            nav, diag, dropped = run(DrSettings(**kw), stream)
            k, pos, std = nav_arrays(nav, truth)
            vel = np.array([m["vel_ned"] for m in nav])
            runs[mode] = score(truth, k, pos, std, C_frame, vel)
            runs[mode]["run_s"] = time.perf_counter() - t0
            runs[mode]["us_per_imu_sample"] = 1e6 * runs[mode]["run_s"] / len(nav)
            runs[mode]["dropped"] = len(dropped)
            runs[mode]["fused"] = {src: sum(1 for d in diag if d["source"] == src and d["fused"])
                                   for src in sorted({d["source"] for d in diag})}
        runs["plain"]["growth_exponent_5_40s"] = growth_exponent(runs["plain"]["err_vs_time"])
        out[attitude] = runs
    return out


def main():
    results = {"rover": {}, "heli": {}}
    for seed in ROVER_SEEDS:
        results["rover"][str(seed)] = bench_scenario("rover", seed)
    for seed in HELI_SEEDS:
        results["heli"][str(seed)] = bench_scenario("heli", seed)
    summary = summarise(results)
    results["summary"] = summary
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=1))
    print(json.dumps(summary, indent=1))
    print(f"written {RESULTS}")


def summarise(results: dict) -> dict:
    """Worst case over seeds of the figures the requirements name, with ratios."""
    summary = {}
    for scen, by_seed in results.items():
        for attitude in ("truth", "core"):
            modes = {}
            for seed_runs in by_seed.values():
                for mode, r in seed_runs[attitude].items():
                    modes.setdefault(mode, []).append(r)
            for mode, rs in modes.items():
                worst = {}
                for key in ("worst_stop_err_over_dist", "max_stop_change_m", "max_stop_hold_m",
                            "max_onset_jump_m",
                            "max_err_over_dist_after_10m", "max_err_over_dist_after_50m",
                            "max_err_horiz_over_dist_after_10m",
                            "max_err_horiz_over_dist_after_50m", "final_err_m",
                            "rms_err_over_sigma_horiz", "growth_exponent_5_40s",
                            "final_err_horiz_m",
                            "us_per_imu_sample"):
                    vals = [r[key] for r in rs if key in r]
                    if vals:
                        worst[key] = max(vals)
                summary[f"{scen}/{attitude}/{mode}"] = worst
            base = summary.get(f"{scen}/{attitude}/plain", {})
            seedm = summary.get(f"{scen}/{attitude}/seed", {})
            for mode in modes:
                s = summary[f"{scen}/{attitude}/{mode}"]
                if "final_err_m" in base and mode != "plain":
                    s["final_err_ratio_to_plain"] = s["final_err_m"] / base["final_err_m"]
                if "worst_stop_err_over_dist" in seedm and mode not in ("plain", "seed"):
                    s["worst_stop_ratio_to_seed"] = (s["worst_stop_err_over_dist"]
                                                     / seedm["worst_stop_err_over_dist"])
    return summary


if __name__ == "__main__":
    main()
