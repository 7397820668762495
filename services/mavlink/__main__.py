"""MAVLink input service: a flight controller's stream in, ``imu`` and ``gps`` out.

    python -m services.mavlink [--connection STRING] [--baud N] \\
        --config FILE --router EP --vid ID

The link thread (``link.MavlinkLink``) posts each packet, stamped with
``time.monotonic_ns()``, to the service loop; the loop runs the pure core
(``core.MavlinkCore``) and publishes on the keys acquisition would
(``ins/{vid}/imu``, ``ins/{vid}/gps``), so every estimator runs unchanged on
the controller's sensors.  Status: ``rx`` counts packets that decoded,
``dropped`` the packets lost to gaps in the controller's sequence numbers,
``errors``/``last_error`` packets with a bad CRC, runs of line noise,
messages beyond ``shared.limits`` and connection outages; the extension
map ``counters`` gives imu, gps, repeats, ignored and rejected.
"""

from __future__ import annotations

import dataclasses

from services.mavlink.core import MavlinkCore, Packet
from services.mavlink.link import MavlinkLink
from services.mavlink.settings import MavlinkSettings
from shared import keys
from shared.config import load_toml
from shared.limits import Limits
from shared.profile import service_config
from shared.runtime import Service, service_args

NAME = "mavlink"


class MavlinkInput:
    """The shell: the link, the core and the publishers of one service."""

    def __init__(self, service: Service, settings: MavlinkSettings, limits: Limits):
        self.service = service
        self.core = MavlinkCore(settings, limits)
        self.pubs = {kind: service.publisher(keys.of_kind(service.vid, kind), kind)
                     for kind in ("imu", "gps")}
        self.link = MavlinkLink(settings, on_packet=lambda p: service.post(self.on_packet, p),
                                on_event=lambda reason: service.post(self.on_event, reason))
        service.add_status(self.status_counters)

    def on_packet(self, packet: Packet):
        result = self.core.feed(packet)
        if packet.kind != "BAD_DATA":
            self.service.rx += 1
        for reason in result.errors:
            self.service.count_error(f"mavlink: {reason}")
        if result.lost:
            self.service.count_dropped("mavlink packets lost (sequence gap)", result.lost)
        for kind, msg in result.messages:
            self.pubs[kind].put(msg)
        self.link.imu_flowing = self.core.counts.imu > 0

    def on_event(self, reason: str | None):
        if reason is not None:
            self.service.count_error(reason)

    def status_counters(self) -> dict:
        c = self.core.counts
        return {"counters": {"imu": c.imu, "gps": c.gps, "repeats": c.repeats,
                             "ignored": c.ignored, "rejected": sum(c.rejected.values())},
                "imu_message": self.core.imu_message}

    def run(self):
        self.link.start()
        try:
            self.service.run()
        finally:
            self.link.stop()


def main():
    p = service_args("MAVLink input: a flight controller's IMU and GPS onto the bus")
    p.add_argument("--connection", help="pymavlink connection string (default udpin:0.0.0.0:14550)")
    p.add_argument("--baud", type=int, help="serial baud rate (default 115200)")
    args = p.parse_args()
    config = service_config(load_toml(args.config), NAME, MavlinkSettings,
                            {k: v for k, v in (("router", args.router), ("vid", args.vid)) if v})
    overrides = {k: v for k, v in (("connection", args.connection), ("baud", args.baud))
                 if v is not None}
    settings = dataclasses.replace(config.settings, **overrides)
    MavlinkInput(Service(NAME, config.bus), settings, config.limits).run()


if __name__ == "__main__":
    main()
