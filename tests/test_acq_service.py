"""Acquisition end to end: a real pty pair, the service process, a real router.

The test plays the sensor board and the GPS: it writes frames and NMEA into
the master side of two pty pairs whose slaves are reached through symlinks,
subscribes to the bus with its own Zenoh session, then closes a pty and
makes a new one at the same symlinked path, as when a USB adapter is pulled
and plugged back in.
"""

import os
import subprocess
import sys
import tty

import pytest

from shared import keys, messages
from shared.board import FLAG_MAG_FRESH, ImuFrame, SensorScales, counts_to_body, encode_frame
from tests.conftest import REPO, wait_for
from tests.test_acq_gps import nmea


class Pty:
    """A pty pair whose slave is reachable at ``link`` (replaced atomically)."""

    def __init__(self, link):
        self.link = link
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no CR/LF translation before the service opens it
        tmp = f"{link}.new"
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, link)

    def write(self, data: bytes):
        os.write(self.master, data)

    def close(self):
        os.close(self.master)
        os.close(self.slave)


def frame(seq: int, flags: int = FLAG_MAG_FRESH) -> ImuFrame:
    return ImuFrame(1000 + seq * 10_000, seq, (seq, -seq, -256), (10 * seq, 0, -5),
                    (300, -200, 100 + seq), flags)


class Tap:
    """Messages of one kind received on one key by the test's session."""

    def __init__(self, session, key, kind):
        self.got = []
        self.kind = kind
        self.sub = session.declare_subscriber(key, lambda s: self.got.append(
            messages.decode(kind, s.payload.to_bytes())))


@pytest.fixture
def ptys(tmp_path):
    made = {"imu": Pty(str(tmp_path / "imu")), "gps": Pty(str(tmp_path / "gps"))}
    yield made
    for p in made.values():
        try:
            p.close()
        except OSError:
            pass


