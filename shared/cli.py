"""``ins``: the command-line tool for anyone on the bus, on the vehicle or not.

    ins tap KEYEXPR [--router EP] [--json] [--count N] [--duration S]
    ins status [--router EP] [--vid ID]
    ins record FILE [KEYEXPR ...] [--router EP] [--duration S]
    ins replay FILE [--speed X|max] [--only KEYEXPR] [--router EP]
    ins replay --offline FILE [--profile P] [-o OUT.mcap]
    ins convert OLD.insrec NEW.mcap
    ins export FILE (--foxglove | --csv) [--only KEYEXPR] [-o OUT]
    ins report FILE [-o OUT.html] [--vid ID]

Connecting to the router endpoint is all any of them needs, so they work
from a laptop on the ground as well as on the vehicle.  On a bus with access
control every command also takes the credentials it joins with and the TLS
files (``--credentials FILE --tls-ca FILE [--tls-cert FILE --tls-key FILE]``,
see ``shared/security.py``), or ``--config FILE`` whose ``[bus]`` table has
them (``deploy/`` writes one into its run dir).  Zenoh callbacks only
enqueue; the main thread decodes and prints.

A recording is an MCAP file, one channel per key, the payloads exactly as
they were on the bus (``shared.recording`` has the layout); ``ins convert``
turns a recording of the old ``.insrec`` format into one.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path

import zenoh

from shared import keys, messages, recording
from shared.config import load_toml, section
from shared.runtime import DEFAULT_ROUTER, BusSettings, open_session


class RateMeter:
    """Samples per second over a sliding window of arrival times."""

    def __init__(self, window_s: float = 2.0):
        self.window_s = window_s
        self._arrivals: dict[str, deque] = {}

    def tick(self, key: str, now_s: float) -> float:
        d = self._arrivals.setdefault(key, deque())
        d.append(now_s)
        while d and now_s - d[0] > self.window_s:
            d.popleft()
        if len(d) < 2 or d[-1] <= d[0]:
            return 0.0
        return (len(d) - 1) / (d[-1] - d[0])


def decode_any(key: str, payload: bytes) -> tuple[dict | None, str | None]:
    """(message, None) when valid for its key's kind, (raw map or None, reason) otherwise."""
    kind = keys.kind_of(key)
    try:
        if kind in messages.SCHEMAS:
            return messages.decode(kind, payload), None
        return messages.unpack(payload), None if kind else "key outside the bus vocabulary"
    except messages.MessageError as exc:
        try:
            raw = messages.unpack(payload)
        except messages.MessageError:
            raw = None
        return raw if isinstance(raw, dict) else None, str(exc)


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return json.dumps(value) if isinstance(value, str) else str(value)


def bus_of(args) -> BusSettings:
    """The bus settings of a command: ``--config``'s ``[bus]``, then the options."""
    table = dict(load_toml(args.config).get("bus", {}))
    for option, name in (("router", "router"), ("credentials", "credentials_file"),
                         ("tls_ca", "tls_ca_file"), ("tls_cert", "tls_cert_file"),
                         ("tls_key", "tls_key_file")):
        if getattr(args, option) is not None:
            table[name] = getattr(args, option)
    if args.tls_cert is not None:
        table["tls_mutual"] = True
    table.pop("mode", None)  # a tool is always a client, whatever the services are
    if getattr(args, "vid", None) is not None:
        table["vid"] = args.vid
    return section({"bus": table}, "bus", BusSettings)


def _session(args) -> zenoh.Session:
    return open_session(bus_of(args))


def _stop_event() -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def cmd_tap(args) -> int:
    stop = _stop_event()
    inbox: queue.Queue = queue.Queue()
    session = _session(args)
    sub = session.declare_subscriber(
        args.keyexpr, lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes(),
                                           time.monotonic_ns())))
    rates = RateMeter()
    n = 0
    deadline = None if args.duration is None else time.monotonic() + args.duration
    try:
        while not stop.is_set() and (args.count is None or n < args.count):
            if deadline is not None and time.monotonic() > deadline:
                break
            try:
                key, payload, recv_ns = inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            n += 1
            rate_hz = rates.tick(key, recv_ns * 1e-9)
            msg, error = decode_any(key, payload)
            latency_ms = None
            if msg and isinstance(msg.get("src_ns"), int) and msg["src_ns"] > 0:
                latency_ms = (recv_ns - msg["src_ns"]) * 1e-6
            if args.json:
                out = {"key": key, "rate_hz": round(rate_hz, 2), "latency_ms": latency_ms,
                       "msg": msg, "error": error}
                print(json.dumps(out, allow_nan=False, default=repr), flush=True)
            else:
                body = " ".join(f"{k}={_fmt(v)}" for k, v in (msg or {}).items()
                                if k not in ("v",))
                flag = f" INVALID({error})" if error else ""
                print(f"{key} {rate_hz:7.1f} Hz{flag} {body}", flush=True)
    except BrokenPipeError:
        pass
    finally:
        sub.undeclare()
        session.close()
    return 0


