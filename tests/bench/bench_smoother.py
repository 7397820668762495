"""Smoother benchmark: the deployed smoother on the simulated heli and on KITTI, cost over time.

Run: ``.venv/bin/python -m tests.bench.bench_smoother [--seeds N] [--long-s S]``.
Prints the figures and writes ``tests/bench/results/smoother.json``.

The path (what the deployed system runs)
    The default profile with the smoother as the navigator (``deploy/up
    --navigator smoother``): the attitude, heading and smoother pipelines of
    ``tests.helpers.deployed_pipelines`` (the profile's settings, input
    schedule, limits, the navigator starting in standby) run together
    through ``shared.offline.run_services``, routed as on the bus: the
    smoother takes the attitude and heading services' own outputs.
    Simulated ``imu`` and ``gps`` arrive as the deployed services receive
    them (``tests.helpers.sim_arrivals``: a fix 0.30 s after its time).
    The cost of an update is the CPU time of the push into the smoother's
    pipeline (schedule, handover, core) of each message that added a
    keyframe.

Helicopter (services.sim ``heli``, 300 s, default board and GPS errors: GPS
1 Hz, Gauss-Markov wander 1.5 m horizontal sigma with tau 100 s plus 0.3 m
white, 0.1 m/s velocity noise, a 20 s outage at 150 s, a 40 m glitch for
3 s at 225 s), seeds 0..N-1, the deployed settings:

* horizontal RMS error at the GPS epochs with a fix, the smoother's real-time
  nav (its latest estimate at the fix time, before that fix is fused) against
  the raw fix's own error, as a ratio; with the glitch epochs counted (what a
  GPS-only user gets) and without them (the slow wander, which no IMU can
  tell from motion, then dominates both);
* the same at IMU rate against a GPS-only navigator extrapolating the last
  fix with its velocity (what a user wanting 100 Hz positions would pick);
* consistency at those epochs: RMS of the published horizontal sigma and
  RMS of error / sigma (1 when the sigma tells the truth);
* outage: largest horizontal error over its first 10 s and over all 20 s,
  beside the same core fed positions only (GPS speed and course removed);
* glitch: fixes accepted, largest error from its start to 2 s after its end;
* biases: |estimate - truth| / |truth| per axis at the end;
* cost of each keyframe update (the steps that add a keyframe: gating,
  iSAM2 update, marginals), wall and CPU time (``time.process_time``);
* the same seeds with the GPS error taken as white (``WHITE_GPS``: the
  smoother settings changed, to show what the slow-error state buys);
* seed 0's update cost with GTSAM's ``IncrementalFixedLagSmoother`` in place
  of ours (``services.smoother.fixed_lag``), same graph, same flight.

Long run: ``heli`` for ``--long-s`` (default 1800 s): median update time over
the first and last five minutes and their ratio, resident memory (VmRSS) at
start and end.

KITTI (real data, GTSAM's example files; z up converted to NED once in
``services.smoother.kitti``), the smoother's pipeline alone (the data has no
magnetometer and GTSAM's example, the comparison, fuses IMU and GPS only)
with the data set's noise (``kitti.SETTINGS``: RTK fixes, the car's IMU),
each message at its own time: fixes 1 and 2 (for the initial velocity and
course, as GTSAM's example starts from fix 1) and every 10th fix are used,
the others held out; 3-D RMS error at the held-out fix times of

* ours, real time (the published nav, linearly interpolated to the fix time);
* ours, fixed-lag smoothed (each keyframe's estimate when it leaves the lag);
  both with the default gate and with the gate open (``gps_gate_chi2`` 1e9);
* GTSAM's ``IMUKittiExampleGPS`` run as shipped in the gtsam 4.3.0 wheel
  except its initial rotation prior, relaxed from precision 0 to 1e-2 (sigma
  10 rad: still no information; with 0 or 1e-4 it fails with
  an indeterminant system otherwise): iSAM2 over the whole drive, a full
  smoother, scored on its final estimate;
* GPS only: linear interpolation between the used fixes (also a smoother:
  it uses the next fix).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import math
import os
import time
from importlib.metadata import version
from pathlib import Path
from unittest import mock

import gtsam
import numpy as np

from services.sim.scenarios import make_truth
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from services.smoother import kitti
from services.smoother.fixed_lag import TimeOrderedFixedLag, set_relinearisation
from services.smoother.settings import SmootherSettings
from shared.earth import LocalFrame
from shared.offline import merge_by_time, run_services
from shared.profile import DEFAULT_PROFILE, deployed
from tests.helpers import SIM_GPS_ARRIVAL_S, deployed_pipelines, sim_arrivals

RESULTS = Path(__file__).resolve().parent / "results" / "smoother.json"
KITTI_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "gtsam_kitti"


def rms(x) -> float:
    return float(math.sqrt(np.mean(np.square(x))))


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


SERVICES = ("attitude", "heading", "smoother")


def replay(arrivals, frame: LocalFrame, over: dict | None = None,
           services=SERVICES, smoothed_every: int = 0) -> dict:
    """The deployed services over ``arrivals`` (the smoother's settings updated with
    ``over``); the smoother's nav positions in ``frame``, the cost of each push that
    added a keyframe, and every ``smoothed_every``-th keyframe's smoothed positions."""
    pipes = deployed_pipelines(services, "smoother", overrides={"smoother": over or {}})
    pipe = pipes["smoother"]
    core = pipe.core
    wall, cpu, kf_t = [], [], []
    smoothed: dict[float, np.ndarray] = {}
    push = pipe.push

    def timed_push(kind, msg):
        n_kf = core.counters_["keyframes"]
        w0, c0 = time.perf_counter(), time.process_time()
        res = push(kind, msg)
        w1, c1 = time.perf_counter(), time.process_time()
        if core.counters_["keyframes"] != n_kf:
            wall.append(w1 - w0)
            cpu.append(c1 - c0)
            kf_t.append(msg["t"])
            if smoothed_every and core.counters_["keyframes"] % smoothed_every == 0:
                for tk, pk in zip(*core.keyframe_positions()):
                    smoothed[float(tk)] = pk
        return res

    pipe.push = timed_push  # the pipeline as it is, its cost measured
    runs = run_services(pipes, arrivals)
    nav = runs["smoother"].of("nav")
    return dict(t=np.array([m["t"] for m in nav]),
                pos=np.array([frame.to_ned(m["lat"], m["lon"], m["alt"])
                              for m in nav]).reshape(-1, 3),
                std=np.array([m["pos_std"] for m in nav]).reshape(-1, 3),
                diag=runs["smoother"].of("diag"), dropped=runs["smoother"].dropped,
                counters=runs["smoother"].counters, core=core,
                wall=np.array(wall), cpu=np.array(cpu), kf_t=np.array(kf_t), smoothed=smoothed)


