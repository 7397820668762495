"""Heading benchmark: compass accuracy after calibration, fallbacks, real data.

Run: ``.venv/bin/python -m tests.bench.bench_heading [--seeds N] [--quick]``.
Prints the figures and writes ``tests/bench/results/heading.json``.

Simulated (services.sim, default sensor errors: hard iron up to +-15 uT per
axis, soft iron 1 +- 0.10 diagonal, +-0.05 off-diagonal, 0.3 uT noise,
75 Hz fresh mag), several seeds, heading RMS error (deg) of the service's
output against the true magnetic heading (ZYX yaw minus the simulated
declination):

* bench (tilts and turns, the pattern twice: the first pass calibrates, the
  second is scored): uncalibrated; the online auto-calibration as the
  service runs it; the 3D ellipsoid fit with the down direction; what a user
  would pick otherwise (plain least-squares sphere fit: hard iron only;
  per-axis min-max: hard iron only); the thesis's planar fit.
* rover (flat turns only, three loops: the first 60 % calibrates, the rest is
  scored): the same, where the ellipsoid fit is the level-turns case, with
  and without the down direction, and the planar fit is the thesis's own
  method for such vehicles.
* rover with no magnetometer at all: the GPS-course fallback (1 Hz fixes,
  gyro carrying the heading in between), scored while moving faster than
  the fallback's speed threshold and over the whole scored window.

Roll and pitch come from the truth and from the attitude service's core
(services.attitude, run over the same IMU stream); both are reported.

The "offline" fits use the samples the service itself would keep (every
0.1 s once the field has turned 3 deg) during the calibration window; the
calibration is then held fixed and the service's core runs over the scored
window (from 10 s before it, to settle).

Real data (BROAD, two trials): the sensor frame is converted once at the
edge, sensor (z up) to FRD with diag(1, -1, -1) and ENU to NED.  The
compass auto-calibrates online; roll and pitch from the optical truth and
from the attitude core.  The error is BROAD's heading error (rotation about
the vertical of ``q_est * conj(q_opt)``, RMSE over the movement samples).
BROAD's optical frame is aligned with magnetic north by the dataset's
authors, and the published Madgwick runs start from their own first
acc/mag sample without any further alignment; we report the same
(unaligned) and, beside it, with the constant heading offset between
magnetic north and the mocap frame removed (circular mean of the error over
the first 10 s of movement).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from services.attitude.core import make_core
from services.attitude.settings import AttitudeSettings
from services.heading.calib import fit_ellipsoid, fit_minmax, fit_planar, fit_sphere
from services.heading.core import HeadingCore, SampleDropped, down_b
from services.heading.settings import HeadingSettings
from services.sim.scenarios import make_truth
from services.sim.sensors import SensorErrors, imu_messages, simulate_gps, simulate_imu
from shared import frames, messages

RESULTS = Path(__file__).resolve().parent / "results" / "heading.json"
DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "broad"
BROAD_TRIALS = ("02_undisturbed_slow_rotation_B", "07_undisturbed_fast_rotation_B")


# ---- helpers ------------------------------------------------------------------

def rms_deg(err_rad) -> float:
    err = np.asarray(err_rad)
    return float(np.degrees(np.sqrt(np.mean(err * err)))) if err.size else float("nan")


def truth_attitudes(truth, gyro_bias):
    eul = truth.euler_rad
    return [messages.make("attitude", t=float(t), src_ns=0, seq=i, roll=float(e[0]),
                          pitch=float(e[1]), yaw=float(e[2]), q=truth.q_nb[i].tolist(),
                          std=[0.001] * 3, gyro_bias=list(gyro_bias))
            for i, (t, e) in enumerate(zip(truth.t_s, eul))]


def core_attitudes(imu_msgs):
    """The attitude service's core over the stream; None where it has no output."""
    core = make_core(AttitudeSettings())
    out = []
    for m in imu_msgs:
        try:
            att, _ = core.on_imu(m)
        except ValueError:
            att = None
        out.append(att if att is None or att.get("aligned", True) else None)
    return out