def cmd_status(args) -> int:
    bus = bus_of(args)
    args.vid, args.router = bus.vid, bus.router
    session = open_session(bus)
    inbox: queue.Queue = queue.Queue()
    sub = session.declare_subscriber(keys.status(args.vid, "*"),
                                     lambda s: inbox.put(s.payload.to_bytes()))
    try:
        alive = set()
        for reply in session.liveliness().get(keys.alive(args.vid, "*"), timeout=2.0):
            if reply.ok is not None:
                alive.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
        latest: dict[str, dict] = {}
        deadline = time.monotonic() + args.wait
        while time.monotonic() < deadline:
            try:
                msg = messages.decode("status", inbox.get(timeout=0.05))
            except queue.Empty:
                continue
            except messages.MessageError:
                continue
            latest[msg["service"]] = msg
    finally:
        sub.undeclare()
        session.close()
    names = sorted(alive | set(latest))
    print(f"{'service':<14}{'alive':<7}{'host':<14}{'pid':>8}{'uptime_s':>10}{'rx':>10}"
          f"{'tx':>10}{'dropped':>9}{'errors':>8}  last_error")
    for name in names:
        s = latest.get(name, {})
        print(f"{name:<14}{('yes' if name in alive else 'NO'):<7}{s.get('host', '-'):<14}"
              f"{s.get('pid', '-'):>8}{s.get('uptime_s', math.nan):>10.1f}{s.get('rx', '-'):>10}"
              f"{s.get('tx', '-'):>10}{s.get('dropped', '-'):>9}{s.get('errors', '-'):>8}  "
              f"{s.get('last_error') or ''}")
    if not names:
        print(f"no service of vehicle {args.vid!r} answered on {args.router}")
        return 1
    return 0 if alive >= set(latest) and alive else 1


def cmd_record(args) -> int:
    stop = _stop_event()
    session = _session(args)
    try:
        path, n = recording.record(session, args.keyexpr, args.file, stop, args.duration)
    finally:
        session.close()
    print(f"recorded {n} samples to {path}", file=sys.stderr)
    return 0


def cmd_convert(args) -> int:
    n = recording.convert_insrec(args.src, args.dst)
    print(f"converted {n} samples from {args.src} to {args.dst}", file=sys.stderr)
    return 0


def cmd_export(args) -> int:
    from shared import export
    stem = Path(args.file).with_suffix("")
    if args.foxglove:
        out = args.output or f"{stem}.foxglove.mcap"
        counts = export.export_foxglove(args.file, out, only=args.only or None)
        print(f"wrote {sum(counts.values())} messages on {len(counts)} channels to {out}",
              file=sys.stderr)
    else:
        out = args.output or f"{stem}_csv"
        for key, (path, n, bad) in export.export_csv(args.file, out,
                                                      only=args.only or None).items():
            dropped = f" ({bad} undecodable left out)" if bad else ""
            print(f"{path}: {n} rows of {key}{dropped}", file=sys.stderr)
    return 0


