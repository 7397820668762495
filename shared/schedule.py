"""The one input schedule: the order in which a core sees its inputs, live and offline.

Zenoh delivers each key in order, but the keys of a service race each other,
and a message derived from an IMU sample by another service (attitude,
heading, nav) comes later still, by however long that service took.
Interface section 2 promises that estimates depend on ``t`` only, so no core
is ever handed its inputs in arrival order: every service feeds its core
through an ``InputSchedule``, and every offline run (benchmarks, tests,
``ins replay --offline``) feeds the same cores through the same class with
the same settings.  What the schedule decides is a function of the
messages' ``t`` and ``seq``, never of when they arrived, as long as each
input arrives within what the settings allow; when one does not, that is
counted (``late``, ``unpaired``), so a run that may differ from its offline
replay says so in ``status``.

Three roles, named per service in its ``Inputs``:

drive (the IMU stream)
    The clock of the core.  Each sample is one step.  Its ``t`` must
    increase.  A sample that breaks the stream (``t`` not increasing, or a
    step beyond ``jump_s``) is held: if the next sample continues from it,
    the clock really jumped (a board reset, a replay started again) and the
    core gets one ``time_reset`` event before it; if the next sample
    continues the old stream, the odd one was bad and is dropped.  A jump is
    therefore one counted reset, never a latch, and one bad ``t`` costs one
    sample.
paired (a stream derived per sample, e.g. ``attitude`` for heading and dr)
    Matched to its driving sample by ``seq`` and ``t`` and released right
    before it.  A driving sample waits for its partner until the partner
    comes, until a later partner shows it never will (each key arrives in
    order), or until ``pair_max_wait`` later driving samples are waiting
    (the deriving service is absent or stalled): then it goes alone,
    counted in ``unpaired``.  From then on, until a partner comes again
    (even one too late for its own sample: a restarted service),
    samples go without waiting (a service that is down costs no latency).
aiding (GPS, odometry, heading, nav, attitude for the smoother)
    Released in ``t`` order right before the first driving sample whose
    ``t`` is at least ``t_aiding + hold`` and that arrived after it (a
    driving sample that came first may be waiting for its partner: arrival
    order is what a replay reproduces, not the order of release).
    A message derived by another service (heading, nav, attitude) is held
    ``hold_s`` of data time: how late it may arrive and still be applied at
    the same point whatever that service's latency.  One that comes later
    still is counted in ``late`` (a run that may differ from its replay).
    A source message (GPS, odometry: ``SOURCE_AIDING``) arrives in the order
    it was published beside the IMU, which a recording keeps and a replay
    reproduces, so it is held only ``source_hold_s`` (default 0: applied as
    soon as it is there, the fix's information not delayed).
    Messages more than ``max_lead_s`` ahead of the driving stream or
    ``max_age_s`` behind it are dropped, counted by reason; so is a source
    message whose ``t`` is not after the last of its kind (a repeated fix
    would be fused twice; a receiver's fixes come in the order of their ``t``).

For every driving sample the core sees, in this order: the aiding messages
now due (by ``t``, then by the order of their kinds in ``Inputs.aiding``),
the paired message (or nothing), the sample itself.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter, OrderedDict
from dataclasses import dataclass

SOURCE_AIDING = ("gps", "odom")
"""Aiding published alongside the IMU by a source (not derived by an estimator)."""

TIME_RESET = "time_reset"
"""Kind of the event the schedule emits before the first sample of a new time base;
its message is ``{"t": new t (s), "reason": str}``."""


@dataclass(frozen=True)
class Inputs:
    """What a core consumes, by role (message kinds of ``shared.messages``)."""

    drive: str = "imu"
    paired: str | None = None
    aiding: tuple[str, ...] = ()

    @property
    def kinds(self) -> tuple[str, ...]:
        return (self.drive,) + ((self.paired,) if self.paired else ()) + self.aiding


@dataclass(frozen=True)
class ScheduleSettings:
    """Settings of the input schedule (TOML table ``[schedule]``, shared by every service).

    hold_s: data time an aiding message derived by another service is held
        before it is applied (s).
    source_hold_s: the same for GPS and odometry (s).
    pair_max_wait: driving samples held waiting for a paired partner before the
        oldest goes alone.
    jump_s: a driving step larger than this (s), or not positive, breaks the
        stream (see the module docstring).
    max_lead_s: aiding messages further ahead of the driving stream are dropped (s).
    max_age_s: aiding messages further behind the driving stream are dropped (s).
    max_pending: bound on held aiding messages (the oldest go first, counted).
    """

    hold_s: float = 0.3
    source_hold_s: float = 0.0
    pair_max_wait: int = 200
    jump_s: float = 1.0
    max_lead_s: float = 10.0
    max_age_s: float = 30.0
    max_pending: int = 5000

    def __post_init__(self):
        if not (self.hold_s >= 0.0 and self.source_hold_s >= 0.0):
            raise ValueError("hold_s and source_hold_s must be >= 0")
        if self.pair_max_wait < 1 or self.max_pending < 1:
            raise ValueError("pair_max_wait and max_pending must be >= 1")
        for name in ("jump_s", "max_lead_s", "max_age_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")


_UNCONFIRMED = "imu t broke the stream and the next sample did not confirm it"


def _pair_key(msg: dict) -> tuple[int, float]:
    return msg["seq"], round(msg["t"], 6)


class InputSchedule:
    """Orders one core's inputs (module docstring).

    ``push(kind, msg)`` takes a validated message of any kind in ``inputs``
    and returns the ``(kind, msg)`` events now due, in the order the core
    must see them; ``flush()`` releases everything still held (end of an
    offline run).  ``counters`` says what the schedule had to do;
    ``take_dropped()`` the reasons of what it dropped since it was last asked.
    """

    def __init__(self, inputs: Inputs, settings: ScheduleSettings = ScheduleSettings()):
        self.inputs = inputs
        self.settings = settings
        self.counters: Counter = Counter()
        self.dropped: list[str] = []  # reasons since the last take_dropped()
        self._aiding_rank = {kind: i for i, kind in enumerate(inputs.aiding)}
        self._t_drive: float | None = None  # t of the last accepted driving sample
        self._t_released: float | None = None  # t of the last released driving sample
        self._suspect: dict | None = None  # a driving sample that broke the stream
        self._waiting: OrderedDict = OrderedDict()  # driving samples waiting for partners
        self._partners: dict = {}
        self._partner_t_max = -float("inf")
        self._partner_absent = False  # the deriving service is silent: do not wait for it
        self._aiding: list = []  # heap of (due t, t, rank, n, kind, msg)
        self._t_source: dict[str, float] = {}  # t of the last source message taken, by kind
        self._n = 0

    @property
    def t_released(self) -> float | None:
        """``t`` of the last driving sample released to the core (None: none yet, or
        none since a time reset)."""
        return self._t_released

    # ---- input --------------------------------------------------------
    def push(self, kind: str, msg: dict) -> list[tuple[str, dict]]:
        if kind == self.inputs.drive:
            return self._push_drive(msg)
        if kind == self.inputs.paired:
            return self._push_partner(msg)
        if kind in self._aiding_rank:
            self._push_aiding(kind, msg)
            return []
        raise ValueError(f"kind {kind!r} is not an input of this schedule")

    def flush(self) -> list[tuple[str, dict]]:
        """Release every held message (offline, at the end of the input)."""
        out: list = []
        if self._suspect is not None:
            self._drop("t_jump_unconfirmed", _UNCONFIRMED)
            self._suspect = None
        self._release_waiting(out, everything=True)
        rest = sorted(self._aiding, key=lambda e: e[1:4])
        self._aiding.clear()
        return out + [(e[4], e[5]) for e in rest]

    # ---- driving stream -----------------------------------------------
    def _push_drive(self, msg: dict) -> list:
        s = self.settings
        t = msg["t"]
        last = self._t_drive
        if last is None or 0.0 < t - last <= s.jump_s:
            if self._suspect is not None:  # the stream went on from before it: it was bad
                self._drop("t_jump_unconfirmed", _UNCONFIRMED)
                self._suspect = None
            return self._accept(msg)
        if t == last:
            self._drop("t_duplicate", "imu t repeated")
            return []
        suspect = self._suspect
        if suspect is not None and 0.0 < t - suspect["t"] <= s.jump_s:
            # Two samples agree on a new time base: the clock jumped.
            self._suspect = None
            out: list = []
            self._release_waiting(out, everything=True)
            self._drop_all_aiding()
            self._partners.clear()
            self._partner_t_max = -float("inf")
            self.counters["time_resets"] += 1
            step = suspect["t"] - last
            out.append((TIME_RESET, {"t": suspect["t"],
                                     "reason": f"imu t jumped by {step:.6g} s"}))
            self._t_drive = self._t_released = None
            out += self._accept(suspect)
            out += self._accept(msg)
            return out
        if suspect is not None:
            self._drop("t_jump_unconfirmed", _UNCONFIRMED)
        self._suspect = msg
        return []

    def _accept(self, msg: dict) -> list:
        self._t_drive = msg["t"]
        out: list = []
        if self.inputs.paired is None:
            self._release(msg, None, out)
            return out
        self._waiting[_pair_key(msg)] = msg
        self._release_waiting(out)
        return out

    # ---- paired stream ------------------------------------------------
    def _push_partner(self, msg: dict) -> list:
        key = _pair_key(msg)
        t_released = self._t_released
        if t_released is not None and msg["t"] <= t_released:
            self._drop("partner_late", f"{self.inputs.paired} came after its imu sample was used")
            # the deriving service is back (restarted, or caught up): wait for it
            # again, or every later partner comes after its sample too
            self._partner_absent = False
            return []
        self._partners[key] = msg
        self._partner_t_max = max(self._partner_t_max, msg["t"])
        self._partner_absent = False
        if len(self._partners) > 4 * self.settings.pair_max_wait:  # partners of nothing
            oldest = min(self._partners, key=lambda k: k[1])
            del self._partners[oldest]
            self._drop("partner_unmatched", f"{self.inputs.paired} matched no imu sample")
        out: list = []
        self._release_waiting(out)
        return out

    def _release_waiting(self, out: list, everything: bool = False):
        waiting, partners = self._waiting, self._partners
        while waiting:
            key, msg = next(iter(waiting.items()))
            partner = partners.pop(key, None)
            if partner is None and not everything and not self._partner_absent:
                gone = self._partner_t_max > msg["t"]  # a later partner came first
                if not gone:
                    if len(waiting) <= self.settings.pair_max_wait:
                        return
                    self._partner_absent = True  # nothing came for pair_max_wait samples
            del waiting[key]
            if partner is None:
                self.counters["unpaired"] += 1
            self._release(msg, partner, out)
        # partners older than everything released will never be used
        t = self._t_released
        if t is not None and partners:
            for key in [k for k in partners if k[1] <= t]:
                del partners[key]
                self._drop("partner_unmatched", f"{self.inputs.paired} matched no imu sample")

    # ---- aiding -------------------------------------------------------
    def _push_aiding(self, kind: str, msg: dict):
        s = self.settings
        t = msg["t"]
        t_drive = self._t_drive
        hold = s.source_hold_s if kind in SOURCE_AIDING else s.hold_s
        if t_drive is not None:
            if t > t_drive + s.max_lead_s:
                self._drop(f"{kind}_ahead", f"{kind} t more than max_lead_s ahead of imu")
                return
            if t < t_drive - s.max_age_s:
                self._drop(f"{kind}_stale", f"{kind} t more than max_age_s behind imu")
                return
        last = self._t_source.get(kind, -math.inf) if kind in SOURCE_AIDING else None
        if last is not None and t <= last:
            if t == last:
                self._drop(f"{kind}_duplicate", f"{kind} t repeated")
            else:
                self._drop(f"{kind}_backwards", f"{kind} t before the last {kind}'s")
            return
        if last is not None:
            self._t_source[kind] = t
        if t_drive is not None:
            released = self._t_released
            if released is not None and t + hold <= released and kind not in SOURCE_AIDING:
                self.counters["late"] += 1
        # Never before a driving sample that had arrived before it: those may be
        # waiting for their partners, and arrival order, not release order, is
        # what a replay reproduces.
        due = t + hold if t_drive is None else max(t + hold, math.nextafter(t_drive, math.inf))
        heapq.heappush(self._aiding, (due, t, self._aiding_rank[kind], self._n, kind, msg))
        self._n += 1
        if len(self._aiding) > s.max_pending:
            # the one due first goes
            old_kind = heapq.heappop(self._aiding)[4]
            self._drop(f"{old_kind}_overflow", f"{old_kind}: too many aiding messages held")

    def _drop_all_aiding(self):
        for entry in self._aiding:
            self._drop(f"{entry[4]}_time_reset", f"{entry[4]} from before the imu clock jumped")
        self._aiding.clear()
        self._t_source.clear()

    def _drop(self, counter: str, reason: str):
        self.counters[f"dropped_{counter}"] += 1
        self.dropped.append(reason)

    def take_dropped(self) -> list[str]:
        """Reasons of the messages dropped since the last call (each counted once)."""
        out, self.dropped = self.dropped, []
        return out

    # ---- release ------------------------------------------------------
    def _release(self, msg: dict, partner: dict | None, out: list):
        t = msg["t"]
        aiding = self._aiding
        due = []
        while aiding and aiding[0][0] <= t:
            due.append(heapq.heappop(aiding))
        due.sort(key=lambda e: e[1:4])  # by t, then kind, then arrival within the kind
        out += [(e[4], e[5]) for e in due]
        if partner is not None:
            out.append((self.inputs.paired, partner))
        out.append((self.inputs.drive, msg))
        self._t_released = t