def run_core(settings, imu_msgs, attitudes, cal=None, gps=(), t_from=-math.inf):
    """Heading messages of a core fed from t_from on; also the core."""
    core = HeadingCore(settings, cal)
    gps = [g for g in gps if g["t"] >= t_from]
    out = []
    for m, att in zip(imu_msgs, attitudes):
        if m["t"] < t_from:
            continue
        while gps and gps[0]["t"] <= m["t"]:
            try:
                core.on_gps(gps.pop(0))
            except SampleDropped:
                pass
        if att is not None:
            core.on_attitude(att)
        for kind, o in core.on_imu(m):
            if kind == "heading":
                out.append(o)
    return out, core


def heading_errors(headings, yaw_mag_rad, t_s, t_from, select=None):
    idx = {round(float(t), 6): i for i, t in enumerate(t_s)}
    err = []
    for h in headings:
        if h["t"] < t_from:
            continue
        i = idx[round(h["t"], 6)]
        if select is None or select[i]:
            err.append(frames.wrap_pi(h["heading"] - yaw_mag_rad[i]))
    return np.array(err)


def kept_samples(imu_msgs, attitudes, t_end, period_s=0.1, step_deg=3.0):
    """The service's sample decimation (settings defaults) over t < t_end."""
    mag, down, last_t, last_u = [], [], -math.inf, None
    for m, att in zip(imu_msgs, attitudes):
        if m["t"] >= t_end:
            break
        if m["mag"] is None or att is None:
            continue
        raw = np.array(m["mag"])
        u = raw / np.linalg.norm(raw)
        if m["t"] - last_t < period_s or (
                last_u is not None and u @ last_u > math.cos(math.radians(step_deg))):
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


# ---- simulated scenarios ----------------------------------------------------------

def sim_case(scenario, seed, duration_s, calib_fraction, methods, gps_fallback=False):
    truth = make_truth(scenario, seed=seed, duration_s=duration_s)
    errors = SensorErrors()
    imu = simulate_imu(truth, errors, seed=seed)
    msgs = imu_messages(imu, truth)
    decl = math.atan2(truth.mag_n_uT[1], truth.mag_n_uT[0])
    field = float(np.linalg.norm(truth.mag_n_uT))
    yaw_mag = truth.euler_rad[:, 2] - decl
    t_eval = float(truth.t_s[-1]) * calib_fraction
    settings = HeadingSettings(declination_deg=math.degrees(decl), expected_field_uT=field)
    fixed = HeadingSettings(declination_deg=math.degrees(decl), expected_field_uT=field,
                            auto_calibrate=False)
    res = {"iron": {"hard_iron_uT": imu.mag_hard_iron_b_uT.tolist(),
                    "soft_iron": imu.mag_soft_iron.ravel().tolist()}, "t_eval_s": t_eval}
    sources = {"truth": truth_attitudes(truth, imu.gyr_bias_b_rad_s),
               "attitude_core": core_attitudes(msgs)}
    for src, atts in sources.items():
        r = {}
        heads, _ = run_core(fixed, msgs, atts, t_from=t_eval - 10.0)
        r["uncalibrated"] = rms_deg(heading_errors(heads, yaw_mag, truth.t_s, t_eval))
        heads, core = run_core(settings, msgs, atts)
        cal_t = next((h["t"] for h in heads if h["calibrated"]), None)
        r["auto"] = rms_deg(heading_errors(heads, yaw_mag, truth.t_s, t_eval))
        r["auto_calibrated_at_s"] = cal_t
        r["auto_method"] = None if core.calibration is None else core.calibration.method
        mag, down = kept_samples(msgs, atts, t_eval)
        for name in methods:
            cal = offline_fit(name, mag, down, field)
            heads, _ = run_core(fixed, msgs, atts, cal=cal, t_from=t_eval - 10.0)
            r[name] = rms_deg(heading_errors(heads, yaw_mag, truth.t_s, t_eval))
            if name.startswith("ellipsoid"):
                r[name + "_quality"] = {"coverage": cal.quality.coverage,
                                        "heading_coverage": cal.quality.heading_coverage,
                                        "residual_rms_uT": cal.quality.residual_rms_uT,
                                        "cond": cal.quality.cond}
        if gps_fallback:
            gps = simulate_gps(truth, errors, seed=seed)
            no_mag = [m | {"mag": None} for m in msgs]
            heads, _ = run_core(settings, no_mag, atts, gps=gps, t_from=t_eval - 30.0)
            speed = np.linalg.norm(truth.vel_n_m_s[:, :2], axis=1)
            r["gps_course_moving"] = rms_deg(heading_errors(
                heads, yaw_mag, truth.t_s, t_eval, select=speed > settings.gps_min_speed_m_s))
            r["gps_course_all"] = rms_deg(heading_errors(heads, yaw_mag, truth.t_s, t_eval))
            r["gps_course_sources"] = sorted({h["heading_source"] for h in heads})
        res[src] = r
    return res