WHITE_GPS = dict(gps_bias_std_m=0.0, gps_uere_m=2.0, gps_min_std_m=0.5)
"""The receiver's whole error taken as white: no slow-error state (the graph of
most GPS/IMU smoothers, GTSAM's KITTI example among them)."""


class GtsamFixedLag:
    """GTSAM's ``IncrementalFixedLagSmoother`` behind the interface of
    ``TimeOrderedFixedLag``: what a user of GTSAM would pick instead."""

    def __init__(self, lag_s, params, thresholds):
        self.lag_s = lag_s
        set_relinearisation(params, thresholds)
        self._smoother = gtsam.IncrementalFixedLagSmoother(lag_s, params)

    def update(self, graph, values, stamps):
        timestamps = gtsam.FixedLagSmootherKeyTimestampMap()
        for key, t in stamps.items():
            timestamps.insert((key, t))
        self._smoother.update(graph, values, timestamps)

    def __getattr__(self, name):
        return getattr(self._smoother, name)


def cost_against_gtsam_fixed_lag(seed: int) -> dict:
    """Update cost of the default graph with our time-ordered fixed-lag smoother
    and with GTSAM's, side by side on the same flight."""
    truth = make_truth("heli", seed=seed)
    errors = SensorErrors()
    arrivals = sim_arrivals(imu_messages(simulate_imu(truth, errors, seed=seed), truth),
                            simulate_gps(truth, errors, seed=seed))
    frame = LocalFrame(*truth.origin_deg_m)
    out = {}
    for name, cls in (("ours", TimeOrderedFixedLag),
                      ("gtsam_incremental_fixed_lag", GtsamFixedLag)):
        with mock.patch("services.smoother.core.TimeOrderedFixedLag", cls):
            r = replay(arrivals, frame)
        out[name] = {"cpu_ms_median": 1e3 * float(np.median(r["cpu"])),
                     "cpu_ms_p99": 1e3 * float(np.percentile(r["cpu"], 99))}
    out["ratio_median_gtsam_to_ours"] = (out["gtsam_incremental_fixed_lag"]["cpu_ms_median"]
                                         / out["ours"]["cpu_ms_median"])
    return out


