"""Attitude benchmark: the deployed attitude service on the simulator, its cost, 1 kHz on the bus.

Run: ``.venv/bin/python -m tests.bench.bench_attitude [--seeds N] [--quick]``.
Prints the figures and writes ``tests/bench/results/attitude.json``.

The path (what the deployed system runs)
    Settings, input schedule and limits of the ``default`` profile
    (``shared.profile``, ``tests.helpers.deployed_pipelines``); the attitude
    and heading services run together through ``shared.offline.run_services``
    as the bus routes them (the profile's attitude fuses the heading
    service's output: ``heading_aiding = true``); the simulated ``imu`` and
    ``gps`` arrive as the deployed acquisition publishes them
    (``tests.helpers.sim_arrivals``: a fix 0.30 s after its time).  Nothing
    feeds a core directly.

Simulated (services.sim, default board errors: accelerometer bias up to
+-60 mg x, y and +-100 mg z, gyro offset up to +-2 deg/s, ARW 0.03
deg/s/rt(Hz), quantised counts; NMEA GPS at 1 Hz), scenarios bench, rover,
heli, several seeds.  Roll and pitch RMS error (deg) over every sample from
the end of the start-up rest (the first ``rest_samples`` samples), and the
yaw RMS once the yaw is referenced to north (its std under 10 deg: the
heading service's compass is calibrated and fused), for

* ``deployed``: the default profile as is;
* settings changed from it, each named in ``VARIANTS`` with the reason, and
  in the JSON (``deviations``): ``along_track`` and ``no_compensation``
  (what the omega x v compensation and the along-track term buy),
  ``levelled_from_acc`` (``acc_level_at_rest`` off: what a start-up that
  levels from the accelerometer, keeping its bias in the tilt, gives),
  ``seed`` (the thesis's method, ``mode = "seed"``, for the comparison with
  the thesis);
* what a user would pick instead, fed the same ``imu`` messages in the same
  order: ``ahrs`` Madgwick (``updateIMU``, default gain 0.033) and ``ahrs``
  EKF (defaults), each with the same static calibration as ours:
  ``*_gyro_cal`` subtracts the rest-average gyro bias, ``*_full_cal`` also
  the accelerometer bias that our default (``acc_level_at_rest``) removes;
  both start from the same levelled attitude at the end of the rest.
  Frames at the edge, once: Madgwick's earth frame has z up and wants +g on
  z at rest, so it gets the body as FLU (``diag(1, -1, -1)`` on gyro and
  accelerometer) and its quaternion is mapped back with the same matrix on
  both sides; ahrs EKF with ``frame="ENU"`` (its gravity reference
  [0, 0, -1]) takes FRD data as is and returns q_nb (checked on static tilts
  in ``edge_check``).

Cost: CPU time of this process (``time.process_time``; other processes on a
loaded host do not inflate it, wall time they do) per IMU sample, best of 3
passes over the same messages: ours as the service pays it, one push of a
sample through the attitude service's pipeline (limits, input schedule,
core; ``shared.offline.run_core`` isolates the attitude service here: its
heading input is absent), against one step of each ``ahrs`` filter
including the edge conversion, timed the same way; ratios.  Ours also at
1 kHz.

Bus at 1 kHz: a real router and ``python -m services.attitude`` with the
default profile's config (as ``deploy/up`` writes it) as separate
processes; the benchmark publishes 11 s of simulated 1 kHz rover IMU in real
time (src_ns = publish time) and receives every attitude message: count,
gaps in seq, end-to-end latency percentiles (overall and per second: a
backlog would show as growth), how far the publisher itself fell behind its
schedule, the service's CPU share and its dropped count.  The latency tail
is the machine's scheduling: it is measured on whatever else runs there.

BROAD: the ten trials through the deployed attitude and heading services are
in ``bench_heading`` (one run gives both the orientation and the heading).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from ahrs.filters import EKF, Madgwick

from services import attitude
from services.sim.scenarios import make_truth
from services.sim.sensors import imu_messages, simulate_gps, simulate_imu
from shared import G0_M_S2, frames, keys, messages
from shared.offline import run_core, run_services
from shared.profile import DEFAULT_PROFILE, config_doc, deployed, dump_toml, load_profile
from shared.runtime import BusSettings, open_session
from tests.conftest import free_tcp_port
from tests.helpers import SIM_GPS_ARRIVAL_S, attitude_arrays, deployed_pipelines, sim_arrivals

REPO = Path(__file__).resolve().parents[2]
RESULTS = Path(__file__).resolve().parent / "results" / "attitude.json"
SCENARIOS = ("bench", "rover", "heli")
FLU = np.diag([1.0, -1.0, -1.0])  # FRD <-> FLU (and NED <-> NWU): Madgwick's edge
DEPLOYED = deployed("attitude", attitude.SETTINGS)
S = DEPLOYED.settings
REFERENCED_STD_RAD = math.radians(10.0)

# Settings changed from the default profile ([attitude] table), and why.
VARIANTS = {
    "deployed": ({}, "the default profile as deploy/up runs it"),
    "along_track": ({"along_track": True},
                    "what the along-track term (GPS speed derivative), off by default, would buy"),
    "no_compensation": ({"along_track": False, "centripetal": False},
                        "what the omega x v compensation buys"),
    "levelled_from_acc": ({"acc_level_at_rest": False},
                          "a start-up that levels from the accelerometer and keeps its bias in "
                          "the tilt: the setting for a start pose that is not level"),
    "seed": ({"mode": "seed"}, "the thesis's method (seed mode), to compare with the thesis"),
}
# Same static calibration, side by side: ours -> the ahrs runs it is compared with.
PAIRS = {"deployed": ("madgwick_full_cal", "ahrs_ekf_full_cal"),
         "levelled_from_acc": ("madgwick_gyro_cal", "ahrs_ekf_gyro_cal")}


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
    """q_nb (N, 4) from sample n_rest - 1 on, with the service's static calibration;
    and the CPU time (us) of each step, edge conversion included."""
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
    cpu_s = []
    for k in range(n_rest, len(imu)):
        start = time.process_time()
        flt.step(gyr_c[k], acc_c[k], t[k] - t[k - 1])
        out[k] = flt.q_nb()
        cpu_s.append(time.process_time() - start)
    return out, 1e6 * float(np.mean(cpu_s))


# ---- scoring -----------------------------------------------------------------

def rms_deg(err_rad):
    return float(np.degrees(np.sqrt(np.mean(np.square(err_rad))))) if len(err_rad) else math.nan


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


def yaw_scores(run, truth, k):
    """Yaw RMS (deg) from the first aligned sample whose yaw std is under 10 deg on."""
    referenced = run.aligned & (run.std_rad[:, 2] < REFERENCED_STD_RAD)
    if not referenced.any():
        return {"yaw_referenced_after_s": None, "yaw_rms_once_referenced_deg": None}
    first = int(np.argmax(referenced))
    err = frames.wrap_pi(run.euler_rad[first:, 2] - truth.euler_rad[k[first:], 2])
    return {"yaw_referenced_after_s": float(run.t_s[first] - truth.t_s[0]),
            "yaw_rms_once_referenced_deg": rms_deg(err)}


def attitude_run(arrivals, overrides):
    """The attitude service's outputs, run with the heading service as deployed."""
    services = ("attitude",) if overrides.get("mode") == "seed" else ("attitude", "heading")
    runs = run_services(deployed_pipelines(services, overrides={"attitude": overrides}), arrivals)
    return attitude_arrays(runs["attitude"])


