"""Attitude benchmark: accuracy on the simulator and on BROAD, cost, 1 kHz on the bus.

Run: ``.venv/bin/python -m tests.bench.bench_attitude [--seeds N] [--quick]``.
Prints the figures and writes ``tests/bench/results/attitude.json``.

Simulated (services.sim, default board errors: accelerometer bias up to
+-60 mg x, y and +-100 mg z, gyro offset up to +-2 deg/s, ARW 0.03
deg/s/rt(Hz), quantised counts; GPS speed at 1 Hz with 0.1 m/s noise),
scenarios bench, rover, heli, several seeds.  Roll and pitch RMS error (deg)
over every sample after the start-up rest (the first ``rest_samples`` =
1000 samples, 10 s at 100 Hz), for

* ``eskf``: the service's default core, fed the imu messages and the
  ``simulate_gps`` messages interleaved by t; ``eskf_along_track`` (the
  along-track term from the GPS speed derivative on) and
  ``eskf_no_compensation`` (no omega x v either) beside it;
  ``eskf_levelled_from_acc``: ``acc_level_at_rest`` off, so the start-up
  levels from the accelerometer and its bias (unobservable to a 6-state
  filter) stays in the tilt;
* ``seed``: the thesis's method (seed mode);
* ``ahrs`` Madgwick (``updateIMU``, default gain 0.033) and ``ahrs`` EKF
  (defaults), each with the same static calibration as ours: ``*_gyro_cal``
  subtracts the same rest-average gyro bias (the issue's comparison),
  ``*_full_cal`` also the accelerometer bias that our default
  (``acc_level_at_rest``) removes; both start from the same levelled
  attitude.  Frames at the edge, once: Madgwick's earth frame has z up and
  wants +g on z at rest, so it gets the body as FLU (``diag(1, -1, -1)`` on
  gyro and accelerometer) and its quaternion is mapped back with the same
  matrix on both sides; ahrs EKF with ``frame="ENU"`` (its gravity reference
  [0, 0, -1]) takes FRD data as is and returns q_nb (checked on static tilts
  in ``edge_check``).

Cost: microseconds of this process's CPU time (``time.process_time``: other
processes on the machine do not inflate it) per IMU sample of each method
over the same messages in the same run (best of 3 passes), and the ratio to
ours; ours also at 1 kHz.  The ahrs filters' figure includes the edge
conversion (two 3x3 products per sample); ours includes building the
attitude message dict.

Real data (BROAD, two trials, 285.7 Hz): sensor frame (z up) to FRD with
``diag(1, -1, -1)``, ENU to NED, at the edge.  BROAD's error definitions
(its paper, ``broad_utils.py``): ``e = q_est * conj(q_true)`` in the earth
frame, total = 2 acos|w|, heading = 2 atan|z / w|, inclination =
2 acos sqrt(w^2 + z^2), RMSE over the ``movement`` samples with truth.  These
are invariant under the ENU-NED change (w kept, z negated).  Our yaw is
gyro-only, so its heading is aligned once to the truth at the first truth
sample after start-up; the start pose is not level, so ``acc_level_at_rest``
is off.  The published Madgwick figures (9-D, magnetometer) are printed
beside ours; ahrs Madgwick 6-D with the same calibration and alignment too.

Bus at 1 kHz: a real router and ``python -m services.attitude`` as separate
processes; the benchmark publishes 11 s of simulated 1 kHz rover IMU in real
time (src_ns = publish time) and receives every attitude message: count,
gaps in seq, end-to-end latency percentiles (overall and per second: a
backlog would show as growth), how far the publisher itself fell behind its
schedule, the service's CPU share and its dropped count.  The latency tail
is the machine's scheduling: it is measured on whatever else runs there.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from ahrs.filters import EKF, Madgwick

from services.attitude.core import make_core
from services.attitude.replay import replay
from services.attitude.settings import AttitudeSettings
from services.sim.scenarios import make_truth
from services.sim.sensors import imu_messages, simulate_gps, simulate_imu
from shared import G0_M_S2, frames, keys, messages
from shared.runtime import BusSettings, open_session

REPO = Path(__file__).resolve().parents[2]
RESULTS = Path(__file__).resolve().parent / "results" / "attitude.json"
BROAD = REPO.parent / "shared" / "data" / "broad"
BROAD_TRIALS = ("02_undisturbed_slow_rotation_B", "07_undisturbed_fast_rotation_B")
SCENARIOS = ("bench", "rover", "heli")
FLU = np.diag([1.0, -1.0, -1.0])  # FRD <-> FLU (and NED <-> NWU): Madgwick's edge
R_NE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # ENU -> NED
S = AttitudeSettings()
ESKF_VARIANTS = {
    "eskf": S,
    "eskf_along_track": dataclasses.replace(S, along_track=True),
    "eskf_no_compensation": dataclasses.replace(S, along_track=False, centripetal=False),
    "eskf_levelled_from_acc": dataclasses.replace(S, acc_level_at_rest=False),
}
# Same static calibration, side by side: ours -> the ahrs runs it is compared with.
PAIRS = {"eskf": ("madgwick_full_cal", "ahrs_ekf_full_cal"),
         "eskf_levelled_from_acc": ("madgwick_gyro_cal", "ahrs_ekf_gyro_cal")}


# ---- the ahrs filters, converted at the edge ---------------------------------

class AhrsMadgwick:
    """ahrs Madgwick.updateIMU on FLU body data; returns q_nb (FRD to NED)."""

    name = "madgwick"

    def __init__(self, fs_hz, q_nb0):
        self.f = Madgwick(frequency=fs_hz)
        self.q = frames.dcm_to_quat(FLU @ frames.quat_to_dcm(q_nb0) @ FLU)

    def step(self, gyr_b, acc_b, dt):
        self.q = self.f.updateIMU(self.q, FLU @ gyr_b, FLU @ acc_b, dt=dt)

    def q_nb(self):
        return frames.dcm_to_quat(FLU @ frames.quat_to_dcm(self.q) @ FLU)


class AhrsEkf:
    """ahrs EKF (frame "ENU": gravity reference [0, 0, -1]) on FRD data; q_nb."""

    name = "ahrs_ekf"

    def __init__(self, fs_hz, q_nb0):
        self.f = EKF(frequency=fs_hz, frame="ENU")
        self.q = np.array(q_nb0, dtype=float)

    def step(self, gyr_b, acc_b, dt):
        self.q = self.f.update(self.q, gyr_b, acc_b, dt=dt)

    def q_nb(self):
        return self.q


def edge_check():
    """Both ahrs filters recover a static tilt through the edge conversions (deg)."""
    roll, pitch = math.radians(12.0), math.radians(-7.0)
    f_b = frames.euler_to_dcm(roll, pitch, 0.4).T @ np.array([0.0, 0.0, -G0_M_S2])
    rng = np.random.default_rng(0)
    out = {}
    for cls in (AhrsMadgwick, AhrsEkf):
        flt = cls(100.0, np.array([1.0, 0.0, 0.0, 0.0]))
        for _ in range(4000):
            flt.step(rng.normal(0, 1e-3, 3), f_b + rng.normal(0, 0.01, 3), 0.01)
        r, p, _ = frames.quat_to_euler(flt.q_nb())
        out[cls.name] = [math.degrees(r), math.degrees(p)]
        assert abs(r - roll) < math.radians(0.2) and abs(p - pitch) < math.radians(0.2), out
    return out


def run_ahrs(cls, imu, fs_hz, n_rest, acc_cal):
    """q_nb (N, 4) from sample n_rest - 1 on, with the service's static calibration."""
    acc = np.array([m["acc"] for m in imu])
    gyr = np.array([m["gyr"] for m in imu])
    t = np.array([m["t"] for m in imu])
    gyr_bias = gyr[:n_rest].mean(axis=0)
    acc_mean = acc[:n_rest].mean(axis=0)
    acc_bias = acc_mean - np.array([0.0, 0.0, -G0_M_S2]) if acc_cal else np.zeros(3)
    fx, fy, fz = acc_mean - acc_bias
    q0 = frames.euler_to_quat(math.atan2(-fy, -fz), math.atan2(fx, math.hypot(fy, fz)), 0.0)
    flt = cls(fs_hz, q0)
    out = np.zeros((len(imu), 4))
    out[n_rest - 1] = q0
    gyr_c, acc_c = gyr - gyr_bias, acc - acc_bias
    t0 = time.process_time()
    for k in range(n_rest, len(imu)):
        flt.step(gyr_c[k], acc_c[k], t[k] - t[k - 1])
        out[k] = flt.q_nb()
    cost_us = 1e6 * (time.process_time() - t0) / (len(imu) - n_rest)
    return out, cost_us


