"""The `ins` tool as a user runs it: separate processes on a real router."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import msgpack

from shared import keys, messages
from shared.recording import read_recording
from shared.runtime import Service
from tests.conftest import REPO, wait_for


def _imu(seq, t):
    return messages.make("imu", t=t, src_ns=time.monotonic_ns(), seq=seq, acc=[0.0, 0.0, -9.8],
                         gyr=[0.01, 0.0, 0.0], mag=None)


def _ins(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "shared.cli", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _publish_until_done(session, key, proc, make_payload, period_s=0.01):
    pub = session.declare_publisher(key)
    n = 0
    while proc.poll() is None and n < 5000:
        pub.put(make_payload(n))
        n += 1
        time.sleep(period_s)
    pub.undeclare()
    return n


def test_tap_prints_decoded_samples_rate_and_invalid_ones_given_a_live_key(router, session):
    # a vehicle id of its own: other tests' services publish on uav0
    tap = _ins("tap", "ins/clitap/**", "--json", "--count", "60", "--router", router)
    key = keys.imu("clitap")

    def payload(n):
        if n % 10 == 5:
            return msgpack.packb(_imu(n, n * 0.01) | {"gyr": [0.0, "x", 0.0]})
        return messages.encode("imu", _imu(n, n * 0.01))

    _publish_until_done(session, key, tap, payload)
    out, err = tap.communicate(timeout=20)
    rows = [json.loads(line) for line in out.splitlines()]
    assert len(rows) == 60, err
    good = [r for r in rows if r["error"] is None]
    bad = [r for r in rows if r["error"] is not None]
    assert bad and all("gyr[1]" in r["error"] for r in bad)
    assert all(r["key"] == key and r["msg"]["acc"] == [0.0, 0.0, -9.8] for r in good)
    assert 50 < rows[-1]["rate_hz"] < 150  # published at about 100 Hz
    assert all(r["latency_ms"] is not None and r["latency_ms"] >= 0 for r in good)


def test_status_lists_every_live_service_with_its_counters(router, bus):
    svc = Service("probe", bus)
    thread = threading.Thread(target=svc.run)
    thread.start()
    try:
        out = subprocess.run([sys.executable, "-m", "shared.cli", "status", "--router", router],
                             cwd=REPO, capture_output=True, text=True, timeout=30)
    finally:
        svc.stop()
        thread.join(5)
    assert out.returncode == 0, out.stdout + out.stderr
    row = next(line for line in out.stdout.splitlines() if line.startswith("probe"))
    assert row.split()[1] == "yes"


def test_replay_republishes_recorded_payloads_bit_for_bit_given_a_recording(router, session,
                                                                             tmp_path):
    path = tmp_path / "r.mcap"
    rec = _ins("record", str(path), "ins/uav0/imu", "--duration", "2.5", "--router", router)
    sent = []

    def payload(n):
        p = messages.encode("imu", _imu(n, 100.0 + n * 0.01))
        sent.append(p)
        return p

    time.sleep(1.0)  # the recorder's subscription is declared by then; samples before are not
    _publish_until_done(session, keys.imu("uav0"), rec, payload)
    rec.communicate(timeout=20)
    recorded = [p for _, _, p in read_recording(str(path))]
    assert len(recorded) > 50
    start = sent.index(recorded[0])
    assert recorded == sent[start:start + len(recorded)]

    got, arrival_s = [], []

    def on_sample(s):
        got.append(s.payload.to_bytes())
        arrival_s.append(time.monotonic())

    sub = session.declare_subscriber(keys.imu("uav0"), on_sample)
    time.sleep(0.5)
    rep = subprocess.run([sys.executable, "-m", "shared.cli", "replay", str(path), "--speed", "4",
                          "--router", router], cwd=REPO, capture_output=True, text=True,
                         timeout=60)
    assert rep.returncode == 0, rep.stderr
    wait_for(lambda: len(got) >= len(recorded), timeout_s=5, what="replayed samples")
    sub.undeclare()
    assert got == recorded
    recv_ns = [r for _, r, _ in read_recording(str(path))]
    recorded_span_s = (recv_ns[-1] - recv_ns[0]) * 1e-9
    replayed_span_s = arrival_s[-1] - arrival_s[0]
    assert replayed_span_s < recorded_span_s / 2  # paced four times faster, not all at once
    assert replayed_span_s > recorded_span_s / 12


def test_replay_refuses_a_file_that_is_not_a_recording(tmp_path):
    bad = tmp_path / "x"
    bad.write_bytes(b"not msgpack at all")
    out = subprocess.run([sys.executable, "-m", "shared.cli", "replay", str(bad), "--router",
                          "tcp/127.0.0.1:1"], cwd=REPO, capture_output=True, text=True, timeout=30)
    assert out.returncode != 0 and "is not an MCAP recording" in out.stderr
