"""A real u-blox receiver's bytes (the rtklib walk) through acquisition.

``../shared/data/rtklib_walk/gnss_1730.ubx`` is a receiver's raw stream:
UBX NAV-PVT, RXM-RAWX, RXM-SFRBX and NMEA RMC, GGA, GLL, TXT mixed, 4 Hz.
It goes through the acquisition service over a real pty pair, with
garbage, corrupted frames and a false sync put between its frames, and is
checked against an independent decode of the file with pyubx2 itself and
against ``gnss_1730_sf.pos``.  The converter for benchmarks
(``services.acquisition.walk``) is checked against the time tags.
"""

from __future__ import annotations

import calendar
import datetime as dt
import io
import math
import os
import subprocess
import sys
import time

import numpy as np
import pynmea2
import pytest
from pyubx2 import UBX_PROTOCOL, UBXReader

from services.acquisition.walk import UBX_FILE, read_tags, walk_gps_messages
from shared import keys, messages
from tests.conftest import REPO, data_dir, wait_for
from tests.test_acq_service import Pty, Tap

GPS_UTC_S = 18  # GPS time - UTC on the walk's date
SPEEDUP = 10.0


def reference_pvts(folder) -> list:
    """Every NAV-PVT in the file, decoded by pyubx2's own stream reader."""
    reader = UBXReader(io.BytesIO((folder / UBX_FILE).read_bytes()), protfilter=UBX_PROTOCOL,
                       msgfilter=0x0107)  # frames it does not parse come as (raw, None)
    return [msg for _, msg in reader if msg is not None]


def solution(folder) -> dict[int, tuple]:
    """gnss_1730_sf.pos by GPST ms: (lat deg, lon deg, height m, Q)."""
    rows = {}
    for line in (folder / "gnss_1730_sf.pos").read_text().splitlines():
        if line.startswith("%"):
            continue
        f = line.split()
        stamp = dt.datetime.strptime(f"{f[0]} {f[1]}", "%Y/%m/%d %H:%M:%S.%f")
        ms = calendar.timegm(stamp.timetuple()) * 1000 + stamp.microsecond // 1000
        rows[round(ms / 250) * 250] = (float(f[2]), float(f[3]), float(f[4]), int(float(f[5])))
    return rows


def gga_hdops(data: bytes) -> dict[str, float]:
    """HDOP of each GGA in the file by its time of day "hh:mm:ss.sss"."""
    out = {}
    for line in data.split(b"\r\n"):
        i = line.find(b"$GNGGA")
        if i >= 0:
            gga = pynmea2.parse(line[i:].decode("ascii"), check=True)
            out[f"{gga.timestamp:%H:%M:%S.%f}"[:12]] = float(gga.horizontal_dil)
    return out


def gpst_ms(msg: dict) -> int:
    """GPS time of a message's fix, ms since 1970, from its UTC."""
    stamp = dt.datetime.fromisoformat(msg["utc"].rstrip("Z"))
    ms = calendar.timegm(stamp.timetuple()) * 1000 + stamp.microsecond // 1000
    return ms + GPS_UTC_S * 1000


