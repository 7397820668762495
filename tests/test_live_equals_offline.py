"""What a user of ``deploy/up`` gets is what the offline path measures: the same figures.

Two recordings go through the deployed estimators twice: live (``deploy/up``
with the default profile's estimators and settings, a real router, the
services as processes; ``ins replay --speed max`` publishes the recording)
and offline (the same services' pipelines with the default profile, through
``shared.offline.run_services``: what every benchmark runs).  The figures of
both must agree:

* a BROAD trial (``../shared/data/broad``, ``tests.broad``: real IMU and
  magnetometer, optical truth), the first 45 s of trial 07 (fast rotation:
  26.5 s at rest, then 18.5 s of movement), converted to a recording;
  BROAD's own inclination and heading RMSE of ``attitude`` and the heading
  service's RMSE (the issue "What runs is what we measure" measured 21.2°
  over the bus where the offline benchmark gave 1.9-6.8° on this trial),
  attitude and heading only (BROAD has no GPS: a navigator's figure would
  be the IMU's integration alone);
* the committed simulator recording ``tests/data/rover_25s.mcap``: roll,
  pitch and yaw RMS of ``attitude`` and the horizontal RMS of dead
  reckoning's ``nav`` against the recording's ``truth/nav``.

Tolerance: 0.02° on every angle RMS and 0.02 m on the position RMS, and
every live message equal to the offline one of the same ``t``.  The input
schedule makes each estimate independent of the bus's latency
(``tests/test_determinism.py`` checks bit-identity at 1x, 4x and max), so
the only difference allowed is the end: the live run may stop up to 5
messages short (their partners are the recording's last inputs; offline
flushes what it holds).  5 of the more than 2,000 scored samples here, each
with an error under 5°, move an RMS of 1° or more by under 0.01°
(mean square by at most 5 * 25 / 2000 deg²); 0.02° leaves room for that
and nothing else, while the fault the issue found (several degrees) fails
by far.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from shared import frames, keys, messages, replay
from shared.earth import LocalFrame
from shared.offline import run_services
from shared.profile import config_doc, load_profile
from shared.recording import read_recording
from tests import broad
from tests.conftest import REPO, data_dir
from tests.helpers import replay_into_deploy

pytestmark = [pytest.mark.timeout(900), pytest.mark.cost_s(130)]

BROAD_TRIAL = "07_undisturbed_fast_rotation_B"
BROAD_SLICE_S = 45.0
SIM_RECORDING = REPO / "tests" / "data" / "rover_25s.mcap"
OUTPUTS = ("attitude", "heading", "nav")
TAIL = 5
TOL_DEG = 0.02
TOL_M = 0.02


def live(recording: Path, run_dir: Path, navigator: str | None) -> dict[str, list[dict]]:
    """The recording through ``deploy/up`` and ``ins replay --speed max``: what the
    estimators published."""
    return replay_into_deploy(recording, run_dir, navigator, "max", outputs=outputs(navigator))


def outputs(navigator: str | None) -> tuple[str, ...]:
    return OUTPUTS if navigator else OUTPUTS[:2]


def offline(recording: Path, navigator: str | None) -> dict[str, list[dict]]:
    doc = config_doc(load_profile("default"))
    pipes = replay.pipelines(doc, ["attitude", "heading"] + ([navigator] if navigator else []),
                             navigator)
    runs = run_services(pipes, [(k, m) for k, m, _ in replay.source_messages(recording)])
    out = {"attitude": runs["attitude"].of("attitude"), "heading": runs["heading"].of("heading")}
    return out | ({"nav": runs[navigator].of("nav")} if navigator else {})


def differences(got: dict, want: dict) -> dict:
    """Per output: how many live and offline messages, and the ``t`` of the live ones
    that differ from the offline one of the same ``t`` (or have none)."""
    out = {}
    for kind in want:
        by_t = {m["t"]: m for m in want[kind]}
        out[kind] = {"live": len(got[kind]), "offline": len(want[kind]),
                     "differ_t": [m["t"] for m in got[kind] if by_t.get(m["t"]) != m]}
    return out


def assert_same_messages(diff: dict):
    for kind, d in diff.items():
        assert d["offline"] - TAIL <= d["live"] <= d["offline"], (kind, d["live"], d["offline"])
        assert not d["differ_t"], (f"{len(d['differ_t'])} {kind} messages differ, first at "
                                   f"t={d['differ_t'][0]}")


def broad_figures(trial: broad.Trial, out: dict) -> dict:
    e = broad.errors_deg(trial, out["attitude"]) | broad.heading_errors_deg(trial, out["heading"])
    return {"inclination_deg": e["inclination_deg"], "heading_deg": e["heading_deg"],
            "heading_service_deg": e["heading_service_deg"], "missing": e["missing"]}


def test_live_gives_the_offline_figures_given_a_broad_trial(tmp_path):
    full = broad.load(data_dir("broad"), BROAD_TRIAL)
    n = int(BROAD_SLICE_S * full.fs_hz)
    trial = broad.Trial(full.name, full.imu[:n], full.q_true[:n], full.scored[:n], full.fs_hz)
    recording = tmp_path / "broad.mcap"
    broad.write_recording(trial, recording)
    want_msgs = offline(recording, None)
    want = broad_figures(trial, want_msgs)
    assert want["missing"] == 0 and math.isfinite(want["heading_service_deg"]), want
    got_msgs = live(recording, tmp_path, None)
    got = broad_figures(trial, got_msgs)
    diff = differences(got_msgs, want_msgs)
    print(f"BROAD {BROAD_TRIAL} first {BROAD_SLICE_S:g} s: live {got}, offline {want}; "
          + ", ".join(f"{k} {d['live']}/{d['offline']} ({len(d['differ_t'])} differ)"
                      for k, d in diff.items()))
    assert got["missing"] <= TAIL, got
    for k in ("inclination_deg", "heading_deg", "heading_service_deg"):
        assert abs(got[k] - want[k]) <= TOL_DEG, (k, got, want)
    assert_same_messages(diff)


def sim_figures(recording: Path, out: dict) -> dict:
    truth = [messages.decode("truth_nav", p) for k, _, p in read_recording(recording)
             if keys.kind_of(k) == "truth_nav"]
    t = np.array([m["t"] for m in truth])
    euler = np.unwrap(np.array([[m["roll"], m["pitch"], m["yaw"]] for m in truth]), axis=0)
    pos = np.array([m["pos_ned"] for m in truth])
    frame = LocalFrame(truth[0]["lat0"], truth[0]["lon0"], truth[0]["alt0"])
    att = [a for a in out["attitude"] if a["aligned"] and t[0] <= a["t"] <= t[-1]]
    ta = np.array([a["t"] for a in att])
    err = np.array([[a["roll"], a["pitch"], a["yaw"]] for a in att]) - np.column_stack(
        [np.interp(ta, t, euler[:, i]) for i in range(3)])
    err = np.degrees(frames.wrap_pi(err))
    nav = [m for m in out["nav"] if t[0] <= m["t"] <= t[-1] and m["lat"] is not None]
    tn = np.array([m["t"] for m in nav])
    p = np.array([frame.to_ned(m["lat"], m["lon"], m["alt"]) for m in nav])
    e_h = p[:, :2] - np.column_stack([np.interp(tn, t, pos[:, i]) for i in range(2)])
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    return {"roll_deg": rms(err[:, 0]), "pitch_deg": rms(err[:, 1]), "yaw_deg": rms(err[:, 2]),
            "nav_h_m": rms(np.linalg.norm(e_h, axis=1)), "attitude_n": len(att),
            "nav_n": len(nav)}


def test_live_gives_the_offline_figures_given_a_simulator_recording(tmp_path):
    want_msgs = offline(SIM_RECORDING, "dr")
    want = sim_figures(SIM_RECORDING, want_msgs)
    assert want["attitude_n"] > 2000 and want["nav_n"] > 1000, want
    got_msgs = live(SIM_RECORDING, tmp_path, "dr")
    got = sim_figures(SIM_RECORDING, got_msgs)
    diff = differences(got_msgs, want_msgs)
    print(f"rover_25s: live {got}, offline {want}; "
          + ", ".join(f"{k} {d['live']}/{d['offline']} ({len(d['differ_t'])} differ)"
                      for k, d in diff.items()))
    for k in ("roll_deg", "pitch_deg", "yaw_deg"):
        assert abs(got[k] - want[k]) <= TOL_DEG, (k, got, want)
    assert abs(got["nav_h_m"] - want["nav_h_m"]) <= TOL_M, (got, want)
    assert_same_messages(diff)

