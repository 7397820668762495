"""The simulated sensor board and GPS receiver as a process.

::

    python -m services.sim --imu-link PATH --gps-link PATH
        [--scenario bench|rover|heli|random|spin|brake|magnets] [--seed N]
        [--imu-rate-hz HZ] [--gps-rate-hz HZ] [--duration-s S] [--loop | --no-loop]
        [--truth | --no-truth] [--draw-errors | --no-draw-errors]
        [--config FILE] [--router EP] [--vid ID]

Opens two pty pairs and symlinks ``--imu-link`` and ``--gps-link`` to their
slave devices (replacing existing symlinks atomically); acquisition opens
those paths like any serial port.  The IMU link carries the 31-byte frames
of interface section 5 at the IMU rate, the GPS link the receiver's
messages about each fix at the GPS rate (``gps_protocol``: NMEA GGA, RMC,
VTG, GSA; or UBX NAV-DOP and NAV-PVT; or both), paced by the host monotonic
clock as the receiver's UART sends them: the first byte ``gps_latency_s``
(0.05 s) after the fix, then one byte every 10 bits at ``gps_baud`` (4800),
each written on the first IMU tick after its transmission ended.

It is the ``sim`` service: status, liveliness and, unless ``--no-truth``,
the truth on ``ins/{vid}/truth/nav`` (kind truth_nav, 20 Hz:
pos_ned, vel_ned, q, roll, pitch, yaw, plus stationary, scenario and the
NED origin lat0, lon0, alt0) and ``ins/{vid}/truth/imu`` (kind truth_imu,
20 Hz: true acc, gyr, mag in body, plus the board's true acc_bias,
gyr_bias, mag_hard_iron, mag_soft_iron in force, mag_near, mag_earth_ned,
declination, inclination).  Truth ``t`` is the host monotonic time the
sample was scheduled for writing, so estimates can be scored live.

``--scenario random --seed N`` plays the seed's random scenario (vehicle,
place on Earth, motion and events: ``services.sim.compose``); with
``--draw-errors`` the board and receiver errors are drawn from the seed
across the datasheets' range too (``SensorErrors.draw``).

When the scenario ends the default is ``--loop``: it runs again from where
it ended (rotated about the vertical and moved, so nothing jumps);
``--no-loop`` holds the final state still.  The links stay open either way.

Config: table ``[sim]`` (``PlayerSettings``: scenario, seed, imu_rate_hz,
gps_rate_hz, duration_s, loop, truth, truth_rate_hz, gps_latency_s,
gps_baud, gps_protocol, draw_errors) with a sub-table ``[sim.errors]``
overriding any ``SensorErrors`` setting (ignored with ``draw_errors``), e.g.::

    [sim]
    scenario = "heli"
    [sim.errors]
    gyr_bias_limit_rad_s = [0.698, 0.698, 0.698]   # the datasheet's 40 deg/s
    clock_start_us = 4284967296                    # wraps after 10 s

Command-line flags override the config.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import threading
import traceback

from services.sim.player import Player, PlayerSettings, PtyLink
from services.sim.scenarios import ALL_SCENARIOS, make_truth
from shared import keys
from shared.config import ConfigError
from shared.runtime import Service, load_service_config, service_args


def parse_args(argv=None) -> argparse.Namespace:
    p = service_args("Simulated sensor board and GPS receiver on two ptys")
    p.add_argument("--imu-link", required=True, help="symlink to create for the IMU serial link")
    p.add_argument("--gps-link", required=True, help="symlink to create for the GPS serial link")
    p.add_argument("--scenario", choices=ALL_SCENARIOS)
    p.add_argument("--seed", type=int)
    p.add_argument("--imu-rate-hz", type=float)
    p.add_argument("--gps-rate-hz", type=float)
    p.add_argument("--duration-s", type=float)
    p.add_argument("--loop", action=argparse.BooleanOptionalAction, default=None)
    p.add_argument("--truth", action=argparse.BooleanOptionalAction, default=None)
    p.add_argument("--draw-errors", action=argparse.BooleanOptionalAction, default=None)
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    try:
        bus, settings = load_service_config(args, "sim", PlayerSettings)
        overrides = {name: getattr(args, name) for name in
                     ("scenario", "seed", "imu_rate_hz", "gps_rate_hz", "duration_s", "loop",
                      "truth", "draw_errors") if getattr(args, name) is not None}
        settings = dataclasses.replace(settings, **overrides)
        truth = make_truth(settings.scenario, settings.seed, settings.imu_rate_hz,
                           settings.duration_s)
        if not truth.stationary[-1]:
            raise ValueError(f"{settings.duration_s} s cuts the {settings.scenario} scenario "
                             "short of its final rest; the board can neither loop nor hold it")
    except (ConfigError, ValueError) as exc:
        sys.exit(f"sim: {exc}")

    service = Service("sim", bus)
    pubs = {"truth_nav": service.publisher(keys.truth(bus.vid, "nav"), "truth_nav"),
            "truth_imu": service.publisher(keys.truth(bus.vid, "imu"), "truth_imu")}
    links = []
    try:
        for path in (args.imu_link, args.gps_link):
            links.append(PtyLink(path))
    except OSError as exc:
        for link in links:
            link.close()
        service.close()
        sys.exit(f"sim: cannot create the link {path}: {exc.strerror}")
    imu_link, gps_link = links

    def on_truth(kind: str, msg: dict):
        service.post(pubs[kind].put, msg)

    player = Player(truth, settings, imu_link, gps_link, on_truth)
    last_dropped = [0]

    def report_links():
        dropped = imu_link.dropped + gps_link.dropped
        if dropped > last_dropped[0]:
            service.count_dropped("link buffer full (nobody reading)", dropped - last_dropped[0])
            last_dropped[0] = dropped

    def play():
        try:
            player.run()
        except Exception as exc:  # noqa: BLE001 - report, then stop the service
            traceback.print_exc()
            service.post(service.count_error, f"writer died: {type(exc).__name__}: {exc}")
            service.post(service.stop)

    service.every(1.0, report_links)
    writer = threading.Thread(target=play, name="sim-writer", daemon=True)
    print(f"sim: {settings.scenario} imu {imu_link.device} -> {args.imu_link}, "
          f"gps {gps_link.device} -> {args.gps_link}", flush=True)
    writer.start()
    try:
        service.run()
    finally:
        player.stop()
        writer.join(timeout=5.0)
        imu_link.close()
        gps_link.close()


if __name__ == "__main__":
    main()
