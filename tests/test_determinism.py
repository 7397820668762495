"""What runs is what we measure: the deployed services over the bus give exactly the offline path's
estimates, at 1x, 4x and as fast as they keep up.

A committed recording of what the deployed acquisition published from the
simulated board (``tests/data/``, made once by ``tests/data/make_recordings.py``)
is replayed with ``ins replay`` into ``deploy/up`` (the default profile's
estimators and settings, the simulator and acquisition left out); the same
recording runs through the pure cores offline (``shared.replay``, the
services' own pipelines).  Every ``attitude``, ``heading`` and ``nav``
message must be bit for bit the same: the rover with dead reckoning as the
navigator, the helicopter with the smoother.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from shared import keys, replay
from shared.offline import run_services
from shared.profile import config_doc, dump_toml, load_profile
from tests.conftest import REPO, free_tcp_port, wait_for
from tests.helpers import Tap

pytestmark = pytest.mark.timeout(900)

DATA = REPO / "tests" / "data"
CASES = {"rover": ("rover_25s.mcap", "dr"), "heli": ("heli_60s.mcap", "smoother")}
OUTPUTS = ("attitude", "heading", "nav")
SOURCES = ("ins/uav0/imu", "ins/uav0/gps")


def profile_toml(navigator: str) -> str:
    """The default profile's estimators and settings, with ``navigator`` as the navigator."""
    prof = load_profile("default")
    prof["profile"] = {"description": "the default estimators, fed by ins replay",
                       "services": ["router", "attitude", "heading", navigator],
                       "navigator": navigator}
    return dump_toml(prof)


def offline(recording: Path, navigator: str) -> dict[str, list[dict]]:
    prof = load_profile("default")
    pipes = replay.pipelines(config_doc(prof), ["attitude", "heading", navigator], navigator)
    runs = run_services(pipes, [(k, m) for k, m, _ in replay.source_messages(recording)])
    return {"attitude": runs["attitude"].of("attitude"), "heading": runs["heading"].of("heading"),
            "nav": runs[navigator].of("nav")}


def live(recording: Path, navigator: str, speed: str) -> dict[str, list[dict]]:
    run_dir = Path(tempfile.mkdtemp(prefix="ins-det-"))
    profile = run_dir / "det.toml"
    profile.write_text(profile_toml(navigator))
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = os.environ | {"INS_RUN_DIR": str(run_dir / "run")}
    subprocess.run([str(REPO / "deploy" / "up"), str(profile), "--router", router], env=env,
                   cwd=REPO, check=True, timeout=180, capture_output=True)
    from shared.runtime import BusSettings, open_session
    session = open_session(BusSettings(router=router))
    taps = {kind: Tap(session, keys.of_kind("uav0", kind)) for kind in OUTPUTS}
    try:
        cmd = [sys.executable, "-m", "shared.cli", "replay", str(recording), "--speed", speed,
               "--router", router] + [a for k in SOURCES for a in ("--only", k)]
        subprocess.run(cmd, env=env, cwd=REPO, check=True, timeout=600, capture_output=True)
        last = {kind: -1 for kind in OUTPUTS}  # until every output has stopped growing

        def settled():
            now = {kind: len(tap) for kind, tap in taps.items()}
            done = now == last
            last.update(now)
            return done
        wait_for(lambda: (time.sleep(1.0), settled())[1], timeout_s=60, what="outputs settled")
        return {kind: tap.messages(kind) for kind, tap in taps.items()}
    finally:
        for tap in taps.values():
            tap.close()
        session.close()
        subprocess.run([str(REPO / "deploy" / "down")], env=env, cwd=REPO, timeout=120,
                       capture_output=True)


def assert_same(got: dict, want: dict, what: str):
    for kind in OUTPUTS:
        by_t = {m["t"]: m for m in want[kind]}
        assert got[kind], f"{what}: no {kind} published"
        # live may stop a few samples short: its last inputs' partners are the
        # last messages; offline flushes what it holds at the end
        assert len(want[kind]) - 5 <= len(got[kind]) <= len(want[kind]), (
            what, kind, len(got[kind]), len(want[kind]))
        differ = [m["t"] for m in got[kind] if by_t.get(m["t"]) != m]
        assert not differ, f"{what}: {len(differ)} {kind} messages differ, first at t={differ[0]}"


@pytest.mark.parametrize("case", sorted(CASES))
def test_live_services_give_the_offline_estimates_given_a_committed_recording_at_any_speed(case):
    name, navigator = CASES[case]
    recording = DATA / name
    want = offline(recording, navigator)
    assert len(want["nav"]) > 1000 and {m["source"] for m in want["nav"]} == {navigator}
    for speed in ("1", "4", "max"):
        assert_same(live(recording, navigator, speed), want, f"{case} at {speed}")
