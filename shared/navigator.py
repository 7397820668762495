"""Navigator handover: exactly one navigator publishes ``ins/{vid}/nav``, one source at a time.

Both navigators (dead reckoning, source "dr", and the GPS-aided smoother,
source "smoother") are cores (``NavigatorCore``) whose ``nav`` and
``nav_origin`` outputs pass through a ``Handover``: one state machine, pure
(no bus, no clock: time is the IMU's ``t``), used by the live shell and by
the offline runner alike.

Roles
    standby   listening; nothing published.  A navigator started with
              ``--standby`` (``deploy/up`` and ``deploy/swap`` start them so)
              begins here.
    adopted   it heard an active navigator (its ``nav`` and ``nav/origin``)
              and its core has continued from them: same NED origin, the
              other's latest position and velocity.  When its core has a
              ``nav`` to publish it claims, at a data time ``t_cut``.
    active    publishing ``nav`` (and ``nav/origin``, republished by the
              shell once a second).
    silenced  another navigator claimed: it published only ``t < t_cut``
              and said so (a release carrying its last ``t``).

The cut
    The claimer sends ``nav/claim`` {phase "claim", ``t_cut``} and holds its
    own output from ``t_cut`` on.  The active navigator publishes only
    ``t < t_cut``; at its first output at or past the cut (at once, if it
    has already published past it) it sends {phase "release", ``t_last``}
    and falls silent.  The claimer then publishes what it held after
    ``t_last`` and goes on.  Whatever order the messages arrive in, a
    subscriber sees ``t`` strictly increasing and one source change.  No
    release within ``release_timeout_s`` of data time and the other
    navigator's liveliness token gone (it died): the claimer starts after
    the last ``t`` it heard from it.  While the other is alive the claimer
    waits for its release (a loaded host delays it, and taking over early
    would overlap), up to ``hung_after_s``.

Authority
    A claim counts only from a navigator source ("dr", "smoother") whose
    liveliness token is alive: a made-up claim changes nothing (counted).  A
    silenced navigator whose claimer then publishes nothing for
    ``claim_timeout_s`` of data time and is gone takes ``nav`` back; a
    claimer alive but silent, after ``hung_after_s``.

Alone
    A standby navigator that hears no other for ``alone_after_s`` of data
    time (its IMU ``t``) from its first sample, while no other navigator
    holds a liveliness token, is the only one: it becomes active on its own
    and its core may take its origin from its own first good fix.  Another
    navigator that is alive but has published nothing yet (dead reckoning
    waits for the attitude to level) is waited for, up to
    ``silent_other_s`` of data time.  Becoming active alone it claims too,
    so that a navigator it could not hear yields.  The wall clock decides
    nothing here.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from shared import messages
from shared.core import Core, Result
from shared.earth import LocalFrame

SOURCES = ("dr", "smoother")
STANDBY, ADOPTED, ACTIVE, SILENCED = "standby", "adopted", "active", "silenced"


@dataclass(frozen=True)
class NavigatorSettings:
    """The handover's settings (TOML table ``[navigator]``, shared by both navigators).

    alone_after_s: data time a standby navigator listens before it starts alone (s).
    silent_other_s: data time it waits for a live navigator that publishes nothing (s).
    release_timeout_s: data time a claimer waits for the active navigator's release (s).
    claim_timeout_s: data time a silenced navigator waits for its claimer's nav (s).
    hung_after_s: data time after which a navigator that is alive but silent
        (no release, no nav) is taken as hung: the other goes on without it (s).
    adopt_max_age_s: the other navigator's nav must be this fresh to continue from (s).
    """

    alone_after_s: float = 1.0
    silent_other_s: float = 20.0
    release_timeout_s: float = 1.0
    claim_timeout_s: float = 2.0
    hung_after_s: float = 10.0
    adopt_max_age_s: float = 2.0

    def __post_init__(self):
        for name, value in self.__dict__.items():
            if not value > 0.0:
                raise ValueError(f"{name} must be > 0")


class NavigatorCore(Core):
    """A core that publishes ``nav`` (and ``nav_origin``).

    ``source``: its nav ``source``.  ``origin``: (lat0 deg, lon0 deg, alt0 m)
    in force, or None.  ``permit_own_origin`` lets it take one from its own
    fix (it is alone); ``adopt`` makes it continue from another navigator's
    origin and latest ``nav``.
    """

    source: str = ""
    origin: tuple[float, float, float] | None = None

    def permit_own_origin(self, res: Result):
        raise NotImplementedError

    def adopt(self, origin: tuple[float, float, float], nav: dict, res: Result):
        raise NotImplementedError


def nav_message(t: float, src_ns: int, source: str, frame: LocalFrame | None, pos_n_m,
                vel_n_m_s, pos_std_m, vel_std_m_s, q_nb) -> dict:
    """The ``nav`` message, the same fields from every navigator.

    pos_n_m, vel_n_m_s (3,) NED; pos_std_m, vel_std_m_s (3,) 1 sigma or None;
    q_nb (4,) [w, x, y, z] or None.  ``lat``/``lon``/``alt`` from ``frame``
    (None without an origin).  Extensions: ``vel_std``, ``q`` and ``yaw``
    (rad, (-pi, pi] like ``attitude.yaw``; None without q).
    """
    pos = [float(v) for v in pos_n_m]
    lat = lon = alt = None
    if frame is not None:
        lat, lon, alt = frame.to_geodetic(pos)
    q = yaw = None
    if q_nb is not None:
        w, x, y, z = (float(v) for v in q_nb)
        if w < 0.0:
            w, x, y, z = -w, -x, -y, -z
        q = [w, x, y, z]
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return {"v": messages.VERSION, "t": t, "src_ns": src_ns, "source": source,
            "pos_ned": pos, "vel_ned": [float(v) for v in vel_n_m_s], "lat": lat, "lon": lon,
            "alt": alt, "pos_std": None if pos_std_m is None else [float(v) for v in pos_std_m],
            "vel_std": None if vel_std_m_s is None else [float(v) for v in vel_std_m_s],
            "q": q, "yaw": yaw}


def claim_message(t: float, src_ns: int, source: str, phase: str, t_mark: float) -> dict:
    """A ``nav_claim``: phase "claim" carries ``t_cut``, phase "release" ``t_last``."""
    field = "t_cut" if phase == "claim" else "t_last"
    return {"v": messages.VERSION, "t": t, "src_ns": src_ns, "source": source, "phase": phase,
            field: t_mark}


class Handover:
    """The handover state machine of one navigator (module docstring).

    The pipeline calls ``tick(t)`` before each IMU step, passes the core's
    results through ``filter``; the bus's ``nav``, ``nav_origin`` and
    ``nav_claim`` of other sources go to ``on_bus``.  Each returns the
    ``Result`` to publish (``nav``, ``nav_origin``, ``nav_claim``).
    """

    def __init__(self, core: NavigatorCore, standby: bool,
                 settings: NavigatorSettings | None = None):
        self.core = core
        self.source = core.source
        self.settings = settings or NavigatorSettings()
        self.role = STANDBY if standby else ACTIVE
        self.counters: Counter = Counter()
        self._t_first: float | None = None
        self._t_now: float | None = None
        self._t_published: float = -math.inf  # t of the last nav this navigator published
        self._other_nav: dict | None = None  # latest nav of another source
        self._other_nav_heard_t: float | None = None  # our data time then
        self._other_origin: tuple | None = None
        self._t_cut: float | None = None  # our claim's cut (adopted) or the other's (active)
        self._held: list = []  # our nav from t_cut on, until the release
        self._claimer: str | None = None  # who silenced us
        self._silenced_at_t: float | None = None
        self._alive: set[str] = set()  # other navigators holding a liveliness token
        if not standby:
            core.permit_own_origin(Result())

    @property
    def active(self) -> bool:
        return self.role == ACTIVE

    @property
    def _others_alive(self) -> bool:
        return bool(self._alive)

    def on_alive(self, source: str, alive: bool):
        """Another navigator's liveliness token appeared or vanished."""
        if source in SOURCES and source != self.source:
            (self._alive.add if alive else self._alive.discard)(source)

    @property
    def t_now(self) -> float | None:
        """The latest data time (IMU ``t``) seen, or None."""
        return self._t_now

    # ---- data time ----------------------------------------------------
    def tick(self, t: float) -> Result:
        """Data time advanced to ``t`` (an IMU sample about to be stepped)."""
        res = Result()
        self._t_now = t
        if self._t_first is None:
            self._t_first = t
        s = self.settings
        if self.role == STANDBY:
            other = self._other_nav
            other_age_s = math.inf if other is None else t - other["t"]
            waited_s = t - self._t_first
            if other_age_s <= s.adopt_max_age_s and self._other_origin is not None:
                self.core.adopt(self._other_origin, other, res)
                self.role = ADOPTED
                self.counters["adopted"] += 1
            elif other_age_s >= s.alone_after_s and (
                    (waited_s >= s.alone_after_s and not self._others_alive)
                    or waited_s >= s.silent_other_s):
                self.role = ACTIVE
                self.counters["started_alone"] += 1
                self.core.permit_own_origin(res)
                res.emit("nav_claim", claim_message(t, 0, self.source, "claim", t))
        elif self.role == ADOPTED and self._t_cut is not None:
            waited_s = t - self._t_cut
            if waited_s >= s.release_timeout_s and (
                    not self._others_alive or waited_s >= s.hung_after_s):
                # the other died (or hangs): no release will come
                self.counters["release_timeouts"] += 1
                last = self._other_nav["t"] if self._other_nav else -math.inf
                self._take_over(last, res)
        elif self.role == SILENCED:
            heard = self._other_nav_heard_t
            since = self._silenced_at_t if heard is None or heard < self._silenced_at_t else heard
            silent_s = t - since
            if silent_s >= s.claim_timeout_s and (
                    self._claimer not in self._alive or silent_s >= s.hung_after_s):
                # the claimer publishes nothing and is gone (or hangs): take nav back
                self.counters["claims_timed_out"] += 1
                self.role = ACTIVE
                self._t_published = max(self._t_published,
                                        self._other_nav["t"] if self._other_nav else -math.inf)
                res.emit("nav_claim", claim_message(t, 0, self.source, "claim", t))
        return self.filter(res)

    def time_reset(self, t: float):
        """The IMU clock jumped to ``t``.

        Forwards (a stall, a gap) every time held is earlier than ``t`` and
        every comparison still holds: nothing changes.  Back, every data time
        held is of the old base: nothing it published is compared with the
        new base (it would be silent until the new clock caught up: a
        latch); a claim under way is dropped (ours is made again at the next
        ``nav``), and a silenced navigator's claim timeout starts again
        from ``t``.
        """
        self.counters["time_resets"] += 1
        if self._t_now is None or t > self._t_now:
            return
        self._t_now = self._t_first = None
        self._t_published = -math.inf
        self._other_nav = self._other_nav_heard_t = None
        if self.role == SILENCED:  # still silenced by the same claimer
            self._silenced_at_t = t
        else:
            self._t_cut = self._claimer = None
            self._held = []

    # ---- the core's outputs --------------------------------------------
    def filter(self, res: Result) -> Result:
        """What of the core's result to publish now."""
        out = Result(dropped=res.dropped)
        for kind, msg in res.out:
            if kind == "nav":
                self._on_own_nav(msg, out)
            elif kind == "nav_origin":
                if self.role == ACTIVE:
                    out.emit(kind, msg)
            else:
                out.emit(kind, msg)
        return out

    def _on_own_nav(self, msg: dict, out: Result):
        t = msg["t"]
        role = self.role
        if role == ACTIVE:
            cut = self._t_cut
            if cut is not None and t >= cut:
                self._release(msg["src_ns"], out)
                return
            if t > self._t_published:
                self._t_published = t
                out.emit("nav", msg)
        elif role == ADOPTED:
            if self._t_cut is None:
                self._t_cut = t
                out.emit("nav_claim", claim_message(t, msg["src_ns"], self.source, "claim", t))
                self.counters["claims"] += 1
            self._held.append(msg)

    def _release(self, src_ns: int, out: Result):
        self.role = SILENCED
        self._t_cut = None
        self._silenced_at_t = self._t_now
        self._other_nav_heard_t = None
        out.emit("nav_claim", claim_message(self._t_now or 0.0, src_ns, self.source, "release",
                                            self._t_published))
        self.counters["released"] += 1

    def _take_over(self, t_last: float, out: Result):
        self.role = ACTIVE
        self._t_cut = None
        self._t_published = t_last
        held, self._held = self._held, []
        for msg in held:
            if msg["t"] > self._t_published:
                self._t_published = msg["t"]
                out.emit("nav", msg)
        if self.core.origin is not None:
            out.emit("nav_origin", self.origin_message(self._t_published, 0))

    # ---- the bus ------------------------------------------------------
    def on_bus(self, kind: str, msg: dict, alive: bool = True) -> Result:
        """A ``nav``, ``nav_origin`` or ``nav_claim`` heard on the bus (ours are ignored).

        alive: whether the sender's liveliness token is held (claims only).
        """
        res = Result()
        if kind == "nav_origin":
            if self.role != ACTIVE:
                self._other_origin = (msg["lat0"], msg["lon0"], msg["alt0"])
            return res
        if msg["source"] == self.source:
            return res
        if kind == "nav":
            self._other_nav = msg
            self._other_nav_heard_t = self._t_now
            return res
        if kind != "nav_claim":
            return res
        if msg["source"] not in SOURCES or not alive:
            self.counters["claims_ignored"] += 1
            res.drop(f"nav/claim from {msg['source']!r}: not a live navigator")
            return res
        phase = msg.get("phase", "claim")
        if phase == "release":
            if self.role == ADOPTED and self._t_cut is not None:
                t_last = msg.get("t_last")
                self._take_over(t_last if isinstance(t_last, float) else -math.inf, res)
            return res
        t_cut = msg.get("t_cut")
        if not isinstance(t_cut, float):
            t_cut = msg["t"]
        if self.role == ACTIVE:
            self._claimer = msg["source"]
            self._t_cut = t_cut
            if self._t_published >= t_cut:
                self._release(msg["src_ns"], res)
        return res

    def origin_message(self, t: float, src_ns: int) -> dict | None:
        """The ``nav_origin`` to (re)publish while active, or None."""
        if self.role != ACTIVE or self.core.origin is None:
            return None
        lat0, lon0, alt0 = self.core.origin
        return messages.make("nav_origin", t=t, src_ns=src_ns, lat0=lat0, lon0=lon0, alt0=alt0)

    def status(self) -> dict:
        """Counters for ``status`` (the role rides separately, as ``navigator_role``)."""
        return {f"handover_{k}": v for k, v in sorted(self.counters.items())}
