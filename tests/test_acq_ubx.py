"""UBX path of the GPS link core: framing, epochs, the fix-code mapping,
implausible fixes, the auto protocol, and a receiver clock that jumps."""

from __future__ import annotations

import math
import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyubx2 import GET, UBXMessage, calc_checksum

from services.acquisition import core_ubx
from services.acquisition.core_port import CLOCK_JUMP, GpsPort
from services.acquisition.core_split import GARBAGE
from services.sim.ubx import ubx_frames
from shared import messages
from tests.test_acq_gps import nmea

ITOW0_MS = 4 * 86_400_000 + (15 * 3600 + 18) * 1000  # Thursday 15:00:00 UTC in GPS time


def pvt(itow_ms: int, **fields) -> bytes:
    """A NAV-PVT frame: a 3D fix at 48.1 N 11.5 E unless ``fields`` say otherwise."""
    tod_s = (itow_ms // 1000 - 18) % 86_400
    base = dict(iTOW=itow_ms, year=2026, month=3, day=19, hour=tod_s // 3600,
                min=tod_s // 60 % 60, second=tod_s % 60, validDate=1, validTime=1,
                fixType=3, gnssFixOk=1, numSV=12, lat=48.1000001, lon=11.5000001,
                height=600_000, hMSL=552_000, hAcc=1200, vAcc=2100, velN=1000, velE=-500,
                velD=200, gSpeed=1118, headMot=333.43, sAcc=150, headAcc=8.5, pDOP=1.55)
    return UBXMessage("NAV", "NAV-PVT", GET, **(base | fields)).serialize()


def dop(itow_ms: int) -> bytes:
    return UBXMessage("NAV", "NAV-DOP", GET, iTOW=itow_ms, gDOP=2.0, pDOP=1.5, tDOP=1.0,
                      vDOP=1.25, hDOP=0.85, nDOP=0.6, eDOP=0.6).serialize()


def eoe(itow_ms: int) -> bytes:
    return UBXMessage("NAV", "NAV-EOE", GET, iTOW=itow_ms).serialize()


def feed_all(port: GpsPort, chunks, t0_s: float = 100.0, step_s: float = 0.25):
    """Feed chunks at step_s apart; (messages, errors)."""
    out, errors = [], []
    for k, chunk in enumerate(chunks):
        r = port.feed(chunk, int((t0_s + k * step_s) * 1e9))
        out += r.messages
        errors += r.errors
    return out, errors


def test_checksum_matches_pyubx2_given_random_payloads():
    for n in (0, 1, 7, 92, 2328):
        body = os.urandom(n)
        assert core_ubx.checksum(body) == calc_checksum(body)


def test_nav_pvt_fields_and_units_given_a_3d_fix_with_nav_dop():
    port = GpsPort("ubx", uart=False)
    (m,), errors = feed_all(port, [dop(ITOW0_MS) + pvt(ITOW0_MS)])
    assert errors == []
    assert m["utc"] == "2026-03-19T15:00:00.000Z" and m["protocol"] == "ubx"
    assert (m["fix"], m["sats"]) == (1, 12)
    assert (m["lat"], m["lon"]) == (pytest.approx(48.1000001), pytest.approx(11.5000001))
    assert (m["alt"], m["geoid_sep"]) == (pytest.approx(552.0), pytest.approx(48.0))
    assert m["vel_ned"] == pytest.approx([1.0, -0.5, 0.2])
    assert (m["speed"], m["speed_acc_m_s"]) == (pytest.approx(1.118), pytest.approx(0.15))
    assert m["course"] == pytest.approx(math.radians(333.43), abs=1e-6)
    assert m["course_acc_rad"] == pytest.approx(math.radians(8.5), abs=1e-6)
    assert (m["h_acc_m"], m["v_acc_m"]) == (pytest.approx(1.2), pytest.approx(2.1))
    assert (m["hdop"], m["vdop"], m["pdop"]) == (0.85, 1.25, 1.5)  # NAV-DOP's
    messages.validate("gps", m)


@pytest.mark.parametrize("flags,fix", [
    (dict(fixType=0, gnssFixOk=0), 0),
    (dict(fixType=1), 0),  # dead reckoning only: no GNSS fix
    (dict(fixType=5), 0),  # time only
    (dict(fixType=3, gnssFixOk=0), 0),  # outside the receiver's accuracy masks
    (dict(fixType=3, invalidLlh=1), 0),
    (dict(fixType=2), 1),
    (dict(fixType=4), 1),  # GNSS + dead reckoning
    (dict(fixType=3, diffSoln=1), 2),
    (dict(fixType=3, diffSoln=1, carrSoln=1), 5),  # RTK float
    (dict(fixType=3, diffSoln=1, carrSoln=2), 4),  # RTK fixed
])
def test_fix_code_follows_gga_given_nav_pvt_fix_flags(flags, fix):
    (m,), _ = feed_all(GpsPort("ubx", uart=False), [pvt(ITOW0_MS, **flags)])
    assert m["fix"] == fix
    if fix == 0:
        assert all(m[k] is None for k in ("lat", "lon", "alt", "geoid_sep", "hdop", "speed",
                                          "course", "vel_ned", "h_acc_m", "v_acc_m", "pdop"))


def test_course_is_nil_given_the_receivers_unknown_heading_accuracy():
    (m,), _ = feed_all(GpsPort("ubx", uart=False), [pvt(ITOW0_MS, headAcc=180.0)])
    assert m["course"] is None and m["course_acc_rad"] == pytest.approx(math.pi)


def test_epoch_waits_for_what_the_epoch_before_held_given_dop_after_pvt():
    """A receiver that sends NAV-DOP after NAV-PVT (or NAV-EOE last): the
    first epoch goes at its NAV-PVT, the next ones once their NAV-DOP is in."""
    port = GpsPort("ubx", uart=False)
    chunks = []
    for k in range(3):
        chunks += [pvt(ITOW0_MS + 1000 * k), dop(ITOW0_MS + 1000 * k)]
    got = [len(port.feed(c, int(1e9 * (10 + i))).messages) for i, c in enumerate(chunks)]
    # epoch 0 at its PVT; epoch 1's PVT waits for its DOP; and so on
    assert got == [1, 0, 0, 1, 0, 1]
    port = GpsPort("ubx", uart=False)
    out, _ = feed_all(port, [pvt(ITOW0_MS) + dop(ITOW0_MS), eoe(ITOW0_MS),
                             pvt(ITOW0_MS + 1000), eoe(ITOW0_MS + 1000)])
    assert [m["hdop"] for m in out] == [None, None]  # EOE: nothing more for this epoch


def test_bad_frames_are_counted_and_the_next_valid_frame_is_accepted_given_any_damage():
    good = [pvt(ITOW0_MS + 1000 * k) for k in range(6)]
    flipped = bytearray(good[1])
    flipped[40] ^= 0x01
    long_claim = b"\xb5\x62\x01\x07\xff\x1f"  # a plausible header claiming 8191 bytes
    stream = (b"\x00\x13junk" + good[0] + bytes(flipped) + b"\xb5\x62\x99\x01\x00\x00"
              + good[2] + b"\xb5\x62\x01\x07\xff\xff" + good[3] + good[4][:50] + good[4]
              + long_claim + good[5])
    port = GpsPort("ubx", uart=False)
    out = []
    errors = []
    for i in range(0, len(stream), 13):  # any split of the byte stream
        r = port.feed(stream[i:i + 13], int(1e9 * (100 + i / 1e4)),
                      final=i + 13 >= len(stream))
        out += r.messages
        errors += r.errors
    # the false sync held frame 5 until the stream ended (its claimed length never came)
    assert [m["utc"][11:] for m in out] == [f"15:00:0{k}.000Z" for k in (0, 2, 3, 4, 5)]
    counted = port.splitter.counts.rejected
    assert counted[GARBAGE] == 1 and counted[core_ubx.BAD_CHECKSUM] >= 2
    assert counted[core_ubx.BAD_HEADER] >= 1 and counted[core_ubx.BAD_LENGTH] >= 1
    assert counted[core_ubx.TRUNCATED] == 1 and len(errors) >= 6


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200), st.binary(max_size=200), st.integers(1, 60))
def test_ubx_path_never_raises_given_arbitrary_bytes_around_valid_frames(junk, junk2, chunk):
    stream = junk + dop(ITOW0_MS) + pvt(ITOW0_MS) + junk2 + pvt(ITOW0_MS + 1000) + junk
    for protocol in ("ubx", "auto"):
        port = GpsPort(protocol, uart=False)
        out = []
        for i in range(0, len(stream), chunk):
            out += port.feed(stream[i:i + chunk], 10**9 + i,
                             final=i + chunk >= len(stream)).messages
        fixes = [m for m in out if m["protocol"] == "ubx"]
        assert [m["utc"][11:19] for m in fixes] == ["15:00:00", "15:00:01"]
        for m in out:
            messages.validate("gps", m)


