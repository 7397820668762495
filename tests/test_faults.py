"""Faults, for real: the router killed under the running deploy, the IMU's device gone
for 10 s, a subscriber that blocks.

Every test uses free ports and its own run dir; the processes it kills are
its own (found by their run dir or started here).  Times are printed: they
were measured on a host shared with other test runs.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import aiohttp
import psutil
import pytest

from services.acquisition.core_imu import FrameParser  # noqa: F401 - the parser under test
from shared import keys, messages
from shared.board import ImuFrame, encode_frame
from shared.runtime import BusSettings, open_session
from tests.conftest import REPO, free_tcp_port, wait_for

pytestmark = [pytest.mark.timeout(300), pytest.mark.cost_s(55)]


def _deploy(env, *args, timeout=120):
    return subprocess.run([str(REPO / "deploy" / args[0]), *args[1:]], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def _pid_of(run_dir: Path, module: str) -> int:
    for p in psutil.process_iter(["pid", "cmdline"]):
        cmd = p.info["cmdline"] or []
        if module in cmd and any(str(run_dir) in c for c in cmd):
            return p.info["pid"]
    raise AssertionError(f"no {module} process of {run_dir}")


class Tap:
    """A running ``ins tap --json`` process; per key, each message's arrival (when this
    process read its line) and its own ``t`` (host monotonic, as every ``t``)."""

    def __init__(self, env, router: str, keyexpr: str):
        self.arrivals: dict[str, list[tuple[float, float]]] = {}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "shared.cli", "tap", keyexpr, "--json", "--router", router],
            env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        for line in self.proc.stdout:
            sample = json.loads(line)
            t = (sample.get("msg") or {}).get("t")
            self.arrivals.setdefault(sample["key"], []).append(
                (time.monotonic(), t if isinstance(t, (int, float)) else -float("inf")))

    def first_after(self, key: str, t: float) -> float | None:
        """Arrival of the first message made after ``t`` (its own ``t`` later): one read
        from the pipe late, made before, says nothing about the bus after ``t``."""
        return next((a for a, made in self.arrivals.get(key, []) if made > t), None)

    def stop(self):
        self.proc.terminate()
        self.proc.wait(timeout=10)


async def _hmi_fresh_attitude_after(url: str, t: float, timeout_s: float) -> float | None:
    """First time after ``t`` the HMI's frames show a fresh attitude (its page reconnecting)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            async with aiohttp.ClientSession() as client:
                async with client.ws_connect(url) as ws:
                    while time.monotonic() < deadline:
                        m = await ws.receive(timeout=5)
                        f = json.loads(m.data)
                        age = f.get("age_s", {}).get("attitude") if f["type"] == "tick" else None
                        if age is not None and age < 0.5 and time.monotonic() - age > t:
                            return time.monotonic()
        except (aiohttp.ClientError, asyncio.TimeoutError):
            await asyncio.sleep(0.2)
    return None


def test_everything_reconnects_given_router_killed_when_supervisor_restarts_it(tmp_path):
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    run_dir = tmp_path / "run"
    env = os.environ | {"INS_RUN_DIR": str(run_dir)}
    hmi = f"127.0.0.1:{free_tcp_port()}"
    up = _deploy(env, "up", "--router", router, "--hmi", hmi)
    assert up.returncode == 0, up.stdout + up.stderr
    tap = Tap(env, router, "ins/uav0/**")
    try:
        wait_for(lambda: tap.first_after(keys.nav("uav0"), 0.0), timeout_s=60,
                 what="nav at the tap before the fault")
        old = _pid_of(run_dir, "services.router")
        killed = time.monotonic()
        os.kill(old, signal.SIGKILL)
        back = wait_for(lambda: tap.first_after(keys.imu("uav0"), killed + 0.05), timeout_s=30,
                        what="imu at the already-running tap after the router came back")
        nav = wait_for(lambda: tap.first_after(keys.nav("uav0"), back), timeout_s=30,
                       what="nav end to end after the restart")
        hmi_at = asyncio.run(_hmi_fresh_attitude_after(f"ws://{hmi}/ws", killed + 0.05, 30))
        new = _pid_of(run_dir, "services.router")
        status = {k: tap.first_after(keys.status("uav0", k), back) for k in
                  ("sim", "acquisition", "attitude", "heading", "dr", "hmi")}
        wait_for(lambda: all(tap.first_after(keys.status("uav0", k), back) for k in status),
                 timeout_s=15, what="every service's status again")
        print(f"router kill -9 -> imu at the tap {back - killed:.2f} s, nav {nav - killed:.2f} s,"
              f" the HMI's page fresh {hmi_at - killed:.2f} s")
        assert new != old
        assert back - killed < 5.0, "data took more than 5 s to flow again"
        assert hmi_at is not None, "the HMI never showed fresh data again"
        assert tap.proc.poll() is None
    finally:
        tap.stop()
        _deploy(env, "down")