# ---- BROAD --------------------------------------------------------------------

D_BS = np.diag([1.0, -1.0, -1.0])                              # sensor (z up) -> FRD
C_NE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # ENU -> NED


def broad_trial(name):
    d = np.load(DATA / f"{name}.npz")
    fs = float(d["sampling_rate"].ravel()[0])
    acc, gyr, mag = (d[k] @ D_BS.T for k in ("imu_acc", "imu_gyr", "imu_mag"))
    q_opt = d["opt_quat"]
    move = d["movement"].ravel().astype(bool)
    n = len(acc)
    t = np.arange(n) / fs
    msgs = [messages.make("imu", t=float(t[i]), src_ns=i, seq=i, acc=acc[i].tolist(),
                          gyr=gyr[i].tolist(), mag=mag[i].tolist()) for i in range(n)]
    C_nb = np.full((n, 3, 3), np.nan)
    ok = np.all(np.isfinite(q_opt), axis=1)
    for i in np.flatnonzero(ok):
        C_nb[i] = C_NE @ frames.quat_to_dcm(q_opt[i]) @ D_BS.T
    eul = np.array([frames.quat_to_euler(frames.dcm_to_quat(C)) if ok[i] else (np.nan,) * 3
                    for i, C in enumerate(C_nb)])
    # truth attitude messages carry the last valid optical roll/pitch over dropouts
    truth_att, last = [], None
    for i in range(n):
        if ok[i]:
            last = messages.make("attitude", t=float(t[i]), src_ns=i, seq=i,
                                 roll=float(eul[i, 0]), pitch=float(eul[i, 1]),
                                 yaw=float(eul[i, 2]), q=[1.0, 0.0, 0.0, 0.0],
                                 std=[0.001] * 3, gyro_bias=[0.0] * 3)
        truth_att.append(None if last is None else last | {"t": float(t[i])})
    res = {"samples": n, "rate_hz": fs}
    published = json.loads((DATA / "results_madgwick_average_rmse.json").read_text())
    res["madgwick_published"] = published["trials"][name]
    for src, atts in (("truth", truth_att), ("attitude_core", core_attitudes(msgs))):
        settings = HeadingSettings(dt_max_s=0.1)
        heads, core = run_core(settings, msgs, atts)
        by_t = {round(h["t"], 9): h for h in heads}
        err, err_t = [], []
        for i in range(n):
            h = by_t.get(round(float(t[i]), 9))
            a = atts[i]
            if h is None or a is None or not ok[i]:
                continue
            C_est = frames.euler_to_dcm(a["roll"], a["pitch"], h["heading"])
            # BROAD's error: heading part of q_est * conj(q_opt), both sensor -> ENU
            C_es_est = C_NE.T @ C_est @ D_BS
            q_err = frames.quat_mult(frames.dcm_to_quat(C_es_est), frames.quat_conj(
                frames.quat_normalize(q_opt[i])))
            e = 2.0 * math.atan2(q_err[3], q_err[0])  # signed rotation about the vertical
            err.append(frames.wrap_pi(e))
            err_t.append(i)
        err, err_t = np.array(err), np.array(err_t)
        moving = move[err_t]
        first = err_t[moving][0]
        early = moving & (err_t < first + int(10 * fs))
        offset = math.atan2(np.mean(np.sin(err[early])), np.mean(np.cos(err[early])))
        res[src] = {
            "heading_rmse_deg": rms_deg(err[moving]),
            "heading_rmse_offset_removed_deg": rms_deg(frames.wrap_pi(err[moving] - offset)),
            "offset_deg": math.degrees(offset),
            "calibrated_at_s": next((h["t"] for h in heads if h["calibrated"]), None),
            "calibration": None if core.calibration is None else {
                "method": core.calibration.method,
                "hard_iron_uT": core.calibration.hard_iron_b_uT.tolist(),
                "field_uT": core.calibration.field_uT,
                "residual_rms_uT": core.calibration.quality.residual_rms_uT}}
    return res