def test_implausible_fixes_are_counted_and_never_published_given_impossible_values():
    port = GpsPort("ubx", uart=False)
    out, errors = feed_all(port, [pvt(ITOW0_MS, gSpeed=700_000),
                                  pvt(ITOW0_MS + 1000, velD=-650_000),
                                  pvt(ITOW0_MS + 2000, hMSL=200_000_000, height=200_048_000),
                                  pvt(ITOW0_MS + 3000)])
    assert [m["utc"][11:19] for m in out] == ["15:00:03"]
    assert sorted(port.counts.rejected) == [
        "altitude 200000 m outside [-1000, 50000]",
        "gps speed 700 m/s beyond what receivers report",
        "gps vel_ned beyond what receivers report"]
    assert len(errors) == 3


def test_auto_takes_nmea_until_ubx_speaks_then_ubx_alone_given_a_mixed_link():
    def gga(hhmmss: str) -> bytes:
        return nmea(f"GPGGA,{hhmmss}.00,4806.0000,N,01130.0000,E,1,08,0.9,552.0,M,48.0,M,,"
                    ).encode()

    def rmc(hhmmss: str) -> bytes:
        return nmea(f"GPRMC,{hhmmss}.00,A,4806.0000,N,01130.0000,E,2.17,333.4,190326,,,A"
                    ).encode()

    port = GpsPort("auto", uart=False)
    # epoch 0: NMEA first (published), then its NAV-PVT (not again);
    # epochs 1, 2: NAV-PVT, then NMEA (only its GGA's HDOP is used)
    out, errors = feed_all(port, [gga("150000") + rmc("150000"), pvt(ITOW0_MS),
                                  pvt(ITOW0_MS + 1000) + gga("150001") + rmc("150001"),
                                  pvt(ITOW0_MS + 2000) + gga("150002")])
    assert errors == []
    assert [(m["protocol"], m["utc"][11:19]) for m in out] == [
        ("nmea", "15:00:00"), ("ubx", "15:00:01"), ("ubx", "15:00:02")]
    # epoch 0's NAV-PVT met the GGA before it, so epochs 1 and 2 wait for
    # theirs, and take its HDOP
    assert (out[1]["hdop"], out[2]["hdop"]) == (0.9, 0.9)
    assert port.counts.superseded == 1