# ---- scoring -----------------------------------------------------------------

def rms_deg(err_rad):
    return float(np.degrees(np.sqrt(np.mean(np.square(err_rad)))))


def tilt_scores(q_est, q_true, std=None):
    est = np.array([frames.quat_to_euler(q) for q in q_est])
    tru = np.array([frames.quat_to_euler(q) for q in q_true])
    err = frames.wrap_pi(est[:, :2] - tru[:, :2])
    out = {"roll_rms_deg": rms_deg(err[:, 0]), "pitch_rms_deg": rms_deg(err[:, 1]),
           "roll_max_deg": float(np.degrees(np.abs(err[:, 0]).max())),
           "pitch_max_deg": float(np.degrees(np.abs(err[:, 1]).max()))}
    if std is not None:
        z = np.sqrt(np.mean((err / std[:, :2]) ** 2, axis=0))
        out["roll_rms_err_over_sigma"], out["pitch_rms_err_over_sigma"] = map(float, z)
    return out


def sim_case(name, seed):
    truth = make_truth(name, seed=seed)
    samples = simulate_imu(truth, seed=seed)
    imu = imu_messages(samples, truth)
    gps = simulate_gps(truth, seed=seed)
    n_rest = S.rest_samples
    scored = slice(n_rest - 1, None)
    q_true = truth.q_nb[scored]
    res = {}
    for label, settings in ESKF_VARIANTS.items():
        run = replay(make_core(settings), imu, gps)
        assert run.aligned[n_rest - 1] and not run.aligned[n_rest - 2] and not run.dropped
        res[label] = tilt_scores(run.q_nb[scored], q_true, run.std_rad[scored])
        if label == "eskf":
            rej = [d for d in run.diags if not d["fused"]]
            res[label]["corrections"] = len(run.diags)
            res[label]["rejected"] = {r: sum(d["reason"] == r for d in rej)
                                      for r in ("|f| far from g", "gate")}
            res[label]["gyro_bias_err_rad_s"] = (run.gyro_bias_rad_s[-1]
                                                 - samples.gyr_bias_b_rad_s).tolist()
    run = replay(make_core(dataclasses.replace(S, mode="seed")), imu)
    res["seed"] = tilt_scores(run.q_nb[scored], q_true)
    for cls in (AhrsMadgwick, AhrsEkf):
        for acc_cal in (False, True):
            q, _ = run_ahrs(cls, imu, truth.imu_rate_hz, n_rest, acc_cal)
            res[f"{cls.name}_{'full' if acc_cal else 'gyro'}_cal"] = tilt_scores(q[scored],
                                                                                 q_true)
    return res


