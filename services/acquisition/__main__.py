"""Acquisition service: serial IMU frames and NMEA/UBX in, ``imu``, ``imu/raw``, ``gps`` out.

    python -m services.acquisition --imu-port URL --gps-port URL \\
        [--imu-baud N --gps-baud N --gps-protocol nmea|ubx|auto] \\
        --config FILE --router EP --vid ID

Each link has a reader thread (``link.SerialLink``) that posts the bytes it
reads, stamped with ``time.monotonic_ns()``, to the service loop; the loop
runs the pure cores (frame parser, clock mapping, the GPS port) and
publishes.  Status: ``rx`` counts valid frames, sentences and UBX frames,
``dropped`` the frames lost to sequence gaps, ``errors``/``last_error``
rejected frames (bad CRC, bad length, unknown type), rejected GPS input
(bad checksum, bad fields, bad UBX frames, garbage, implausible fixes, a
jump of the receiver's clock) and port outages (one per outage).
"""

from __future__ import annotations

import dataclasses

from services.acquisition.core_imu import FrameParser, imu_messages
from services.acquisition.core_port import PROTOCOLS, GpsPort
from services.acquisition.link import SerialLink
from services.acquisition.settings import AcquisitionSettings
from shared import keys
from shared.clock import ClockMapper
from shared.config import load_toml
from shared.limits import Limits
from shared.profile import service_config
from shared.runtime import Service, service_args

NAME = "acquisition"


class Acquisition:
    """The shell: links, cores and publishers of one service."""

    def __init__(self, service: Service, settings: AcquisitionSettings,
                 limits: Limits | None = None):
        self.service = service
        self.settings = settings
        self.links: list[SerialLink] = []
        if settings.imu_port is not None:
            self.parser = FrameParser()
            self.clock = ClockMapper(settings.clock)
            self.pub_raw = service.publisher(keys.imu_raw(service.vid), "imu_raw")
            self.pub_imu = service.publisher(keys.imu(service.vid), "imu")
            self.links.append(self._link("imu", settings.imu_port, settings.imu_baud,
                                         self.on_imu_bytes, self.parser))
        if settings.gps_port is not None:
            self.gps = GpsPort(settings.gps_protocol, settings.gps_baud, settings.gps_uart,
                               settings.gps_latency_s, settings.gps_clock, limits)
            self.pub_gps = service.publisher(keys.gps(service.vid), "gps")
            self.links.append(self._link("gps", settings.gps_port, settings.gps_baud,
                                         self.on_gps_bytes, self.gps))

    def _link(self, name, url, baud, on_bytes, stream) -> SerialLink:
        post = self.service.post
        return SerialLink(name, url, baud, self.settings.reconnect_period_s,
                          on_bytes=lambda data, src_ns: post(on_bytes, data, src_ns),
                          on_event=lambda reason: post(self.on_link_event, reason, stream))

    def on_link_event(self, reason: str | None, stream):
        stream.reset_stream()  # bytes from before and after an outage do not join
        if reason is not None:
            self.service.count_error(reason)

    def on_imu_bytes(self, data: bytes, src_ns: int):
        result = self.parser.feed(data)
        for reason, n in result.rejected.items():
            for _ in range(n):
                self.service.count_error(f"imu frame: {reason}")
        if result.missing:
            self.service.count_dropped("imu frames lost (sequence gap)", result.missing)
        if result.restarts:
            self.service.count_error("imu sequence restarted (board reset?)")
        arrival_s = src_ns * 1e-9
        scales = self.settings.scales
        for frame in result.frames:
            self.service.rx += 1
            t = self.clock.map(frame.t_us, arrival_s)
            raw, imu = imu_messages(frame, t, src_ns, scales)
            self.pub_imu.put(imu)
            self.pub_raw.put(raw)

    def on_gps_bytes(self, data: bytes, src_ns: int):
        result = self.gps.feed(data, src_ns)
        for reason in result.errors:
            self.service.count_error(f"gps: {reason}")
        self.service.rx += result.used
        for msg in result.messages:
            self.pub_gps.put(msg)

    def run(self):
        for link in self.links:
            link.start()
        try:
            self.service.run()
        finally:
            for link in self.links:
                link.stop()


def main():
    p = service_args("Acquisition: serial IMU board and NMEA GPS onto the bus")
    p.add_argument("--imu-port", help="IMU device path or pyserial URL")
    p.add_argument("--gps-port", help="GPS device path or pyserial URL")
    p.add_argument("--imu-baud", type=int, help="IMU baud rate (default 57600)")
    p.add_argument("--gps-baud", type=int, help="GPS baud rate (default 4800)")
    p.add_argument("--gps-protocol", choices=PROTOCOLS, help="GPS protocol (default nmea)")
    args = p.parse_args()
    config = service_config(load_toml(args.config), NAME, AcquisitionSettings,
                            {k: v for k, v in (("router", args.router), ("vid", args.vid)) if v})
    bus, settings = config.bus, config.settings
    overrides = {k: v for k, v in (("imu_port", args.imu_port), ("gps_port", args.gps_port),
                                   ("imu_baud", args.imu_baud), ("gps_baud", args.gps_baud),
                                   ("gps_protocol", args.gps_protocol))
                 if v is not None}
    settings = dataclasses.replace(settings, **overrides)
    if settings.imu_port is None and settings.gps_port is None:
        p.error("no port: give --imu-port and/or --gps-port (or set them in [acquisition])")
    Acquisition(Service(NAME, bus), settings, config.limits).run()


if __name__ == "__main__":
    main()
