"""The board on real ptys, and ``python -m services.sim`` against a real router."""

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time

import pynmea2
import pytest
import serial

from services.sim import truth as T
from services.sim.__main__ import parse_args
from services.sim.player import Player, PlayerSettings, PtyLink, gps_epoch_bytes
from services.sim.scenarios import make_truth
from services.sim.sensors import SensorErrors, simulate_gps, simulate_imu
from shared import keys, messages
from shared.board import FRAME_LEN, SYNC, FrameError, decode_frame, encode_frame
from shared.config import ConfigError, section
from tests.conftest import REPO, wait_for


def frames_in(data: bytes):
    """Valid frames in a byte stream (resyncing on the sync word)."""
    out, i = [], data.find(SYNC)
    while 0 <= i <= len(data) - FRAME_LEN:
        try:
            out.append(decode_frame(data[i:i + FRAME_LEN]))
            i += FRAME_LEN
        except FrameError:
            i = data.find(SYNC, i + 1)
    return out


def read_for(fd: int, seconds: float, first_within_s: float = 0.0) -> bytes:
    """Bytes read for ``seconds`` (counted from the first byte if it comes
    within ``first_within_s``)."""
    data, end = b"", time.monotonic() + first_within_s
    while not data and time.monotonic() < end:
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            time.sleep(0.002)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            data += os.read(fd, 4096)
        except BlockingIOError:
            time.sleep(0.005)
    return data


def record(fd: int, stop: threading.Event, chunks: list):
    """(arrival monotonic s, bytes) of everything read from fd until stop."""
    while not stop.is_set():
        try:
            chunks.append((time.monotonic(), os.read(fd, 4096)))
        except BlockingIOError:
            time.sleep(0.001)


