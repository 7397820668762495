"""MAVLink input: a real MAVLink stream from pymavlink's own encoder.

The core is fed what pymavlink's parser makes of the encoder's bytes; the
service runs as a process reading a real pty pair (a serial connection
string) and a UDP loopback socket, publishing on a real router.  Known
values check units and frames; corrupted packets, line noise and lost
packets are counted.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import all as mavlink  # noqa: E402

from services.mavlink.core import MavlinkCore, Packet  # noqa: E402
from services.mavlink.settings import MavlinkSettings  # noqa: E402
from shared import G0_M_S2, keys, messages  # noqa: E402
from tests.conftest import REPO, free_tcp_port, wait_for  # noqa: E402
from tests.test_acq_service import Pty, Tap  # noqa: E402

pytestmark = pytest.mark.cost_s(28)

BOOT_US = 123_456_789  # the controller has been up a while


class Wire:
    """pymavlink's encoder writing into a byte buffer, as a flight controller would."""

    def __init__(self, sysid: int = 1, compid: int = 1):
        self.buf = bytearray()
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)

    def write(self, data: bytes):
        self.buf += data

    def take(self) -> bytes:
        out, self.buf = bytes(self.buf), bytearray()
        return out


def highres(w: Wire, k: int, fields_updated: int = 0x1FF, dt_us: int = 5000):
    w.mav.highres_imu_send(BOOT_US + k * dt_us, 0.5, -0.25, -9.75, 0.01, -0.02, 0.03,
                           0.21, -0.05, 0.43, 1013.0, 0.0, 100.0, 25.0, fields_updated)


def gps_raw(w: Wire, k: int, **kw):
    args = dict(time_usec=BOOT_US + k * 5000, fix_type=3, lat=481_234_567, lon=115_765_432,
                alt=552_000, eph=85, epv=130, vel=250, cog=9000, satellites_visible=12,
                alt_ellipsoid=600_000, h_acc=1200, v_acc=2100, vel_acc=150, hdg_acc=850_000)
    w.mav.gps_raw_int_send(**(args | kw))


