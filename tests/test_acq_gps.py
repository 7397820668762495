"""NMEA path of the GPS link core against real receiver logs (gpsd's
regression logs) and broken input."""

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.acquisition.core_fix import DAY_US
from services.acquisition.core_gps import BAD_CHECKSUM, BAD_FIELDS, GpsMerger
from services.acquisition.core_port import GpsPort
from services.acquisition.core_split import GARBLED, GpsSplitter
from shared import messages
from tests.conftest import data_dir

# Agreement within the resolution of the formats: NMEA gives minutes to 1e-4
# (some receivers to 1e-5), altitude to 0.1 m, speed to 0.01 kn, track to
# 0.01 deg; gpsd prints its decoded values with more digits than that.
TOL = {"lat": 1e-4 / 60.0, "lon": 1e-4 / 60.0, "alt": 0.1 + 1e-9, "speed": 0.01 * 1852 / 3600,
       "track": 0.01 + 1e-9}


def nmea(body: str) -> str:
    """A sentence with its checksum, from the text between ``$`` and ``*``."""
    cs = 0
    for ch in body:
        cs ^= ord(ch)
    return f"${body}*{cs:02X}\r\n"


def _checksum_ok(line: str) -> bool:
    if not line.startswith("$") or "*" not in line:
        return False
    body, _, cs = line[1:].rstrip().partition("*")
    x = 0
    for ch in body:
        x ^= ord(ch)
    return cs[:2].upper() == f"{x:02X}"


def _time_of_day(line: str) -> str | None:
    """The hhmmss.ss field of a GGA or RMC sentence, the key of its epoch."""
    parts = line.split(",")
    if len(parts) > 1 and parts[0][3:6] in ("GGA", "RMC") and _checksum_ok(line):
        return parts[1] or None
    return None


def run_log(raw: bytes):
    """Feed a log line by line through the NMEA port (arrival ns = line
    number); its messages, the first line of each, and the port."""
    port = GpsPort("nmea")
    out, first_line = [], {}
    lines = raw.splitlines(keepends=True)
    for i, line in enumerate(lines):
        out += port.feed(line, i, final=i == len(lines) - 1).messages
    for msg in out:
        first_line[id(msg)] = lines[msg["src_ns"]].decode("latin-1")
    return out, first_line, port


def gpsd_epochs(chk: str) -> dict[str, dict]:
    """gpsd's last TPV report of each epoch (keyed by GGA/RMC time of day).

    A .chk file echoes each sentence gpsd read, followed by the JSON reports
    it emitted on it.  Where no RMC or VTG of the epoch came before the
    report, gpsd's speed and track are its own differences of positions, not
    decoded values: those are left out of the comparison.
    """
    epochs, tod, velocity = {}, None, False
    for line in chk.splitlines():
        if line.startswith("$"):
            new_tod = _time_of_day(line)
            if new_tod is not None and new_tod != tod:
                tod, velocity = new_tod, False
            velocity = velocity or (line[3:6] in ("RMC", "VTG") and _checksum_ok(line))
        elif line.startswith("{") and tod is not None:
            report = json.loads(line)
            if report.get("class") == "TPV":
                if not velocity:
                    report = {k: v for k, v in report.items() if k not in ("speed", "track")}
                epochs[tod] = report
    return epochs


def agreement(log_path) -> dict:
    """Field-by-field agreement of our messages with gpsd's decoding of one log."""
    msgs, first_line, _ = run_log(log_path.read_bytes())
    truth = gpsd_epochs(log_path.with_name(log_path.name + ".chk").read_text("latin-1"))
    stats = {"epochs": len(msgs), "unmatched_fixes": 0, "matched": 0, "fix_agree": 0}
    for name in TOL:
        stats[name] = {"n": 0, "agree": 0, "max_err": 0.0, "ours_missing": 0}
    for msg in msgs:
        tpv = truth.get(_time_of_day(first_line[id(msg)]))
        if tpv is None:
            stats["unmatched_fixes"] += msg["fix"] > 0
            continue
        stats["matched"] += 1
        stats["fix_agree"] += (msg["fix"] > 0) == (tpv.get("mode", 0) >= 2)
        ours = {"lat": msg["lat"], "lon": msg["lon"], "alt": msg["alt"], "speed": msg["speed"],
                "track": None if msg["course"] is None else math.degrees(msg["course"])}
        theirs = {"lat": tpv.get("lat"), "lon": tpv.get("lon"),
                  "alt": tpv.get("altMSL", tpv.get("alt")), "speed": tpv.get("speed"),
                  "track": tpv.get("track")}
        for name, tol in TOL.items():
            if theirs[name] is None:
                continue
            s = stats[name]
            s["n"] += 1
            if ours[name] is None:
                s["ours_missing"] += 1
                continue
            err = abs(ours[name] - theirs[name])
            if name == "track":
                err = min(err, 360.0 - err)
            s["max_err"] = max(s["max_err"], err)
            s["agree"] += err <= tol
    return stats