def heli_seed(seed: int, over: dict | None = None) -> dict:
    truth = make_truth("heli", seed=seed)
    errors = SensorErrors()
    samples = simulate_imu(truth, errors, seed=seed)
    imu = imu_messages(samples, truth)
    gps = simulate_gps(truth, errors, seed=seed)
    frame = LocalFrame(*truth.origin_deg_m)
    r = replay(sim_arrivals(imu, gps), frame, over)
    core = r["core"]
    pos_only = [m | {"speed": None, "course": None} for m in gps]
    r_pos = replay(sim_arrivals(imu, pos_only), frame, over)

    def err_h(res):
        k = np.searchsorted(truth.t_s, res["t"])
        return np.linalg.norm(res["pos"][:, :2] - truth.pos_n_m[k, :2], axis=1)

    e, e_pos = err_h(r), err_h(r_pos)
    fixes = [m for m in gps if m["lat"] is not None]
    t_fix = np.array([m["t"] for m in fixes])
    p_fix = np.array([frame.to_ned(m["lat"], m["lon"], m["alt"]) for m in fixes])
    v_fix = np.array([[m["speed"] * math.cos(m["course"]), m["speed"] * math.sin(m["course"])]
                      if m["course"] is not None else [0.0, 0.0] for m in fixes])
    k_fix = np.searchsorted(truth.t_s, t_fix)
    gps_err = np.linalg.norm(p_fix[:, :2] - truth.pos_n_m[k_fix, :2], axis=1)
    (g0, g1, _), = truth.gps_glitches
    (o0, o1), = truth.gps_outages
    glitch = (t_fix >= g0) & (t_fix < g1)
    flying = t_fix >= r["t"][0]  # from the smoother's first nav (its initialisation)
    i_nav = np.searchsorted(r["t"], t_fix).clip(0, len(r["t"]) - 1)
    nav_at_fix = e[i_nav]
    std_at_fix = np.hypot(r["std"][i_nav, 0], r["std"][i_nav, 1])
    # GPS-only at IMU rate: last fix extrapolated with its velocity
    j = np.searchsorted(t_fix, r["t"], side="right") - 1
    ok = j >= 0
    outage = (r["t"] >= o0) & (r["t"] < o1)
    ok &= ~outage  # a GPS-only navigator has nothing in the outage
    k_nav = np.searchsorted(truth.t_s, r["t"][ok])
    extrap = p_fix[j[ok], :2] + v_fix[j[ok]] * (r["t"][ok] - t_fix[j[ok]])[:, None]
    extrap_err = np.linalg.norm(extrap - truth.pos_n_m[k_nav, :2], axis=1)
    first10 = (r["t"] >= o0) & (r["t"] < o0 + 10.0)
    first10_pos = (r_pos["t"] >= o0) & (r_pos["t"] < o0 + 10.0)
    outage_pos = (r_pos["t"] >= o0) & (r_pos["t"] < o1)
    through = (r["t"] >= g0) & (r["t"] < g1 + 2.0)
    glitch_diag = [d for d in r["diag"] if d["source"] == "gps" and g0 <= d["t"] < g1]
    acc_b, gyr_b = core.bias
    return {
        "seed": seed,
        "rms_h_at_fixes_m": {"smoother": rms(nav_at_fix[flying]), "gps": rms(gps_err[flying])},
        "ratio_h_vs_gps_with_glitch": rms(nav_at_fix[flying]) / rms(gps_err[flying]),
        "ratio_h_vs_gps_without_glitch": rms(nav_at_fix[flying & ~glitch])
        / rms(gps_err[flying & ~glitch]),
        "ratio_h_vs_gps_extrapolated_imu_rate": rms(e[ok]) / rms(extrap_err),
        # consistency: the published horizontal sigma against the real error
        "pos_std_h_rms_at_fixes_m": rms(std_at_fix[flying & ~glitch]),
        "err_over_std_h_rms_at_fixes": rms(nav_at_fix[flying & ~glitch]
                                           / std_at_fix[flying & ~glitch]),
        "outage_first_10_s_max_m": float(e[first10].max()),
        "outage_max_m": float(e[outage].max()),
        "outage_positions_only_first_10_s_max_m": float(e_pos[first10_pos].max()),
        "outage_positions_only_max_m": float(e_pos[outage_pos].max()),
        "glitch_fixes": len(glitch_diag),
        "glitch_fixes_accepted": int(sum(d["fused"] for d in glitch_diag)),
        "glitch_max_error_m": float(e[through].max()),
        "acc_bias_rel_error": (np.abs(acc_b - samples.acc_bias_b_m_s2)
                               / np.abs(samples.acc_bias_b_m_s2)).tolist(),
        "gyr_bias_rel_error": (np.abs(gyr_b - samples.gyr_bias_b_rad_s)
                               / np.abs(samples.gyr_bias_b_rad_s)).tolist(),
        "update_wall_ms": {"median": 1e3 * float(np.median(r["wall"])),
                           "p99": 1e3 * float(np.percentile(r["wall"], 99))},
        "update_cpu_ms": {"median": 1e3 * float(np.median(r["cpu"])),
                          "p99": 1e3 * float(np.percentile(r["cpu"], 99))},
        "counters": r["counters"],
        "dropped": len(r["dropped"]),
    }


