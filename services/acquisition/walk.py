"""The rtklib walk's receiver stream as ``gps`` messages on its logger's timeline.

``../shared/data/rtklib_walk`` holds a u-blox receiver's raw stream
(``gnss_1730.ubx``: UBX NAV-PVT, RXM-RAWX, RXM-SFRBX and NMEA mixed) with
RTKLIB time tags (``gnss_1730.ubx.tag``): a 60-byte header, the logger's
millisecond tick at the file's start (uint32), the GPS time then (uint32
seconds and a float64 fraction, RTKLIB's GPST seconds since 1970), then
pairs (uint32 ms since the start, uint32 file position): the bytes up to
that position had been read by that tick.  The IMU's file
(``imu_1730.csv.tag``) is tagged by the same logger clock.

``walk_gps_messages`` feeds those bytes, chunk by chunk at their ticks,
through the same ``core_port.GpsPort`` that the acquisition service runs
(protocol "auto", the receiver on native USB: no baud-rate pacing), so the
messages are what acquisition would have published live, ``t`` the fix's
time mapped onto the logger's clock in seconds (tick / 1000).
``TimeTags.gpst_s`` turns that clock into GPS time, to meet RTKLIB's
solution (``gnss_1730_sf.pos``, GPST).

``walk_imu_messages`` does the same for the IMU (``imu_1730.csv``: accel
x, y, z in g, gyro x, y, z in deg/s, the IMU's own millisecond tick; about
150 samples a second): each line's tick is mapped onto the logger's clock
by the same ``shared.clock.ClockMapper`` that acquisition runs for the
board's counter, with the tick of the read that brought the line as its
arrival, and the axes are turned into the body frame (FRD) by the mounting
that SOURCE.txt gives (roll, pitch, yaw 180, 0, -90 deg: body x = -IMU y,
body y = -IMU x, body z = -IMU z), units SI.

    python -m services.acquisition.walk FOLDER      # a summary of the decoded walk
"""

from __future__ import annotations

import argparse
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.acquisition.core_port import GpsPort
from shared import G0_M_S2, messages
from shared.clock import ClockMapper, ClockSettings
from shared.frames import euler_to_dcm

UBX_FILE = "gnss_1730.ubx"
IMU_FILE = "imu_1730.csv"
IMU_MOUNTING_DEG = (180.0, 0.0, -90.0)
"""Roll, pitch, yaw of the IMU in the body (SOURCE.txt, the upstream configuration)."""
_HEADER_LEN = 60


@dataclass(frozen=True)
class TimeTags:
    """An RTKLIB time-tag file (module docstring).

    tick0_ms: the logger's tick at the file's start.
    gpst0_s: GPS time then, s since 1970 (RTKLIB's GPST, no leap seconds).
    tick_ms: (N,) ms since the start of each read; pos: (N,) file position
        reached by it.
    """

    tick0_ms: int
    gpst0_s: float
    tick_ms: np.ndarray
    pos: np.ndarray

    def host_s(self, tick_ms) -> np.ndarray:
        """The logger's clock, s, at ``tick_ms`` after the file's start."""
        return (self.tick0_ms + np.asarray(tick_ms, dtype=np.float64)) * 1e-3

    def gpst_s(self, host_s) -> np.ndarray:
        """GPS time (s since 1970, RTKLIB's) at the logger's clock ``host_s``."""
        return self.gpst0_s + np.asarray(host_s) - self.tick0_ms * 1e-3


def read_tags(path: str | Path) -> TimeTags:
    raw = Path(path).read_bytes()
    if not raw.startswith(b"TIMETAG RTKLIB") or (len(raw) - _HEADER_LEN - 16) % 8:
        raise ValueError(f"{path}: not an RTKLIB time-tag file")
    tick0, sec = struct.unpack_from("<II", raw, _HEADER_LEN)
    (frac,) = struct.unpack_from("<d", raw, _HEADER_LEN + 8)
    pairs = np.frombuffer(raw, dtype="<u4", offset=_HEADER_LEN + 16).reshape(-1, 2)
    return TimeTags(tick0, sec + frac, pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64))


