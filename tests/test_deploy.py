"""deploy/up, a tap from another process, deploy/swap and deploy/down, for real.

The whole default profile runs under supervisord on a free loopback port in
a temporary run dir; a separate `ins tap --json` process is the observer.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections import defaultdict

import psutil
import pytest

from tests.conftest import REPO, free_tcp_port

pytestmark = [pytest.mark.timeout(400), pytest.mark.cost_s(130)]


def _deploy(env, *args, timeout=120):
    return subprocess.run([str(REPO / "deploy" / args[0]), *args[1:]], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def _tap(env, router, keyexpr, duration_s):
    out = subprocess.run([sys.executable, "-m", "shared.cli", "tap", keyexpr, "--json",
                          "--router", router, "--duration", str(duration_s)],
                         env=env, cwd=REPO, capture_output=True, text=True,
                         timeout=duration_s + 30)
    return [json.loads(line) for line in out.stdout.splitlines() if line.strip()]


def _processes_under(run_dir):
    """Processes whose command line names the run dir (every service's --config does)."""
    found = []
    for p in psutil.process_iter(["pid", "cmdline"]):
        try:
            if any(str(run_dir) in (c or "") for c in p.info["cmdline"] or []):
                found.append(p.info["pid"])
        except psutil.Error:
            pass
    return found


@pytest.fixture(scope="module")
def deployed(tmp_path_factory):
    """One deploy for the module's tests, in their order: the rates, the swaps, then
    ``deploy/down`` itself (the last test takes it down)."""
    run_dir = tmp_path_factory.mktemp("deployed") / "run"
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = os.environ | {"INS_RUN_DIR": str(run_dir)}
    hmi = f"127.0.0.1:{free_tcp_port()}"
    up = _deploy(env, "up", "--router", router, "--hmi", hmi)
    assert up.returncode == 0, up.stdout + up.stderr
    assert f"hmi: http://{hmi}/" in up.stdout
    yield env, router, up.stdout, run_dir
    _deploy(env, "down")  # (already down unless a test failed before the last)


def test_every_key_arrives_at_its_rate_given_default_profile_when_tapped_from_another_process(
        deployed):
    env, router, up_out, run_dir = deployed
    assert f"router: {router}" in up_out
    samples = _tap(env, router, "ins/**", duration_s=6.0)
    by_key = defaultdict(list)
    for s in samples:
        assert s["error"] is None, s
        by_key[s["key"]].append(s)
    rate = {k: len(v) / 6.0 for k, v in by_key.items()}
    assert rate["ins/uav0/imu"] == pytest.approx(100, rel=0.15), rate
    assert rate["ins/uav0/imu/raw"] == pytest.approx(100, rel=0.15), rate
    assert rate["ins/uav0/gps"] == pytest.approx(1, abs=0.4), rate
    for service in ("router", "sim", "acquisition", "attitude", "heading", "dr", "hmi"):
        assert rate[f"ins/uav0/status/{service}"] == pytest.approx(1, abs=0.4), (service, rate)
    imu = [s["msg"] for s in by_key["ins/uav0/imu"]]
    seqs = [m["seq"] for m in imu]
    assert all((b - a) % 65536 == 1 for a, b in zip(seqs, seqs[1:])), "imu samples lost"
    ts = [m["t"] for m in imu]
    assert all(b > a for a, b in zip(ts, ts[1:]))


def test_one_navigator_at_a_time_and_t_increasing_given_twenty_swaps_of_the_real_navigators(
        deployed):
    """deploy/swap nav smoother, then dr, ten times each, on the running default
    profile (real dead reckoning and smoother processes, real router): a
    subscriber of nav sees t strictly increasing, one source at a time, the
    source changing only at a swap (twenty changes, never back), the same
    fields from both, no gap beyond a second, one origin; nothing else restarts."""
    env, router, _, run_dir = deployed
    status = _deploy(env, "status")
    pids_before = {line.split()[0]: line.split()[3] for line in status.stdout.splitlines()
                   if "RUNNING" in line}
    from shared import keys
    from shared.runtime import BusSettings, open_session
    from tests.helpers import Tap
    session = open_session(BusSettings(router=router))
    nav_tap = Tap(session, keys.nav("uav0"))
    origin_tap = Tap(session, keys.nav_origin("uav0"))
    targets = ["smoother", "dr"] * 10
    try:
        nav_tap.wait(50, timeout_s=90)  # dead reckoning needs an aligned attitude and a fix
        for target in targets:
            swap = _deploy(env, "swap", "nav", target, timeout=120)
            assert swap.returncode == 0, swap.stdout + swap.stderr
        time.sleep(1.0)
        nav = nav_tap.messages("nav")
        origins = {(o["lat0"], o["lon0"], o["alt0"]) for o in origin_tap.messages("nav_origin")}
    finally:
        nav_tap.close()
        origin_tap.close()
        session.close()
    times = [m["t"] for m in nav]
    bad = [(a, b) for a, b in zip(times, times[1:]) if not b > a]
    assert not bad, f"t not strictly increasing {len(bad)} times, first {bad[0]}"
    sources = [m["source"] for m in nav]
    changes = [b for a, b in zip(sources, sources[1:]) if a != b]
    assert changes == targets, changes
    assert {frozenset(m) for m in nav} == {frozenset(nav[0])}, "fields differ between sources"
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert max(gaps) < 1.0, f"nav gap of {max(gaps):.2f} s"
    assert len(origins) == 1, origins
    status = _deploy(env, "status")
    pids_after = {line.split()[0]: line.split()[3] for line in status.stdout.splitlines()
                  if "RUNNING" in line}
    for name in ("router", "sim", "acquisition", "attitude", "heading"):
        assert pids_after[name] == pids_before[name], f"{name} was restarted by the swaps"


def test_no_process_is_left_given_a_running_deploy_when_down(deployed):
    """(after the swaps: the navigators they started go too)"""
    env, _, _, run_dir = deployed
    assert len(_processes_under(run_dir)) >= 6
    down = _deploy(env, "down")
    assert down.returncode == 0, down.stderr
    deadline = time.monotonic() + 10
    while _processes_under(run_dir) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _processes_under(run_dir) == []