def long_run(duration_s: float) -> dict:
    rss_start = rss_mb()
    truth = make_truth("heli", seed=0, duration_s=duration_s)
    errors = SensorErrors()
    imu = imu_messages(simulate_imu(truth, errors, seed=0), truth)
    gps = simulate_gps(truth, errors, seed=0)
    rss_loaded = rss_mb()
    r = replay(sim_arrivals(imu, gps), LocalFrame(*truth.origin_deg_m))
    core = r["core"]
    first = r["kf_t"] < 300.0
    last = r["kf_t"] >= r["kf_t"][-1] - 300.0
    med = lambda x: 1e3 * float(np.median(x))  # noqa: E731
    return {
        "duration_s": float(truth.t_s[-1]),
        "keyframes": int(core.counters_["keyframes"]),
        "update_wall_ms_first_5_min": med(r["wall"][first]),
        "update_wall_ms_last_5_min": med(r["wall"][last]),
        "ratio_last_to_first_wall": med(r["wall"][last]) / med(r["wall"][first]),
        "update_cpu_ms_first_5_min": med(r["cpu"][first]),
        "update_cpu_ms_last_5_min": med(r["cpu"][last]),
        "ratio_last_to_first_cpu": med(r["cpu"][last]) / med(r["cpu"][first]),
        "update_wall_ms_p99": 1e3 * float(np.percentile(r["wall"], 99)),
        "update_cpu_ms_p99": 1e3 * float(np.percentile(r["cpu"], 99)),
        "update_cpu_ms_median_per_5_min": [med(r["cpu"][(r["kf_t"] >= a) & (r["kf_t"] < a + 300)])
                                           for a in np.arange(0.0, r["kf_t"][-1], 300.0)],
        "rss_mb_at_start": rss_start,
        "rss_mb_with_messages_loaded": rss_loaded,
        "rss_mb_at_end": rss_mb(),
    }