# ---- a receiver clock that jumps ---------------------------------------------

def nmea_epoch(tod_s: float) -> bytes:
    """GGA and RMC of a fix at ``tod_s`` s of the UTC day (86400: 23:59:60)."""
    hh, rest = divmod(min(tod_s, 86_399), 3600)
    mm, ss = divmod(rest, 60)
    stamp = f"{int(hh):02d}{int(mm):02d}{ss + max(0, tod_s - 86_399):05.2f}"
    return (nmea(f"GPGGA,{stamp},4806.0000,N,01130.0000,E,1,08,0.9,552.0,M,48.0,M,,")
            + nmea(f"GPRMC,{stamp},A,4806.0000,N,01130.0000,E,0.0,,190326,,,A")).encode()


def run_clock(tods_s: list[float], host_s: list[float]) -> tuple[list[float], GpsPort]:
    """Epochs with these receiver times of day, each fix valid at host_s,
    read 20-60 ms later; the mapped t minus the host fix time."""
    port = GpsPort("nmea", uart=False)
    errs = []
    for k, (tod, fix_s) in enumerate(zip(tods_s, host_s)):
        arrival_s = fix_s + 0.020 + 0.040 * ((k * 7) % 11) / 10
        (m,) = port.feed(nmea_epoch(tod), int(arrival_s * 1e9)).messages
        errs.append(m["t"] - fix_s)
    return errs, port


