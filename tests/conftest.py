"""Shared fixtures: a real Zenoh router on loopback, client sessions to it."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from filelock import FileLock

from shared.runtime import BusSettings, open_session

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout_s: float = 10.0, interval_s: float = 0.02, what: str = ""):
    """Poll ``predicate`` until it returns a truthy value; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what or predicate}")


def pytest_collection_modifyitems(items):
    """The costliest modules first (their ``cost_s`` marker), so that the workers
    finish together instead of one starting a long module at the end."""
    def cost(item) -> float:
        mark = item.get_closest_marker("cost_s")
        return -float(mark.args[0]) if mark else 0.0
    items.sort(key=cost)  # stable: the order within a module and among the rest is kept


def data_dir(name: str) -> Path:
    """A folder of ../shared/data, or skip the test saying it is absent."""
    path = DATA / name
    if not path.is_dir():
        pytest.skip(f"real data set {path} is not present beside this checkout")
    return path


@pytest.fixture(scope="session")
def router():
    """A real Zenoh router process on a free loopback port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.router", "--router", endpoint],
        cwd=REPO, env=os.environ | {"PYTHONUNBUFFERED": "1"},
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    assert "listening" in line, line
    yield endpoint
    proc.terminate()
    proc.wait(timeout=10)


@pytest.fixture
def bus(router) -> BusSettings:
    return BusSettings(router=router)


@pytest.fixture
def session(bus):
    s = open_session(bus)
    yield s
    s.close()


@pytest.fixture(scope="session")
def default_recording(tmp_path_factory, worker_id) -> Path:
    """A recording of the deployed default profile (every service but the HMI, simulated
    rover), ~20 s.

    ``deploy/up`` on free loopback ports in a run dir of its own; the
    profile's recorder writes the file; ``deploy/down`` closes it.  Made once
    per test run: the test workers share it (a file lock in their common
    temporary folder).
    """
    base = tmp_path_factory.getbasetemp()
    common = base if worker_id == "master" else base.parent
    with FileLock(common / "default_recording.lock"):
        made = sorted((common / "default_recording" / "run" / "recordings").glob("*.mcap"))
        if made:
            return made[0]
        return _record_default(common / "default_recording" / "run")


def _record_default(run_dir: Path) -> Path:
    env = os.environ | {"INS_RUN_DIR": str(run_dir)}
    up = subprocess.run([str(REPO / "deploy" / "up"), "--router",
                         f"tcp/127.0.0.1:{free_tcp_port()}", "--without", "hmi"],
                        env=env, cwd=REPO, capture_output=True, text=True, timeout=180)
    assert up.returncode == 0, up.stdout + up.stderr
    try:
        time.sleep(20.0)  # the recording's length: nothing to wait for but time
    finally:
        down = subprocess.run([str(REPO / "deploy" / "down")], env=env, cwd=REPO,
                              capture_output=True, text=True, timeout=120)
    assert down.returncode == 0, down.stdout + down.stderr
    files = sorted((run_dir / "recordings").glob("*.mcap"))
    assert len(files) == 1, files
    return files[0]