def cmd_report(args) -> int:
    from shared import report
    out = report.write_report(args.file, args.output or Path(args.file).with_suffix(".html"),
                              vid=args.vid)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def cmd_replay(args) -> int:
    from shared import replay
    if args.offline:
        out = args.output or Path(args.file).with_name(Path(args.file).stem + ".offline.mcap")
        runs = replay.replay_offline(args.file, out, profile=args.profile, vid=args.vid,
                                     heading_calib=args.heading_calib)
        n = sum(len(v) for r in runs.values() for v in r.outputs.values())
        print(f"wrote {n} estimates of {', '.join(runs)} to {out}", file=sys.stderr)
        return 0
    speed = None if args.speed == "max" else float(args.speed)
    if speed is not None and not speed > 0:
        print("--speed must be > 0 or max", file=sys.stderr)
        return 2
    try:  # a file that is not a recording is refused before the bus is touched
        recording.read_recording(args.file).close()
    except (OSError, ValueError) as e:
        print(f"ins replay: {e}", file=sys.stderr)
        return 2
    stop = _stop_event()
    session = _session(args)
    try:
        n = replay.replay_live(session, args.file, speed, only=args.only or None,
                               window_s=args.window, stop=stop, progress=sys.stderr.isatty())
    finally:
        session.close()
    print(f"replayed {n} samples from {args.file}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ins", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)

    def common(p):
        p.add_argument("--router", help=f"router endpoint (default {DEFAULT_ROUTER})")
        p.add_argument("--config", help="TOML file whose [bus] table says how to join")
        p.add_argument("--credentials", metavar="FILE", help="file holding user:password")
        p.add_argument("--tls-ca", metavar="FILE", help="CA certificate of the routers (TLS)")
        p.add_argument("--tls-cert", metavar="FILE", help="own certificate (mutual TLS)")
        p.add_argument("--tls-key", metavar="FILE", help="own private key (mutual TLS)")
        return p

    tap = common(sub.add_parser("tap", help="print samples of a key expression live"))
    tap.add_argument("keyexpr", nargs="?", default="ins/**")
    tap.add_argument("--json", action="store_true", help="one JSON object per sample")
    tap.add_argument("--count", type=int, help="stop after N samples")
    tap.add_argument("--duration", type=float, help="stop after S seconds")
    tap.set_defaults(func=cmd_tap)

    st = common(sub.add_parser("status", help="health of every service of a vehicle"))
    st.add_argument("--vid", help=f"vehicle id (default {keys.DEFAULT_VID})")
    st.add_argument("--wait", type=float, default=1.5, help="seconds to collect status")
    st.set_defaults(func=cmd_status)

    rec = common(sub.add_parser("record", help="record key expressions to an MCAP file"))
    rec.add_argument("file", help="file, or folder for a new timestamped file")
    rec.add_argument("keyexpr", nargs="*", default=["ins/**"])
    rec.add_argument("--duration", type=float, help="stop after S seconds")
    rec.set_defaults(func=cmd_record)

    conv = sub.add_parser("convert", help="convert an old .insrec recording to MCAP")
    conv.add_argument("src", help="the .insrec file")
    conv.add_argument("dst", help="the .mcap file to write")
    conv.set_defaults(func=cmd_convert)

    exp = sub.add_parser("export", help="a recording for Foxglove, or as CSV files")
    exp.add_argument("file")
    fmt = exp.add_mutually_exclusive_group(required=True)
    fmt.add_argument("--foxglove", action="store_true",
                     help="an MCAP file with Foxglove's own schemas beside the raw channels")
    fmt.add_argument("--csv", action="store_true", help="one CSV file per key")
    exp.add_argument("--only", action="append", default=[], help="export only these keys")
    exp.add_argument("-o", "--output", help="file (--foxglove) or folder (--csv) to write")
    exp.set_defaults(func=cmd_export)

    rpt = sub.add_parser("report", help="a self-contained HTML page of plots of a recording")
    rpt.add_argument("file")
    rpt.add_argument("-o", "--output", help="the .html file (default: beside the recording)")
    rpt.add_argument("--vid", help="vehicle id (default: the one with the most messages)")
    rpt.set_defaults(func=cmd_report)

    rep = common(sub.add_parser("replay", help="publish a recording again, or run it offline"))
    rep.add_argument("file")
    rep.add_argument("--speed", default="1", help="time scale (2 = twice as fast), or max: "
                     "as fast as the services keep up")
    rep.add_argument("--only", action="append", default=[], help="replay only these keys")
    rep.add_argument("--window", type=float, default=0.2,
                     help="data seconds the replay may run ahead of the estimators' outputs")
    rep.add_argument("--offline", action="store_true",
                     help="no bus: run the recording's imu, gps and odom through the pure "
                          "cores of a profile's estimators and write their outputs")
    rep.add_argument("--profile", default="default", help="the profile (--offline)")
    rep.add_argument("--vid", default=keys.DEFAULT_VID, help="vehicle id (--offline)")
    rep.add_argument("--heading-calib", help="magnetometer calibration file to start from "
                     "(--offline; the heading service's calib_path)")
    rep.add_argument("-o", "--output", help="the MCAP file to write (--offline)")
    rep.set_defaults(func=cmd_replay)

    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (zenoh.ZError, OSError, ValueError) as exc:  # ConfigError, SecurityError too
        print(f"ins {args.cmd}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
