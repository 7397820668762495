"""Plays a scenario onto two pseudo-terminals as the real board and receiver would.

``PtyLink`` is one pty pair in raw mode whose slave device is reachable under
a symlink; ``Player`` writes the 31-byte IMU frames and the GPS receiver's
messages (NMEA sentences, UBX frames or both) onto two links at their
rates, paced by the host monotonic clock, and hands truth messages to a
callback.  The GPS bytes go out as a UART at ``gps_baud`` sends them: on
each IMU tick, the bytes whose transmission has ended by then.

Writes never block: when a link's buffer is full (nobody reads it) its
pending input is discarded and the write is retried once, the way a UART
whose receiver is absent simply loses what it sent; a write that still does
not go through whole is dropped.  Both are counted.  So a reader that opens
the link late sees fresh data, not a backlog.
"""

from __future__ import annotations

import itertools
import os
import termios
import threading
import time
import tty
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np

from services.sim.nmea import nmea_sentences
from services.sim.sensors import SensorErrors, simulate_gps, simulate_imu
from services.sim.truth import Truth, at_rest, continued, quat_to_euler
from services.sim.ubx import ubx_frames
from shared import messages
from shared.board import encode_frame

HOLD_CHUNK_S = 60.0
GPS_PROTOCOLS = ("nmea", "ubx", "both")
# Longest epoch on the wire, bytes: GGA + RMC + VTG + GSA with CRLF are about
# 260 characters, NAV-DOP + NAV-PVT 126 bytes.
EPOCH_BYTES_MAX = {"nmea": 300, "ubx": 130, "both": 430}
BITS_PER_BYTE = 10  # 8N1


class PtyLink:
    """A pty pair in raw mode, its slave device symlinked at ``link_path``.

    The slave stays open here too, so the device lives as long as the link
    (readers may come and go).
    """

    def __init__(self, link_path: str):
        self.link_path = link_path
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.slave_fd)
        os.set_blocking(self.master_fd, False)
        self.device = os.ttyname(self.slave_fd)
        tmp = f"{link_path}.{os.getpid()}.tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(self.device, tmp)
        os.replace(tmp, link_path)  # atomic: a reader never sees the path missing
        self.written = 0
        self.flushed = 0
        self.dropped = 0

    def write(self, data: bytes) -> bool:
        """Write all of ``data`` or drop it; never blocks."""
        for _ in range(2):
            try:
                n = os.write(self.master_fd, data)
            except BlockingIOError:
                n = 0
            if n == len(data):
                self.written += 1
                return True
            # Full: discard what nobody read (and the head of a partial write).
            termios.tcflush(self.slave_fd, termios.TCIFLUSH)
            self.flushed += 1
            if n:
                break
        self.dropped += 1
        return False

    def close(self):
        try:
            if os.readlink(self.link_path) == self.device:
                os.unlink(self.link_path)
        except OSError:
            pass
        os.close(self.master_fd)
        os.close(self.slave_fd)


