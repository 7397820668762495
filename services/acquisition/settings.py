"""Settings of the acquisition service (TOML table ``[acquisition]``).

Example::

    [acquisition]
    imu_port = "/dev/ttyUSB0"      # or any pyserial URL: "socket://10.0.0.2:5000"
    imu_baud = 57600
    gps_port = "/dev/ttyUSB1"
    gps_baud = 4800

    [acquisition.scales]           # interface section 5 defaults when omitted
    gyr_rad_s_per_count = [0.0012141, 0.0012141, 0.0012141]
    acc_axis_map = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]

    [acquisition.clock]
    block_s = 0.5

``--imu-port``, ``--gps-port``, ``--imu-baud`` and ``--gps-baud`` override
the file.
"""

from __future__ import annotations

from dataclasses import dataclass

from services.acquisition.core_clock import ClockSettings
from shared.board import SensorScales


@dataclass(frozen=True)
class AcquisitionSettings:
    """imu_port, gps_port: device path or pyserial URL; None leaves that link out.

    imu_baud, gps_baud: 8N1 at this rate (seed: XBee at 57600, LS20031 at 4800).
    reconnect_period_s: retry period while a port is gone or cannot be opened.
    scales: SI per count and sensor-to-body axis maps of the three sensors.
    clock: MCU-to-host clock mapping.
    """

    imu_port: str | None = None
    imu_baud: int = 57600
    gps_port: str | None = None
    gps_baud: int = 4800
    reconnect_period_s: float = 0.5
    scales: SensorScales = SensorScales()
    clock: ClockSettings = ClockSettings()

    def __post_init__(self):
        if self.imu_baud <= 0 or self.gps_baud <= 0:
            raise ValueError("baud rates must be > 0")
        if self.reconnect_period_s <= 0:
            raise ValueError("reconnect_period_s must be > 0")
        s = self.scales
        for name in ("acc_axis_map", "gyr_axis_map", "mag_axis_map"):
            m = getattr(s, name)
            if len(m) != 3 or any(len(row) != 3 for row in m):
                raise ValueError(f"scales.{name} must be 3x3")