def gtsam_example_held_out(used_every: int) -> tuple[dict, np.ndarray, np.ndarray]:
    """GTSAM's shipped KITTI example (rotation prior relaxed); its estimates at GPS epochs."""
    from gtsam import noiseModel
    from gtsam.examples import IMUKittiExampleGPS as example
    from gtsam.symbol_shorthand import X

    with contextlib.redirect_stdout(io.StringIO()):
        calib, imu, gps = example.loadKittiData()
        first = 1
        start = time.perf_counter()
        isam = example.optimize(
            gps, imu, noiseModel.Diagonal.Precisions(np.asarray([1e-2] * 3 + [1.0] * 3)),
            noiseModel.Diagonal.Sigmas(np.ones(3) * 1000.0),
            noiseModel.Diagonal.Sigmas(np.asarray([0.1] * 3 + [5.00e-05] * 3)),
            noiseModel.Diagonal.Precisions(np.asarray([0, 0, 0] + [1.0 / 0.07] * 3)),
            calib, first, used_every)
        wall_s = time.perf_counter() - start
    est = isam.calculateEstimate()
    idx = np.arange(first, len(gps))
    pos = np.array([est.atPose3(X(int(i))).translation() for i in idx])
    return {"wall_s": wall_s, "gtsam": version("gtsam")}, idx, pos


