"""The navigator handover (shared.navigator) with the real cores: one source at a time, t
strictly increasing, whatever order the handover's messages arrive in.

Dead reckoning (active) and the smoother (standby) run on the same IMU and
GPS stream in this process, each behind its own pipeline.  What each
publishes goes through one router (a single FIFO: the order subscribers
see); each navigator hears the other's messages a random number of IMU
samples late (its own link FIFO), as processes on a loaded host do.
"""

from __future__ import annotations

import random

import pytest

from services.dr import make_core as make_dr
from services.dr.settings import DrSettings
from services.smoother.core import SmootherCore
from services.smoother.settings import SmootherSettings
from shared import G0_M_S2, messages
from shared.navigator import ACTIVE, SILENCED, Handover
from shared.pipeline import Pipeline

ORIGIN = (-0.21, -78.49, 2800.0)


def stream(duration_s: float):
    """Level, at rest, at ORIGIN: IMU 100 Hz with its attitude, GPS 1 Hz."""
    out = []
    for k in range(int(duration_s * 100)):
        t = round(0.01 * k, 6)
        out.append(("attitude", messages.make(
            "attitude", t=t, src_ns=k, seq=k, roll=0.0, pitch=0.0, yaw=0.0,
            q=[1.0, 0.0, 0.0, 0.0], std=[1e-3] * 3, gyro_bias=[0.0] * 3)))
        out.append(("imu", messages.make("imu", t=t, src_ns=k, seq=k,
                                         acc=[0.0, 0.0, -G0_M_S2], gyr=[0.0] * 3, mag=None)))
        if k % 100 == 0:
            out.append(("gps", messages.make(
                "gps", t=t, src_ns=k, utc=None, lat=ORIGIN[0], lon=ORIGIN[1], alt=ORIGIN[2],
                geoid_sep=None, fix=1, sats=8, hdop=1.0, speed=0.0, course=None)))
    return out


def swap(seed: int, max_lag_samples: int):
    rng = random.Random(seed)
    dr_core = make_dr(DrSettings())
    sm_core = SmootherCore(SmootherSettings())
    nav = {"dr": Pipeline(dr_core, handover=Handover(dr_core, standby=False)),
           "smoother": Pipeline(sm_core, handover=Handover(sm_core, standby=True))}
    for name, p in nav.items():
        p.handover.on_alive("smoother" if name == "dr" else "dr", True)
    router = []  # (sender, kind, msg) in the order published
    inbox = {name: [] for name in nav}  # (release at imu count, kind, msg)
    n_imu = 0

    def publish(sender, res):
        for kind, msg in res.out:
            if kind in ("nav", "nav_origin", "nav_claim"):
                router.append((sender, kind, msg))
                other = "smoother" if sender == "dr" else "dr"
                box = inbox[other]
                due = n_imu + rng.randint(0, max_lag_samples)
                inbox[other].append((max(due, box[-1][0] if box else 0), kind, msg))

    for kind, msg in stream(12.0):
        if kind == "imu":
            n_imu += 1
        for name, p in nav.items():
            box = inbox[name]
            while box and box[0][0] <= n_imu:
                _, k, m = box.pop(0)
                publish(name, p.bus_input(k, m))
            publish(name, p.push(kind, msg))
    return router, nav


# 120 samples: a release later than release_timeout_s (a loaded host), both alive
@pytest.mark.parametrize("seed, lag",
                         [(0, 0), (1, 3), (2, 20), (3, 45), (4, 45), (5, 120), (6, 120)])
def test_one_source_at_a_time_and_t_increasing_given_handover_messages_late_by_any_amount(
        seed, lag):
    router, nav = swap(seed, lag)
    seen = [msg for sender, kind, msg in router if kind == "nav"]
    sources = [m["source"] for m in seen]
    assert sources[0] == "dr" and sources[-1] == "smoother"
    switch = sources.index("smoother")
    assert set(sources[switch:]) == {"smoother"}  # one source change
    assert all(b["t"] > a["t"] for a, b in zip(seen, seen[1:]))  # no overlap
    assert seen[switch]["t"] - seen[switch - 1]["t"] < 0.0105  # no gap: consecutive samples
    assert {frozenset(m) for m in seen} == {frozenset(seen[0])}  # the same fields
    origins = {(m["lat0"], m["lon0"], m["alt0"]) for _, kind, m in router if kind == "nav_origin"}
    assert len(origins) == 1
    assert nav["dr"].handover.role == SILENCED and nav["smoother"].handover.role == ACTIVE


def test_made_up_claim_changes_nothing_given_no_live_claimer():
    dr_core = make_dr(DrSettings())
    p = Pipeline(dr_core, handover=Handover(dr_core, standby=False))
    out = []
    for i, (kind, msg) in enumerate(stream(2.0)):
        out += p.push(kind, msg).out
        if i == 200:
            fake = {"v": 1, "t": msg["t"], "src_ns": 0, "source": "smoother", "phase": "claim",
                    "t_cut": msg["t"]}
            res = p.bus_input("nav_claim", fake, alive=False)
            assert res.dropped == ["nav/claim from 'smoother': not a live navigator"]
            res = p.bus_input("nav_claim", fake | {"source": "intruder"}, alive=True)
            assert res.dropped
    t = [m["t"] for kind, m in out if kind == "nav"]
    assert len(t) == 200 and p.handover.role == ACTIVE
    assert p.counters()["handover_claims_ignored"] == 2


def test_silenced_navigator_takes_nav_back_given_its_claimer_then_publishes_nothing():
    dr_core = make_dr(DrSettings())
    p = Pipeline(dr_core, handover=Handover(dr_core, standby=False))
    out = []
    for i, (kind, msg) in enumerate(stream(6.0)):
        out += p.push(kind, msg).out
        if i == 200:  # a live smoother claims, then dies before publishing anything
            out += p.bus_input("nav_claim", {"v": 1, "t": msg["t"], "src_ns": 0,
                                             "source": "smoother", "phase": "claim",
                                             "t_cut": msg["t"]}).out
    t = [m["t"] for kind, m in out if kind == "nav"]
    gaps = [b - a for a, b in zip(t, t[1:])]
    assert max(gaps) == pytest.approx(2.0, abs=0.02)  # claim_timeout_s of silence
    assert p.handover.role == ACTIVE and p.counters()["handover_claims_timed_out"] == 1
