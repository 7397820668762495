"""The heading service over a real router: heading out, calibration get/put/persist."""

import math
import os
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest

from shared import frames, keys, messages
from tests.conftest import REPO, wait_for

VID = "hdg0"
YAW_RAD = 1.2
HARD_B_UT = [15.0, -12.0, 8.0]
MAG_N_UT = np.array([25.0, 0.0, 35.0])


class Feeder:
    """Publishes level attitude and IMU samples (with a hard-iron offset) at 100 Hz."""

    def __init__(self, session):
        self.imu = session.declare_publisher(keys.imu(VID))
        self.att = session.declare_publisher(keys.attitude(VID))
        self.stop = threading.Event()
        self.t = 0.0
        self.thread = threading.Thread(target=self.run, daemon=True)

    def run(self):
        mag_b = frames.euler_to_dcm(0.0, 0.0, YAW_RAD).T @ MAG_N_UT + HARD_B_UT
        seq = 0
        while not self.stop.is_set():
            self.t += 0.01
            seq += 1
            self.att.put(messages.encode("attitude", messages.make(
                "attitude", t=self.t, src_ns=time.monotonic_ns(), seq=seq, roll=0.0, pitch=0.0,
                yaw=0.0, q=[1.0, 0.0, 0.0, 0.0], std=[0.01] * 3, gyro_bias=[0.0] * 3)))
            self.imu.put(messages.encode("imu", messages.make(
                "imu", t=self.t, src_ns=time.monotonic_ns(), seq=seq, acc=[0.0, 0.0, -9.80665],
                gyr=[0.0, 0.0, 0.0], mag=mag_b.tolist())))
            time.sleep(0.01)

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        self.imu.undeclare()
        self.att.undeclare()


def start_service(router, config):
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.heading", "--config", str(config), "--router", router,
         "--vid", VID], cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"})
    return proc


def stop_service(proc):
    proc.terminate()
    assert proc.wait(timeout=10) == 0


def calib_get(session, payload=None):
    """(calibration, None), (None, error text), or (None, None) without a reply."""
    replies = list(session.get(keys.calib_mag(VID), payload=payload, timeout=5.0))
    assert len(replies) <= 1
    if not replies:
        return None, None
    r = replies[0]
    if r.ok is None:
        return None, r.err.payload.to_bytes().decode()
    return messages.decode("calib_mag", r.ok.payload.to_bytes()), None


@pytest.fixture
def config(tmp_path):
    path = tmp_path / "ins.toml"
    path.write_text(f'[heading]\ncalib_path = "{tmp_path / "calib_mag.json"}"\n'
                    'auto_calibrate = false\ndeclination_rad = 0.17453292519943295\n')
    return path


def test_heading_follows_the_calibration_given_put_over_the_bus_when_restarted(
        router, session, config, tmp_path):
    headings = []
    sub = session.declare_subscriber(keys.heading(VID), lambda s: headings.append(
        messages.decode("heading", s.payload.to_bytes())))
    proc = start_service(router, config)
    feeder = Feeder(session)
    try:
        alive = lambda: [r for r in session.liveliness().get(  # noqa: E731
            keys.alive(VID, "heading"), timeout=1.0) if r.ok is not None]
        wait_for(alive, timeout_s=15, what="heading service alive")
        feeder.thread.start()
        wait_for(lambda: headings, timeout_s=10, what="first heading")
        wait_for(lambda: calib_get(session)[0], timeout_s=10, what="calibration queryable")
        # garbage on the input is dropped, the service goes on
        session.put(keys.imu(VID), b"\xc1not msgpack")
        session.put(keys.imu(VID), msgpack.packb({"v": 1, "t": 1.0}))
        before = headings[-1]
        assert not before["calibrated"] and before["heading_source"] == "mag"
        raw_error = abs(frames.wrap_pi(before["heading"] - YAW_RAD))
        assert raw_error > math.radians(10)  # the hard iron pulls the raw compass off
        cal, err = calib_get(session)
        assert err is None and cal["method"] == "none"

        cal, err = calib_get(session, msgpack.packb({"hard_iron_uT": [1.0, 2.0]}))
        assert cal is None and "expected 3 elements" in err
        cal, err = calib_get(session, msgpack.packb({"hard_iron_uT": HARD_B_UT,
                                                     "field_uT": 43.0}))
        assert err is None and cal["source"] == "manual" and cal["hard_iron_uT"] == HARD_B_UT
        n = len(headings)
        wait_for(lambda: len(headings) > n + 5 and headings[-1]["calibrated"], timeout_s=5,
                 what="calibrated heading")
        after = headings[-1]
        assert frames.wrap_pi(after["heading"] - YAW_RAD) == pytest.approx(0.0, abs=0.01)
        assert after["heading_true"] == pytest.approx(
            frames.wrap_2pi(YAW_RAD + math.radians(10.0)), abs=0.01)
        assert after["field"] == pytest.approx(float(np.linalg.norm(MAG_N_UT)), abs=0.5)
        assert (tmp_path / "calib_mag.json").exists()

        stop_service(proc)
        proc = start_service(router, config)
        wait_for(alive, timeout_s=15, what="heading service back")
        # the saved calibration is used once the live field has been checked against it
        cal, err = wait_for(lambda: (lambda r: r if r[0] and r[0]["method"] != "none" else None)(
            calib_get(session)), timeout_s=10, what="saved calibration verified after restart")
        assert cal["source"] == "file" and cal["method"] == "manual"
        assert cal["hard_iron_uT"] == HARD_B_UT and cal["field_uT"] == 43.0
        n = len(headings)
        wait_for(lambda: len(headings) > n + 5, timeout_s=10, what="heading after restart")
        assert headings[-1]["calibrated"]
        assert frames.wrap_pi(headings[-1]["heading"] - YAW_RAD) == pytest.approx(0.0, abs=0.01)
    finally:
        feeder.close()
        sub.undeclare()
        if proc.poll() is None:
            stop_service(proc)


def test_status_counts_dropped_given_garbage_when_running(router, session, config):
    statuses = []
    sub = session.declare_subscriber(keys.status(VID, "heading"), lambda s: statuses.append(
        messages.decode("status", s.payload.to_bytes())))
    proc = start_service(router, config)
    try:
        wait_for(lambda: statuses, timeout_s=15, what="status")
        pub = session.declare_publisher(keys.gps(VID))
        wait_for(lambda: (pub.put(b"\x00garbage"), statuses[-1]["dropped"] > 0)[1],
                 timeout_s=10, what="garbage counted")
        assert proc.poll() is None
        pub.undeclare()
    finally:
        sub.undeclare()
        stop_service(proc)