class Board:
    """A sensor board on a pty pair the test owns: 100 Hz frames, a device that can vanish."""

    def __init__(self, link: Path):
        self.link = link
        self.seq = 0
        self._lock = threading.Lock()
        self._open()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _open(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tmp = self.link.with_suffix(".tmp")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.ttyname(self.slave))
        os.replace(tmp, self.link)

    def _run(self):
        t0 = time.monotonic()
        while not self._stop.wait(0.01):
            with self._lock:
                self.seq += 1
                if self.master is None:
                    continue  # the board keeps counting while its cable is out
                frame = ImuFrame(int((time.monotonic() - t0) * 1e6) & 0xFFFFFFFF,
                                 self.seq & 0xFFFF, (0, 0, -256), (0, 0, 0), (0, 0, 0), 0)
                try:
                    os.write(self.master, encode_frame(frame))
                except OSError:
                    pass

    def vanish(self):
        with self._lock:
            self.seq_at_vanish = self.seq
            self.link.unlink()
            os.close(self.master)
            os.close(self.slave)
            self.master = self.slave = None

    def come_back(self):
        with self._lock:
            self.unsent = self.seq - self.seq_at_vanish  # counted while gone, never sent
            self._open()

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        if self.master is not None:
            os.close(self.master)
            os.close(self.slave)


def test_acquisition_resumes_and_counts_the_gap_given_imu_device_gone_10_s_when_it_returns(
        router, tmp_path):
    board = Board(tmp_path / "imu.tty")
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.acquisition", "--router", router, "--vid", "faults",
         "--imu-port", str(board.link)], cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    session = open_session(BusSettings(router=router, vid="faults"))
    imu: list[tuple[float, int]] = []
    status: list[dict] = []
    session.declare_subscriber(keys.imu("faults"), lambda s: imu.append(
        (time.monotonic(), messages.unpack(s.payload.to_bytes())["seq"])))
    session.declare_subscriber(keys.status("faults", "acquisition"), lambda s: status.append(
        messages.unpack(s.payload.to_bytes())))
    try:
        wait_for(lambda: len(imu) > 100, timeout_s=30, what="imu before the outage")
        board.vanish()
        gone_at = time.monotonic()
        time.sleep(10.0)
        wait_for(lambda: status and "imu port" in (status[-1]["last_error"] or ""),
                 what="the outage in status")
        errors_during = status[-1]["errors"]
        board.come_back()
        back_at = time.monotonic()
        wait_for(lambda: imu[-1][0] > back_at, timeout_s=20, what="imu after the device returned")
        resumed_at = next(t for t, _ in imu if t > back_at)
        seqs_after = [q for t, q in imu if t > back_at]
        wait_for(lambda: status[-1]["dropped"] >= board.unsent, timeout_s=10,
                 what=f"the {board.unsent} frames of the gap counted as dropped")
        print(f"imu device gone {back_at - gone_at:.1f} s; imu again {resumed_at - back_at:.2f} s "
              f"after it returned; dropped {status[-1]['dropped']} ({board.unsent} frames never "
              f"sent), errors {errors_during}")
        assert proc.poll() is None, "acquisition died"
        assert errors_during >= 1
        assert all((b - a) % 65536 == 1 for a, b in zip(seqs_after, seqs_after[1:]))
        # the frames sent but unread when the device went count too (at most a buffer's worth)
        assert status[-1]["dropped"] - board.unsent < 50
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        session.close()
        board.close()


def _role(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tests.bus_roles", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _run_pub_and_sub(endpoint: str, key: str, with_slow: bool) -> tuple[dict, dict]:
    slow = _role("slow", endpoint, key, "60") if with_slow else None
    sub = _role("sub", endpoint, key, "10")
    try:
        if slow is not None:
            assert json.loads(slow.stdout.readline())["ready"]
        assert json.loads(sub.stdout.readline())["ready"]
        time.sleep(0.5)
        pub = subprocess.run([sys.executable, "-m", "tests.bus_roles", "pub", endpoint, key,
                              "1000", "6"], cwd=REPO, capture_output=True, text=True,
                             timeout=60)
        pub_fig = json.loads(pub.stdout.strip().splitlines()[-1])
        sub_fig = json.loads(sub.communicate(timeout=30)[0].strip().splitlines()[-1])
    finally:
        for p in (slow, sub):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    return pub_fig, sub_fig


def test_slow_subscriber_slows_nobody_given_a_blocking_callback_when_1khz_flows(router):
    key = "ins/slowtest/imu"
    base_pub, base_sub = _run_pub_and_sub(router, key, with_slow=False)
    pub, sub = _run_pub_and_sub(router, key, with_slow=True)
    print(f"1 kHz publisher alone: {base_pub['rate_hz']:.0f} Hz, worst put "
          f"{base_pub['worst_put_s'] * 1e3:.0f} ms, other subscriber {base_sub['received']} of "
          f"{base_pub['sent']}, max gap {base_sub['max_gap_s'] * 1e3:.0f} ms; with a subscriber "
          f"blocking 1 s per sample: {pub['rate_hz']:.0f} Hz, worst put "
          f"{pub['worst_put_s'] * 1e3:.0f} ms, other subscriber {sub['received']} of "
          f"{pub['sent']}, max gap {sub['max_gap_s'] * 1e3:.0f} ms")
    assert pub["rate_hz"] > 0.95 * base_pub["rate_hz"]
    assert sub["received"] >= 0.99 * pub["sent"], "the other subscriber lost samples"
    # Before the router dropped for slow receivers: worst put 0.8 s, a 5 s gap elsewhere.
    assert pub["worst_put_s"] < 0.5 and sub["max_gap_s"] < 1.0