def summarise(per_seed):
    out = {}
    for method in per_seed[0]:
        out[method] = {}
        for k in ("roll_rms_deg", "pitch_rms_deg"):
            vals = [c[method][k] for c in per_seed]
            out[method][k] = {"mean": float(np.mean(vals)), "worst": float(np.max(vals))}
    return out


# ---- cost --------------------------------------------------------------------

def cost_case(rate_hz=100.0, seconds=60.0):
    truth = make_truth("rover", seed=0, imu_rate_hz=rate_hz, duration_s=seconds)
    imu = imu_messages(simulate_imu(truth, seed=0), truth)
    n_rest = S.rest_samples
    out = {}
    for label, settings in (("eskf", S), ("seed", dataclasses.replace(S, mode="seed"))):
        best = math.inf
        for _ in range(3):
            core = make_core(settings)
            for m in imu[:n_rest]:
                core.on_imu(m)
            t0 = time.process_time()
            for m in imu[n_rest:]:
                core.on_imu(m)
            best = min(best, (time.process_time() - t0) / (len(imu) - n_rest))
        out[label] = 1e6 * best
    if rate_hz == 100.0:
        for cls in (AhrsMadgwick, AhrsEkf):
            out[cls.name] = min(run_ahrs(cls, imu, rate_hz, n_rest, True)[1] for _ in range(3))
    return out