def sim_case(name, seed):
    truth = make_truth(name, seed=seed)
    samples = simulate_imu(truth, seed=seed)
    imu = imu_messages(samples, truth)
    arrivals = sim_arrivals(imu, simulate_gps(truth, seed=seed))
    n_rest = S.rest_samples
    res = {}
    for label, (overrides, _) in VARIANTS.items():
        run = attitude_run(arrivals, overrides)
        k = np.round((run.t_s - truth.t_s[0]) * truth.imu_rate_hz).astype(int)
        assert np.array_equal(k, np.arange(len(imu))), f"{label}: not one output per sample"
        assert run.aligned[n_rest - 1] and not run.aligned[n_rest - 2], label
        scored = slice(n_rest - 1, None)
        std = None if label == "seed" else run.std_rad[scored]
        res[label] = tilt_scores(run.q_nb[scored], truth.q_nb[scored], std)
        res[label]["dropped"] = len(run.dropped)
        if label == "seed":
            continue
        res[label] |= yaw_scores(run, truth, k)
        if label == "deployed":
            rej = [d for d in run.diags if d["source"] == "acc" and not d["fused"]]
            res[label]["acc_corrections"] = sum(d["source"] == "acc" for d in run.diags)
            res[label]["acc_rejected"] = {r: sum(d["reason"] == r for d in rej)
                                          for r in ("|f| far from g", "gate")}
            res[label]["heading_fused"] = sum(d["source"] == "heading" and d["fused"]
                                              for d in run.diags)
            res[label]["gyro_bias_err_rad_s"] = (run.gyro_bias_rad_s[-1]
                                                 - samples.gyr_bias_b_rad_s).tolist()
    for cls in (AhrsMadgwick, AhrsEkf):
        for acc_cal in (False, True):
            q, _ = run_ahrs(cls, imu, truth.imu_rate_hz, n_rest, acc_cal)
            res[f"{cls.name}_{'full' if acc_cal else 'gyro'}_cal"] = tilt_scores(
                q[n_rest - 1:], truth.q_nb[n_rest - 1:])
    return res


