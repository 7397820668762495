"""Settings of the MAVLink input service (TOML table ``[mavlink]``).

Example::

    [mavlink]
    connection = "udpin:0.0.0.0:14550"   # or "/dev/ttyACM0", "tcp:192.168.1.5:5760"
    baud = 921600                        # serial connections only
    imu_message = "auto"                 # HIGHRES_IMU, else SCALED_IMU, else RAW_IMU
    imu_rate_hz = 200.0                  # asked of the flight controller

``--connection`` overrides the file (``deploy/up mavlink --mavlink ...``).
"""

from __future__ import annotations

from dataclasses import dataclass

from shared import G0_M_S2
from shared.clock import ClockSettings

IMU_MESSAGES = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")
GPS_MESSAGES = ("GPS_RAW_INT", "GPS2_RAW")


@dataclass(frozen=True)
class MavlinkSettings:
    """connection: any pymavlink connection string: ``udpin:HOST:PORT`` (listen),
        ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, a serial device path.
    baud: the serial rate (ignored by network connections).
    system_id: the flight controller's MAVLink system id; 0 takes the first
        system that sends an IMU message (a GCS on the same link is ignored).
    imu_message: "auto" (the best the controller sends: HIGHRES_IMU, else
        SCALED_IMU, else RAW_IMU) or one of them.
    imu_id: which IMU of the controller (HIGHRES_IMU's and RAW_IMU's ``id``).
    gps_message: "GPS_RAW_INT" (the first receiver) or "GPS2_RAW".
    raw_acc_m_s2_per_count, raw_gyr_rad_s_per_count, raw_mag_uT_per_count:
        RAW_IMU's scales (no standard: ArduPilot sends mG, mrad/s, mgauss,
        the defaults).
    request_rates: ask the controller for ``imu_rate_hz`` of the IMU message
        and ``gps_rate_hz`` of the GPS message (MAV_CMD_SET_MESSAGE_INTERVAL)
        when its heartbeat is seen, again every ``request_period_s`` while
        the IMU message does not come.
    heartbeat_period_s: our own HEARTBEAT (an onboard computer); 0: silent.
    reconnect_period_s: retry period while the connection is gone.
    clock: the controller's boot clock onto the host timeline.
    """

    connection: str = "udpin:0.0.0.0:14550"
    baud: int = 115200
    system_id: int = 0
    imu_message: str = "auto"
    imu_id: int = 0
    gps_message: str = "GPS_RAW_INT"
    raw_acc_m_s2_per_count: float = G0_M_S2 * 1e-3
    raw_gyr_rad_s_per_count: float = 1e-3
    raw_mag_uT_per_count: float = 0.1
    request_rates: bool = True
    imu_rate_hz: float = 200.0
    gps_rate_hz: float = 5.0
    request_period_s: float = 5.0
    heartbeat_period_s: float = 1.0
    reconnect_period_s: float = 1.0
    clock: ClockSettings = ClockSettings()

    def __post_init__(self):
        if self.imu_message not in ("auto",) + IMU_MESSAGES:
            raise ValueError(f"imu_message must be auto or one of {', '.join(IMU_MESSAGES)}")
        if self.gps_message not in GPS_MESSAGES:
            raise ValueError(f"gps_message must be one of {', '.join(GPS_MESSAGES)}")
        if self.baud <= 0 or not 0 <= self.system_id <= 255:
            raise ValueError("baud must be > 0 and system_id in 0..255")
        for name in ("imu_rate_hz", "gps_rate_hz", "request_period_s", "reconnect_period_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0")
        if self.heartbeat_period_s < 0:
            raise ValueError("heartbeat_period_s must be >= 0")