# ---- BROAD -------------------------------------------------------------------

def broad_errors(q_est, q_true):
    """BROAD's total, heading and inclination errors (rad) of q_est against q_true."""
    e = np.array([frames.quat_mult(a, frames.quat_conj(b)) for a, b in zip(q_est, q_true)])
    w, z = np.abs(e[:, 0]), e[:, 3]
    total = 2.0 * np.arccos(np.clip(w, 0.0, 1.0))
    heading = 2.0 * np.arctan(np.abs(z / w))
    incl = 2.0 * np.arccos(np.clip(np.sqrt(e[:, 0] ** 2 + z ** 2), 0.0, 1.0))
    return total, heading, incl


def align_heading(q_est, q_true, k):
    """Rotate q_est about NED down so that its heading error is zero at sample k."""
    e = frames.quat_mult(q_est[k], frames.quat_conj(q_true[k]))
    fix = frames.rotvec_to_quat([0.0, 0.0, -2.0 * math.atan2(e[3], e[0])])
    return np.array([frames.quat_mult(fix, q) for q in q_est])


def broad_trial(name):
    d = np.load(BROAD / f"{name}.npz")
    fs = float(d["sampling_rate"].ravel()[0])
    acc_b = d["imu_acc"] @ FLU  # sensor (z up) to FRD: diag(1, -1, -1)
    gyr_b = d["imu_gyr"] @ FLU
    C_es = np.array([frames.quat_to_dcm(q) if np.all(np.isfinite(q)) else np.full((3, 3), np.nan)
                     for q in d["opt_quat"]])
    valid = np.all(np.isfinite(d["opt_quat"]), axis=1)
    q_true = np.full((len(acc_b), 4), np.nan)
    q_true[valid] = [frames.dcm_to_quat(R_NE @ C @ FLU) for C in C_es[valid]]
    t = np.arange(len(acc_b)) / fs
    imu = [{"v": 1, "t": float(ti), "src_ns": 0, "seq": k, "acc": a.tolist(), "gyr": g.tolist(),
            "mag": None} for k, (ti, a, g) in enumerate(zip(t, acc_b, gyr_b))]
    settings = dataclasses.replace(S, acc_level_at_rest=False)
    n_rest = settings.rest_samples
    scored = (d["movement"].ravel() > 0) & valid
    ref = int(np.argmax(valid & (np.arange(len(t)) >= n_rest - 1)))
    estimates = {"eskf": replay(make_core(settings), imu).q_nb}
    q_mw, _ = run_ahrs(AhrsMadgwick, imu, fs, n_rest, acc_cal=False)
    estimates["ahrs_madgwick_6d_gyro_cal"] = q_mw
    out = {"samples_scored": int(scored.sum()), "heading_aligned_at_s": float(t[ref])}
    for label, q in estimates.items():
        q = align_heading(q, q_true, ref)
        total, heading, incl = broad_errors(q[scored], q_true[scored])
        out[label] = {"total_rmse_deg": rms_deg(total), "heading_rmse_deg": rms_deg(heading),
                      "inclination_rmse_deg": rms_deg(incl)}
    pub = json.loads((BROAD / "results_madgwick_average_rmse.json").read_text())
    out["madgwick_9d_published"] = pub["trials"][name]["tagp_parameters"]
    return out