N_EPOCHS = 90


@pytest.mark.parametrize("what,tods", [
    ("midnight", [(86_400 - 30 + k) % 86_400 for k in range(N_EPOCHS)]),
    # a UTC leap second, announced: 23:59:59, 23:59:60, 00:00:00
    ("leap second", [86_400 - 30 + k for k in range(31)] + list(range(N_EPOCHS - 31))),
])
def test_receiver_clock_runs_on_given_midnight_or_an_announced_leap_second(what, tods):
    errs, port = run_clock(tods, [1000.0 + k for k in range(N_EPOCHS)])
    assert port.counts.clock_jumps == 0, what
    assert max(abs(e - 0.020) for e in errs) < 0.001, (what, errs)


HOST_S = [1000.0 + k for k in range(N_EPOCHS)]


@pytest.mark.parametrize("what,tods,host_s", [
    # the receiver resets and restarts its clock from its RTC, 3 h behind
    ("reset", [50_000 + k for k in range(30)] + [39_200 + k for k in range(N_EPOCHS - 30)],
     HOST_S),
    # a cold start: the clock jumps forwards by hours once the time is known
    ("forwards", [3_600 + k for k in range(30)] + [30_000 + k for k in range(N_EPOCHS - 30)],
     HOST_S),
    # UTC repeating a second without saying so (no 23:59:60 epoch, 00:00:00
    # two seconds after 23:59:59): the fixes look a second late, which takes
    # two envelope blocks (16-24 s) to tell from a late link; t is a second
    # early until then
    ("unannounced leap second", [86_370 + k for k in range(30)]
     + [k for k in range(N_EPOCHS - 30)], HOST_S[:30] + [h + 1 for h in HOST_S[30:]]),
])
def test_receiver_clock_jump_is_one_reset_given_a_jump(what, tods, host_s):
    errs, port = run_clock(tods, host_s)
    assert port.counts.clock_jumps == 1, what
    assert max(abs(e - 0.020) for e in errs[:30]) < 0.001, (what, errs)
    # re-converged: within a few ms of the fix again 30 s after the jump
    assert max(abs(e - 0.020) for e in errs[60:]) < 0.005, (what, errs)
    r = port.feed(nmea_epoch(tods[-1] + 1), int((host_s[-1] + 1.03) * 1e9))
    assert CLOCK_JUMP not in r.errors and len(r.messages) == 1


def test_sim_ubx_frames_decode_as_the_gps_message_given_a_fix_and_no_fix():
    base = {"v": 1, "t": 0.0, "src_ns": 0, "utc": "2026-03-20T15:00:07.000Z", "fix": 1,
            "sats": 9, "lat": -0.2, "lon": -78.5, "alt": 2800.0, "geoid_sep": 26.0, "hdop": 0.9,
            "speed": 5.0, "course": 1.0, "vel_ned": [2.7, 4.2, -0.1], "h_acc_m": 1.53,
            "v_acc_m": 3.06, "speed_acc_m_s": 0.1, "course_acc_rad": 0.02}
    (m,), _ = feed_all(GpsPort("ubx", uart=False), [b"".join(ubx_frames(base))])
    assert (m["utc"], m["fix"], m["hdop"], m["h_acc_m"]) == (base["utc"], 1, 0.9, 1.53)
    void = base | {"fix": 0, "lat": None, "lon": None, "alt": None, "hdop": None, "sats": 0}
    (m,), _ = feed_all(GpsPort("ubx", uart=False), [b"".join(ubx_frames(void))])
    assert m["fix"] == 0 and m["lat"] is None