@dataclass(frozen=True)
class PlayerSettings:
    """What to play and how.

    loop: when the scenario ends, run it again from where it ended (rotated
        and moved so nothing jumps; the same board errors, fresh noise, the GPS
        error wandering on); False: hold the final state still, forever (in
        60 s pieces).
    truth_rate_hz: rate of the truth_nav and truth_imu messages (a
        decimation of the samples; 20 Hz is plenty to score estimates and
        keeps the board's own load small).
    gps_latency_s: from the fix to the first byte about it (the receiver's
        computing time).
    gps_baud: the GPS link's rate: a byte is written on the first IMU tick
        after its transmission at this rate (10 bits a byte) has ended.  An
        epoch must fit into one GPS period.
    gps_protocol: what the receiver speaks: "nmea" (GGA, RMC, VTG, GSA, as
        the LS20031), "ubx" (NAV-DOP and NAV-PVT, as a u-blox configured for
        UBX) or "both" (the UBX frames, then the NMEA sentences, as a u-blox
        with both enabled); acquisition reads them with ``gps_protocol``
        "nmea", "ubx" and "auto".
    draw_errors: take the board's and the receiver's errors from
        ``SensorErrors.draw(seed)`` (anywhere in the datasheets' range)
        instead of ``errors``.
    """

    scenario: str = "rover"
    seed: int = 0
    imu_rate_hz: float = 100.0
    gps_rate_hz: float = 1.0
    duration_s: float | None = None
    loop: bool = True
    truth: bool = True
    truth_rate_hz: float = 20.0
    gps_latency_s: float = 0.05
    gps_baud: int = 4800
    gps_protocol: str = "nmea"
    errors: SensorErrors = SensorErrors()
    draw_errors: bool = False

    def __post_init__(self):
        if self.draw_errors:
            object.__setattr__(self, "errors", SensorErrors.draw(self.seed))
        if not 0 < self.truth_rate_hz <= self.imu_rate_hz:
            raise ValueError("truth_rate_hz must be in (0, imu_rate_hz]")
        if self.gps_protocol not in GPS_PROTOCOLS:
            raise ValueError(f"gps_protocol must be one of {', '.join(GPS_PROTOCOLS)}, "
                             f"not {self.gps_protocol!r}")
        epoch_s = (self.gps_latency_s
                   + EPOCH_BYTES_MAX[self.gps_protocol] * BITS_PER_BYTE / self.gps_baud)
        if self.gps_latency_s < 0 or epoch_s >= 1.0 / self.gps_rate_hz:
            raise ValueError(f"an epoch of {self.gps_protocol} takes up to {epoch_s:.2f} s at "
                             f"{self.gps_baud} "
                             f"baud with {self.gps_latency_s} s latency: more than a GPS period "
                             f"at {self.gps_rate_hz} Hz (raise gps_baud)")


def gps_epoch_bytes(gps_msg: dict, protocol: str) -> bytes:
    """What the receiver sends about one fix (``PlayerSettings.gps_protocol``)."""
    nmea = b"".join((line + "\r\n").encode("ascii") for line in nmea_sentences(gps_msg))
    if protocol == "nmea":
        return nmea
    ubx = b"".join(ubx_frames(gps_msg))
    return ubx if protocol == "ubx" else ubx + nmea


def truth_nav_message(truth: Truth, k: int, t: float) -> dict:
    """Truth of sample k; ``lat0``, ``lon0``, ``alt0`` (deg, deg, m MSL) is the origin of
    its NED frame, so a recording can put it beside a navigator's own frame."""
    roll, pitch, yaw = quat_to_euler(truth.q_nb[k])
    return messages.make(
        "truth_nav", t=t, src_ns=int(round(t * 1e9)), pos_ned=truth.pos_n_m[k].tolist(),
        vel_ned=truth.vel_n_m_s[k].tolist(), q=truth.q_nb[k].tolist(), roll=float(roll),
        pitch=float(pitch), yaw=float(yaw), stationary=bool(truth.stationary[k]),
        scenario=truth.scenario, lat0=float(truth.origin_deg_m[0]),
        lon0=float(truth.origin_deg_m[1]), alt0=float(truth.origin_deg_m[2]))


def truth_imu_message(truth: Truth, samples, k: int, t: float) -> dict:
    """True body rate, specific force and earth field of sample k, and the
    board's true errors (``acc_bias``, ``gyr_bias`` body, ``mag_hard_iron``
    uT and ``mag_soft_iron`` row-major 3x3 in force then: what a calibration
    should find, attached magnets included); ``mag_near`` uT body, the field
    of magnets standing near; ``mag_earth_ned`` uT, ``declination`` and
    ``inclination`` rad of the true earth field."""
    return messages.make(
        "truth_imu", t=t, src_ns=int(round(t * 1e9)), seq=int(samples.seq[k]),
        acc=truth.f_b_m_s2[k].tolist(), gyr=truth.gyr_b_rad_s[k].tolist(),
        mag=truth.mag_b_uT[k].tolist(), acc_bias=samples.acc_bias_b_m_s2.tolist(),
        gyr_bias=(samples.gyr_bias_b_rad_s + samples.gyr_bias_walk_b_rad_s[k]).tolist(),
        mag_hard_iron=samples.mag_hard_iron_at(k).tolist(),
        mag_soft_iron=samples.mag_soft_iron_at(k).ravel().tolist(),
        mag_near=truth.mag_near_b_uT[k].tolist(), mag_earth_ned=truth.mag_n_uT.tolist(),
        declination=truth.mag_declination_rad, inclination=truth.mag_inclination_rad)


