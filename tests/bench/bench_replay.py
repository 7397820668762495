"""Replay throughput: ``ins replay --offline`` and ``ins replay --speed max`` through the pipeline.

Run: ``.venv/bin/python -m tests.bench.bench_replay [--recording FILE] [--repeat N]``.
Prints a table and writes ``tests/bench/results/replay.json``.

Offline: the recording's sources through the deployed default profile's
estimators (``shared.replay.pipelines``: the services' own pipelines, the
path ``ins replay --offline`` takes), timed without the MCAP writing;
IMU samples per second of wall time, for attitude + heading + dead
reckoning (the issue's target: >= 20,000/s) and for each estimator alone,
the smoother included.  Live: ``deploy/up`` with the default profile's
estimators (router, attitude, heading, dr; the simulator and acquisition
left out), then ``ins replay FILE --speed max``, timed from its start to
the last estimate; every service's ``status.rx`` must equal what was sent
to it (zero loss), and the IMU samples per second is the figure (target
>= 4,000/s).  Both are beside real time (the recording's own rate) as a
ratio: how many times faster than the vehicle produced it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from shared import keys, messages, replay
from shared.offline import run_services
from shared.profile import config_doc, dump_toml, load_profile

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "tests" / "bench" / "results" / "replay.json"
DEFAULT_RECORDING = REPO / "tests" / "data" / "heli_60s.mcap"
SOURCES = ("ins/uav0/imu", "ins/uav0/gps")
LIVE_SERVICES = ("attitude", "heading", "dr")


def offline_rate(msgs: list, services: list[str], navigator: str | None, repeat: int) -> float:
    """IMU samples per wall second through the pipelines of ``services`` (best of ``repeat``)."""
    n_imu = sum(1 for k, _ in msgs if k == "imu")
    best_s = float("inf")
    for _ in range(repeat):
        pipes = replay.pipelines(config_doc(load_profile("default")), services, navigator)
        t0 = time.perf_counter()
        run_services(pipes, msgs)
        best_s = min(best_s, time.perf_counter() - t0)
    return n_imu / best_s


def live_rate(recording: Path) -> dict:
    """``ins replay --speed max`` into a deployed pipeline: IMU samples per second, zero loss."""
    from shared.runtime import BusSettings, open_session
    from tests.conftest import free_tcp_port
    prof = load_profile("default")
    prof["profile"] = {"description": "the default estimators, fed by ins replay",
                       "services": ["router", *LIVE_SERVICES], "navigator": "dr"}
    run_dir = Path(tempfile.mkdtemp(prefix="ins-bench-replay-"))
    (run_dir / "p.toml").write_text(dump_toml(prof))
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = os.environ | {"INS_RUN_DIR": str(run_dir / "run")}
    subprocess.run([str(REPO / "deploy" / "up"), str(run_dir / "p.toml"), "--router", router],
                   env=env, cwd=REPO, check=True, timeout=180, capture_output=True)
    sent = [(k, m) for k, m, _ in replay.source_messages(recording)]
    n_imu = sum(1 for k, _ in sent if k == "imu")
    n_gps = sum(1 for k, _ in sent if k == "gps")
    session = open_session(BusSettings(router=router))
    last = {"t": 0.0, "wall": 0.0, "attitude": 0}

    def on_nav(sample):
        last["t"] = messages.unpack(sample.payload.to_bytes())["t"]
        last["wall"] = time.monotonic()

    def on_attitude(sample):
        last["attitude"] += 1
    rx: dict[str, dict] = {}

    def on_status(sample):
        msg = messages.unpack(sample.payload.to_bytes())
        rx[msg.get("service")] = msg
    subs = [session.declare_subscriber(keys.nav("uav0"), on_nav),
            session.declare_subscriber(keys.attitude("uav0"), on_attitude),
            *[session.declare_subscriber(keys.status("uav0", name), on_status)
              for name in LIVE_SERVICES]]
    try:
        t_end = max(m["t"] for k, m in sent if k == "imu")
        t0 = time.monotonic()
        subprocess.run([sys.executable, "-m", "shared.cli", "replay", str(recording), "--speed",
                        "max", "--router", router] + [a for k in SOURCES for a in ("--only", k)],
                       env=env, cwd=REPO, check=True, timeout=900, capture_output=True)
        deadline = time.monotonic() + 60
        while last["t"] < t_end - 0.05 and time.monotonic() < deadline:
            time.sleep(0.05)
        wall_s = max(last["wall"], time.monotonic() if last["t"] < t_end - 0.05 else 0) - t0
        time.sleep(2.5)  # one more status of each service
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
        subprocess.run([str(REPO / "deploy" / "down")], env=env, cwd=REPO, timeout=120,
                       capture_output=True)
    return {"imu_per_s": n_imu / wall_s, "wall_s": wall_s, "imu_sent": n_imu, "gps_sent": n_gps,
            "attitude_received": last["attitude"],
            "status": {k: {f: v.get(f) for f in ("rx", "dropped", "errors", "last_error")}
                       for k, v in rx.items()}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recording", type=Path, default=DEFAULT_RECORDING)
    p.add_argument("--repeat", type=int, default=2, help="offline runs, best taken")
    p.add_argument("--no-live", action="store_true", help="offline figures only")
    args = p.parse_args(argv)
    msgs = [(k, m) for k, m, _ in replay.source_messages(args.recording)]
    imu_t = [m["t"] for k, m in msgs if k == "imu"]
    real_rate = (len(imu_t) - 1) / (imu_t[-1] - imu_t[0])
    out = {"recording": args.recording.name, "imu_samples": len(imu_t),
           "recording_imu_hz": real_rate,
           "command": "python -m tests.bench.bench_replay " + " ".join(argv or sys.argv[1:]),
           "offline_imu_per_s": {}}
    cases = {"attitude+heading+dr": (["attitude", "heading", "dr"], "dr"),
             "attitude": (["attitude"], None), "heading": (["attitude", "heading"], None),
             "dr": (["attitude", "dr"], "dr"), "smoother": (["attitude", "heading", "smoother"],
                                                            "smoother")}
    for name, (services, navigator) in cases.items():
        rate = offline_rate(msgs, services, navigator, args.repeat)
        out["offline_imu_per_s"][name] = rate
        print(f"offline {name:<22} {rate:10.0f} IMU samples/s "
              f"({rate / real_rate:7.1f}x real time)")
    if not args.no_live:
        live = live_rate(args.recording)
        out["speed_max"] = live
        out["speed_max"]["over_real_time"] = live["imu_per_s"] / real_rate
        print(f"--speed max attitude+heading+dr {live['imu_per_s']:8.0f} IMU samples/s "
              f"({live['imu_per_s'] / real_rate:.1f}x real time); rx per service: "
              + ", ".join(f"{k} {v['rx']} (dropped {v['dropped']})"
                          for k, v in live["status"].items())
              + f"; attitude {live['attitude_received']} of {live['imu_sent']} IMU samples")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
