"""Bus clients for the fault tests, each its own process (``python -m tests.bus_roles ROLE``).

    pub ENDPOINT KEY RATE_HZ SECONDS    puts 1 kB samples (blocking congestion control, as
                                        the services' sensor streams), prints its figures
    sub ENDPOINT KEY SECONDS            counts what it receives, prints its figures
    slow ENDPOINT KEY SECONDS           a subscriber whose callback blocks 1 s per sample

Figures are one JSON line on stdout.
"""

from __future__ import annotations

import json
import sys
import time

import zenoh

from shared.runtime import BusSettings, open_session


def main(argv: list[str]) -> int:
    role, endpoint, key = argv[:3]
    session = open_session(BusSettings(router=endpoint))
    try:
        if role == "pub":
            rate_hz, seconds = float(argv[3]), float(argv[4])
            pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            payload = b"x" * 1000
            t0 = time.monotonic()
            n, worst_s, over_50ms = 0, 0.0, 0
            while time.monotonic() - t0 < seconds:
                a = time.monotonic()
                pub.put(payload)
                took_s = time.monotonic() - a
                worst_s, over_50ms, n = max(worst_s, took_s), over_50ms + (took_s > 0.05), n + 1
                time.sleep(max(0.0, t0 + n / rate_hz - time.monotonic()))
            print(json.dumps({"sent": n, "rate_hz": n / (time.monotonic() - t0),
                              "worst_put_s": worst_s, "puts_over_50ms": over_50ms}), flush=True)
        elif role == "sub":
            arrivals: list[float] = []
            session.declare_subscriber(key, lambda s: arrivals.append(time.monotonic()))
            print(json.dumps({"ready": True}), flush=True)
            time.sleep(float(argv[3]))
            gaps = [b - a for a, b in zip(arrivals, arrivals[1:])]
            print(json.dumps({"received": len(arrivals), "max_gap_s": max(gaps, default=None)}),
                  flush=True)
        elif role == "slow":
            session.declare_subscriber(key, lambda s: time.sleep(1.0))
            print(json.dumps({"ready": True}), flush=True)
            time.sleep(float(argv[3]))
        else:
            raise SystemExit(f"unknown role {role}")
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
