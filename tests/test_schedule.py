"""The one input schedule (shared.schedule): what a core sees depends on t and seq, not arrival."""

from __future__ import annotations

import itertools
import random

import pytest

from shared.schedule import TIME_RESET, Inputs, InputSchedule, ScheduleSettings

HEADING = Inputs(drive="imu", paired="attitude", aiding=("gps",))
ATTITUDE = Inputs(drive="imu", aiding=("gps", "heading"))


def imu(k: int, t0: float = 0.0) -> dict:
    return {"t": round(t0 + 0.01 * k, 6), "seq": k}


def derived(k: int, t0: float = 0.0) -> dict:
    return {"t": round(t0 + 0.01 * k, 6), "seq": k, "of": k}


def run(schedule: InputSchedule, arrivals) -> list:
    out = []
    for kind, msg in arrivals:
        out += schedule.push(kind, msg)
    return [(kind, msg.get("seq", msg["t"])) for kind, msg in out + schedule.flush()]


def test_core_sees_the_same_events_given_derived_messages_arriving_with_any_latency():
    # heading and attitude derived per IMU sample, arriving 0 to 25 samples late
    rng = random.Random(3)
    reference = None
    for trial in range(20):
        events = []
        for k in range(200):
            lag = 0 if trial == 0 else rng.randint(0, 25)
            events += [(k, 0, "imu", imu(k)), (k + lag, 1, "heading", derived(k))]
        events.sort(key=lambda e: e[:2])
        got = run(InputSchedule(ATTITUDE), [(kind, m) for _, _, kind, m in events])
        if reference is None:
            reference = got
        assert got == reference, trial
    # each heading is released right before the first IMU sample 0.3 s after it
    at = [i for i, (kind, _) in enumerate(reference) if kind == "heading"]
    assert reference[at[0] + 1] == ("imu", 30)


def test_pairs_are_released_before_their_imu_sample_given_any_interleaving():
    # each key arrives in order; the two keys interleave every way they can
    expected = [("attitude", 0), ("imu", 0), ("attitude", 1), ("imu", 1),
                ("attitude", 2), ("imu", 2)]
    for partner_slots in itertools.combinations(range(6), 3):
        imus, partners = iter(range(3)), iter(range(3))
        arrivals = [("attitude", derived(next(partners))) if i in partner_slots
                    else ("imu", imu(next(imus))) for i in range(6)]
        assert run(InputSchedule(HEADING), arrivals) == expected, partner_slots


def test_sample_goes_alone_given_a_later_partner_showed_its_own_never_comes():
    s = InputSchedule(HEADING)
    out = s.push("imu", imu(0)) + s.push("imu", imu(1)) + s.push("attitude", derived(1))
    assert [(k, m["seq"]) for k, m in out] == [("imu", 0), ("attitude", 1), ("imu", 1)]
    assert s.counters["unpaired"] == 1


def test_no_latency_given_the_deriving_service_is_gone_after_the_first_wait():
    s = InputSchedule(HEADING, ScheduleSettings(pair_max_wait=5))
    released = [len(s.push("imu", imu(k))) for k in range(20)]
    # the first samples wait pair_max_wait, then each goes at once (counted)
    assert released == [0] * 5 + [6] + [1] * 14
    assert s.counters["unpaired"] == 20
    # the service comes back: pairing resumes
    out = s.push("attitude", derived(20)) + s.push("imu", imu(20))
    assert [k for k, _ in out] == ["attitude", "imu"]


def test_one_bad_t_dropped_and_a_real_jump_one_reset_given_the_imu_clock():
    s = InputSchedule(ATTITUDE)
    out = []
    for k in range(5):
        out += s.push("imu", imu(k))
    out += s.push("imu", {"t": 1e6, "seq": 99})  # one forged sample hours ahead
    for k in range(5, 8):
        out += s.push("imu", imu(k))
    assert [m["seq"] for _, m in out] == list(range(8))
    assert s.counters["dropped_t_jump_unconfirmed"] == 1 and s.take_dropped()
    # the clock really jumps back (a board reset): one reset, then the new base
    out = s.push("imu", imu(0, t0=-50.0)) + s.push("imu", imu(1, t0=-50.0))
    assert [k for k, _ in out] == [TIME_RESET, "imu", "imu"]
    assert out[0][1]["t"] == pytest.approx(-50.0) and s.counters["time_resets"] == 1
    out = s.push("imu", imu(2, t0=-50.0))  # and it goes on: no latch
    assert [k for k, _ in out] == ["imu"]


def test_duplicate_t_dropped_and_aiding_far_off_the_imu_time_dropped():
    s = InputSchedule(ATTITUDE)
    s.push("imu", imu(0))
    assert s.push("imu", imu(0)) == [] and s.counters["dropped_t_duplicate"] == 1
    s.push("gps", {"t": 1e5})
    s.push("gps", {"t": -1e5})
    assert s.counters["dropped_gps_ahead"] == 1 and s.counters["dropped_gps_stale"] == 1


def test_source_aiding_applied_on_arrival_and_derived_aiding_late_counted():
    s = InputSchedule(ATTITUDE)
    out = []
    for k in range(60):
        out += s.push("imu", imu(k))
        if k == 40:
            out += s.push("gps", {"t": 0.2})  # a fix 0.2 s old: applied at the next sample
            out += s.push("heading", {"t": 0.05})  # later than its 0.3 s hold: late
    order = [(kind, m.get("seq", m["t"])) for kind, m in out]
    i = order.index(("heading", 0.05))  # both due at once: in t order, before sample 41
    assert order[i:i + 3] == [("heading", 0.05), ("gps", 0.2), ("imu", 41)]
    assert s.counters["late"] == 1
