"""The Foxglove bridge as a process on a real router, read by a real WebSocket client.

The client speaks the Foxglove WebSocket protocol as the Foxglove app does:
it waits for the channels to be advertised, subscribes to them, and decodes
the binary message frames (JSON, and protobuf through the advertised
schema with the same decoder an MCAP reader uses).
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
import subprocess
import sys
import threading
import time

import aiohttp
import pytest
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from shared import keys, messages
from tests.conftest import REPO, free_tcp_port

pytestmark = pytest.mark.timeout(120)

VID = "foxbridge"
RATE_HZ = 100.0
MAX_RATE_HZ = 10.0


def _publish(session, stop: threading.Event):
    pubs = {name: session.declare_publisher(key) for name, key in (
        ("attitude", keys.attitude(VID)), ("nav", keys.nav(VID)), ("gps", keys.gps(VID)))}
    i = 0
    while not stop.is_set():
        t = time.monotonic()
        q = [0.9238795325112867, 0.0, 0.0, 0.3826834323650898]  # 45 deg yaw
        pubs["attitude"].put(messages.encode("attitude", messages.make(
            "attitude", t=t, src_ns=time.monotonic_ns(), seq=i, roll=0.0, pitch=0.0,
            yaw=0.7853981633974483, q=q, std=[0.01, 0.01, 0.05], gyro_bias=[0.0, 0.0, 0.0])))
        pubs["nav"].put(messages.encode("nav", messages.make(
            "nav", t=t, src_ns=time.monotonic_ns(), source="dr", pos_ned=[i * 0.01, 2.0, -1.0],
            vel_ned=[1.0, 0.0, 0.0], lat=-0.2, lon=-78.5, alt=2800.0, pos_std=[0.5, 0.6, 1.0])))
        if i % 10 == 0:
            pubs["gps"].put(messages.encode("gps", messages.make(
                "gps", t=t, src_ns=time.monotonic_ns(), utc="2026-01-01T00:00:00Z", lat=-0.2,
                lon=-78.5, alt=2800.0, geoid_sep=None, fix=1, sats=9, hdop=0.8, speed=1.0,
                course=0.0)))
        i += 1
        time.sleep(1.0 / RATE_HZ)
    for p in pubs.values():
        p.undeclare()


async def _client(url: str, topics: set[str], seconds: float):
    """Channels advertised, and the decoded messages per topic over ``seconds``."""
    channels: dict[int, dict] = {}
    got: dict[str, list] = {}
    async with aiohttp.ClientSession() as http:
        async with http.ws_connect(url, protocols=("foxglove.sdk.v1",
                                                   "foxglove.websocket.v1")) as ws:
            deadline = time.monotonic() + 30
            while {c["topic"] for c in channels.values()} < topics:
                assert time.monotonic() < deadline, sorted(c["topic"] for c in channels.values())
                msg = await ws.receive(timeout=10)
                if msg.type == aiohttp.WSMsgType.TEXT:
                    op = json.loads(msg.data)
                    if op["op"] == "advertise":
                        channels.update({c["id"]: c for c in op["channels"]})
            wanted = [c for c in channels.values() if c["topic"] in topics]
            await ws.send_str(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": c["id"]} for i, c in enumerate(wanted)]}))
            decoders = {}
            for i, c in enumerate(wanted):
                if c["encoding"] == "protobuf":
                    schema = Schema(id=1, name=c["schemaName"], encoding="protobuf",
                                    data=base64.b64decode(c["schema"]))
                    decoders[i] = DecoderFactory().decoder_for("protobuf", schema)
                else:
                    decoders[i] = json.loads
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                msg = await ws.receive(timeout=10)
                if msg.type == aiohttp.WSMsgType.BINARY and msg.data[0] == 0x01:
                    sub_id, log_ns = struct.unpack_from("<IQ", msg.data, 1)
                    got.setdefault(wanted[sub_id]["topic"], []).append(
                        (log_ns, decoders[sub_id](msg.data[13:])))
    return {c["topic"]: c for c in channels.values()}, got


def test_a_websocket_client_gets_the_advertised_channels_and_their_messages_given_live_keys(
        router, session, tmp_path):
    port = free_tcp_port()
    config = tmp_path / "bridge.toml"
    config.write_text(f"[foxglove_bridge]\nws_port = {port}\nmax_rate_hz = {MAX_RATE_HZ}\n")
    proc = subprocess.Popen([sys.executable, "-m", "services.foxglove_bridge", "--config",
                             str(config), "--router", router, "--vid", VID], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stop = threading.Event()
    publisher = threading.Thread(target=_publish, args=(session, stop))
    try:
        line = proc.stdout.readline()
        assert f"serving ws://127.0.0.1:{port}" in line, line
        publisher.start()
        base = f"/ins/{VID}"
        topics = {f"{base}/attitude", f"{base}/nav", f"{base}/gps", f"{base}/attitude/pose",
                  f"{base}/nav/pose", f"{base}/tf", f"{base}/nav/fix", f"{base}/gps/fix"}
        seconds = 3.0
        channels, got = asyncio.run(_client(f"ws://127.0.0.1:{port}", topics, seconds))
    finally:
        stop.set()
        if publisher.is_alive():
            publisher.join(5)
        proc.terminate()
        out = proc.communicate(timeout=15)[0]
    assert proc.returncode == 0, out
    schemas = {t: (c["encoding"], c["schemaName"]) for t, c in channels.items()}
    assert schemas[f"{base}/attitude"] == ("json", "ins.attitude")
    assert schemas[f"{base}/attitude/pose"] == ("protobuf", "foxglove.PoseInFrame")
    assert schemas[f"{base}/tf"] == ("protobuf", "foxglove.FrameTransform")
    assert schemas[f"{base}/nav/fix"] == ("protobuf", "foxglove.LocationFix")
    assert schemas[f"{base}/gps/fix"] == ("protobuf", "foxglove.LocationFix")
    assert set(got) == topics
    # decimated to max_rate_hz by the messages' own t (published at 100 Hz)
    n = len(got[f"{base}/attitude"])
    assert 0.5 * MAX_RATE_HZ * seconds <= n <= 1.5 * MAX_RATE_HZ * seconds + 2, n
    att = got[f"{base}/attitude"][-1][1]
    assert att["q"] == [0.9238795325112867, 0.0, 0.0, 0.3826834323650898]
    pose = got[f"{base}/attitude/pose"][-1][1].pose
    assert (pose.orientation.w, pose.orientation.z) == (att["q"][0], att["q"][3])
    fix = got[f"{base}/nav/fix"][-1][1]
    assert (fix.latitude, fix.longitude, fix.altitude) == (-0.2, -78.5, 2800.0)
    assert fix.position_covariance[0] == pytest.approx(0.36)  # east: pos_std[1] squared
    frames = {(m.parent_frame_id, m.child_frame_id) for _, m in got[f"{base}/tf"]}
    assert frames == {("map", "ned"), ("ned", VID)}
    log_ns, nav = got[f"{base}/nav"][-1]
    assert log_ns == round(nav["t"] * 1e9)
