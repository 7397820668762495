"""The pipeline's own speed: end-to-end latency against a bare Zenoh relay, CPU, memory.

Run: ``.venv/bin/python -m tests.bench.bench_pipeline [--rates 200,1000] [--seconds S]
[--warmup-s S] [--soak-s S]``.
Prints the figures and writes ``tests/bench/results/pipeline.json``.

For each IMU rate, ``deploy/up`` starts the default profile (every service:
router, recorder, sim, acquisition, attitude, heading, dr, hmi) on free
loopback ports in a temporary run dir, with ``[sim] imu_rate_hz`` set.  Beside
it, in the same run, a bare relay process (``--relay``: a Zenoh subscriber on
``ins/{vid}/imu`` whose loop puts each payload unchanged on
``bench/relay/imu``, zenoh-python's ``z_sub_queued`` shape) makes the same
number of hops as a service does: acquisition -> router -> relay -> router
-> this process, against acquisition -> router -> attitude (or heading, or
dr) -> router -> this process.  After ``--warmup-s`` (alignment, start-up
backlogs) this process records for ``--seconds``:

* latency = ``monotonic_ns()`` at arrival here - ``src_ns`` of the message
  (the host time acquisition received the IMU sample's bytes) of
  ``attitude``, ``heading``, ``nav`` and of the relayed ``imu``: p50, p99,
  max, and each output's ratio to the relay (p50 and p99);
* keeping up: outputs per relayed IMU sample, IMU ``seq`` gaps, each
  service's ``dropped`` and ``errors`` during the window (``status/*``), and
  whether latency grows (p50 of the window's last tenth against its first);
* each service's CPU share (of one core: user + system time over wall time)
  and resident memory (psutil, by the pid in its status) during the window.

``--soak-s`` then keeps the highest rate running and samples every
service's resident memory every 10 s: the figure is the memory at the end
against the memory one minute in (a live run standing in for a long replay:
the replay throughput figures, ``ins replay --speed max`` and
``--offline``, are measured by the replay's own benchmark and belong in the
``replay`` entry, left null here).

The serial link's ceiling is arithmetic: 8N1 is 10 bits a byte, a frame 31
bytes, so 57600 baud carries 185.8 frames/s and 921600 baud 2973; the
pipeline's figure beside it is the highest rate here that kept up with
nothing dropped.

This host is shared (2 cores, other developers' tests running): the
figures are contended, and recorded as such.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import psutil
import zenoh

from shared import keys
from shared.profile import dump_toml, load_profile
from shared.runtime import BusSettings, open_session
from tests.conftest import REPO, free_tcp_port

RESULTS = REPO / "tests" / "bench" / "results"
VID = "uav0"
RELAY_KEY = "bench/relay/imu"
OUTPUTS = {"attitude": keys.attitude(VID), "heading": keys.heading(VID), "nav": keys.nav(VID)}
FRAME_BYTES = 31
BITS_PER_BYTE = 10  # 8N1: start, 8 data, stop


def relay_main(router: str, vid: str) -> int:
    """The bare relay: ``ins/{vid}/imu`` payloads, unchanged, onto ``bench/relay/imu``."""
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(BusSettings(router=router, vid=vid))
    pub = session.declare_publisher(RELAY_KEY, congestion_control=zenoh.CongestionControl.BLOCK)
    sub = session.declare_subscriber(keys.imu(vid))  # a FIFO channel, drained by one loop

    def loop():
        for sample in sub:
            pub.put(sample.payload)

    threading.Thread(target=loop, daemon=True).start()
    print("relay: running", flush=True)
    stop.wait()
    session.close()
    return 0


def _profile(rate_hz: float, run_dir: Path) -> Path:
    prof = load_profile("default")
    prof.setdefault("sim", {})["imu_rate_hz"] = float(rate_hz)
    path = run_dir / "pipeline.toml"
    path.write_text(dump_toml(prof))
    return path


def _percentiles(lat_ms: np.ndarray) -> dict:
    if not lat_ms.size:
        return {"n": 0}
    p50, p99 = np.percentile(lat_ms, [50, 99])
    tenth = max(1, lat_ms.size // 10)
    return {"n": int(lat_ms.size), "p50_ms": float(p50), "p99_ms": float(p99),
            "max_ms": float(lat_ms.max()),
            "p50_first_tenth_ms": float(np.median(lat_ms[:tenth])),
            "p50_last_tenth_ms": float(np.median(lat_ms[-tenth:]))}


class _Tap:
    """Arrival time and payload of every sample of some keys (callbacks only append)."""

    def __init__(self, session, key_by_name: dict[str, str]):
        self.got: dict[str, list] = {name: [] for name in key_by_name}
        self.recording = False
        self._subs = [session.declare_subscriber(key, self._on(name))
                      for name, key in key_by_name.items()]

    def _on(self, name):
        store = self.got[name]

        def on_sample(sample):
            if self.recording:
                store.append((time.monotonic_ns(), sample.payload.to_bytes()))
        return on_sample

    def close(self):
        for s in self._subs:
            s.undeclare()


def _processes(statuses: dict[str, dict]) -> dict[str, psutil.Process]:
    out = {}
    for name, st in statuses.items():
        try:
            out[name] = psutil.Process(st["pid"])
        except psutil.Error:
            pass
    return out


def _usage(procs: dict[str, psutil.Process]) -> dict[str, tuple[float, int]]:
    out = {}
    for name, p in procs.items():
        try:
            t = p.cpu_times()
            out[name] = (t.user + t.system, p.memory_info().rss)
        except psutil.Error:
            pass
    return out


def measure(rate_hz: float, seconds: float, warmup_s: float, soak_s: float = 0.0) -> dict:
    """deploy/up at ``rate_hz``, the relay beside it, measure; deploy/down."""
    run_dir = Path(tempfile.mkdtemp(prefix="ins-pipeline-"))
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = os.environ | {"INS_RUN_DIR": str(run_dir / "run")}
    up = subprocess.run([str(REPO / "deploy" / "up"), str(_profile(rate_hz, run_dir)),
                         "--router", router, "--hmi", f"127.0.0.1:{free_tcp_port()}"],
                        env=env, cwd=REPO, capture_output=True, text=True, timeout=180)
    if up.returncode != 0:
        raise RuntimeError(f"deploy/up failed:\n{up.stdout}\n{up.stderr}")
    relay = subprocess.Popen([sys.executable, "-m", "tests.bench.bench_pipeline", "--relay",
                              router], cwd=REPO, stdout=subprocess.PIPE, text=True)
    session = open_session(BusSettings(router=router))
    statuses: dict[str, dict] = {}
    status_sub = session.declare_subscriber(
        keys.status(VID, "*"), lambda s: statuses.__setitem__(
            str(s.key_expr).rsplit("/", 1)[-1], msgpack.unpackb(s.payload.to_bytes())))
    tap = _Tap(session, OUTPUTS | {"relay": RELAY_KEY})
    try:
        assert "running" in relay.stdout.readline()
        time.sleep(warmup_s)
        procs = _processes(statuses)
        before = {n: dict(s) for n, s in statuses.items()}
        use0, wall0 = _usage(procs), time.monotonic()
        tap.recording = True
        time.sleep(seconds)
        tap.recording = False
        use1, wall1 = _usage(procs), time.monotonic()
        time.sleep(1.5)  # the status after the window
        after = {n: dict(s) for n, s in statuses.items()}
        soak = _soak(procs, soak_s) if soak_s > 0 else None
    finally:
        tap.close()
        status_sub.undeclare()
        session.close()
        relay.terminate()
        relay.wait(10)
        subprocess.run([str(REPO / "deploy" / "down")], env=env, cwd=REPO,
                       capture_output=True, timeout=120)

    lat = {}
    for name, rows in tap.got.items():
        src = np.array([msgpack.unpackb(p)["src_ns"] for _, p in rows], float)
        arrival = np.array([a for a, _ in rows], float)
        lat[name] = (arrival - src) * 1e-6
    relay_seq = [msgpack.unpackb(p)["seq"] for _, p in tap.got["relay"]]
    gaps = sum((b - a) % 65536 - 1 for a, b in zip(relay_seq, relay_seq[1:]))
    latency = {name: _percentiles(v) for name, v in lat.items()}
    for name in OUTPUTS:
        r, o = latency["relay"], latency[name]
        if o["n"] and r["n"]:
            o["ratio_p50"] = o["p50_ms"] / r["p50_ms"]
            o["ratio_p99"] = o["p99_ms"] / r["p99_ms"]
        o["per_imu_sample"] = o["n"] / max(1, latency["relay"]["n"])
    wall = wall1 - wall0
    services = {}
    for name in sorted(set(before) & set(after)):
        services[name] = {
            "rx_hz": (after[name]["rx"] - before[name]["rx"]) / (wall + 1.5),
            "dropped_in_window": after[name]["dropped"] - before[name]["dropped"],
            "errors_in_window": after[name]["errors"] - before[name]["errors"],
            "last_error": after[name]["last_error"]}
        if name in use0 and name in use1:
            services[name]["cpu_share"] = (use1[name][0] - use0[name][0]) / wall
            services[name]["rss_mb"] = use1[name][1] / 2**20
    kept_up = (gaps == 0 and all(s["dropped_in_window"] == 0 for s in services.values())
               and all(latency[n]["per_imu_sample"] > 0.98 for n in ("attitude", "heading"))
               and all(latency[n]["n"] and latency[n]["p50_last_tenth_ms"]
                       < 3.0 * latency[n]["p50_first_tenth_ms"] + 5.0 for n in OUTPUTS))
    return {"imu_rate_hz": rate_hz, "window_s": wall, "imu_relayed": latency["relay"]["n"],
            "imu_seq_gaps": int(gaps), "kept_up_nothing_dropped": bool(kept_up),
            "latency": latency, "services": services, "soak": soak}


def _soak(procs: dict[str, psutil.Process], soak_s: float) -> dict:
    samples = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < soak_s:
        samples.append((time.monotonic() - t0, {n: u[1] for n, u in _usage(procs).items()}))
        time.sleep(10.0)
    samples.append((time.monotonic() - t0, {n: u[1] for n, u in _usage(procs).items()}))
    at_1min = min(samples, key=lambda s: abs(s[0] - 60.0))
    end = samples[-1]
    return {"duration_s": end[0], "rss_mb_at_1_min": {n: v / 2**20 for n, v in at_1min[1].items()},
            "rss_mb_at_end": {n: v / 2**20 for n, v in end[1].items()},
            "end_over_1_min": {n: end[1][n] / at_1min[1][n] for n in end[1] if n in at_1min[1]}}


def serial_ceiling(sustained_hz: float | None) -> dict:
    out = {}
    for baud in (57600, 921600):
        frames = baud / BITS_PER_BYTE / FRAME_BYTES
        out[str(baud)] = {"frames_per_s": frames,
                          "pipeline_sustained_over_ceiling": (sustained_hz / frames
                                                              if sustained_hz else None)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", default="200,1000", help="IMU rates, Hz, comma-separated")
    ap.add_argument("--seconds", type=float, default=30.0, help="measured window per rate")
    ap.add_argument("--warmup-s", type=float, default=15.0)
    ap.add_argument("--soak-s", type=float, default=300.0,
                    help="memory soak at the highest rate (0: none)")
    ap.add_argument("--relay", metavar="ROUTER", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.relay:
        return relay_main(args.relay, VID)
    rates = [float(r) for r in args.rates.split(",")]
    runs = []
    for i, rate in enumerate(rates):
        run = measure(rate, args.seconds, args.warmup_s,
                      args.soak_s if i == len(rates) - 1 else 0.0)
        runs.append(run)
        print(f"\n== IMU {rate:.0f} Hz: kept up, nothing dropped: {run['kept_up_nothing_dropped']}"
              f" ({run['imu_relayed']} imu relayed, {run['imu_seq_gaps']} seq gaps)")
        for name, lat in run["latency"].items():
            if not lat["n"]:
                print(f"  {name:<9} no samples")
                continue
            ratio = (f"  x{lat['ratio_p50']:.2f} / x{lat['ratio_p99']:.2f} the relay"
                     if "ratio_p50" in lat else "")
            print(f"  {name:<9} p50 {lat['p50_ms']:6.2f} ms  p99 {lat['p99_ms']:7.2f} ms  "
                  f"max {lat['max_ms']:7.1f} ms{ratio}")
        for name, s in run["services"].items():
            cpu = f"cpu {100 * s['cpu_share']:5.1f} %  rss {s['rss_mb']:6.1f} MB" \
                if "cpu_share" in s else ""
            why = f"  ({s['last_error']})" if s["dropped_in_window"] or s["errors_in_window"] \
                else ""
            print(f"  {name:<12} rx {s['rx_hz']:7.1f}/s dropped {s['dropped_in_window']} "
                  f"errors {s['errors_in_window']}  {cpu}{why}")
        if run["soak"]:
            print(f"  soak {run['soak']['duration_s']:.0f} s, rss end / 1 min: " + ", ".join(
                f"{n} {v:.2f}" for n, v in sorted(run["soak"]["end_over_1_min"].items())))
    sustained = max((r["imu_rate_hz"] for r in runs if r["kept_up_nothing_dropped"]),
                    default=None)
    ceiling = serial_ceiling(sustained)
    for baud, c in ceiling.items():
        over = c["pipeline_sustained_over_ceiling"]
        print(f"serial {baud} baud: {c['frames_per_s']:.1f} frames/s; pipeline sustained "
              f"{sustained} Hz" + (f" = x{over:.1f} that" if over else ""))
    result = {
        "host": "shared 2-core host, other developers' tests running: contended figures",
        "command": "python -m tests.bench.bench_pipeline " + " ".join(argv or sys.argv[1:]),
        "runs": runs, "serial": ceiling, "pipeline_sustained_hz": sustained,
        "replay": {"note": "ins replay --speed max and --offline throughput: measured by the "
                           "replay's own benchmark (the lead's); not here",
                   "speed_max_imu_per_s": None, "offline_imu_per_s": None},
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "pipeline.json").write_text(json.dumps(result, indent=1))
    print(f"wrote {RESULTS / 'pipeline.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