def test_service_publishes_imu_and_gps_and_resumes_given_ptys_when_one_is_replugged(
        router, session, ptys, tmp_path):
    vid = "acqtest"
    config = tmp_path / "acq.toml"
    config.write_text("[acquisition]\nimu_baud = 115200\nreconnect_period_s = 0.2\n")
    imu, raw, gps, status = (Tap(session, keys.imu(vid), "imu"),
                             Tap(session, keys.imu_raw(vid), "imu_raw"),
                             Tap(session, keys.gps(vid), "gps"),
                             Tap(session, keys.status(vid, "acquisition"), "status"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.acquisition", "--imu-port", ptys["imu"].link,
         "--gps-port", ptys["gps"].link, "--config", str(config), "--router", router,
         "--vid", vid],
        cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # its first status message on our subscriber: its puts now reach us
        wait_for(lambda: status.got, timeout_s=20, what="acquisition status")
        # frames 0..19, then 21..29 (20 lost), a corrupted frame and garbage between
        stream = b"".join(encode_frame(frame(s, flags=s % 2)) for s in range(20))
        broken = bytearray(encode_frame(frame(99)))
        broken[12] ^= 0x10
        stream += b"\x00junk\xa5" + bytes(broken)
        stream += b"".join(encode_frame(frame(s, flags=s % 2)) for s in range(21, 30))
        for i in range(0, len(stream), 50):
            ptys["imu"].write(stream[i:i + 50])
        gga = nmea("GNGGA,101112.00,4807.0380,N,01131.0000,E,1,09,0.8,545.4,M,46.9,M,,")
        rmc = nmea("GNRMC,101112.00,A,4807.0380,N,01131.0000,E,010.0,090.0,150624,,,A")
        bad = nmea("GNGGA,101113.00,4807.0380,N,01131.0000,E,1,09,0.8,545.4,M,46.9,M,,")
        ptys["gps"].write(b"\xff\xfe" + gga.encode() + bad[:-5].encode() + b"*00\r\n"
                          + rmc.encode())
        wait_for(lambda: len(imu.got) == 29 and len(raw.got) == 29 and gps.got, timeout_s=10,
                 what="29 imu, 29 imu/raw and a gps message")

        sent = [frame(s, flags=s % 2) for s in list(range(20)) + list(range(21, 30))]
        scales = SensorScales()
        for f, m, r in zip(sent, imu.got, raw.got):
            assert (m["seq"], r["seq"], r["t_us"], r["flags"]) == (f.seq, f.seq, f.t_us, f.flags)
            assert r["acc_counts"] == list(f.acc_counts)
            assert m["acc"] == counts_to_body(f.acc_counts, scales.acc_m_s2_per_count,
                                              scales.acc_axis_map)
            assert m["gyr"] == counts_to_body(f.gyr_counts, scales.gyr_rad_s_per_count,
                                              scales.gyr_axis_map)
            if f.flags & FLAG_MAG_FRESH:
                assert m["mag"] == counts_to_body(f.mag_counts, scales.mag_uT_per_count,
                                                  scales.mag_axis_map)
            else:
                assert m["mag"] is None
            assert m["t"] == r["t"] and m["src_ns"] == r["src_ns"]
        assert all(b["t"] > a["t"] for a, b in zip(imu.got, imu.got[1:]))
        (g,) = gps.got
        assert g["utc"] == "2024-06-15T10:11:12.000Z" and g["fix"] == 1 and g["sats"] == 9
        assert abs(g["lat"] - (48 + 7.038 / 60)) < 1e-9
        assert abs(g["speed"] - 10 * 1852 / 3600) < 1e-9

        def status_shows(pred):
            return status.got and pred(status.got[-1])
        wait_for(lambda: status_shows(lambda s: s["dropped"] == 1 and s["errors"] >= 2),
                 timeout_s=5, what="status counting the lost frame and the bad input")

        # pull the plug: the pty goes away, then comes back at the same path
        ptys["imu"].close()
        wait_for(lambda: status_shows(lambda s: "lost" in (s["last_error"] or "")
                                      or "cannot be opened" in (s["last_error"] or "")),
                 timeout_s=5, what="status reporting the lost port")
        ptys["imu"] = Pty(ptys["imu"].link)
        n_before = len(imu.got)
        seqs = iter(range(30, 1000))
        wait_for(lambda: (ptys["imu"].write(encode_frame(frame(next(seqs)))),
                          len(imu.got) > n_before)[1],
                 timeout_s=10, interval_s=0.1, what="imu messages after the replug")
        # (opening a port flushes what was waiting in it, as pyserial does)
        assert imu.got[n_before]["seq"] >= 30
        assert imu.got[n_before]["t"] > imu.got[n_before - 1]["t"]
        assert proc.poll() is None
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        for tap in (imu, raw, gps, status):
            tap.sub.undeclare()
    assert proc.returncode == 0, out


def test_settings_come_from_the_acquisition_table_given_a_toml_with_scales_and_maps(tmp_path):
    from services.acquisition.settings import AcquisitionSettings
    from shared.config import ConfigError, load_toml, section

    path = tmp_path / "c.toml"
    path.write_text('[acquisition]\nimu_port = "socket://127.0.0.1:5000"\ngps_baud = 9600\n'
                    "[acquisition.scales]\n"
                    "gyr_axis_map = [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]\n"
                    "acc_m_s2_per_count = [0.04, 0.04, 0.04]\n"
                    "[acquisition.clock]\nblock_s = 1.0\n")
    s = section(load_toml(path), "acquisition", AcquisitionSettings)
    assert (s.imu_port, s.imu_baud, s.gps_port, s.gps_baud) == (
        "socket://127.0.0.1:5000", 57600, None, 9600)
    assert s.scales.gyr_axis_map == ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
    assert s.scales.acc_m_s2_per_count == (0.04, 0.04, 0.04)
    assert s.scales.mag_axis_map == SensorScales().mag_axis_map  # default kept
    assert s.clock.block_s == 1.0
    for bad in ("[acquisition]\nimu_buad = 1\n",  # typo
                "[acquisition.scales]\nacc_axis_map = [[1.0, 0.0], [0.0, 1.0]]\n",
                "[acquisition]\nreconnect_period_s = 0\n"):
        path.write_text(bad)
        with pytest.raises(ConfigError):
            section(load_toml(path), "acquisition", AcquisitionSettings)