# ---- 1 kHz on the bus --------------------------------------------------------

def cpu_s(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bus_case(seconds=11.0):
    truth = make_truth("rover", seed=0, imu_rate_hz=1000.0, duration_s=24.0)
    samples = simulate_imu(truth, seed=0)
    start = int(11.0 * 1000)  # 1 s of rest before the rover sets off at 12 s
    imu = imu_messages(samples, truth)[start:start + int(seconds * 1000)]
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    env = os.environ | {"PYTHONUNBUFFERED": "1"}
    router = subprocess.Popen([sys.executable, "-m", "services.router", "--router", endpoint],
                              cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    assert "listening" in router.stdout.readline()
    cfg = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False)
    cfg.write("[attitude]\nrest_samples = 1000\n")
    cfg.close()
    svc = subprocess.Popen([sys.executable, "-m", "services.attitude", "--config", cfg.name,
                            "--router", endpoint, "--vid", "bench"], cwd=REPO, env=env)
    session = open_session(BusSettings(router=endpoint))
    got, status = [], []
    lock = threading.Lock()

    def on_att(sample):
        now = time.monotonic_ns()
        with lock:
            got.append((now, sample.payload.to_bytes()))

    subs = [session.declare_subscriber(keys.attitude("bench"), on_att),
            session.declare_subscriber(keys.status("bench", "attitude"),
                                       lambda s: status.append(s.payload.to_bytes()))]
    pub = session.declare_publisher(keys.imu("bench"),
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        deadline = time.monotonic() + 20
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        cpu0 = cpu_s(svc.pid)
        t_start = time.monotonic()
        behind_max = 0.0
        for k, m in enumerate(imu):
            target = t_start + k * 0.001
            while (now := time.monotonic()) < target:
                if target - now > 0.0015:
                    time.sleep(0.0005)
            behind_max = max(behind_max, now - target)
            pub.put(messages.encode("imu", m | {"src_ns": time.monotonic_ns()}))
        publish_s = time.monotonic() - t_start
        deadline = time.monotonic() + 10
        while len(got) < len(imu) and time.monotonic() < deadline:
            time.sleep(0.01)
        cpu = cpu_s(svc.pid) - cpu0
        time.sleep(1.2)  # one more status period
        decoded = [(now, messages.decode("attitude", p)) for now, p in got]
        lat_ms = np.array([(now - a["src_ns"]) / 1e6 for now, a in decoded])
        seqs = [a["seq"] for _, a in decoded]
        st = messages.decode("status", status[-1]) if status else {}
        return {"published": len(imu), "received": len(decoded),
                "in_order_no_gaps": seqs == [m["seq"] for m in imu],
                "publish_s": publish_s, "publisher_behind_max_ms": 1e3 * behind_max,
                "latency_ms": {"p50": float(np.percentile(lat_ms, 50)),
                               "p99": float(np.percentile(lat_ms, 99)),
                               "max": float(lat_ms.max())},
                "latency_p99_ms_per_second": [float(np.percentile(c, 99))
                                              for c in np.array_split(lat_ms, len(lat_ms) // 1000)],
                "service_cpu_fraction": cpu / publish_s,
                "service_dropped": st.get("dropped"), "service_errors": st.get("errors")}
    finally:
        for s in subs:
            s.undeclare()
        pub.undeclare()
        session.close()
        for p in (svc, router):
            p.terminate()
            p.wait(timeout=10)
        os.unlink(cfg.name)


# ---- main --------------------------------------------------------------------

def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="one seed, no BROAD, no bus")
    args = ap.parse_args()
    seeds = list(range(1 if args.quick else args.seeds))
    t0 = time.perf_counter()
    out = {"seeds": seeds, "settings": dataclasses.asdict(S), "edge_check_deg": edge_check()}

    cost = cost_case(100.0)
    cost["ratio_madgwick_over_eskf"] = cost["madgwick"] / cost["eskf"]
    cost["ratio_ahrs_ekf_over_eskf"] = cost["ahrs_ekf"] / cost["eskf"]
    cost["eskf_at_1khz"] = cost_case(1000.0, seconds=20.0)["eskf"]
    out["cost_us_per_sample"] = cost
    print("cost us/sample at 100 Hz: " + ", ".join(
        f"{k} {v:.1f}" for k, v in cost.items() if not k.startswith("ratio")))
    print(f"  Madgwick / eskf = x{cost['ratio_madgwick_over_eskf']:.1f}, "
          f"ahrs EKF / eskf = x{cost['ratio_ahrs_ekf_over_eskf']:.1f}")

    out["sim"] = {}
    for name in SCENARIOS:
        per_seed = [sim_case(name, s) for s in seeds]
        summ = summarise(per_seed)
        ours = summ["eskf"]
        never_worse = {f"{ours_m} vs {m}": all(c[ours_m][k] <= c[m][k] for c in per_seed
                                               for k in ("roll_rms_deg", "pitch_rms_deg"))
                       for ours_m, theirs in PAIRS.items() for m in theirs}
        out["sim"][name] = {"per_seed": per_seed, "summary": summ,
                            "eskf_never_worse_than": never_worse}
        print(f"{name}: roll / pitch RMS deg, mean (worst) over seeds {seeds}")
        for m, v in summ.items():
            print(f"  {m:22s} {v['roll_rms_deg']['mean']:6.3f} ({v['roll_rms_deg']['worst']:.3f})"
                  f"  {v['pitch_rms_deg']['mean']:6.3f} ({v['pitch_rms_deg']['worst']:.3f})")
        e = per_seed[0]["eskf"]
        print(f"  eskf rms(err/sigma) roll {e['roll_rms_err_over_sigma']:.2f} pitch "
              f"{e['pitch_rms_err_over_sigma']:.2f} (seed 0); rejected {e['rejected']} of "
              f"{e['corrections']}; worst eskf "
              f"{max(ours['roll_rms_deg']['worst'], ours['pitch_rms_deg']['worst']):.3f}")
        print(f"  never worse (every seed, roll and pitch): {never_worse}")

    if not args.quick and BROAD.is_dir():
        out["broad"] = {}
        for name in BROAD_TRIALS:
            r = broad_trial(name)
            out["broad"][name] = r
            print(f"BROAD {name} (RMSE deg, heading aligned once at "
                  f"{r['heading_aligned_at_s']:.1f} s):")
            for label in ("eskf", "ahrs_madgwick_6d_gyro_cal", "madgwick_9d_published"):
                v = r[label]
                print(f"  {label:26s} inclination {v['inclination_rmse_deg']:.2f}  heading "
                      f"{v['heading_rmse_deg']:.2f}  total {v['total_rmse_deg']:.2f}")
    if not args.quick:
        out["bus_1khz"] = b = bus_case()
        print(f"bus 1 kHz: {b['received']}/{b['published']} attitude messages, in order "
              f"{b['in_order_no_gaps']}, latency ms p50 {b['latency_ms']['p50']:.2f} p99 "
              f"{b['latency_ms']['p99']:.2f} max {b['latency_ms']['max']:.2f}, service CPU "
              f"{100 * b['service_cpu_fraction']:.0f} %, dropped {b['service_dropped']}")
    out["wall_s"] = time.perf_counter() - t0
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1))
    print(f"wrote {RESULTS.relative_to(REPO)} in {out['wall_s']:.0f} s")


if __name__ == "__main__":
    main()