def kitti_bench(used_every: int = 10) -> dict:
    if not KITTI_DIR.is_dir():
        return {"skipped": f"{KITTI_DIR.name} not present beside this checkout"}
    data = kitti.load(KITTI_DIR)
    n = len(data.t_gps_s)
    used = sorted({1, 2} | {i for i in range(n) if i % used_every == 0})
    frame = LocalFrame(*kitti.ORIGIN_DEG_M)
    items = merge_by_time(imu=kitti.imu_messages(data), gps=kitti.gps_messages(data, used))
    held = np.array([i for i in range(n) if i not in used and data.t_gps_s[i] > data.t_gps_s[2]])
    truth = data.pos_n_m[held]
    t_held = data.t_gps_s[held]

    def at(t_src, p_src):
        return np.column_stack([np.interp(t_held, t_src, p_src[:, a]) for a in range(3)])

    out, err = {}, {}
    # with the default gate, and with it open: these RTK fixes have no glitch, and
    # after 10 s on the IMU alone the linearised prediction is over-confident
    for name, over in (("gated", {}), ("gate_open", {"gps_gate_chi2": 1e9})):
        r = replay(items, frame, kitti.SETTINGS | over, services=("smoother",),
                   smoothed_every=5)
        core = r["core"]
        err[f"ours_{name}_real_time"] = np.linalg.norm(at(r["t"], r["pos"]) - truth, axis=1)
        ts = np.array(sorted(r["smoothed"]))
        # keyframe positions are in the core's own NED frame (its origin is the first fix)
        ps = np.array([frame.to_ned(*core.frame.to_geodetic(r["smoothed"][k])) for k in ts])
        err[f"ours_{name}_fixed_lag_smoothed"] = np.linalg.norm(at(ts, ps) - truth, axis=1)
        out[f"counters_{name}"] = r["counters"]
        out[f"update_wall_ms_median_{name}"] = 1e3 * float(np.median(r["wall"]))
    used_arr = np.array(used)
    err["gps_only_interpolated"] = np.linalg.norm(
        at(data.t_gps_s[used_arr], data.pos_n_m[used_arr]) - truth, axis=1)
    out |= {k: rms(v) for k, v in err.items()}
    info, idx, pos_enu = gtsam_example_held_out(used_every)
    # the example works in the files' z-up frame: compare in it (ENU of ours)
    ex = {int(i): p for i, p in zip(idx, pos_enu)}
    ex_held = [i for i in held if i in ex]
    enu = np.column_stack([data.pos_n_m[:, 1], data.pos_n_m[:, 0], -data.pos_n_m[:, 2]])
    gt_err = np.linalg.norm(np.array([ex[i] for i in ex_held]) - enu[ex_held], axis=1)
    out["gtsam_example_full_smoother"] = rms(gt_err)
    out["gtsam_example_info"] = info
    out["held_out_fixes"] = int(len(held))
    out["used_fixes"] = len(used)
    out["ratios_to_gtsam_example"] = {k: out[k] / out["gtsam_example_full_smoother"]
                                      for k in err}
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--long-s", type=float, default=1800.0)
    args = p.parse_args()
    t0, cpu0 = time.perf_counter(), time.process_time()
    results = {"profile": DEFAULT_PROFILE, "navigator": "smoother",
               "path": "shared.offline.run_services over the default profile's attitude, "
                       "heading and smoother pipelines (tests.helpers.deployed_pipelines, the "
                       "smoother as navigator); simulated imu and gps in arrival order (gps "
                       f"{SIM_GPS_ARRIVAL_S} s after its fix); KITTI: the smoother's pipeline "
                       "alone with kitti.SETTINGS, each message at its own time",
               "args": vars(args),
               "settings": dataclasses.asdict(deployed("smoother", SmootherSettings).settings),
               "deviations": {"white_gps": {"smoother": WHITE_GPS, "why": "the GPS error "
                                            "taken as white: what the slow-error state buys"},
                              "kitti": {"smoother": kitti.SETTINGS, "why": "the data set's "
                                        "RTK fixes and car IMU"}},
               "timing": "update cost: wall and CPU (time.process_time) of each push that "
                         "added a keyframe; host loaded (1-min load average "
                         f"{os.getloadavg()[0]:.1f} at start on {os.cpu_count()} CPUs)",
               "heli": []}
    for seed in range(args.seeds):
        res = heli_seed(seed)
        results["heli"].append(res)
        res["white_gps"] = {k: v for k, v in heli_seed(seed, WHITE_GPS).items() if k != "seed"}
        print(f"heli seed {seed}: ratio vs GPS at fixes {res['ratio_h_vs_gps_with_glitch']:.3f} "
              f"(without glitch {res['ratio_h_vs_gps_without_glitch']:.3f}), vs GPS extrapolated "
              f"{res['ratio_h_vs_gps_extrapolated_imu_rate']:.3f}; sigma_h "
              f"{res['pos_std_h_rms_at_fixes_m']:.2f} m, err/sigma "
              f"{res['err_over_std_h_rms_at_fixes']:.2f}; outage first 10 s "
              f"{res['outage_first_10_s_max_m']:.2f} m, max {res['outage_max_m']:.2f} m "
              f"(positions only {res['outage_positions_only_first_10_s_max_m']:.2f} / "
              f"{res['outage_positions_only_max_m']:.2f} m); glitch accepted "
              f"{res['glitch_fixes_accepted']}/{res['glitch_fixes']}, max "
              f"{res['glitch_max_error_m']:.2f} m; bias rel err acc "
              f"{np.round(res['acc_bias_rel_error'], 3).tolist()} gyr "
              f"{np.round(res['gyr_bias_rel_error'], 3).tolist()}; update ms median "
              f"{res['update_wall_ms']['median']:.2f} p99 {res['update_wall_ms']['p99']:.2f} "
              f"(cpu {res['update_cpu_ms']['median']:.2f} / {res['update_cpu_ms']['p99']:.2f})",
              flush=True)
        es = res["white_gps"]
        print(f"  GPS error taken as white: ratio {es['ratio_h_vs_gps_with_glitch']:.3f} (without "
              f"glitch {es['ratio_h_vs_gps_without_glitch']:.3f}); sigma_h "
              f"{es['pos_std_h_rms_at_fixes_m']:.2f} m, err/sigma "
              f"{es['err_over_std_h_rms_at_fixes']:.2f}; outage {es['outage_first_10_s_max_m']:.2f}"
              f" / {es['outage_max_m']:.2f} m; glitch accepted {es['glitch_fixes_accepted']}, max "
              f"{es['glitch_max_error_m']:.2f} m; bias rel err acc "
              f"{np.round(es['acc_bias_rel_error'], 3).tolist()}; update cpu ms median "
              f"{es['update_cpu_ms']['median']:.2f} p99 {es['update_cpu_ms']['p99']:.2f}",
              flush=True)
    results["against_gtsam_fixed_lag"] = cost_against_gtsam_fixed_lag(0)
    print("against GTSAM's IncrementalFixedLagSmoother, seed 0:",
          json.dumps(results["against_gtsam_fixed_lag"]), flush=True)
    results["kitti"] = kitti_bench()
    print("kitti:", json.dumps(results["kitti"], indent=1), flush=True)
    results["long"] = long_run(args.long_s)
    print("long run:", json.dumps(results["long"], indent=1), flush=True)
    results["wall_s"] = time.perf_counter() - t0
    results["cpu_s"] = time.process_time() - cpu0
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=1, default=float) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
