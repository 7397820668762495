"""ins export on a recording of the deployed default system: Foxglove's MCAP and CSV files."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from collections import Counter

import msgpack
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from shared import keys
from shared.recording import read_recording
from tests.conftest import REPO

pytestmark = [pytest.mark.timeout(300), pytest.mark.cost_s(31)]


def _ins(*args):
    out = subprocess.run([sys.executable, "-m", "shared.cli", *args], cwd=REPO,
                         capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stdout + out.stderr
    return out


def _source(path):
    """Messages of the recording by key, decoded with msgpack alone."""
    by_key: dict[str, list] = {}
    for key, _, payload in read_recording(path):
        by_key.setdefault(key, []).append((payload, msgpack.unpackb(payload)))
    return by_key


def test_foxglove_export_has_every_channel_with_its_schema_and_count_given_a_recording(
        default_recording, tmp_path):
    src = _source(default_recording)
    for needed in ("attitude", "nav", "gps", "heading", "diag/attitude", "truth/nav"):
        assert f"ins/uav0/{needed}" in src, sorted(src)
    out = tmp_path / "flight.foxglove.mcap"
    _ins("export", str(default_recording), "--foxglove", "-o", str(out))

    att = [m for _, m in src["ins/uav0/attitude"]]
    nav = [m for _, m in src["ins/uav0/nav"]]
    gps = [m for _, m in src["ins/uav0/gps"]]
    expected = {}  # topic -> (message encoding, schema name, schema encoding, count)
    for key, msgs in src.items():
        kind = keys.kind_of(key)
        expected[key] = ("msgpack", f"ins.{kind}", "jsonschema", len(msgs))
        expected[f"/{key}"] = ("json", f"ins.{kind}", "jsonschema", len(msgs))
    expected |= {
        "/ins/uav0/attitude/pose": ("protobuf", "foxglove.PoseInFrame", "protobuf", len(att)),
        "/ins/uav0/tf": ("protobuf", "foxglove.FrameTransform", "protobuf", len(att) + 1),
        "/ins/uav0/nav/pose": ("protobuf", "foxglove.PoseInFrame", "protobuf", len(nav)),
        "/ins/uav0/nav/fix": ("protobuf", "foxglove.LocationFix", "protobuf",
                              sum(m["lat"] is not None for m in nav)),
        "/ins/uav0/gps/fix": ("protobuf", "foxglove.LocationFix", "protobuf",
                              sum(m["fix"] > 0 and m["lat"] is not None for m in gps)),
    }
    assert expected["/ins/uav0/gps/fix"][3] > 10 and expected["/ins/uav0/nav/fix"][3] > 100

    got: dict[str, tuple] = {}
    counts: Counter = Counter()
    decoded: dict[str, list] = {}
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            got[channel.topic] = (channel.message_encoding, schema.name, schema.encoding)
        for cid, n in summary.statistics.channel_message_counts.items():
            counts[summary.channels[cid].topic] = n
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _message, value in reader.iter_decoded_messages(
                topics=[t for t in got if got[t][0] == "protobuf"], log_time_order=False):
            decoded.setdefault(channel.topic, []).append(value)
        f.seek(0)
        for _, channel, message in make_reader(f).iter_messages(
                topics=["/ins/uav0/diag/attitude", "/ins/uav0/nav"], log_time_order=False):
            decoded.setdefault(channel.topic, []).append(json.loads(message.data))

    assert set(got) == set(expected)
    for topic, (encoding, schema_name, schema_encoding, n) in expected.items():
        assert got[topic] == (encoding, schema_name, schema_encoding), topic
        assert counts[topic] == n, topic

    # The Foxglove messages carry the estimates: orientation, position, fixes.
    poses = decoded["/ins/uav0/attitude/pose"]
    for pose, a in zip(poses, att):
        o = pose.pose.orientation
        assert [o.w, o.x, o.y, o.z] == a["q"]
        assert pose.timestamp.seconds + pose.timestamp.nanos * 1e-9 == pytest.approx(a["t"],
                                                                                     abs=1e-9)
    tf = decoded["/ins/uav0/tf"]
    assert (tf[0].parent_frame_id, tf[0].child_frame_id) == ("map", "ned")
    assert all((x.parent_frame_id, x.child_frame_id) == ("ned", "uav0") for x in tf[1:])
    last_pos = [tf[-1].translation.x, tf[-1].translation.y, tf[-1].translation.z]
    assert any(m["pos_ned"] == last_pos for m in nav)
    fixes = decoded["/ins/uav0/nav/fix"]
    with_lat = [m for m in nav if m["lat"] is not None]
    for fix, m in zip(fixes, with_lat):
        assert (fix.latitude, fix.longitude) == (m["lat"], m["lon"])
        assert math.sqrt(fix.position_covariance[4]) == pytest.approx(m["pos_std"][0])  # north
    # The JSON copies are the messages themselves, field for field.
    assert decoded["/ins/uav0/nav"] == nav
    assert decoded["/ins/uav0/diag/attitude"] == [m for _, m in src["ins/uav0/diag/attitude"]]
    # and the export is still a recording: its msgpack channels read back unchanged
    assert list(read_recording(out)) == list(read_recording(default_recording))


def test_csv_has_one_file_per_key_with_units_and_the_values_given_a_recording(
        default_recording, tmp_path):
    src = _source(default_recording)
    out = tmp_path / "csv"
    _ins("export", str(default_recording), "--csv", "-o", str(out))
    files = {p.name for p in out.glob("*.csv")}
    assert files == {key.replace("/", "_") + ".csv" for key in src}
    with open(out / "ins_uav0_imu.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    imu = [m for _, m in src["ins/uav0/imu"]]
    assert len(rows) == len(imu)
    assert list(rows[0])[:4] == ["receive_time [s]", "t [s]", "src_ns [ns]", "seq"]
    for row, m in zip(rows, imu):
        assert float(row["t [s]"]) == m["t"] and int(row["seq"]) == m["seq"]
        assert [float(row[f"acc_{c} [m/s^2]"]) for c in "xyz"] == m["acc"]
        assert [float(row[f"gyr_{c} [rad/s]"]) for c in "xyz"] == m["gyr"]
        mag = [row[f"mag_{c} [uT]"] for c in "xyz"]
        assert mag == [""] * 3 if m["mag"] is None else [float(x) for x in mag] == m["mag"]
    with open(out / "ins_uav0_nav.csv", newline="") as f:
        header = next(csv.reader(f))
    for column in ("pos_ned_n [m]", "pos_ned_e [m]", "pos_ned_d [m]", "vel_ned_d [m/s]",
                   "lat [deg]", "pos_std_e [m]", "source"):
        assert column in header

    only = tmp_path / "only"
    _ins("export", str(default_recording), "--csv", "--only", "ins/*/status/**", "-o", str(only))
    assert {p.name for p in only.glob("*.csv")} == {
        key.replace("/", "_") + ".csv" for key in src if "/status/" in key}
    with open(only / "ins_uav0_status_recorder.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and "uptime_s [s]" in rows[0] and "bytes [B]" in rows[0]