def test_frames_and_nmea_on_the_ptys_match_the_simulation_given_a_playing_board(tmp_path):
    settings = PlayerSettings(scenario="bench", seed=3)
    truth = make_truth("bench", seed=3)
    imu_link, gps_link = PtyLink(str(tmp_path / "imu")), PtyLink(str(tmp_path / "gps"))
    fds = [os.open(tmp_path / name, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
           for name in ("imu", "gps")]
    stop, imu_chunks, gps_chunks = threading.Event(), [], []
    readers = [threading.Thread(target=record, args=(fd, stop, chunks))
               for fd, chunks in zip(fds, (imu_chunks, gps_chunks))]
    got_truth = []
    player = Player(truth, settings, imu_link, gps_link, lambda kind, m: got_truth.append(kind))
    thread = threading.Thread(target=player.run)
    for t in readers + [thread]:
        t.start()
    try:
        wait_for(lambda: player.start_s, what="playing")
        time.sleep(max(0.0, player.start_s + 1.8 - time.monotonic()))
        played_s = time.monotonic() - player.start_s
    finally:
        player.stop()
        thread.join()
        stop.set()
        for t in readers:
            t.join()
        for fd in fds:
            os.close(fd)
        imu_link.close()
        gps_link.close()
    data = b"".join(c for _, c in imu_chunks)
    frames = frames_in(data)
    assert len(frames) * FRAME_LEN == len(data)
    assert played_s * 100 - 15 <= len(frames) <= played_s * 100 + 1.5  # 100 Hz, a loaded host
    samples = simulate_imu(truth, settings.errors, settings.seed)
    assert [f.seq for f in frames] == list(range(len(frames)))
    assert all(f == samples.frame(f.seq) for f in frames)
    # GPS, as a UART at 4800 baud sends it: each epoch's first byte leaves
    # gps_latency_s after its fix (whole seconds here), one byte every 10 bits
    data = b"".join(c for _, c in gps_chunks)
    lines = [line for line in data.decode("ascii").split("\r\n") if line]
    assert all(pynmea2.parse(line, check=True) for line in lines)
    fixes = simulate_gps(truth, settings.errors, settings.seed)
    byte_s = 10 / settings.gps_baud
    ends_s = [m["t"] - truth.t_s[0] + settings.gps_latency_s + (i + 1) * byte_s
              for m in fixes for i in range(len(gps_epoch_bytes(m, "nmea")))]
    assert data == b"".join(gps_epoch_bytes(m, "nmea") for m in fixes)[:len(data)]
    assert len(data) >= len(gps_epoch_bytes(fixes[0], "nmea"))
    n = 0
    for t, chunk in gps_chunks:
        # never before its transmission ended; within a loaded host's lateness after it
        assert ends_s[n + len(chunk) - 1] - 0.001 <= t - player.start_s <= ends_s[n] + 0.25
        n += len(chunk)
    assert got_truth.count("truth_imu") == got_truth.count("truth_nav")
    assert got_truth.count("truth_nav") == pytest.approx(len(frames) / 5, abs=2)  # 20 Hz
    assert not (tmp_path / "imu").exists()


@pytest.mark.parametrize("loop", [True, False])
def test_stream_stays_continuous_given_the_scenario_ends_when_looping_or_holding(tmp_path, loop):
    short = T.at_rest(make_truth("bench", seed=1), 0.3)  # a 0.3 s "scenario"
    settings = PlayerSettings(scenario="bench", seed=1, loop=loop)
    imu_link, gps_link = PtyLink(str(tmp_path / "imu")), PtyLink(str(tmp_path / "gps"))
    fd = os.open(tmp_path / "imu", os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
    stop, chunks = threading.Event(), []
    reader = threading.Thread(target=record, args=(fd, stop, chunks))
    player = Player(short, settings, imu_link, gps_link)
    thread = threading.Thread(target=player.run)
    reader.start()
    thread.start()
    try:
        wait_for(lambda: sum(len(c) for _, c in chunks) >= 100 * FRAME_LEN, what="100 frames")
    finally:
        player.stop()
        thread.join()
        stop.set()
        reader.join()
        os.close(fd)
        imu_link.close()
        gps_link.close()
    frames = frames_in(b"".join(c for _, c in chunks))
    assert len(frames) >= 100 and (player.laps >= 3 if loop else player.laps == 1)
    seqs = [f.seq for f in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    steps = {(b.t_us - a.t_us) % 2 ** 32 for a, b in zip(frames, frames[1:])}
    assert steps <= {9999, 10000, 10001}


def test_link_drops_instead_of_blocking_given_nobody_reads(tmp_path):
    link = PtyLink(str(tmp_path / "imu"))
    try:
        truth = make_truth("rover", imu_rate_hz=100.0, duration_s=30.0)
        samples = simulate_imu(truth)
        t0 = time.monotonic()
        for k in range(len(truth)):
            link.write(encode_frame(samples.frame(k)))
        assert time.monotonic() - t0 < 2.0
        assert link.flushed >= 1 and link.written + link.dropped == len(truth)
        fd = os.open(tmp_path / "imu", os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            backlog = frames_in(read_for(fd, 0.2))
        finally:
            os.close(fd)
        # a late reader finds recent frames, not the first ones
        assert backlog and backlog[-1].seq == len(truth) - 1 and backlog[0].seq > 0
        old = os.readlink(tmp_path / "imu")
        second = PtyLink(str(tmp_path / "imu"))  # replaces the symlink atomically
        assert os.readlink(tmp_path / "imu") == second.device != old
        second.close()
    finally:
        link.close()


def test_settings_come_from_the_sim_table_given_a_config_with_error_overrides():
    doc = {"sim": {"scenario": "heli", "gps_rate_hz": 5.0, "gps_baud": 38400,
                   "errors": {"clock_start_us": 4284967296, "gyr_bias_limit_rad_s": [0.7] * 3}}}
    s = section(doc, "sim", PlayerSettings)
    assert s.scenario == "heli" and s.gps_rate_hz == 5.0
    assert s.errors == dataclasses.replace(SensorErrors(), clock_start_us=4284967296,
                                           gyr_bias_limit_rad_s=(0.7, 0.7, 0.7))
    with pytest.raises(ConfigError, match="raise gps_baud"):
        section({"sim": {"gps_rate_hz": 5.0}}, "sim", PlayerSettings)  # 4800 baud is too slow
    args = parse_args(["--imu-link", "a", "--gps-link", "b", "--no-loop"])
    assert args.loop is False and args.truth is None


def test_board_process_streams_frames_nmea_and_truth_given_a_router(router, session, tmp_path):
    vid = "simtest"
    config = tmp_path / "sim.toml"
    config.write_text("[sim]\nscenario = \"rover\"\n[sim.errors]\n"
                      f"clock_start_us = {2 ** 32 - 1_500_000}\n")
    nav, imu_truth = [], []
    session.declare_subscriber(keys.truth(vid, "nav"), lambda s: nav.append(
        (time.monotonic(), messages.decode("truth_nav", s.payload.to_bytes()))))
    session.declare_subscriber(keys.truth(vid, "imu"), lambda s: imu_truth.append(
        messages.decode("truth_imu", s.payload.to_bytes())))
    status = []
    session.declare_subscriber(keys.status(vid, "sim"), lambda s: status.append(
        s.payload.to_bytes()))
    imu_path, gps_path = tmp_path / "imu", tmp_path / "gps"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.sim", "--config", str(config), "--router", router,
         "--vid", vid, "--imu-link", str(imu_path), "--gps-link", str(gps_path)],
        cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: imu_path.is_symlink() and gps_path.is_symlink(), what="links")
        wait_for(lambda: any(r.ok for r in session.liveliness().get(keys.alive(vid, "sim"))),
                 what="liveliness token")
        port = serial.Serial(str(imu_path), 57600, timeout=0.05)
        gps = serial.Serial(str(gps_path), 4800, timeout=0.05)
        data = wait_for(lambda: port.read(4096), what="first frame bytes")
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:  # settle: the board prepares its next lap
            data += port.read(4096)
        settled = len(frames_in(data))
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.5:
            data += port.read(4096)
        elapsed = time.monotonic() - t0
        nmea = bytearray()
        wait_for(lambda: nmea.extend(gps.read(4096)) or b"RMC" in nmea, timeout_s=3, what="NMEA")
        port.close()
        gps.close()
        frames = frames_in(data)
        assert (len(frames) - settled) / elapsed == pytest.approx(100.0, rel=0.1)  # Hz
        seqs = [f.seq for f in frames]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        t_us = [f.t_us for f in frames]
        assert any(b < a for a, b in zip(t_us, t_us[1:]))  # wrapped 1.5 s after start
        wait_for(lambda: len(nav) > 30, what="truth_nav")
        arrival, first = nav[-1]
        assert abs(arrival - first["t"]) < 0.5  # t is on this host's monotonic clock
        assert first["stationary"] and first["vel_ned"] == [0.0, 0.0, 0.0]
        wait_for(lambda: len(imu_truth) > 20, what="truth_imu")
        assert imu_truth[-1]["acc"][2] == pytest.approx(-9.80665)
        wait_for(lambda: status, what="status")
        assert messages.decode("status", status[-1])["tx"] > 0
        gga = next(line for line in nmea.decode("ascii").split("\r\n") if "GGA" in line)
        assert pynmea2.parse(gga, check=True).gps_qual == 1
    finally:
        proc.send_signal(signal.SIGTERM)
        out = proc.communicate(timeout=10)[0]
    assert proc.returncode == 0, out
    assert not imu_path.exists() and not gps_path.exists()


def test_board_process_plays_a_random_scenario_given_a_seed_and_drawn_errors(router, session,
                                                                            tmp_path):
    vid, seed = "simrandom", 5
    truth = make_truth("random", seed)
    samples = simulate_imu(truth, SensorErrors.draw(seed), seed)
    nav, imu_truth = [], []
    session.declare_subscriber(keys.truth(vid, "nav"), lambda s: nav.append(
        messages.decode("truth_nav", s.payload.to_bytes())))
    session.declare_subscriber(keys.truth(vid, "imu"), lambda s: imu_truth.append(
        messages.decode("truth_imu", s.payload.to_bytes())))
    imu_path, gps_path = tmp_path / "imu", tmp_path / "gps"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.sim", "--scenario", "random", "--seed", str(seed),
         "--draw-errors", "--router", router, "--vid", vid, "--imu-link", str(imu_path),
         "--gps-link", str(gps_path)],
        cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: imu_path.is_symlink() and gps_path.is_symlink(), what="links")
        port = serial.Serial(str(imu_path), 57600, timeout=0.05)
        gps = serial.Serial(str(gps_path), 4800, timeout=0.05)
        data = bytearray()
        wait_for(lambda: data.extend(port.read(4096)) or len(data) > 100 * FRAME_LEN,
                 what="100 frames")
        nmea = bytearray()
        wait_for(lambda: nmea.extend(gps.read(4096)) or b"RMC" in nmea, timeout_s=3, what="NMEA")
        port.close()
        gps.close()
        frames = frames_in(bytes(data))
        assert len(frames) > 50 and all(f == samples.frame(f.seq) for f in frames)
        wait_for(lambda: nav and imu_truth, what="truth")
        assert (nav[-1]["lat0"], nav[-1]["lon0"], nav[-1]["alt0"]) == truth.origin_deg_m
        assert nav[-1]["scenario"] == "random"
        k = imu_truth[-1]["seq"]
        assert imu_truth[-1]["gyr_bias"] == pytest.approx(
            (samples.gyr_bias_b_rad_s + samples.gyr_bias_walk_b_rad_s[k]).tolist())
        assert imu_truth[-1]["declination"] == pytest.approx(truth.mag_declination_rad)
        gga = next(line for line in nmea.decode("ascii").split("\r\n") if "GGA" in line)
        fix = pynmea2.parse(gga, check=True)
        assert fix.latitude == pytest.approx(truth.origin_deg_m[0], abs=1e-3)
    finally:
        proc.send_signal(signal.SIGTERM)
        out = proc.communicate(timeout=10)[0]
    assert proc.returncode == 0, out
