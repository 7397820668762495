"""``gps.t`` is the time the fix was valid (issue 9), on the host timeline.

Three ways in: the simulated receiver over real pty pairs into the
acquisition service (the simulator knows each fix's true host time), the
real receiver logs of ``../shared/data/gpsd_nmea`` paced at a baud rate on
a timeline the test knows, and a receiver whose clock jumps.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from datetime import datetime

import numpy as np
import pytest

from services.acquisition.core_fix import DAY_US
from services.acquisition.core_port import GpsPort
from services.sim.player import Player, PlayerSettings, PtyLink
from services.sim.scenarios import make_truth
from services.sim.sensors import UTC_START
from shared import keys, messages
from tests.conftest import REPO, data_dir, wait_for
from tests.test_acq_gps import _time_of_day

pytestmark = pytest.mark.cost_s(60)

SIM_LATENCY_S = 0.05  # the simulated receiver's output latency (PlayerSettings default)


def truth_time_s(gps_msg: dict) -> float:
    """The simulator's truth time of a fix, from its UTC."""
    return (datetime.fromisoformat(gps_msg["utc"]) - UTC_START).total_seconds()


def play_and_acquire(tmp_path, router, session, protocol: str, baud: int, seconds: float):
    """The simulated receiver on a pty, the acquisition service reading it;
    (received gps messages, the player's start time)."""
    vid = f"gpstime{protocol}"
    links = {name: PtyLink(str(tmp_path / name)) for name in ("imu", "gps")}
    settings = PlayerSettings(scenario="rover", seed=2, truth=False, gps_baud=baud,
                              gps_protocol={"auto": "both"}.get(protocol, protocol))
    player = Player(make_truth("rover", seed=2), settings, links["imu"], links["gps"])
    config = tmp_path / f"{protocol}.toml"
    config.write_text(f'[acquisition]\ngps_protocol = "{protocol}"\ngps_baud = {baud}\n'
                      f"gps_latency_s = {SIM_LATENCY_S}\n")
    got = []
    sub = session.declare_subscriber(keys.gps(vid), lambda s: got.append(
        messages.decode("gps", s.payload.to_bytes())))
    status = []
    status_sub = session.declare_subscriber(keys.status(vid, "acquisition"),
                                            lambda s: status.append(s))
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.acquisition", "--gps-port", str(tmp_path / "gps"),
         "--config", str(config), "--router", router, "--vid", vid],
        cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    thread = threading.Thread(target=player.run)
    try:
        wait_for(lambda: status, timeout_s=30, what="acquisition status")
        thread.start()
        wait_for(lambda: player.start_s, what="playing")
        time.sleep(seconds)
    finally:
        player.stop()
        if thread.is_alive():
            thread.join()
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        sub.undeclare()
        status_sub.undeclare()
        for link in links.values():
            link.close()
    assert proc.returncode == 0, out
    return got, player.start_s


@pytest.mark.parametrize("protocol,baud", [("nmea", 4800), ("ubx", 38400), ("auto", 38400)])
def test_gps_t_is_the_fix_time_given_the_simulator_over_a_pty_when_acquired(
        tmp_path, router, session, protocol, baud):
    got, start_s = play_and_acquire(tmp_path, router, session, protocol, baud, 16.0)
    assert len(got) >= 14
    assert {m["protocol"] for m in got} == {"nmea" if protocol == "nmea" else "ubx"}
    true_s = np.array([start_s + truth_time_s(m) for m in got])
    err_s = np.array([m["t"] for m in got]) - true_s
    first_byte_s = np.array([m["src_ns"] * 1e-9 for m in got]) - true_s
    # The fit needs a few fixes; from the 4th on the fix time is within a few
    # ms (a loaded host delays a read, never advances it), where the arrival
    # of the first message is tens to hundreds of ms late.
    assert np.all(np.diff([m["t"] for m in got]) > 0)
    assert np.all(err_s <= first_byte_s + 1e-6)
    assert np.abs(np.median(err_s[3:])) < 0.005, err_s
    assert np.abs(err_s[3:]).max() < 0.030, err_s
    assert np.median(first_byte_s) > 0.05


# ---- real receivers' sentence streams, paced on a known timeline -------------

BAUDS = (4800, 9600, 19200, 38400, 115200)


