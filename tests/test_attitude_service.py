"""The attitude service end to end: its own process on a real router, IMU in, attitude out."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import msgpack
import numpy as np
import pytest
import zenoh

from shared import G0_M_S2, frames, keys, messages
from tests.conftest import REPO, wait_for

VID = "att-e2e"
REST = 50


@pytest.fixture
def attitude_process(router, tmp_path):
    cfg = tmp_path / "ins.toml"
    cfg.write_text("[attitude]\nacc_level_at_rest = false\n\n[attitude.rest]\n"
                   f"window_s = {REST / 100.0}\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.attitude", "--config", str(cfg), "--router", router,
         "--vid", VID], cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    yield proc
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out


def test_publishes_one_attitude_per_sample_and_counts_bad_ones_given_imu_stream(
        attitude_process, session):
    got = {"attitude": [], "diag": [], "status": []}

    def collect(kind):
        return lambda s: got[kind].append(messages.decode(kind, s.payload.to_bytes()))

    subs = [session.declare_subscriber(keys.attitude(VID), collect("attitude")),
            session.declare_subscriber(keys.diag(VID, "attitude"), collect("diag")),
            session.declare_subscriber(keys.status(VID, "attitude"), collect("status"))]
    pub = session.declare_publisher(keys.imu(VID), congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        wait_for(lambda: pub.matching_status.matching, timeout_s=20, what="attitude subscribed")
        roll, pitch = math.radians(10.0), math.radians(-5.0)
        f_b = frames.euler_to_dcm(roll, pitch, 0.0).T @ np.array([0.0, 0.0, -G0_M_S2])
        n = 150
        for k in range(n):
            msg = messages.make("imu", t=10.0 + 0.01 * k, src_ns=k, seq=k, acc=f_b.tolist(),
                                gyr=[0.001, -0.002, 0.003], mag=None)
            pub.put(messages.encode("imu", msg))
            if k == 100:  # an out-of-order sample and an undecodable one: counted, dropped
                pub.put(messages.encode("imu", msg | {"t": 5.0, "seq": 9999}))
                pub.put(msgpack.packb({"v": 1, "t": "bad"}))
        wait_for(lambda: len(got["attitude"]) >= n, timeout_s=20, what="all attitude messages")
        att = got["attitude"]
        assert [a["seq"] for a in att] == list(range(n))
        # one rest window (REST samples), then aligned (ambiguous: no magnetometer)
        assert [a["aligned"] for a in att] == [False] * REST + [True] * (n - REST)
        last = att[-1]
        assert last["roll"] == pytest.approx(roll, abs=1e-3)
        assert last["pitch"] == pytest.approx(pitch, abs=1e-3)
        assert last["gyro_bias"] == pytest.approx([0.001, -0.002, 0.003], abs=1e-6)
        assert last["src_ns"] == n - 1 and last["t"] == pytest.approx(10.0 + 0.01 * (n - 1))
        # roll and pitch known; yaw's std honest: without a magnetometer the start
        # is ambiguous (rest or a steady turn?) and the gyro z bias stays unknown
        assert all(0.0 <= s < 0.1 for s in last["std"][:2]) and last["std"][2] > 0.1
        wait_for(lambda: len(got["diag"]) > 1, timeout_s=5, what="diag")
        start, acc = got["diag"][0], got["diag"][1]
        assert start["source"] == "start" and not start["attempt"]
        assert start["reason"].startswith("aligned ambiguous")
        assert acc["source"] == "acc" and acc["fused"] and acc["attempt"]
        wait_for(lambda: got["status"] and got["status"][-1]["dropped"] >= 2, timeout_s=5,
                 what="status counting the two bad samples")
        assert got["status"][-1]["dropped"] == 2
    finally:
        for s in subs:
            s.undeclare()
        pub.undeclare()
