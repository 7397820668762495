"""The deployed default system against the simulator's truth, over the real bus.

``deploy/up`` (every service, simulated rover) on free loopback ports, the
bus recorded for 60 s by the profile's recorder, then scored with the functions of
``tests/bench/bench_live.py``.  What a user of the default system relies
on: dead reckoning with GPS speed stays within 2 % of the distance driven
(after the origin fix's own error), the heading and the attitude agree with
the truth, and no service drops anything once running.  The rover leaves after 12 s at
rest, before the compass is calibrated: this is the start-up that once left
dead reckoning 24 m off after 260 m.  The HMI is left out: not under test here, it is
a sixth of the deploy's CPU on a 2-core host (``bench_live`` runs everything).
"""

from __future__ import annotations

import pytest

from tests.bench.bench_live import load, record_live, score

pytestmark = [pytest.mark.timeout(300), pytest.mark.cost_s(95)]


def test_default_system_tracks_the_truth_given_the_simulated_rover_when_deployed(tmp_path):
    path = tmp_path / "live.mcap"
    record_live(60.0, "rover", 0, "dr", path, run_dir=tmp_path, with_hmi=False)
    result = score(load(path))
    nav = result["nav"]
    assert nav["source"] == "dr" and nav["distance_m"] > 60.0, nav
    assert nav["drift_h_end_share"] < 0.02, nav
    assert nav["error_h_start_m"] < 10.0, nav  # the origin is a real fix
    assert all(stop["error_h_m"] < 0.05 * stop["distance_m"] + 10.0 for stop in nav["stops"])
    assert result["heading"]["rms_deg"] < 3.0, result["heading"]
    att = result["attitude"]
    assert att["roll_rms_deg"] < 0.5 and att["pitch_rms_deg"] < 0.5, att
    assert att["yaw_referenced_after_s"] < 40.0 and att["yaw_rms_once_referenced_deg"] < 4.0, att
    for service, counts in result["status"].items():  # (start-up: see bench_live)
        assert counts["dropped_after_10_s"] == 0, (service, counts)