class Player:
    """Writes a scenario onto the IMU and GPS links in real time.

    Sample k of the run is written at ``start + t_s[k] - t_s[0]`` on the host
    monotonic clock (sleeping until then, so the schedule never drifts);
    the bytes of a GPS epoch go out from ``gps_latency_s`` after its fix
    time at ``gps_baud`` (``gps_epoch_bytes``).  ``on_truth(kind, msg)``
    (if given) receives truth_nav and truth_imu messages whose ``t`` is
    that scheduled write time; it is called from the writer thread and must
    only hand them on (e.g. ``Service.post``).
    """

    def __init__(self, base: Truth, settings: PlayerSettings, imu_link: PtyLink,
                 gps_link: PtyLink, on_truth: Callable[[str, dict], None] | None = None):
        self.base = base
        self.settings = settings
        self.imu_link = imu_link
        self.gps_link = gps_link
        self.on_truth = on_truth
        self.laps = 0
        self.late_s = 0.0
        self.start_s: float | None = None
        self._stop = threading.Event()

    def stop(self):
        self._stop.set()

    def _segments(self):
        truth = self.base
        yield truth
        while True:
            if self.settings.loop:
                truth = continued(self.base, truth)
            else:
                truth = at_rest(truth, HOLD_CHUNK_S)
            yield truth

    def _prepare(self, segments):
        """Next segment with its samples and GPS bytes by sample index."""
        s = self.settings
        truth = next(segments)
        samples = simulate_imu(truth, s.errors, s.seed)
        byte_s = BITS_PER_BYTE / s.gps_baud
        gps: dict[int, bytes] = {}
        for msg in simulate_gps(truth, s.errors, s.seed, s.gps_rate_hz):
            data = gps_epoch_bytes(msg, s.gps_protocol)
            # sample index on or after the end of each byte's transmission
            end_s = msg["t"] - truth.t_s[0] + s.gps_latency_s + byte_s * np.arange(1, len(data) + 1)
            ks = np.minimum(np.ceil(end_s * truth.imu_rate_hz - 1e-9).astype(np.int64),
                            len(truth) - 1)
            cuts = np.flatnonzero(np.diff(ks)) + 1
            for j0, j1 in zip(np.r_[0, cuts], np.r_[cuts, len(data)]):
                k = int(ks[j0])
                gps[k] = gps.get(k, b"") + data[j0:j1]
        return truth, samples, gps

    def run(self, start_s: float | None = None):
        """Play until ``stop()``; ``start_s``: monotonic time of sample 0
        (default: as soon as the first segment is ready).

        The next segment is prepared on a helper thread while the current
        one plays, so a lap boundary costs no lateness.
        """
        s = self.settings
        truth_every = max(1, int(round(s.imu_rate_hz / s.truth_rate_hz)))
        segments = self._segments()
        with ThreadPoolExecutor(max_workers=1) as pool:
            upcoming = pool.submit(self._prepare, segments)
            for lap in itertools.count():
                truth, samples, gps = upcoming.result()
                upcoming = pool.submit(self._prepare, segments)
                if start_s is None:
                    start_s = time.monotonic() + 0.01
                self.start_s = start_s
                for k in range(len(truth)):
                    due_s = start_s + float(truth.t_s[k] - self.base.t_s[0])
                    wait_s = due_s - time.monotonic()
                    if (wait_s > 0 and self._stop.wait(wait_s)) or self._stop.is_set():
                        upcoming.cancel()
                        return
                    self.late_s = max(self.late_s, -wait_s)
                    self.imu_link.write(encode_frame(samples.frame(k)))
                    if k in gps:
                        self.gps_link.write(gps[k])
                    if (self.on_truth is not None and s.truth
                            and int(round(truth.t_s[k] * truth.imu_rate_hz)) % truth_every == 0):
                        self.on_truth("truth_nav", truth_nav_message(truth, k, due_s))
                        self.on_truth("truth_imu", truth_imu_message(truth, samples, k, due_s))
                self.laps = lap + 1
