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

    python -m services.acquisition.walk FOLDER      # a summary of the decoded walk
"""

from __future__ import annotations

import argparse
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.acquisition.core_port import GpsPort

UBX_FILE = "gnss_1730.ubx"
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