def summarise(per_seed):
    out = {}
    for method in per_seed[0]:
        out[method] = {}
        for k in ("roll_rms_deg", "pitch_rms_deg", "yaw_rms_once_referenced_deg"):
            vals = [c[method][k] for c in per_seed if c[method].get(k) is not None]
            if vals:
                out[method][k] = {"mean": float(np.mean(vals)), "worst": float(np.max(vals))}
    return out


# ---- cost --------------------------------------------------------------------

def process_time_overhead_us(n=100_000):
    """CPU time of one pair of ``process_time`` calls (in every per-sample figure)."""
    start = time.process_time()
    for _ in range(n):
        time.process_time()
        time.process_time()
    return 1e6 * (time.process_time() - start) / n


def cost_case(rate_hz=100.0, seconds=60.0):
    truth = make_truth("rover", seed=0, imu_rate_hz=rate_hz, duration_s=seconds)
    imu = imu_messages(simulate_imu(truth, seed=0), truth)
    arrivals = sim_arrivals(imu, simulate_gps(truth, seed=0))
    n_rest = S.rest_samples
    out = {}
    for label in ("deployed", "seed"):
        cfg = deployed("attitude", attitude.SETTINGS, **VARIANTS[label][0])
        best = math.inf
        for _ in range(3):
            cpu_s = []
            run_core(attitude.make_core(cfg.settings), arrivals, cfg.schedule, cfg.limits,
                     cpu_s=cpu_s)
            best = min(best, float(np.mean(cpu_s[n_rest:])))
        out[label] = 1e6 * best
    if rate_hz == 100.0:
        for cls in (AhrsMadgwick, AhrsEkf):
            out[cls.name] = min(run_ahrs(cls, imu, rate_hz, n_rest, True)[1] for _ in range(3))
    return out


# ---- 1 kHz on the bus --------------------------------------------------------

