"""GPS-aided smoother service.

``python -m services.smoother [--standby] --config F --router EP --vid ID``

Thin shell around ``services.smoother.core.SmootherCore``: subscribes to
imu and gps (FIFO) and attitude and heading (latest value), feeds the core
from the service loop, publishes ``nav`` (source "smoother") and
``nav/origin`` through ``shared.navigator.NavigatorOutput`` and every GPS
decision on ``diag/smoother``; the core's counters ride along in
``status/smoother`` (field ``counters``, a project extension).

Started active, the origin is the configured one or the first good fix.
With ``--standby`` it listens silently, adopts the active navigator's origin
as soon as it hears it (so ``pos_ned`` stays continuous), initialises on
the next good fix and claims ``nav``.
"""

from __future__ import annotations

from services.smoother.core import SOURCE, Outputs, SmootherCore
from services.smoother.settings import SmootherSettings
from shared import keys
from shared.navigator import NavigatorOutput
from shared.ordering import AidingQueue
from shared.runtime import BusSettings, Service, load_service_config, service_args

NAME = "smoother"


class SmootherService(Service):
    """The service runtime with the core's counters in its status."""

    def __init__(self, bus: BusSettings, core: SmootherCore):
        self.core = core
        super().__init__(NAME, bus)

    def status_message(self) -> dict:
        return super().status_message() | {"counters": dict(self.core.counters)}


class SmootherShell:
    """Wires the core to the bus."""

    def __init__(self, service: SmootherService, standby: bool):
        self.service = service
        self.core = service.core
        self.nav = NavigatorOutput(service, SOURCE, standby)
        vid = service.vid
        self._diag = service.publisher(keys.diag(vid, NAME), "diag")
        # GPS, attitude and heading enter at points fixed by time stamps, not by
        # arrival (shared.ordering): a replay at any speed gives the same nav.
        self._aiding = AidingQueue()
        service.subscribe(keys.imu(vid), "imu", self._on_imu)
        service.subscribe(keys.gps(vid), "gps", lambda m: self._aiding.push(m, self._on_gps))
        service.subscribe(keys.attitude(vid), "attitude",
                          lambda m: self._aiding.push(m, self.core.on_attitude))
        service.subscribe(keys.heading(vid), "heading",
                          lambda m: self._aiding.push(m, self.core.on_heading))

    def _on_imu(self, msg: dict):
        self._aiding.release(msg["t"])
        self._handle(self.core.on_imu(msg))

    def _on_gps(self, msg: dict):
        if self.core.wait_for_origin and not self.nav.waiting_for_other() \
                and self.nav.last_active_nav is None:
            self.core.wait_for_origin = False  # no other navigator: origin from our own fix
        adopted = self.nav.adopted_origin
        if not self.core.initialised and adopted is not None and adopted != self.core.origin:
            self.core.set_origin(*adopted)
        self._handle(self.core.on_gps(msg))

    def _handle(self, out: Outputs):
        for reason in out.dropped:
            self.service.count_dropped(reason)
        for msg in out.diag:
            self._diag.put(msg)
        if out.initialised:
            t, src_ns = (out.nav["t"], out.nav["src_ns"]) if out.nav else (out.diag[-1]["t"],
                                                                            out.diag[-1]["src_ns"])
            self.nav.ready(t, src_ns)
            self.nav.set_origin(t, src_ns, *self.core.origin)
        if out.nav is not None:
            self.nav.publish(out.nav)


def main(argv=None):
    p = service_args("GPS-aided smoother navigator (source smoother)")
    p.add_argument("--standby", action="store_true",
                   help="start silent, adopt the active navigator's origin, take over when ready")
    args = p.parse_args(argv)
    bus, settings = load_service_config(args, NAME, SmootherSettings)
    core = SmootherCore(settings, wait_for_origin=args.standby)
    service = SmootherService(bus, core)
    SmootherShell(service, args.standby)
    service.run()


if __name__ == "__main__":
    main()
