"""What runs is what we measure: the deployed services over the bus give exactly the offline path's
estimates, at 1x, 4x and as fast as they keep up.

A committed recording of what the deployed acquisition published from the
simulated board (``tests/data/``, made once by ``tests/data/make_recordings.py``)
is replayed with ``ins replay`` into ``deploy/up`` (the default profile's
estimators and settings, the simulator and acquisition left out); the same
recording runs through the pure cores offline (``shared.replay``, the
services' own pipelines).  Every ``attitude``, ``heading`` and ``nav``
message must be bit for bit the same: the rover with dead reckoning as the
navigator at 1x (``tests/test_live_equals_offline.py`` replays it at max), the
helicopter with the smoother at 4x and at max.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from shared import replay
from shared.offline import run_services
from shared.profile import config_doc, load_profile
from tests.conftest import REPO
from tests.helpers import replay_into_deploy

pytestmark = [pytest.mark.timeout(900), pytest.mark.cost_s(110)]

DATA = REPO / "tests" / "data"
CASES = {"rover": ("rover_25s.mcap", "dr", ("1",)),
         "heli": ("heli_60s.mcap", "smoother", ("4", "max"))}
OUTPUTS = ("attitude", "heading", "nav")


def offline(recording: Path, navigator: str) -> dict[str, list[dict]]:
    prof = load_profile("default")
    pipes = replay.pipelines(config_doc(prof), ["attitude", "heading", navigator], navigator)
    runs = run_services(pipes, [(k, m) for k, m, _ in replay.source_messages(recording)])
    return {"attitude": runs["attitude"].of("attitude"), "heading": runs["heading"].of("heading"),
            "nav": runs[navigator].of("nav")}


def assert_same(got: dict, want: dict, what: str):
    # what each service's input schedule had to do: a late or unpaired input is
    # the usual reason a live run differs
    counters = {name: m.get("counters") for name, m in got["status"].items()}
    what = f"{what} (counters {counters})"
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
    name, navigator, speeds = CASES[case]
    recording = DATA / name
    want = offline(recording, navigator)
    assert len(want["nav"]) > 1000 and {m["source"] for m in want["nav"]} == {navigator}
    for speed in speeds:
        got = replay_into_deploy(recording, tempfile.mkdtemp(prefix="ins-det-"), navigator,
                                 speed)
        assert_same(got, want, f"{case} at {speed}")
