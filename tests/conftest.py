"""Shared fixtures: a real Zenoh router on loopback, client sessions to it."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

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
def default_recording(tmp_path_factory) -> Path:
    """A recording of the deployed default profile (every service, simulated rover), ~20 s.

    ``deploy/up`` on free loopback ports in a run dir of its own; the
    profile's recorder writes the file; ``deploy/down`` closes it.
    """
    run_dir = tmp_path_factory.mktemp("deployed") / "run"
    env = os.environ | {"INS_RUN_DIR": str(run_dir)}
    up = subprocess.run([str(REPO / "deploy" / "up"), "--router",
                         f"tcp/127.0.0.1:{free_tcp_port()}", "--hmi",
                         f"127.0.0.1:{free_tcp_port()}"],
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
