"""The flight controller's MAVLink connection on a reader thread.

The only module of the service that imports pymavlink.  Any pymavlink
connection string works (``mavutil.mavlink_connection``): ``udpin:HOST:PORT``
listens for the controller's datagrams, ``udpout:HOST:PORT`` and
``tcp:HOST:PORT`` connect, a device path is a serial port at ``baud``.
MAVLink 2 and 1 are both parsed (the ``all`` dialect, so that no known
message of ArduPilot's or PX4's reads as noise); pymavlink's robust parsing
hands what does not decode on as BAD_DATA.

The thread stamps each packet with ``time.monotonic_ns()`` as it comes out of
the parser and hands it to ``on_packet`` (which posts it to the service
loop; the thread never touches Zenoh).  It also writes, on the same thread:
a HEARTBEAT every ``heartbeat_period_s`` (an onboard computer), and, when
``request_rates``, MAV_CMD_SET_MESSAGE_INTERVAL for the IMU and GPS
messages at the first heartbeat of the controller and every
``request_period_s`` until ``imu_flowing`` is set (``_request``).  When the connection
fails or cannot be opened it reports ``on_event(reason)`` once per outage,
closes it and retries every ``reconnect_period_s``, then reports
``on_event(None)``.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's MAVLink 2 parser (it reads 1 too)

from pymavlink import mavutil  # noqa: E402 - after choosing the protocol version

from services.mavlink.core import Packet  # noqa: E402
from services.mavlink.settings import MavlinkSettings  # noqa: E402

SOURCE_SYSTEM = 255
SOURCE_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
_RECV_TIMEOUT_S = 0.1  # bounds how long stop() waits


class MavlinkLink:
    """A reader thread on one pymavlink connection (module docstring)."""

    def __init__(self, settings: MavlinkSettings, on_packet: Callable[[Packet], None],
                 on_event: Callable[[str | None], None]):
        self.settings = settings
        self.imu_flowing = False  # set by the service loop once the IMU message comes
        self._on_packet = on_packet
        self._on_event = on_event
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mavlink", daemon=True)

    def start(self):
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=2.0)

    def _open(self):
        s = self.settings
        return mavutil.mavlink_connection(
            s.connection, baud=s.baud, source_system=SOURCE_SYSTEM,
            source_component=SOURCE_COMPONENT, dialect="all", robust_parsing=True)

    def _run(self):
        in_outage = False
        while not self._stop.is_set():
            try:
                conn = self._open()
            except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds
                if not in_outage:
                    in_outage = True
                    self._on_event(f"mavlink {self.settings.connection} cannot be opened: {exc}")
                self._stop.wait(self.settings.reconnect_period_s)
                continue
            if in_outage:
                in_outage = False
                self._on_event(None)
            try:
                self._read(conn)
            except Exception as exc:  # noqa: BLE001 - a serial port gone, a socket error
                in_outage = True
                self._on_event(f"mavlink {self.settings.connection} lost: {exc}")
            finally:
                conn.close()
            self._stop.wait(self.settings.reconnect_period_s)

    def _read(self, conn):
        s = self.settings
        next_beat = time.monotonic()
        next_request = None  # due once the controller's heartbeat is seen
        target, attempts = None, 0
        while not self._stop.is_set():
            msg = conn.recv_match(blocking=True, timeout=_RECV_TIMEOUT_S)
            now_s = time.monotonic()
            if msg is not None:
                arrival_ns = time.monotonic_ns()
                kind = msg.get_type()
                if kind == "BAD_DATA":
                    self._on_packet(Packet(kind, {"reason": getattr(msg, "reason", "")}, 0, 0,
                                           0, arrival_ns))
                else:
                    self._on_packet(Packet(kind, msg.to_dict(), msg.get_srcSystem(),
                                           msg.get_srcComponent(), msg.get_seq(), arrival_ns))
                    if (kind == "HEARTBEAT" and target is None
                            and msg.autopilot != mavutil.mavlink.MAV_AUTOPILOT_INVALID
                            and (not s.system_id or msg.get_srcSystem() == s.system_id)):
                        target = (msg.get_srcSystem(), msg.get_srcComponent())
                        next_request = now_s
            if s.heartbeat_period_s and now_s >= next_beat:
                conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                        mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_beat = now_s + s.heartbeat_period_s
            if (s.request_rates and next_request is not None and now_s >= next_request
                    and not self.imu_flowing):
                self._request(conn, target, attempts)
                attempts += 1
                next_request = now_s + s.request_period_s

    def _request(self, conn, target: tuple[int, int], attempts: int):
        """Ask for the IMU and GPS messages at their rates (MAV_CMD_SET_MESSAGE_INTERVAL).

        "auto" asks for HIGHRES_IMU, and from the second attempt on for RAW_IMU
        too (ArduPilot before 4.6 has no HIGHRES_IMU); the core uses the best.
        """
        s, mav = self.settings, mavutil.mavlink
        if s.imu_message != "auto":
            imus = [s.imu_message]
        else:
            imus = ["HIGHRES_IMU"] + (["RAW_IMU"] if attempts else [])
        wanted = [(imu, s.imu_rate_hz) for imu in imus] + [(s.gps_message, s.gps_rate_hz)]
        for name, rate_hz in wanted:
            msg_id = getattr(mav, f"MAVLINK_MSG_ID_{name}")
            conn.mav.command_long_send(*target, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                       round(1e6 / rate_hz), 0, 0, 0, 0, 0)