def pvt_spans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of every NAV-PVT frame in the file (100 bytes each)."""
    spans, i = [], data.find(b"\xb5\x62\x01\x07\x5c\x00")
    while i >= 0:
        spans.append((i, i + 100))
        i = data.find(b"\xb5\x62\x01\x07\x5c\x00", i + 100)
    return spans


def damage(frame: bytes, false_sync: bool) -> bytes:
    """Line noise, a copy of a NAV-PVT with a flipped payload bit, one cut
    short, one with its length changed, and (once) a false sync with a
    plausible header claiming 2000 bytes: none of them a valid frame."""
    flipped, relength = bytearray(frame), bytearray(frame)
    flipped[30] ^= 0x04
    relength[4] ^= 0x01
    out = b"\x00\xffjunk\r\n" + bytes(flipped) + frame[:40] + bytes(relength)
    return out + (b"\xb5\x62\x01\x07\xd0\x07" + b"\x55" * 10 if false_sync else b"")


def damaged_reads(data: bytes, ends: list[int], spans) -> list[bytes]:
    """The file cut at the logged read boundaries ``ends``, with ``damage``
    before every 50th NAV-PVT (the 75th with the false sync)."""
    cuts = {spans[n][0]: damage(data[slice(*spans[n])], n == 75)
            for n in range(25, len(spans), 50)}
    reads, start = [], 0
    for end in ends:
        chunk = bytearray()
        for pos in sorted(p for p in cuts if start <= p < end):
            chunk += data[start:pos] + cuts[pos]
            start = pos
        reads.append(bytes(chunk + data[start:end]))
        start = end
    return reads


def test_every_epoch_is_published_given_the_walks_ubx_over_a_pty_when_acquired(
        router, session, tmp_path):
    folder = data_dir("rtklib_walk")
    data = (folder / UBX_FILE).read_bytes()
    tags = read_tags(folder / (UBX_FILE + ".tag"))
    ref = reference_pvts(folder)
    spans = pvt_spans(data)
    assert len(spans) == len(ref) == 536  # the file's epochs (4 Hz, 134 s)
    ends = tags.pos.tolist() + [len(data)]
    reads = damaged_reads(data, ends, spans)
    n_damaged = len(range(25, len(spans), 50))
    vid = "walk"
    config = tmp_path / "walk.toml"
    config.write_text('[acquisition]\ngps_protocol = "auto"\ngps_baud = 115200\n'
                      "gps_uart = false\n")
    pty = Pty(str(tmp_path / "gps"))
    gps = Tap(session, keys.gps(vid), "gps")
    status = Tap(session, keys.status(vid, "acquisition"), "status")
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.acquisition", "--gps-port", pty.link, "--config",
         str(config), "--router", router, "--vid", vid],
        cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: status.got, timeout_s=30, what="acquisition status")
        # play it at SPEEDUP times the logged pace, in the logged reads
        due_s = (np.r_[tags.tick_ms, tags.tick_ms[-1]] - tags.tick_ms[0]) / 1e3 / SPEEDUP
        t0 = time.monotonic()
        for chunk, due in zip(reads, due_s):
            time.sleep(max(0.0, t0 + due - time.monotonic()))
            pty.write(chunk)
        wait_for(lambda: len(gps.got) >= len(ref), timeout_s=30, what="every epoch")
        time.sleep(0.5)  # nothing more comes
        # each damage: the noise, the flipped bit (checksum), the cut frame and
        # the changed length (each found bad when the bytes after it arrive)
        wait_for(lambda: status.got[-1]["errors"] >= 3 * n_damaged, timeout_s=5,
                 what="the damage counted")
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        gps.sub.undeclare()
        status.sub.undeclare()
        pty.close()
    assert proc.returncode == 0, out
    got = gps.got
    assert len(got) == len(ref), (len(got), len(ref))
    sol = solution(folder)
    for m, pvt in zip(got, ref):
        assert m["protocol"] == "ubx"
        # what the file says, decoded independently
        assert (m["lat"], m["lon"]) == (pytest.approx(pvt.lat, abs=1e-12),
                                        pytest.approx(pvt.lon, abs=1e-12))
        assert m["alt"] == pytest.approx(pvt.hMSL / 1000, abs=1e-9)
        assert m["geoid_sep"] == pytest.approx((pvt.height - pvt.hMSL) / 1000, abs=1e-9)
        assert m["vel_ned"] == pytest.approx([pvt.velN / 1000, pvt.velE / 1000,
                                              pvt.velD / 1000], abs=1e-9)
        assert (m["h_acc_m"], m["v_acc_m"], m["speed_acc_m_s"]) == pytest.approx(
            (pvt.hAcc / 1000, pvt.vAcc / 1000, pvt.sAcc / 1000), abs=1e-9)
        assert m["course_acc_rad"] == pytest.approx(math.radians(pvt.headAcc), abs=1e-9)
        assert (m["sats"], m["speed"]) == (pvt.numSV, pytest.approx(pvt.gSpeed / 1000))
        assert m["pdop"] == pytest.approx(pvt.pDOP)
        # RTKLIB's solution file holds this receiver's own solution: the same
        # position to its print resolution, RTK fixed (Q 1) where we say fix 4
        # and float (Q 2) where we say 5
        lat, lon, height, q = sol[gpst_ms(m)]
        assert (m["lat"], m["lon"]) == (pytest.approx(lat, abs=1e-7),
                                        pytest.approx(lon, abs=1e-7))
        assert m["alt"] == pytest.approx(height, abs=1e-3)
        assert m["fix"] == {1: 4, 2: 5}[q]
    # from the second epoch on (the first is out before its GGA comes), the GGA
    # of the same UTC time lends its HDOP: the receiver sends no NAV-DOP
    hdops = gga_hdops(data)
    assert got[0]["hdop"] is None
    assert all(m["hdop"] == hdops[m["utc"][11:23]] for m in got[1:])
    assert all(b["t"] > a["t"] for a, b in zip(got, got[1:]))


def test_walk_converter_puts_each_fix_at_its_time_given_the_time_tags():
    folder = data_dir("rtklib_walk")
    tags = read_tags(folder / (UBX_FILE + ".tag"))
    msgs = walk_gps_messages(folder)
    assert len(msgs) == len(reference_pvts(folder))
    fix_host_s = np.array([tags.host_s(0) + (gpst_ms(m) / 1e3 - tags.gpst0_s) for m in msgs])
    err_s = np.array([m["t"] for m in msgs]) - fix_host_s
    read_s = np.array([m["src_ns"] * 1e-9 for m in msgs]) - fix_host_s
    # Each NAV-PVT was read 24-74 ms after its fix (the receiver's own
    # latency, then USB and the logger); the mapped time is never before
    # the fix nor after the read, and once the fit has 20 s of fixes it is
    # steady within a few ms, where the reads scatter over 50 ms.
    assert read_s.min() > 0.02 and read_s.max() < 0.08
    assert np.all(err_s > 0) and np.all(err_s <= read_s + 1e-9)
    later = fix_host_s > fix_host_s[0] + 20
    p5, p95 = np.percentile(err_s[later], [5, 95])
    assert p95 - p5 < 0.006 and np.percentile(read_s[later], 95) - p5 > 0.02
    # the receiver's latency given, the fix time itself
    shifted = walk_gps_messages(folder, latency_s=0.024)
    err_s = np.array([m["t"] for m in shifted]) - fix_host_s
    assert np.abs(np.median(err_s[later])) < 0.006
    assert all(messages.validate("gps", m) for m in msgs)
