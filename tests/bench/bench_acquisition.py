"""Acquisition benchmark: frame parsing speed and end-to-end ``imu`` latency.

Run: ``.venv/bin/python -m tests.bench.bench_acquisition [--seconds S]``.
Prints the figures and writes ``tests/bench/results/acquisition.json``.

The acquisition service runs with the ``default`` profile's config (as
``deploy/up`` writes it, ``shared.profile``); only its ports and the router
endpoint are the benchmark's own (a pty this process plays the board on, a
free loopback port).

1. Parsing, pinned to one core: frames per CPU second (``time.process_time``:
   a loaded host does not inflate it) of ``FrameParser`` on a
   clean stream and on a damaged one (5 % of frames with a bit flip,
   truncated or behind garbage), fed in 4 KiB reads; side by side, the
   parser a user would write first: a per-byte state machine with a
   table-driven CRC in Python that decodes each 31-byte candidate with
   ``struct`` (ratio = ours / naive).  Also the CRC alone: the table loop in
   Python against ``binascii.crc_hqx``.
2. Latency: a real router process, the acquisition service process reading
   a pty, and a tap in a third process subscribed to ``imu``, which records
   ``monotonic_ns() - src_ns`` per message: from the bytes completing a frame
   being read by the service to the message in another process.  This
   process plays the board, writing frames into the pty master at 200 Hz
   and at 1 kHz.  p50, p99, max in ms, and the messages lost.  Side by side,
   the bus hop alone (this process putting ``imu`` messages through the
   same router to the same kind of tap): what the bus and the host's
   scheduling cost without the serial link and the service.
3. NMEA: field-by-field agreement with gpsd's decoding of its own
   regression logs (when the real data folder is present): lat, lon (deg),
   alt (m), speed (m/s), track (deg); tolerances in ``tests/test_acq_gps.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import struct
import subprocess
import sys
import tempfile
import threading
import time
import timeit
import tty
from pathlib import Path

import numpy as np

from services.acquisition.core_imu import FrameParser
from shared import keys, messages
from shared.board import FRAME_LEN, SYNC, ImuFrame, crc16_ccitt_false, encode_frame
from shared.profile import DEFAULT_PROFILE, config_doc, dump_toml, load_profile

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "tests" / "bench" / "results" / "acquisition.json"


# ---- what a user writes first -------------------------------------------------

def _table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_TABLE = _table()
_NAIVE = struct.Struct("<2xBBIH3h3h3hBH")


def crc_table_loop(data) -> int:
    crc = 0xFFFF
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


class NaiveParser:
    """Per-byte state machine: hunt the sync word, collect 31 bytes, check, decode."""

    def __init__(self):
        self.buf = bytearray()

    def feed(self, data: bytes) -> list[ImuFrame]:
        out = []
        buf = self.buf
        for b in data:
            if len(buf) == 0:
                if b == SYNC[0]:
                    buf.append(b)
            elif len(buf) == 1:
                if b == SYNC[1]:
                    buf.append(b)
                elif b != SYNC[0]:
                    buf.clear()
            else:
                buf.append(b)
                if len(buf) == FRAME_LEN:
                    (n, ftype, t_us, seq, ax, ay, az, gx, gy, gz, mx, my, mz, flags,
                     crc) = _NAIVE.unpack(buf)
                    if n == 25 and ftype == 1 and crc == crc_table_loop(buf[2:29]):
                        out.append(ImuFrame(t_us, seq, (ax, ay, az), (gx, gy, gz),
                                            (mx, my, mz), flags))
                    buf.clear()
        return out


# ---- 1. parsing -----------------------------------------------------------------

def make_stream(n: int, damaged: bool, seed: int = 0) -> tuple[bytes, int]:
    r = random.Random(seed)
    pieces, intact = [], 0
    for i in range(n):
        c = tuple(r.randint(-2000, 2000) for _ in range(9))
        data = bytearray(encode_frame(ImuFrame(i * 5000, i & 0xFFFF, c[0:3], c[3:6], c[6:9],
                                               1)))
        what = r.random() if damaged else 1.0
        if what < 0.02:
            data[r.randrange(2, FRAME_LEN)] ^= 1 << r.randrange(8)
        elif what < 0.035:
            data = data[:r.randrange(1, FRAME_LEN)]
        elif what < 0.05:
            pieces.append(bytes(r.getrandbits(8) for _ in range(r.randrange(1, 40))))
            intact += 1
        else:
            intact += 1
        pieces.append(bytes(data))
    return b"".join(pieces), intact


def frames_per_s(parser_cls, stream: bytes, repeats: int = 3) -> tuple[float, int]:
    best, got = 0.0, 0
    for _ in range(repeats):
        parser = parser_cls()
        t0 = time.process_time()
        n = 0
        for i in range(0, len(stream), 4096):
            result = parser.feed(stream[i:i + 4096])
            n += len(result if isinstance(result, list) else result.frames)
        dt = time.process_time() - t0
        best, got = max(best, n / dt), n
    return best, got


def bench_parsing(n_frames: int) -> dict:
    out = {}
    for name, damaged in (("clean", False), ("damaged_5pct", True)):
        stream, intact = make_stream(n_frames, damaged)
        ours, ours_n = frames_per_s(FrameParser, stream)
        naive, naive_n = frames_per_s(NaiveParser, stream, repeats=1)
        out[name] = {"frames_in_stream_intact": intact, "ours_frames_per_s": round(ours),
                     "ours_frames_found": ours_n, "naive_frames_per_s": round(naive),
                     "naive_frames_found": naive_n, "ratio": round(ours / naive, 1)}
    bodies = [os.urandom(27) for _ in range(2000)]
    assert all(crc_table_loop(b) == crc16_ccitt_false(b) for b in bodies)

    def per_call_s(crc) -> float:
        return min(timeit.repeat(lambda: [crc(b) for b in bodies], number=1, repeat=7,
                                 timer=time.process_time)) / len(bodies)

    table_s, hqx_s = per_call_s(crc_table_loop), per_call_s(crc16_ccitt_false)
    out["crc_27_bytes_us"] = {"python_table_loop": round(table_s * 1e6, 3),
                              "binascii_crc_hqx": round(hqx_s * 1e6, 3),
                              "ratio": round(table_s / hqx_s, 1)}
    return out


# ---- 2. latency -----------------------------------------------------------------

def tap_main(router: str, vid: str, first_seq: int, last_seq: int, timeout_s: float):
    """The tap process: latency of every ``imu`` message with seq in the range."""
    from shared.runtime import BusSettings, open_session

    session = open_session(BusSettings(router=router))
    lat_ns, seen = [], set()
    status = []

    def on_imu(sample):
        now_ns = time.monotonic_ns()
        msg = messages.unpack(sample.payload.to_bytes())
        if first_seq <= msg["seq"] <= last_seq:
            lat_ns.append(now_ns - msg["src_ns"])
            seen.add(msg["seq"])

    subs = [session.declare_subscriber(keys.imu(vid), on_imu),
            session.declare_subscriber(keys.status(vid, "acquisition"),
                                       lambda s: status.append(1))]
    deadline = time.monotonic() + 20.0
    while not status and time.monotonic() < deadline:
        time.sleep(0.01)
    print("ready", flush=True)
    deadline = time.monotonic() + timeout_s
    while last_seq not in seen and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    for s in subs:
        s.undeclare()
    session.close()
    print(json.dumps({"lat_ns": lat_ns, "received": len(seen)}), flush=True)


def free_endpoint() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def cpu_times() -> tuple[int, int]:
    """(idle, total) jiffies of the host from /proc/stat: how busy the machine was."""
    with open("/proc/stat") as f:
        values = [int(v) for v in f.readline().split()[1:]]
    return values[3] + values[4], sum(values)


def bench_latency(rate_hz: float, seconds: float, router: str, vid: str, send,
                  seq0: int, announce=None) -> dict:
    """Latency seen by a tap process of ``send(seq, t_us)`` called at ``rate_hz``.

    announce: called repeatedly until the tap is ready, when nothing else
        publishes a status on ``vid`` yet (the tap starts once it hears one:
        routes from the publisher to it then exist).
    """
    warm = int(rate_hz * 1.0)
    n = int(rate_hz * seconds)
    first, last = seq0 + warm, seq0 + warm + n - 1
    tap = subprocess.Popen(
        [sys.executable, "-m", "tests.bench.bench_acquisition", "--tap", router, vid,
         str(first), str(last), str(seconds + 20)],
        cwd=REPO, stdout=subprocess.PIPE, text=True)
    ready = threading.Event()
    reader = threading.Thread(target=lambda: (tap.stdout.readline(), ready.set()))
    reader.start()
    while not ready.wait(0.05):
        if announce is not None:
            announce()
    reader.join()
    period_s = 1.0 / rate_hz
    idle0, total0 = cpu_times()
    t0 = time.monotonic()
    for k in range(warm + n):
        # sleep, never spin: the writer must not load the cores it is measuring
        now = time.monotonic()
        if t0 + k * period_s > now:
            time.sleep(t0 + k * period_s - now)
            now = time.monotonic()
        send(seq0 + k, int((now - t0) * 1e6) & 0xFFFFFFFF)
    idle1, total1 = cpu_times()
    out = json.loads(tap.stdout.readline())
    tap.wait(timeout=10)
    lat_ms = np.array(out["lat_ns"]) * 1e-6
    return {"rate_hz": rate_hz, "frames_sent": n, "received": out["received"],
            "p50_ms": round(float(np.percentile(lat_ms, 50)), 3),
            "p99_ms": round(float(np.percentile(lat_ms, 99)), 3),
            "max_ms": round(float(lat_ms.max()), 3),
            # other work on the machine preempts these processes: say how busy it was
            "host_cpu_idle_pct": round(100.0 * (idle1 - idle0) / max(1, total1 - total0), 1),
            "load_avg_1min": round(os.getloadavg()[0], 2)}


def run_latency(seconds: float) -> dict:
    """End to end through the service; and the bus hop alone, for comparison.

    The bus hop alone: this process puts ``imu`` messages itself (src_ns at
    the put) through the same router to the same kind of tap, so the
    difference is what serial reading, parsing and the service add.
    """
    from shared.runtime import BusSettings, open_session

    router = free_endpoint()
    env = os.environ | {"PYTHONUNBUFFERED": "1"}
    procs = []
    master, slave = os.openpty()
    tty.setraw(slave)
    tmp = tempfile.mkdtemp()
    link = os.path.join(tmp, "imu")
    os.symlink(os.ttyname(slave), link)
    config = os.path.join(tmp, "config.toml")
    with open(config, "w") as f:
        f.write(dump_toml(config_doc(load_profile(DEFAULT_PROFILE))))
    session = None
    try:
        r = subprocess.Popen([sys.executable, "-m", "services.router", "--router", router],
                             cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
        procs.append(r)
        assert "listening" in r.stdout.readline()
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "services.acquisition", "--config", config, "--imu-port",
             link, "--router", router, "--vid", "benchacq"], cwd=REPO, env=env))

        def write_frame(seq, t_us):
            os.write(master, encode_frame(ImuFrame(t_us, seq & 0xFFFF, (1, 2, -256), (3, 4, 5),
                                                   (6, 7, 8), 1)))

        session = open_session(BusSettings(router=router))
        pub = session.declare_publisher(keys.imu("benchbus"))
        status_pub = session.declare_publisher(keys.status("benchbus", "acquisition"))

        def put_imu(seq, t_us):
            pub.put(messages.encode("imu", {
                "v": 1, "t": t_us * 1e-6, "src_ns": time.monotonic_ns(), "seq": seq,
                "acc": [0.0, 0.0, -9.8], "gyr": [0.0, 0.0, 0.0], "mag": None}))

        def announce():
            status_pub.put(messages.encode("status", messages.make(
                "status", t=time.monotonic(), src_ns=time.monotonic_ns(), service="bench",
                host="bench", pid=os.getpid(), uptime_s=0.0, rx=0, tx=0, dropped=0, errors=0,
                last_error=None)))

        results = {"service_end_to_end": [], "bus_hop_only": []}
        seq0 = 0
        for rate in (200.0, 1000.0):
            results["service_end_to_end"].append(
                bench_latency(rate, seconds, router, "benchacq", write_frame, seq0))
            results["bus_hop_only"].append(
                bench_latency(rate, seconds, router, "benchbus", put_imu, seq0, announce))
            seq0 += int(rate * (seconds + 1.0))
        return results
    finally:
        if session is not None:
            session.close()
        for p in reversed(procs):
            p.terminate()
            p.wait(timeout=10)
        os.close(master)
        os.close(slave)
        os.unlink(link)
        os.unlink(config)
        os.rmdir(tmp)


def host_sleep_jitter(seconds: float) -> dict:
    """How late a plain 5 ms sleep wakes up on this host: the floor under any latency tail.

    A latency p99 is bounded below by the scheduler's own wake-up jitter; a
    virtual machine that stalls for tens of ms shows it here with no bus at all.
    """
    late_ms = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t = time.monotonic()
        time.sleep(0.005)
        late_ms.append((time.monotonic() - t - 0.005) * 1e3)
    q = np.percentile(late_ms, [50, 99, 100])
    return {"samples": len(late_ms), "p50_ms": round(float(q[0]), 3),
            "p99_ms": round(float(q[1]), 3), "max_ms": round(float(q[2]), 3)}


# ---- 3. NMEA against gpsd ----------------------------------------------------

def gpsd_agreement() -> dict | None:
    """Per log: epochs, matched to gpsd's reports, and per field n/agree/max error."""
    from tests.conftest import DATA
    from tests.test_acq_gps import agreement

    folder = DATA / "gpsd_nmea"
    if not folder.is_dir():
        return None
    return {log.name: agreement(log) for log in sorted(folder.glob("*.log"))}


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--tap":
        router, vid, first, last, timeout = sys.argv[2:7]
        tap_main(router, vid, int(first), int(last), float(timeout))
        return
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0, help="measured seconds per rate")
    p.add_argument("--frames", type=int, default=200_000, help="frames in the parsing stream")
    args = p.parse_args()
    cpu = sorted(os.sched_getaffinity(0))[0]
    os.sched_setaffinity(0, {cpu})  # parsing on one core
    parsing = bench_parsing(args.frames)
    os.sched_setaffinity(0, set(range(os.cpu_count())))
    latency = run_latency(args.seconds)
    latency["host_sleep_5ms_lateness"] = host_sleep_jitter(args.seconds)
    result = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                          "processor": platform.processor() or platform.machine()},
              "profile": DEFAULT_PROFILE,
              "timing": "parsing and CRC: time.process_time (CPU) on one pinned core; latency: "
                        "wall clock (monotonic_ns) on a loaded host (see host_cpu_idle_pct, "
                        "load_avg_1min, host_sleep_5ms_lateness)",
              "parsing": parsing, "latency": latency, "gpsd_agreement": gpsd_agreement()}
    print(json.dumps(result, indent=2))
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