def _logs():
    return sorted(data_dir("gpsd_nmea").glob("*.log"))


def test_every_epoch_agrees_with_gpsd_given_real_receiver_logs_when_parsed():
    for log in _logs():
        stats = agreement(log)
        assert stats["epochs"] > 0, log.name
        # gpsd reports nothing on void epochs of a cold boot, and a log may end
        # before gpsd's report on its last epoch
        assert stats["unmatched_fixes"] <= 1, (log.name, stats)
        assert stats["fix_agree"] == stats["matched"], (log.name, stats)
        for name in TOL:
            s = stats[name]
            assert s["agree"] == s["n"] - s["ours_missing"], (log.name, name, s)
            assert s["ours_missing"] <= 0.05 * s["n"] + 1, (log.name, name, s)


def test_garbage_and_bad_checksums_are_counted_given_real_logs_when_parsed():
    counted = 0
    for log in _logs():
        msgs, _, port = run_log(log.read_bytes())
        for msg in msgs:
            messages.validate("gps", msg)
            assert msg["protocol"] == "nmea"
        garbled = port.splitter.counts.rejected[GARBLED]
        counted += garbled + sum(port.nmea.counts.dropped.values())
        assert port.counts.rejected == {}, (log.name, port.counts)  # every fix is plausible
        if log.name == "gp-320fw-2019-04-07-coldboot.log":
            # this cold boot log has truncated, NUL-filled and run-together sentences
            assert port.nmea.counts.dropped[BAD_CHECKSUM] > 10 and garbled >= 1
    assert counted > 0


def test_epoch_is_published_at_its_completing_sentence_given_gga_then_rmc_when_fed():
    merger = GpsMerger()
    gga = nmea("GNGGA,123519.00,4807.0380,N,01131.0000,E,2,08,0.9,545.4,M,46.9,M,,")
    rmc = nmea("GNRMC,123519.00,A,4807.0380,N,01131.0000,E,022.4,084.4,230394,003.1,W,D")
    gsa = nmea("GNGSA,A,3,01,02,,,,,,,,,,,1.5,0.9,1.2")
    assert merger.feed(gga.strip(), 10.0, 10).fixes == []
    assert merger.feed(gsa.strip(), 10.1, 11).fixes == []
    result = merger.feed(rmc.strip(), 10.2, 12)
    assert result.reason is None and len(result.fixes) == 1
    fix = result.fixes[0]
    # the fix's own time (UTC time of day) and when its first sentence arrived
    assert fix.time_us == (12 * 3600 + 35 * 60 + 19) * 1_000_000 and fix.wrap_us == DAY_US
    assert fix.sent_s == 10.0 and fix.src_ns == 10
    m = fix.fields
    assert m["utc"] == "1994-03-23T12:35:19.000Z"
    assert m["lat"] == pytest.approx(48 + 7.038 / 60, abs=1e-12)
    assert m["lon"] == pytest.approx(11 + 31.0 / 60, abs=1e-12)
    assert (m["alt"], m["geoid_sep"], m["fix"], m["sats"], m["hdop"]) == (545.4, 46.9, 2, 8, 0.9)
    assert m["speed"] == pytest.approx(22.4 * 1852 / 3600)
    assert m["course"] == pytest.approx(math.radians(84.4))
    # extension fields: what NMEA gives (GSA's PDOP and VDOP), nil for the rest
    assert (m["protocol"], m["pdop"], m["vdop"]) == ("nmea", 1.5, 1.2)
    assert all(m[k] is None for k in ("vel_ned", "h_acc_m", "v_acc_m", "speed_acc_m_s",
                                      "course_acc_rad"))
    # a late GSA of the same epoch changes nothing and publishes nothing
    assert merger.feed(gsa.strip(), 10.3, 13).fixes == []