def packets(data: bytes, arrival_s: float = 100.0, step_s: float = 0.0) -> list[Packet]:
    """What pymavlink's own parser makes of the bytes, as the link hands it on
    (the i-th read at ``arrival_s + i * step_s``)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for i, msg in enumerate(parser.parse_buffer(data) or []):
        kind = msg.get_type()
        fields = {"reason": msg.reason} if kind == "BAD_DATA" else msg.to_dict()
        out.append(Packet(kind, fields, msg.get_srcSystem() if kind != "BAD_DATA" else 0,
                          msg.get_srcComponent() if kind != "BAD_DATA" else 0,
                          msg.get_seq() if kind != "BAD_DATA" else 0,
                          int((arrival_s + i * step_s) * 1e9)))
    return out


def feed(core: MavlinkCore, data: bytes, arrival_s: float = 100.0, step_s: float = 0.0):
    out, errors, lost = [], [], 0
    for p in packets(data, arrival_s, step_s):
        r = core.feed(p)
        out += r.messages
        errors += r.errors
        lost += r.lost
    return out, errors, lost


def test_highres_imu_maps_to_frd_si_given_known_values():
    w = Wire()
    highres(w, 0)
    highres(w, 1, fields_updated=0x03F)  # the magnetometer not new
    highres(w, 2, fields_updated=0x1C0)  # only the magnetometer new: a repeat
    core = MavlinkCore(MavlinkSettings())
    out, errors, lost = feed(core, w.take())
    assert errors == [] and lost == 0 and core.counts.repeats == 1
    (k0, m0), (k1, m1) = out
    assert k0 == k1 == "imu" and (m0["seq"], m1["seq"]) == (0, 1)
    # MAVLink's body frame is FRD and its accelerometer is specific force: as ours
    assert m0["acc"] == pytest.approx([0.5, -0.25, -9.75], abs=1e-6)
    assert m0["gyr"] == pytest.approx([0.01, -0.02, 0.03], abs=1e-7)
    assert m0["mag"] == pytest.approx([21.0, -5.0, 43.0], abs=1e-5)  # gauss -> uT
    assert m1["mag"] is None
    messages.validate("imu", m0)


def test_scaled_and_raw_imu_use_their_scales_given_ardupilot_units():
    w = Wire()
    w.mav.scaled_imu_send(BOOT_US // 1000, 100, -50, -1000, 10, -20, 30, 210, -50, 430)
    w.mav.scaled_imu_send(BOOT_US // 1000 + 20, 100, -50, -1000, 10, -20, 30, 210, -50, 430)
    core = MavlinkCore(MavlinkSettings(imu_message="SCALED_IMU"))
    (_, a), (_, b) = feed(core, w.take(), step_s=0.03)[0]
    assert a["acc"] == pytest.approx([0.1 * G0_M_S2, -0.05 * G0_M_S2, -G0_M_S2])  # mG
    assert a["gyr"] == pytest.approx([0.01, -0.02, 0.03])  # mrad/s
    assert a["mag"] == pytest.approx([21.0, -5.0, 43.0])  # mgauss -> uT
    assert b["mag"] is None  # the same reading again: not new
    assert b["t"] - a["t"] == pytest.approx(0.020, abs=1e-9)
    w.mav.raw_imu_send(BOOT_US, 100, -50, -1000, 10, -20, 30, 210, -50, 430)
    core = MavlinkCore(MavlinkSettings(imu_message="RAW_IMU"))
    ((_, r),) = feed(core, w.take())[0]
    assert r["acc"] == pytest.approx(a["acc"]) and r["mag"] == pytest.approx(a["mag"])


def test_auto_takes_the_best_imu_message_and_ignores_other_systems():
    w, gcs = Wire(sysid=1), Wire(sysid=255)
    w.mav.raw_imu_send(BOOT_US, 0, 0, -1000, 0, 0, 0, 0, 0, 0)
    first = w.take()
    gcs.mav.highres_imu_send(BOOT_US, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x1FF)
    highres(w, 1)
    w.mav.raw_imu_send(BOOT_US + 10_000, 0, 0, -1000, 0, 0, 0, 0, 0, 0)
    core = MavlinkCore(MavlinkSettings())
    out, _, _ = feed(core, first + gcs.take() + w.take())
    assert core.imu_message == "HIGHRES_IMU" and core.system_id == 1
    assert [m["seq"] for _, m in out] == [0, 1]  # RAW_IMU, then HIGHRES_IMU only
    assert core.counts.ignored == 2  # the GCS's sample and the later RAW_IMU


def test_gps_raw_int_maps_every_field_given_known_values():
    w = Wire()
    highres(w, 0)
    w.mav.system_time_send(1_774_018_800_000_000, BOOT_US // 1000)  # 2026-03-20 15:00 UTC
    gps_raw(w, 20)
    gps_raw(w, 20)  # ArduPilot streams the same fix again: a repeat
    gps_raw(w, 40, fix_type=6, eph=65535, vel=65535, cog=65535, satellites_visible=255,
            h_acc=0, alt_ellipsoid=0)
    core = MavlinkCore(MavlinkSettings())
    out, errors, _ = feed(core, w.take(), step_s=0.06)  # each read after its sample
    assert errors == [] and core.counts.repeats == 1
    (_, imu), (_, g), (_, rtk) = out
    assert g["t"] - imu["t"] == pytest.approx(0.1, abs=1e-9)  # on the IMU's boot clock
    assert g["utc"] == "2026-03-20T15:00:00.100Z"
    assert (g["fix"], g["sats"], g["protocol"]) == (1, 12, "mavlink")
    assert (g["lat"], g["lon"]) == (pytest.approx(48.1234567), pytest.approx(11.5765432))
    assert (g["alt"], g["geoid_sep"]) == (pytest.approx(552.0), pytest.approx(48.0))
    assert (g["hdop"], g["vdop"], g["speed"]) == (0.85, 1.3, 2.5)
    assert g["course"] == pytest.approx(math.pi / 2)
    assert (g["h_acc_m"], g["v_acc_m"], g["speed_acc_m_s"]) == (1.2, 2.1, 0.15)
    assert g["course_acc_rad"] == pytest.approx(math.radians(8.5))
    assert g["vel_ned"] is None and g["pdop"] is None
    # RTK fixed; what the controller does not know is nil
    assert rtk["fix"] == 4
    assert all(rtk[k] is None for k in ("hdop", "speed", "course", "sats", "h_acc_m",
                                        "geoid_sep"))
    messages.validate("gps", g)


@pytest.mark.parametrize("fix_type,fix", [(0, 0), (1, 0), (2, 1), (3, 1), (4, 2), (5, 5),
                                          (6, 4), (7, 1), (8, 2)])
def test_gps_fix_type_maps_to_gga_codes(fix_type, fix):
    w = Wire()
    highres(w, 0)
    gps_raw(w, 1, fix_type=fix_type)
    out, _, _ = feed(MavlinkCore(MavlinkSettings()), w.take())
    assert out[-1][1]["fix"] == fix
    if fix == 0:
        assert out[-1][1]["lat"] is None


def test_bad_packets_and_lost_ones_are_counted_given_a_damaged_stream():
    w = Wire()
    good = []
    for k in range(10):
        highres(w, k)
        good.append(w.take())
    corrupt = bytearray(good[3])
    corrupt[20] ^= 0xFF  # a payload byte: the CRC fails
    # packet 6 lost on the way; line noise before packet 8
    stream = b"".join(good[:3]) + bytes(corrupt) + good[4] + good[5] + good[7] \
        + b"\x00\x13\x37noise" + good[8] + good[9]
    core = MavlinkCore(MavlinkSettings())
    out, errors, lost = feed(core, stream)
    assert [m["seq"] for _, m in out] == list(range(8))  # 0-2, 4, 5, 7, 8, 9 published
    assert sum("CRC" in e for e in errors) == 1 and sum("noise" in e for e in errors) == 1
    assert lost == 2  # packets 3 (its CRC) and 6 never came through


def test_imu_time_is_the_controllers_clock_mapped_given_jitter_and_drift():
    """200 Hz on a clock 40 ppm fast, read with 0-8 ms of jitter in bursts."""
    rng = np.random.default_rng(3)
    core = MavlinkCore(MavlinkSettings())
    sent_s, errs = [], []
    for k in range(2000):
        w = Wire()
        w.mav.seq = k % 256
        w.mav.highres_imu_send(BOOT_US + round(k * 5000 * (1 + 40e-6)), 0, 0, -9.8, 0, 0, 0,
                               0, 0, 0, 0, 0, 0, 0, 0x03F)
        true_s = 50.0 + k * 0.005
        arrival_s = true_s + 0.001 + rng.exponential(0.002)
        ((_, m),) = feed(core, w.take(), arrival_s)[0]
        sent_s.append(true_s)
        errs.append(m["t"] - true_s)
    errs = np.array(errs)
    assert np.abs(errs[400:] - 0.001).max() < 1e-3  # the link's own 1 ms floor stays


# ---- the service, over a pty and over UDP ----------------------------------

def run_service(router: str, vid: str, connection: str, tmp_path, send):
    """The service process on ``connection``; ``send()`` plays the controller once
    it is up; returns (imu, gps, last status)."""
    config = tmp_path / "mav.toml"
    config.write_text(f'[mavlink]\nconnection = "{connection}"\nbaud = 921600\n'
                      "request_rates = false\n")
    session_taps = []
    from shared.runtime import BusSettings, open_session
    session = open_session(BusSettings(router=router))
    imu, gps = Tap(session, keys.imu(vid), "imu"), Tap(session, keys.gps(vid), "gps")
    status = Tap(session, keys.status(vid, "mavlink"), "status")
    session_taps += [imu, gps, status]
    proc = subprocess.Popen([sys.executable, "-m", "services.mavlink", "--config", str(config),
                             "--router", router, "--vid", vid], cwd=REPO,
                            env=os.environ | {"PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: status.got, timeout_s=60, what="mavlink status")
        n_imu, n_gps = send()
        wait_for(lambda: len(imu.got) >= n_imu and len(gps.got) >= n_gps, timeout_s=20,
                 what=f"{n_imu} imu and {n_gps} gps")
        last = wait_for(lambda: status.got[-1] if status.got[-1]["counters"]["imu"] >= n_imu
                        else None, timeout_s=5, what="a status after the stream")
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        for tap in session_taps:
            tap.sub.undeclare()
        session.close()
    assert proc.returncode == 0, out
    return imu.got, gps.got, last


def stream_with_damage(n: int) -> tuple[list[bytes], int]:
    """n HIGHRES_IMU at 200 Hz with a GPS_RAW_INT every 40, one packet with a
    corrupted CRC and some line noise among them; (chunks, GPS messages)."""
    w, chunks, n_gps = Wire(), [], 0
    for k in range(n):
        highres(w, k)
        if k % 40 == 0:
            gps_raw(w, k)
            n_gps += 1
        chunk = w.take()
        if k == n // 2:
            bad = Wire()
            highres(bad, k)
            corrupt = bytearray(bad.take())
            corrupt[15] ^= 0x55
            chunk = bytes(corrupt) + b"\x00noise!" + chunk
        chunks.append(chunk)
    return chunks, n_gps


def paced(chunks: list[bytes], write, rate_hz: float = 200.0):
    """Write the chunks at rate_hz on the host's clock, as the controller's own
    clock (which stamped them 5 ms apart) runs."""
    t0 = time.monotonic()
    for k, chunk in enumerate(chunks):
        time.sleep(max(0.0, t0 + k / rate_hz - time.monotonic()))
        write(chunk)


def check_stream(imu, gps, status, n: int):
    assert [m["seq"] for m in imu] == list(range(n))
    assert all(m["acc"] == pytest.approx([0.5, -0.25, -9.75], abs=1e-6) for m in imu)
    t = np.array([m["t"] for m in imu])
    assert np.all(np.diff(t) > 0)
    assert np.abs(np.diff(t)[50:] - 0.005).max() < 2e-3  # the controller's 5 ms, mapped
    assert all(g["lat"] == pytest.approx(48.1234567) and g["h_acc_m"] == 1.2 for g in gps)
    assert status["dropped"] == 0 and status["counters"]["imu"] == n
    assert status["errors"] >= 2 and status["imu_message"] == "HIGHRES_IMU"


def test_service_maps_a_serial_stream_given_a_pty(router, tmp_path):
    pty = Pty(str(tmp_path / "fc"))
    chunks, n_gps = stream_with_damage(400)

    def send():
        paced(chunks, pty.write)
        return 400, n_gps

    try:
        imu, gps, status = run_service(router, "mavpty", str(tmp_path / "fc"), tmp_path, send)
    finally:
        pty.close()
    check_stream(imu, gps, status, 400)


def test_service_maps_a_udp_stream_given_a_loopback_socket(router, tmp_path):
    port = free_tcp_port()
    chunks, n_gps = stream_with_damage(400)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send():
        paced(chunks, lambda chunk: sock.sendto(chunk, ("127.0.0.1", port)))
        return 400, n_gps

    try:
        imu, gps, status = run_service(router, "mavudp", f"udpin:127.0.0.1:{port}", tmp_path,
                                       send)
    finally:
        sock.close()
    check_stream(imu, gps, status, 400)


# ---- the deployed system at 200 Hz -------------------------------------------

def deployed_200hz(run_dir, seconds: float, rate_hz: float = 200.0) -> dict:
    """``deploy/up mavlink`` on free ports in ``run_dir``; a stream of
    HIGHRES_IMU at ``rate_hz`` (GPS_RAW_INT at 5 Hz) over UDP for
    ``seconds``; what reached a tap in this process.  Returns the counts
    sent and received per key, the imu seqs missing, the attitude outputs,
    every service's dropped count, and the imu latency to the tap (ms)."""
    from shared.runtime import BusSettings, open_session
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    port = free_tcp_port()
    env = os.environ | {"INS_RUN_DIR": str(run_dir)}
    deploy = [str(REPO / "deploy" / "up"), "mavlink", "--mavlink", f"udpin:127.0.0.1:{port}",
              "--router", router, "--hmi", f"127.0.0.1:{free_tcp_port()}"]
    up = subprocess.run(deploy, env=env, cwd=REPO, capture_output=True, text=True, timeout=180)
    assert up.returncode == 0, up.stdout + up.stderr
    session = open_session(BusSettings(router=router))
    got = {"imu": [], "attitude": [], "gps": []}
    latency_ms = []

    def on_imu(sample):
        msg = messages.decode("imu", sample.payload.to_bytes())
        latency_ms.append((time.monotonic_ns() - msg["src_ns"]) * 1e-6)
        got["imu"].append(msg)

    status = {}
    subs = [session.declare_subscriber(keys.imu("uav0"), on_imu),
            session.declare_subscriber(keys.attitude("uav0"), lambda s: got["attitude"].append(
                messages.decode("attitude", s.payload.to_bytes()))),
            session.declare_subscriber(keys.gps("uav0"), lambda s: got["gps"].append(
                messages.decode("gps", s.payload.to_bytes()))),
            session.declare_subscriber(keys.status("uav0", "*"), lambda s: status.__setitem__(
                str(s.key_expr).rsplit("/", 1)[-1], messages.unpack(s.payload.to_bytes())))]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        wait_for(lambda: {"mavlink", "attitude"} <= set(status), timeout_s=30,
                 what="mavlink and attitude status")
        w = Wire()
        n = int(seconds * rate_hz)
        gps_every = int(rate_hz / 5)
        t0 = time.monotonic()
        for k in range(n):
            highres(w, k, dt_us=round(1e6 / rate_hz))
            if k % gps_every == 0:
                gps_raw(w, k)
            time.sleep(max(0.0, t0 + k / rate_hz - time.monotonic()))
            sock.sendto(w.take(), ("127.0.0.1", port))
        sent = {"imu": n, "gps": len(range(0, n, gps_every))}
        try:
            wait_for(lambda: len(got["imu"]) >= n and len(got["attitude"]) >= n, timeout_s=30,
                     what="every imu sample and its attitude")
        except AssertionError:
            pass  # the counts below say what is missing
        time.sleep(2.5)  # a status after the last sample
        seqs = {m["seq"] for m in got["imu"]}
        att_seqs = {m["seq"] for m in got["attitude"]}
        return {"rate_hz": rate_hz, "seconds": seconds, "sent": sent,
                "received": {k: len(v) for k, v in got.items()},
                "imu_seq_missing": len(set(range(n)) - seqs),
                "attitude_seq_missing": len(seqs - att_seqs),
                "dropped": {name: st["dropped"] for name, st in status.items()},
                "mavlink_errors": status["mavlink"]["errors"],
                "imu_latency_ms": {"p50": float(np.percentile(latency_ms, 50)),
                                   "p99": float(np.percentile(latency_ms, 99)),
                                   "max": float(np.max(latency_ms))}}
    finally:
        sock.close()
        for sub in subs:
            sub.undeclare()
        session.close()
        subprocess.run([str(REPO / "deploy" / "down")], env=env, cwd=REPO, capture_output=True,
                       timeout=60)