def _tod_ms(line: bytes) -> int | None:
    """Time of day, ms, of a line holding a valid GGA or RMC with a time."""
    hhmmss = _time_of_day(line.decode("latin-1"))
    if hhmmss is None or len(hhmmss) < 6 or not hhmmss[:6].isdigit():
        return None
    return round(((int(hhmmss[0:2]) * 60 + int(hhmmss[2:4])) * 60 + float(hhmmss[4:])) * 1000)


def paced_log(raw: bytes, latency_s: float, rng: np.random.Generator):
    """The log's bytes as a receiver would send them, on a timeline we know.

    Epochs start at each GGA/RMC of a new time of day; the host time of the
    fix advances by the receiver's own step when that is 0-10 s, else by
    one second (the receiver's clock jumped, the host's did not).  Each
    epoch's bytes leave ``latency_s`` after its fix at the lowest common
    baud rate that fits the longest epoch into 0.4 s, and are read in
    chunks of 1-64 bytes, each late by a random OS delay.  Returns (chunks
    as (bytes, arrival s), baud, {time of day ms: true host time of its
    fix}, receiver clock jumps).
    """
    epochs: list[list[bytes]] = [[]]
    tods: list[int | None] = [None]
    for line in raw.splitlines(keepends=True):
        tod = _tod_ms(line)
        if tod is not None and tod != tods[-1]:
            epochs.append([])
            tods.append(tod)
        epochs[-1].append(line)
    longest = max(len(b"".join(e)) for e in epochs[1:])
    baud = next(b for b in BAUDS if longest * 10 / b < 0.4)
    byte_s = 10 / baud
    truth, chunks, jumps = {}, [], 0
    host_fix_s, last_tod = 100.0, None
    # what came before the first fix is in the port already
    chunks.append((b"".join(epochs[0]), host_fix_s - 1.0))
    for tod, epoch in zip(tods[1:], epochs[1:]):
        if last_tod is not None:
            step_ms = (tod - last_tod) % (DAY_US // 1000)
            if 0 < step_ms <= 10_000:
                host_fix_s += step_ms * 1e-3
            else:
                host_fix_s += 1.0
                jumps += 1
        last_tod = tod
        truth.setdefault(tod, host_fix_s)
        data = b"".join(epoch)
        sent_s = host_fix_s + latency_s
        i = 0
        while i < len(data):
            n = int(rng.integers(1, 65))
            end_s = sent_s + (i + min(n, len(data) - i)) * byte_s
            delay_s = rng.exponential(0.002) + (0.1 if rng.random() < 0.02 else 0.0)
            chunks.append((data[i:i + n], end_s + delay_s))
            i += n
    return chunks, baud, truth, jumps


def test_fix_time_is_recovered_given_real_receiver_logs_when_paced_at_their_baud():
    rng = np.random.default_rng(7)
    latency_s = 0.08
    for log in sorted(data_dir("gpsd_nmea").glob("*.log")):
        chunks, baud, truth, jumps = paced_log(log.read_bytes(), latency_s, rng)
        port = GpsPort("nmea", baud, latency_s=latency_s)
        got, last_arrival = [], 0.0
        for data, arrival_s in chunks:
            arrival_s = max(arrival_s, last_arrival)  # reads come in order
            last_arrival = arrival_s
            got += port.feed(data, int(arrival_s * 1e9)).messages
        got += port.feed(b"", int(last_arrival * 1e9), final=True).messages
        t = np.array([m["t"] for m in got])
        assert np.all(np.diff(t) > 0), log.name
        assert port.counts.clock_jumps <= jumps, log.name  # never more than the receiver's
        errs = []
        for m in got:
            if m["utc"] is None or m["fix"] == 0:
                continue
            tod = datetime.fromisoformat(m["utc"].rstrip("Z"))
            tod_ms = (tod.hour * 3600 + tod.minute * 60 + tod.second) * 1000 \
                + tod.microsecond // 1000
            if tod_ms in truth:
                errs.append(m["t"] - truth[tod_ms])
        errs = np.array(errs)
        # a fix is never mapped before its time (but for the fit's own noise),
        # and from the 5th on within 10 ms of it, where the reads are up to
        # 100 ms late and an epoch takes up to 0.4 s on the wire
        assert np.all(errs > -0.003), (log.name, errs)
        assert np.all(errs[4:] < 0.010), (log.name, errs)