def test_no_fix_gives_nil_position_given_void_sentences_when_merged():
    merger = GpsMerger()
    merger.feed(nmea("GPGGA,000001.00,,,,,0,00,99.9,,M,,M,,").strip(), 1.0, 1)
    (fix,) = merger.feed(nmea("GPRMC,000001.00,V,,,,,,,010120,,,N").strip(), 1.1, 2).fixes
    m = fix.fields
    assert m["fix"] == 0 and m["utc"] == "2020-01-01T00:00:01.000Z"
    assert all(m[k] is None for k in ("lat", "lon", "alt", "hdop", "speed", "course"))
    messages.make("gps", t=1.0, src_ns=1, **m)


def test_epoch_without_velocity_is_published_when_the_next_epoch_starts():
    merger = GpsMerger()
    first = nmea("BDGGA,010203.50,3000.0000,S,15000.0000,W,1,05,1.2,10.0,M,,M,,").strip()
    assert merger.feed(first, 1.0, 1).fixes == []
    second = nmea("BDGGA,010204.50,3000.0000,S,15000.0000,W,1,05,1.2,10.5,M,,M,,").strip()
    (fix,) = merger.feed(second, 2.0, 2).fixes
    m = fix.fields
    assert (m["lat"], m["lon"], m["alt"], m["geoid_sep"]) == (-30.0, -150.0, 10.0, None)
    assert m["utc"] is None and m["speed"] is None and m["course"] is None
    assert fix.time_us == 3723_500_000 and fix.sent_s == 1.0
    assert [x.fields["alt"] for x in merger.flush()] == [10.5]


def test_bad_fields_and_checksums_are_counted_and_dropped_given_broken_sentences():
    merger = GpsMerger()
    broken = [
        nmea("GPGGA,123519,48x7.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),  # lat
        nmea("GPGGA,123519,4807.038,Q,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),  # hemisphere
        nmea("GPGGA,256119,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),  # time
        nmea("GPGGA,123519,9907.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),  # > 90 deg
        nmea("GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,320394,,"),  # 32 March
        nmea("GPRMC,123519,A,4807.038,N,01131.000,E,fast,084.4,230394,,"),  # speed
        nmea("GPGGA,123519,4807.038,N,01131.000,E,1,08"),  # too few fields
    ]
    for s in broken:
        result = merger.feed(s.strip(), 1.0, 1)
        assert (result.fixes, result.reason) == ([], BAD_FIELDS), s
    bad_cs = nmea("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")[:-4] + "00"
    result = merger.feed(bad_cs, 1.0, 1)
    assert (result.fixes, result.reason) == ([], BAD_CHECKSUM)
    assert merger.counts.dropped[BAD_FIELDS] == len(broken)
    assert merger.counts.dropped[BAD_CHECKSUM] == 1


def test_splitter_finds_every_sentence_given_garbage_and_lost_line_ends():
    gga = nmea("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,").strip()
    rmc = nmea("GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,,").strip()
    stream = (b"\x00\xff\xa5\x5a" + gga.encode() + rmc.encode() + b"\r\n"
              + b"$GPGGA,12\x00\x01\x02garbage\r\n" + b"\xfe" * 500 + b"\n"
              + gga.encode() + b"\n")
    for ubx in (False, True):  # an NMEA link, and one that may carry UBX too
        splitter = GpsSplitter(ubx=ubx)
        got = []
        for i in range(0, len(stream), 7):  # any split of the byte stream
            got += [p.data for p in splitter.feed(stream[i:i + 7])[0]]
        assert got == [gga, rmc, gga]
        assert splitter.counts.rejected[GARBLED] == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300), st.integers(1, 40))
def test_gps_path_never_raises_given_arbitrary_bytes_around_a_valid_epoch(junk, chunk):
    gga = nmea("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")
    rmc = nmea("GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,,")
    stream = junk + b"\r\n" + gga.encode() + rmc.encode() + junk
    for protocol in ("nmea", "auto"):
        port = GpsPort(protocol)
        out = []
        for i in range(0, len(stream), chunk):
            out += port.feed(stream[i:i + chunk], 1 + i,
                             final=i + chunk >= len(stream)).messages
        assert any(m["alt"] == 545.4 and m["speed"] is not None for m in out)
        for m in out:
            messages.validate("gps", m)
