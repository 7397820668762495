"""Dead-reckoning service: ``python -m services.dr [--standby] --config F --router EP --vid ID``.

Thin shell around ``services.dr.core.DrCore``: subscribes to imu, attitude,
gps and odom, feeds the core from the service loop, publishes ``nav`` and
``nav/origin`` through ``shared.navigator.NavigatorOutput`` and one diag
record per correction step on ``diag/dr``.

With ``--standby`` it runs silent; once the active navigator is publishing
(its origin and latest nav are known) and the core is integrating, it
adopts that origin, continues from that nav and claims the key, so
``deploy/swap nav dr`` leaves no jump and no gap.
"""

from __future__ import annotations

from services.dr.core import SOURCE, DrCore, DrResult
from services.dr.settings import DrSettings
from shared import keys
from shared.navigator import NavigatorOutput
from shared.ordering import AidingQueue, SeqPairer
from shared.runtime import Service, load_service_config, service_args

NAME = "dr"


class DrShell:
    """Wires the core to the bus."""

    def __init__(self, service: Service, settings: DrSettings, standby: bool):
        self.service = service
        self.core = DrCore(settings)
        self.nav = NavigatorOutput(service, SOURCE, standby)
        vid = service.vid
        self._diag = service.publisher(keys.diag(vid, NAME), "diag")
        # Inputs reach the core in an order fixed by seq and t, never by
        # arrival (shared.ordering): a replay at any speed gives the same nav.
        self._pairs = SeqPairer()
        self._aiding = AidingQueue()
        on_gps = lambda m: self._handle(self.core.on_gps(m))  # noqa: E731
        on_odom = lambda m: self._handle(self.core.on_odom(m))  # noqa: E731
        service.subscribe(keys.imu(vid), "imu", lambda m: self._step(self._pairs.add_imu(m)))
        service.subscribe(keys.attitude(vid), "attitude",
                          lambda m: self._step(self._pairs.add_derived(m)))
        service.subscribe(keys.gps(vid), "gps", lambda m: self._aiding.push(m, on_gps))
        service.subscribe(keys.odometry(vid), "odom", lambda m: self._aiding.push(m, on_odom))

    def _step(self, pairs: list):
        for imu, attitude in pairs:
            self._aiding.release(imu["t"])
            self._handle(self.core.on_imu(imu))
            if attitude is not None:
                self._handle(self.core.on_attitude(attitude))

    def _handle(self, res: DrResult):
        for reason in res.dropped:
            self.service.count_dropped(reason)
        for kind, msg in res.out:
            if kind == "nav":
                self.nav.publish(self._take_over_if_due(msg))
            elif kind == "nav_origin":
                self.nav.set_origin(msg["t"], msg["src_ns"], msg["lat0"], msg["lon0"],
                                    msg["alt0"])
            else:
                self._diag.put(msg)

    def _take_over_if_due(self, msg: dict) -> dict:
        """In standby: adopt the active navigator's origin and state, then claim.

        Returns the nav message to publish (rebuilt from the adopted state at
        the moment of the takeover).
        """
        nav = self.nav
        if nav.active or nav.silenced:
            return msg
        if nav.adopted_origin is None or nav.last_active_nav is None:
            if nav.last_active_nav is None and not nav.waiting_for_other():
                nav.ready(msg["t"], msg["src_ns"])  # no other navigator: start on our own
            return msg
        if abs(msg["t"] - nav.last_active_nav["t"]) > self.core.settings.max_obs_lag_s:
            return msg  # too old to continue from (or not on our timeline yet): wait

        self.core.adopt(nav.adopted_origin, nav.last_active_nav)
        nav.set_origin(msg["t"], msg["src_ns"], *nav.adopted_origin)
        nav.ready(msg["t"], msg["src_ns"])
        return self.core.nav_message(msg["t"], msg["src_ns"])


def main(argv=None):
    p = service_args("Dead-reckoning navigator (source dr)")
    p.add_argument("--standby", action="store_true",
                   help="start silent; take over nav from the active navigator when ready")
    args = p.parse_args(argv)
    bus, settings = load_service_config(args, NAME, DrSettings)
    service = Service(NAME, bus)
    DrShell(service, settings, args.standby)
    service.run()


if __name__ == "__main__":
    main()
