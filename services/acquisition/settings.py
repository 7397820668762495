"""Settings of the acquisition service (TOML table ``[acquisition]``).

Example::

    [acquisition]
    imu_port = "/dev/ttyUSB0"      # or any pyserial URL: "socket://10.0.0.2:5000"
    imu_baud = 57600
    gps_port = "/dev/ttyUSB1"
    gps_baud = 4800
    gps_protocol = "nmea"          # "ubx" for a u-blox speaking UBX, "auto" for both mixed
    gps_latency_s = 0.0            # the receiver's own output latency, if known

    [acquisition.scales]           # interface section 5 defaults when omitted
    gyr_rad_s_per_count = [0.0012141, 0.0012141, 0.0012141]
    acc_axis_map = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]

    [acquisition.clock]
    block_s = 0.5

    [acquisition.gps_clock]        # the fix-time mapping (shared.clock.GpsClockSettings)
    block_s = 4.0

``--imu-port``, ``--gps-port``, ``--imu-baud``, ``--gps-baud`` and
``--gps-protocol`` override the file.
"""

from __future__ import annotations

from dataclasses import dataclass

from services.acquisition.core_port import PROTOCOLS
from shared.board import SensorScales
from shared.clock import ClockSettings, GpsClockSettings


@dataclass(frozen=True)
class AcquisitionSettings:
    """imu_port, gps_port: device path or pyserial URL; None leaves that link out.

    imu_baud, gps_baud: 8N1 at this rate (seed: XBee at 57600, LS20031 at 4800).
    gps_protocol: "nmea" (interface section 6), "ubx" (u-blox binary) or
        "auto" (both on one link, as u-blox receivers mix them); see
        ``core_port``.
    gps_uart: the GPS bytes come through a UART at ``gps_baud`` (a USB-serial
        adapter included), so a message's first byte arrived its length
        before its last; false for a receiver on native USB or a network
        link, where the baud rate paces nothing.
    gps_latency_s: the receiver's output latency, from its fix to the first
        byte it sends about it, s; 0 when unknown (``gps.t`` is then late by it).
    reconnect_period_s: retry period while a port is gone or cannot be opened.
    scales: SI per count and sensor-to-body axis maps of the three sensors.
    clock: MCU-to-host clock mapping.
    gps_clock: receiver-fix-time-to-host clock mapping.
    """

    imu_port: str | None = None
    imu_baud: int = 57600
    gps_port: str | None = None
    gps_baud: int = 4800
    gps_protocol: str = "nmea"
    gps_uart: bool = True
    gps_latency_s: float = 0.0
    reconnect_period_s: float = 0.5
    scales: SensorScales = SensorScales()
    clock: ClockSettings = ClockSettings()
    gps_clock: GpsClockSettings = GpsClockSettings()

    def __post_init__(self):
        if self.imu_baud <= 0 or self.gps_baud <= 0:
            raise ValueError("baud rates must be > 0")
        if self.gps_protocol not in PROTOCOLS:
            raise ValueError(f"gps_protocol must be one of {', '.join(PROTOCOLS)}, "
                             f"not {self.gps_protocol!r}")
        if self.gps_latency_s < 0:
            raise ValueError("gps_latency_s must be >= 0")
        if self.reconnect_period_s <= 0:
            raise ValueError("reconnect_period_s must be > 0")
        s = self.scales
        for name in ("acc_axis_map", "gyr_axis_map", "mag_axis_map"):
            m = getattr(s, name)
            if len(m) != 3 or any(len(row) != 3 for row in m):
                raise ValueError(f"scales.{name} must be 3x3")
