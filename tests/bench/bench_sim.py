"""Benchmark of the simulator: speed, what interval-mean sensors buy, real-time pacing.

Run: ``.venv/bin/python -m tests.bench.bench_sim``; prints the figures and
writes ``tests/bench/results/sim.json``.

The simulator runs with the ``default`` profile's ``[sim]`` settings
(``shared.profile.deployed``: the board errors, rates and truth messages of
what ``deploy/up`` starts); nothing is changed from them but the scenario
where each is measured.

1. Generation: CPU time (``time.process_time``, this process: a loaded host
   does not inflate it) and wall time of truth + IMU + GPS per scenario, as
   a multiple of real time.
2. Interval means versus point samples (what a simple simulator gives): an
   ideal 100 Hz strapdown run over the vibrating heli flight from (a) our
   interval-mean rate and specific force and (b) the rate and specific
   force sampled at each instant (taken from the same scenario generated at
   2 kHz, where the 0.5 ms mean equals the instantaneous value to 1e-4).
   The errors against the truth are reported side by side, as a ratio.
3. Pacing: frames written by ``Player`` (the profile's settings, its truth
   messages built and handed on as the service does) onto a pty for 5 s and
   read back by a reader thread, against the naive ``time.sleep(dt)`` loop: achieved
   rate, lateness of each arrival relative to its schedule, and drift.  The
   lateness tail measures the host's scheduling as much as the board: run
   it on a quiet machine and give the load average with the figures.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from services.sim.player import Player, PlayerSettings, PtyLink
from services.sim.scenarios import SCENARIOS, make_truth
from services.sim.sensors import simulate_gps, simulate_imu
from services.sim.truth import G_N_M_S2, quat_mult, quat_to_dcm, rotate, rotvec_to_quat
from shared.board import FRAME_LEN, decode_frame, encode_frame
from shared.frames import angle_between
from shared.profile import DEFAULT_PROFILE, deployed

RESULTS = Path(__file__).parent / "results" / "sim.json"
SIM = deployed("sim", PlayerSettings).settings


def generation() -> dict:
    out = {}
    for name in SCENARIOS:
        t0, c0 = time.perf_counter(), time.process_time()
        truth = make_truth(name, seed=SIM.seed, imu_rate_hz=SIM.imu_rate_hz)
        c1 = time.process_time()
        simulate_imu(truth, SIM.errors, seed=SIM.seed)
        c2 = time.process_time()
        simulate_gps(truth, SIM.errors, seed=SIM.seed, rate_hz=SIM.gps_rate_hz)
        c3, t3 = time.process_time(), time.perf_counter()
        out[name] = {"samples": len(truth), "duration_s": float(truth.t_s[-1]),
                     "truth_cpu_s": c1 - c0, "imu_cpu_s": c2 - c1, "gps_cpu_s": c3 - c2,
                     "x_real_time_cpu": float(truth.t_s[-1]) / (c3 - c0),
                     "x_real_time_wall": float(truth.t_s[-1]) / (t3 - t0)}
    t0, c0 = time.perf_counter(), time.process_time()
    long = make_truth("heli", duration_s=1800.0, imu_rate_hz=SIM.imu_rate_hz)
    simulate_imu(long, SIM.errors, seed=SIM.seed)
    out["heli_1800_s"] = {"samples": len(long), "total_cpu_s": time.process_time() - c0,
                          "total_wall_s": time.perf_counter() - t0}
    return out


def strapdown_errors(truth, gyr, f) -> dict:
    """Ideal strapdown (rotation-vector attitude, mid-interval velocity) errors."""
    dt = truth.dt_s
    q, v, p = truth.q_nb[0].copy(), truth.vel_n_m_s[0].copy(), truth.pos_n_m[0].copy()
    att, vel, pos = [0.0], [0.0], [0.0]
    for k in range(1, len(truth)):
        q_mid = quat_mult(q, rotvec_to_quat(0.5 * dt * gyr[k]))
        v_new = v + (rotate(quat_to_dcm(q_mid), f[k]) + G_N_M_S2) * dt
        p = p + 0.5 * (v + v_new) * dt
        v = v_new
        q = quat_mult(q, rotvec_to_quat(dt * gyr[k]))
        q /= np.linalg.norm(q)
        if k % 10 == 0:
            att.append(np.degrees(angle_between(q, truth.q_nb[k])))
            vel.append(float(np.linalg.norm(v - truth.vel_n_m_s[k])))
            pos.append(float(np.linalg.norm(p - truth.pos_n_m[k])))
    return {"attitude_max_deg": max(att), "attitude_end_deg": att[-1],
            "vel_max_m_s": max(vel), "pos_end_m": pos[-1]}


def point_versus_mean() -> dict:
    truth = make_truth("heli", imu_rate_hz=100.0)
    fine = make_truth("heli", imu_rate_hz=2000.0)
    step = 20
    assert np.allclose(fine.t_s[::step], truth.t_s)
    mean = strapdown_errors(truth, truth.gyr_b_rad_s, truth.f_b_m_s2)
    point = strapdown_errors(truth, fine.gyr_b_rad_s[::step], fine.f_b_m_s2[::step])
    return {"interval_mean": mean, "point_sampled": point,
            "attitude_max_ratio_point_over_mean": point["attitude_max_deg"]
            / max(mean["attitude_max_deg"], 1e-12),
            "pos_end_ratio_point_over_mean": point["pos_end_m"] / max(mean["pos_end_m"], 1e-12)}


def _reader(fd: int, stop: threading.Event, arrivals: list):
    buf = b""
    while not stop.is_set():
        try:
            chunk = os.read(fd, 4096)
        except BlockingIOError:
            time.sleep(0.0005)
            continue
        now = time.monotonic()
        buf += chunk
        while len(buf) >= FRAME_LEN:
            arrivals.append((now, decode_frame(buf[:FRAME_LEN]).seq))
            buf = buf[FRAME_LEN:]


def _lateness(arrivals, start_s, rate_hz) -> dict:
    seq = np.array([s for _, s in arrivals])
    t = np.array([a for a, _ in arrivals])
    late = t - (start_s + seq / rate_hz)
    # drift: change of the median lateness from the first to the second half
    # (medians, so that a host's scheduling spikes do not count as drift)
    half = len(late) // 2
    slope = ((np.median(late[half:]) - np.median(late[:half]))
             / ((seq[-1] - seq[0]) / rate_hz / 2))
    return {"frames": len(arrivals), "rate_hz": (len(arrivals) - 1) / (t[-1] - t[0]),
            "late_median_ms": 1e3 * float(np.median(late)),
            "late_p99_ms": 1e3 * float(np.percentile(late, 99)),
            "late_max_ms": 1e3 * float(late.max()), "drift_ppm": 1e6 * float(slope)}


def pacing(seconds: float = 5.0) -> dict:
    out = {}
    truth = make_truth(SIM.scenario, seed=SIM.seed, imu_rate_hz=SIM.imu_rate_hz)
    truth_msgs: list = []
    for method in ("player", "naive_sleep"):
        scratch = tempfile.mkdtemp()
        link = PtyLink(os.path.join(scratch, "imu"))
        gps = PtyLink(os.path.join(scratch, "gps"))
        fd = os.open(link.device, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        stop, arrivals = threading.Event(), []
        reader = threading.Thread(target=_reader, args=(fd, stop, arrivals))
        reader.start()
        if method == "player":
            player = Player(truth, SIM, link, gps,
                            on_truth=lambda kind, msg: truth_msgs.append(kind))
            writer = threading.Thread(target=player.run)
            writer.start()
            wait_until = time.monotonic() + 10.0
            while player.start_s is None and time.monotonic() < wait_until:
                time.sleep(0.01)
            start_s = player.start_s
            time.sleep(max(0.0, start_s + seconds - time.monotonic()))
            player.stop()
            writer.join()
        else:
            samples = simulate_imu(truth, SIM.errors, seed=SIM.seed)
            start_s = time.monotonic()
            for k in range(int(seconds * truth.imu_rate_hz)):
                link.write(encode_frame(samples.frame(k)))
                time.sleep(truth.dt_s)
        time.sleep(0.05)
        stop.set()
        reader.join()
        os.close(fd)
        link.close()
        gps.close()
        os.rmdir(scratch)
        out[method] = _lateness(arrivals, start_s, truth.imu_rate_hz)
    out["player"]["truth_messages"] = len(truth_msgs)
    out["drift_ratio_naive_over_player"] = (abs(out["naive_sleep"]["drift_ppm"])
                                            / max(abs(out["player"]["drift_ppm"]), 1e-3))
    return out


def main():
    results = {"profile": DEFAULT_PROFILE, "settings": dataclasses.asdict(SIM),
               "deviations": {"scenario": "each of bench, rover, heli in generation and the "
                                          "heli in point_versus_mean (the profile plays rover)"},
               "timing": "generation: time.process_time (CPU) and wall; pacing: wall clock "
                         "lateness, which a loaded host inflates",
               "generation": generation(), "point_versus_mean": point_versus_mean(),
               "pacing": pacing(), "load_average_1_min": os.getloadavg()[0],
               "cpus": os.cpu_count()}
    print(json.dumps(results, indent=2))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
