"""Shell of the attitude service: bus in, core, bus out.

``python -m services.attitude --config FILE --router EP --vid ID [--mode MODE]``
"""

from __future__ import annotations

import dataclasses

from shared import keys
from shared.ordering import AidingQueue
from shared.runtime import Service, load_service_config, service_args

from .core import SampleRejected, make_core
from .settings import AttitudeSettings

SERVICE = "attitude"


class AttitudeShell:
    """Feeds the core from the bus and publishes what it returns."""

    def __init__(self, service: Service, settings: AttitudeSettings):
        self.service = service
        self.core = make_core(settings)
        vid = service.vid
        self._att = service.publisher(keys.attitude(vid), "attitude")
        self._diag = service.publisher(keys.diag(vid, SERVICE), "diag")
        # Velocity aiding enters at a point fixed by time stamps, not by arrival
        # (shared.ordering), so a replay at any speed gives the same attitude.
        self._aiding = AidingQueue()
        service.subscribe(keys.imu(vid), "imu", self.on_imu)
        if settings.mode == "eskf":
            service.subscribe(keys.gps(vid), "gps",
                              lambda m: self._aiding.push(m, self.core.on_gps))
            service.subscribe(keys.nav(vid), "nav", self.on_nav)
        if settings.mode == "eskf" and settings.heading_aiding:
            service.subscribe(keys.heading(vid), "heading",
                              lambda m: self._aiding.push(m, self.on_heading))

    def on_heading(self, msg: dict):
        diag = self.core.on_heading(msg)
        if diag is not None:
            self._diag.put(diag)

    def on_nav(self, msg: dict):
        if msg["source"] == "smoother":  # dead reckoning's velocity drifts too fast to help
            self._aiding.push(msg, self.core.on_nav)

    def on_imu(self, msg: dict):
        self._aiding.release(msg["t"])
        try:
            att, diag = self.core.on_imu(msg)
        except SampleRejected as exc:
            self.service.count_dropped(str(exc))
            return
        self._att.put(att)
        if diag is not None:
            self._diag.put(diag)


def main():
    parser = service_args("Attitude: quaternion ESKF (default) or the thesis's EKF")
    parser.add_argument("--mode", choices=("eskf", "seed"), help="override [attitude] mode")
    args = parser.parse_args()
    bus, settings = load_service_config(args, SERVICE, AttitudeSettings)
    if args.mode:
        settings = dataclasses.replace(settings, mode=args.mode)
    service = Service(SERVICE, bus)
    AttitudeShell(service, settings)
    service.run()


if __name__ == "__main__":
    main()