# ---- main ---------------------------------------------------------------------------

def summarise(cases, keys_):
    return {k: {"mean": float(np.mean([c[k] for c in cases])),
                "max": float(np.max([c[k] for c in cases]))} for k in keys_}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--quick", action="store_true", help="one seed, no BROAD")
    args = ap.parse_args()
    seeds = range(1 if args.quick else args.seeds)
    t0 = time.perf_counter()
    out = {"seeds": list(seeds), "sim": {}, "broad": {}}
    plans = {
        "bench": dict(duration_s=280.0, calib_fraction=0.5,
                      methods=("ellipsoid_down", "sphere", "minmax", "planar")),
        "rover": dict(duration_s=570.0, calib_fraction=0.6,
                      methods=("ellipsoid_down", "ellipsoid_no_down", "planar", "sphere",
                               "minmax"), gps_fallback=True),
    }
    for scenario, plan in plans.items():
        per_seed = [sim_case(scenario, s, **plan) for s in seeds]
        block = {"per_seed": per_seed}
        for src in ("truth", "attitude_core"):
            names = ["uncalibrated", "auto", *plan["methods"]]
            if plan.get("gps_fallback"):
                names += ["gps_course_moving", "gps_course_all"]
            summ = summarise([c[src] for c in per_seed], names)
            ours = summ["ellipsoid_down"]["mean"]
            summ["ratio_vs_ellipsoid_down"] = {
                k: summ[k]["mean"] / ours for k in ("sphere", "minmax", "planar", "uncalibrated")}
            block[src] = summ
        out["sim"][scenario] = block
        for src in ("truth", "attitude_core"):
            s = block[src]
            line = ", ".join(f"{k} {v['mean']:.2f}" for k, v in s.items()
                             if isinstance(v, dict) and "mean" in v)
            print(f"{scenario:6s} roll/pitch from {src:13s} heading RMS deg (mean over seeds): "
                  f"{line}")
            print(f"{'':6s} ratio to ours (ellipsoid with down): "
                  + ", ".join(f"{k} x{v:.1f}" for k, v in s["ratio_vs_ellipsoid_down"].items()))
    if not args.quick and DATA.is_dir():
        for name in BROAD_TRIALS:
            r = broad_trial(name)
            out["broad"][name] = r
            mw = r["madgwick_published"]["tagp_parameters"]["heading_rmse_deg"]
            for src in ("truth", "attitude_core"):
                print(f"BROAD {name} roll/pitch from {src}: heading RMSE "
                      f"{r[src]['heading_rmse_deg']:.2f} deg unaligned, "
                      f"{r[src]['heading_rmse_offset_removed_deg']:.2f} deg offset removed "
                      f"(offset {r[src]['offset_deg']:.2f} deg); published Madgwick {mw:.2f} deg "
                      f"(ratio x{r[src]['heading_rmse_deg'] / mw:.2f})")
    elif not DATA.is_dir():
        print("BROAD data not present beside this checkout: skipped")
    out["wall_s"] = time.perf_counter() - t0
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {RESULTS} ({out['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