def cpu_s_of(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bus_case(seconds=11.0):
    truth = make_truth("rover", seed=0, imu_rate_hz=1000.0, duration_s=24.0)
    samples = simulate_imu(truth, seed=0)
    start = int(11.0 * 1000)  # 1 s of rest (rest_samples at 1 kHz) before the rover sets off
    imu = imu_messages(samples, truth)[start:start + int(seconds * 1000)]
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = os.environ | {"PYTHONUNBUFFERED": "1"}
    router = subprocess.Popen([sys.executable, "-m", "services.router", "--router", endpoint],
                              cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    assert "listening" in router.stdout.readline()
    cfg = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False)
    cfg.write(dump_toml(config_doc(load_profile(DEFAULT_PROFILE))))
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
        cpu0 = cpu_s_of(svc.pid)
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
        cpu = cpu_s_of(svc.pid) - cpu0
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
    ap.add_argument("--quick", action="store_true", help="one seed, no bus")
    args = ap.parse_args()
    seeds = list(range(1 if args.quick else args.seeds))
    t0, cpu0 = time.perf_counter(), time.process_time()
    out = {"seeds": seeds, "profile": DEFAULT_PROFILE,
           "path": "shared.offline.run_services over the default profile's attitude and heading "
                   "pipelines (tests.helpers.deployed_pipelines); simulated imu and gps in "
                   f"arrival order (tests.helpers.sim_arrivals: gps {SIM_GPS_ARRIVAL_S} s after "
                   "its fix); ahrs filters fed the same imu messages in the same order",
           "deployed_settings": dataclasses.asdict(S),
           "deviations": {label: {"attitude": ov, "why": why}
                          for label, (ov, why) in VARIANTS.items() if ov},
           "timing": "cost: time.process_time (CPU of this process) per IMU sample; the bus "
                     "case: wall-clock latency and the service's CPU from /proc (host loaded: "
                     f"1-min load average {os.getloadavg()[0]:.1f} at start on "
                     f"{os.cpu_count()} CPUs)",
           "edge_check_deg": edge_check()}

    cost = cost_case(100.0)
    cost["ratio_madgwick_over_deployed"] = cost["madgwick"] / cost["deployed"]
    cost["ratio_ahrs_ekf_over_deployed"] = cost["ahrs_ekf"] / cost["deployed"]
    cost["deployed_at_1khz"] = cost_case(1000.0, seconds=20.0)["deployed"]
    cost["process_time_pair_overhead_us"] = process_time_overhead_us()
    out["cost_us_per_sample"] = cost
    print("CPU us/sample at 100 Hz: " + ", ".join(
        f"{k} {v:.1f}" for k, v in cost.items() if not k.startswith("ratio")))
    print(f"  Madgwick / ours = x{cost['ratio_madgwick_over_deployed']:.1f}, "
          f"ahrs EKF / ours = x{cost['ratio_ahrs_ekf_over_deployed']:.1f}")

    out["sim"] = {}
    for name in SCENARIOS:
        per_seed = [sim_case(name, s) for s in seeds]
        summ = summarise(per_seed)
        ours = summ["deployed"]
        never_worse = {f"{ours_m} vs {m}": all(c[ours_m][k] <= c[m][k] for c in per_seed
                                               for k in ("roll_rms_deg", "pitch_rms_deg"))
                       for ours_m, theirs in PAIRS.items() for m in theirs}
        ratios = {m: max(summ[m][k]["mean"] for k in ("roll_rms_deg", "pitch_rms_deg"))
                  / max(ours[k]["mean"] for k in ("roll_rms_deg", "pitch_rms_deg"))
                  for m in summ if m != "deployed"}
        out["sim"][name] = {"per_seed": per_seed, "summary": summ,
                            "ratio_to_deployed_worse_axis_mean": ratios,
                            "deployed_never_worse_than": never_worse}
        print(f"{name}: roll / pitch RMS deg, mean (worst) over seeds {seeds}; yaw once "
              f"referenced")
        for m, v in summ.items():
            yaw = v.get("yaw_rms_once_referenced_deg")
            print(f"  {m:20s} {v['roll_rms_deg']['mean']:6.3f} ({v['roll_rms_deg']['worst']:.3f})"
                  f"  {v['pitch_rms_deg']['mean']:6.3f} ({v['pitch_rms_deg']['worst']:.3f})"
                  + (f"  yaw {yaw['mean']:.2f} ({yaw['worst']:.2f})" if yaw else "")
                  + (f"  x{ratios[m]:.1f}" if m in ratios else ""))
        e = per_seed[0]["deployed"]
        print(f"  deployed rms(err/sigma) roll {e['roll_rms_err_over_sigma']:.2f} pitch "
              f"{e['pitch_rms_err_over_sigma']:.2f} (seed {seeds[0]}); acc rejected "
              f"{e['acc_rejected']} of {e['acc_corrections']}; heading fused "
              f"{e['heading_fused']}; yaw referenced after {e['yaw_referenced_after_s']} s")
        print(f"  never worse (every seed, roll and pitch): {never_worse}")

    if not args.quick:
        out["bus_1khz"] = b = bus_case()
        print(f"bus 1 kHz: {b['received']}/{b['published']} attitude messages, in order "
              f"{b['in_order_no_gaps']}, latency ms p50 {b['latency_ms']['p50']:.2f} p99 "
              f"{b['latency_ms']['p99']:.2f} max {b['latency_ms']['max']:.2f}, service CPU "
              f"{100 * b['service_cpu_fraction']:.0f} %, dropped {b['service_dropped']}")
    out["wall_s"] = time.perf_counter() - t0
    out["cpu_s"] = time.process_time() - cpu0
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {RESULTS.relative_to(REPO)} in {out['wall_s']:.0f} s "
          f"({out['cpu_s']:.0f} s CPU)")


if __name__ == "__main__":
    main()