@pytest.mark.timeout(300)
def test_deployed_system_drops_nothing_given_200_hz_highres_imu_over_udp(tmp_path):
    r = deployed_200hz(tmp_path / "run", seconds=10.0)
    assert r["received"]["imu"] == r["sent"]["imu"] == 2000, r
    assert r["imu_seq_missing"] == 0 and r["attitude_seq_missing"] == 0, r
    assert r["received"]["gps"] == r["sent"]["gps"], r
    assert r["dropped"]["mavlink"] == 0 and r["dropped"]["attitude"] == 0, r
    assert r["mavlink_errors"] == 0, r


def test_service_asks_the_controller_for_its_streams_given_its_heartbeat(router, tmp_path):
    """Over UDP the controller hears us once it has spoken: after its HEARTBEAT
    the service sends its own and SET_MESSAGE_INTERVAL for HIGHRES_IMU at
    200 Hz and GPS_RAW_INT at 5 Hz, then RAW_IMU too while no IMU comes."""
    port = free_tcp_port()
    config = tmp_path / "mav.toml"
    config.write_text(f'[mavlink]\nconnection = "udpin:127.0.0.1:{port}"\n'
                      "request_period_s = 1.0\n")
    from shared.runtime import BusSettings, open_session
    session = open_session(BusSettings(router=router))
    status = Tap(session, keys.status("mavreq", "mavlink"), "status")
    proc = subprocess.Popen([sys.executable, "-m", "services.mavlink", "--config", str(config),
                             "--router", router, "--vid", "mavreq"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.2)
    heard = []
    try:
        wait_for(lambda: status.got, timeout_s=60, what="mavlink status")
        fc = Wire()
        parser = mavlink.MAVLink(None)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(
                {m.param1 for m in heard if m.get_type() == "COMMAND_LONG"}) < 3:
            fc.mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                  0, 0, mavlink.MAV_STATE_ACTIVE)
            sock.sendto(fc.take(), ("127.0.0.1", port))
            try:
                heard += parser.parse_buffer(sock.recv(4096)) or []
            except TimeoutError:
                pass
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        sock.close()
        status.sub.undeclare()
        session.close()
    assert proc.returncode == 0, out
    kinds = {m.get_type() for m in heard}
    assert "HEARTBEAT" in kinds
    asked = {(int(m.param1), int(m.param2)) for m in heard if m.get_type() == "COMMAND_LONG"
             and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
             and (m.target_system, m.target_component) == (1, 1)}
    assert asked == {(mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 5000),
                     (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 200_000),
                     (mavlink.MAVLINK_MSG_ID_RAW_IMU, 5000)}, asked