def walk_gps_messages(folder: str | Path, latency_s: float = 0.0,
                      port: GpsPort | None = None) -> list[dict]:
    """``gps`` messages of the walk (module docstring), in publication order.

    latency_s: the receiver's output latency (``gps_latency_s``); the walk's
        lowest delay from a fix to its NAV-PVT being read is 24 ms.
    port: the port to feed (default: a fresh "auto" port, no baud pacing).
    """
    folder = Path(folder)
    data = (folder / UBX_FILE).read_bytes()
    tags = read_tags(folder / (UBX_FILE + ".tag"))
    if port is None:
        port = GpsPort("auto", uart=False, latency_s=latency_s)
    out: list[dict] = []
    start = 0
    host_ns = np.round(tags.host_s(tags.tick_ms) * 1e9).astype(np.int64)
    for end, arrival_ns in zip(tags.pos.tolist(), host_ns.tolist()):
        out += port.feed(data[start:end], arrival_ns).messages
        start = end
    out += port.feed(data[start:], int(host_ns[-1]), final=True).messages
    return out


def walk_imu_messages(folder: str | Path, clock: ClockSettings | None = None) -> list[dict]:
    """``imu`` messages of the walk (module docstring), in order.

    The file's first and last lines are left out (the logger may have cut
    them).  ``src_ns`` is the logger's tick of the read that brought the
    line, ns.  clock: the mapping's settings (acquisition's default).
    """
    folder = Path(folder)
    data = (folder / IMU_FILE).read_bytes()
    tags = read_tags(folder / (IMU_FILE + ".tag"))
    # the upstream rotation of IMU axes into the body: f_b = C f_imu
    C_b_imu = euler_to_dcm(*np.radians(IMU_MOUNTING_DEG)).T
    lines = data.split(b"\n")
    # The logger wrote CRLF line ends; the copy here has LF ones (its length
    # is the tags' last position less one byte per line): count the CRs.
    if tags.pos[-1] == len(data) + len(lines) - 1 and b"\r" not in data:
        eol = 2
    elif tags.pos[-1] == len(data):
        eol = 1
    else:
        raise ValueError(f"{IMU_FILE}: {len(data)} bytes, its time tags reach {tags.pos[-1]}")
    ends = np.cumsum([len(line) + eol for line in lines])  # position after each line
    read = np.searchsorted(tags.pos, ends)  # the first read that had the whole line
    mapper = ClockMapper(clock or ClockSettings())
    out: list[dict] = []
    for i in range(1, len(lines) - 1):
        if read[i] >= len(tags.pos) or not lines[i].strip():
            break
        ax, ay, az, gx, gy, gz, tick_ms = (float(v) for v in lines[i].split(b","))
        arrival_s = float(tags.host_s(tags.tick_ms[read[i]]))
        t = mapper.map(round(tick_ms) * 1000, arrival_s)
        acc_b = C_b_imu @ np.array([ax, ay, az]) * G0_M_S2
        gyr_b = C_b_imu @ np.radians([gx, gy, gz])
        out.append(messages.make("imu", t=t, src_ns=round(arrival_s * 1e9),
                                 seq=len(out) % 65536, acc=acc_b.tolist(), gyr=gyr_b.tolist(),
                                 mag=None))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="the rtklib walk's UBX stream as gps messages")
    p.add_argument("folder", help="the rtklib_walk data folder")
    p.add_argument("--latency-s", type=float, default=0.0)
    args = p.parse_args(argv)
    msgs = walk_gps_messages(args.folder, args.latency_s)
    fixes = [m for m in msgs if m["fix"] > 0]
    t = np.array([m["t"] for m in msgs])
    print(f"{len(msgs)} gps messages ({len(fixes)} with a fix) over {t[-1] - t[0]:.1f} s; "
          f"fix codes {sorted({m['fix'] for m in msgs})}; "
          f"h_acc median {np.median([m['h_acc_m'] for m in fixes]):.3f} m")
    imu = walk_imu_messages(args.folder)
    t_imu = np.array([m["t"] for m in imu])
    print(f"{len(imu)} imu messages over {t_imu[-1] - t_imu[0]:.1f} s "
          f"({(len(imu) - 1) / (t_imu[-1] - t_imu[0]):.1f} Hz), "
          f"from {t_imu[0] - t[0]:+.2f} s after the first gps message")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
