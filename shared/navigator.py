"""Navigator handover: exactly one navigator publishes ``ins/{vid}/nav``.

Both navigators (dead reckoning, source "dr", and the GPS-aided smoother,
source "smoother") wrap their core in a ``NavigatorOutput``.  A navigator
started with ``standby=True`` runs, listens and warms up without publishing;
when its core is ready it calls ``ready()``, which puts a claim on
``ins/{vid}/nav/claim`` and starts publishing.  The navigator that was
active sees the claim and falls silent the moment the new one speaks, so
subscribers of ``nav`` see no gap and no double publisher; ``deploy/swap``
then stops the silent process.

The origin of the NED frame is shared across a swap: a standby navigator
adopts the origin the active one publishes (``adopted_origin``), so
``pos_ned`` stays continuous for every subscriber.  The active navigator
re-publishes its origin once a second so late subscribers get it.

A standby navigator that hears no other navigator within ``alone_after_s``
of first asking (when its core first has something to publish) is the
only one: it then starts on its own (origin from its own first fix) and
claims when ready.  A navigator silenced by another's
claim stays silent: only a new process may claim again.
"""

from __future__ import annotations

import time

from shared import keys, messages
from shared.runtime import Service


class NavigatorOutput:
    """Publishes nav and nav/origin for one navigator while it is active.

    Parameters
    ----------
    service : Service
        The navigator's service runtime.
    source : str
        "dr" or "smoother": the ``source`` field of every nav message.
    standby : bool
        Start silent and take over on ``ready()``.
    alone_after_s : float
        How long a standby navigator waits to hear another one before it
        starts on its own.
    """

    def __init__(self, service: Service, source: str, standby: bool, alone_after_s: float = 3.0):
        self.service = service
        self.source = source
        self.active = not standby
        self.silenced = False
        self.alone_after_s = alone_after_s
        self._waiting_since_s: float | None = None
        self.origin: tuple[float, float, float] | None = None
        self.adopted_origin: tuple[float, float, float] | None = None
        self.last_active_nav: dict | None = None  # latest nav of the other navigator
        vid = service.vid
        self._nav = service.publisher(keys.nav(vid), "nav")
        self._origin = service.publisher(keys.nav_origin(vid), "nav_origin", sensor_stream=False)
        self._claim = service.publisher(keys.nav_claim(vid), "nav_claim", sensor_stream=False)
        service.subscribe(keys.nav_claim(vid), "nav_claim", self._on_claim)
        service.subscribe(keys.nav_origin(vid), "nav_origin", self._on_origin, latest=True)
        service.subscribe(keys.nav(vid), "nav", self._on_nav, latest=True)
        service.every(1.0, self._republish_origin)

    def _on_claim(self, msg: dict):
        if msg["source"] != self.source and self.active:
            self.active = False
            self.silenced = True

    def waiting_for_other(self) -> bool:
        """True while in standby, no other navigator heard, and within ``alone_after_s``
        of the first time this was asked."""
        if self.active or self.last_active_nav is not None:
            return False
        now_s = time.monotonic()
        if self._waiting_since_s is None:
            self._waiting_since_s = now_s
        return now_s - self._waiting_since_s < self.alone_after_s

    def _on_origin(self, msg: dict):
        if not self.active:
            self.adopted_origin = (msg["lat0"], msg["lon0"], msg["alt0"])

    def _on_nav(self, msg: dict):
        if msg["source"] != self.source:
            self.last_active_nav = msg

    def ready(self, t: float, src_ns: int):
        """The core is initialised: claim the nav key if in standby (never once silenced)."""
        if not self.active and not self.silenced:
            self._claim.put(messages.make("nav_claim", t=t, src_ns=src_ns, source=self.source))
            self.active = True

    def set_origin(self, t: float, src_ns: int, lat0_deg: float, lon0_deg: float, alt0_m: float):
        self.origin = (lat0_deg, lon0_deg, alt0_m)
        self._origin_t = (t, src_ns)
        self._republish_origin()

    def _republish_origin(self):
        if self.active and self.origin is not None:
            t, src_ns = self._origin_t
            lat0, lon0, alt0 = self.origin
            self._origin.put(messages.make("nav_origin", t=t, src_ns=src_ns, lat0=lat0,
                                           lon0=lon0, alt0=alt0))

    def publish(self, nav_msg: dict) -> bool:
        """Publish a nav message if this navigator is the active one."""
        if not self.active:
            return False
        return self._nav.put(nav_msg)
