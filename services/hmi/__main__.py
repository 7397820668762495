"""HMI service: ``python -m services.hmi --config F --router EP --vid ID [--http HOST:PORT]``.

The thesis's LabVIEW panels as one live web page.  Thin shell around
``services.hmi.core.HmiCore``: Zenoh callbacks only enqueue (``Service``);
the service loop feeds the core, ticks it at the panel rate and hands each
frame, already JSON text, to the web thread (``services.hmi.web``), which
sends it to every open page.  The page's commands (read or write the
magnetometer calibration) come back to the service loop, which queries the
heading service's queryable ``ins/{vid}/calib/mag`` with a reply callback,
so the loop never blocks on a query.

An operator's ``nav_swap`` runs ``deploy/swap nav NAME`` (the same command a
person types, of the deployment this HMI belongs to: ``INS_RUN_DIR`` is
inherited from ``deploy/up``) on a thread of its own; its outcome is shown
on the page.  Only one swap runs at a time.
"""

from __future__ import annotations

import dataclasses
import json
import ssl
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import zenoh

from services.hmi.core import HmiCore, calib_put_message
from services.hmi.login import Sessions, read_operators
from services.hmi.settings import HmiSettings
from services.hmi.web import WebServer
from shared import keys, messages
from shared.runtime import Service, load_service_config, service_args

NAME = "hmi"
SWAP = Path(__file__).resolve().parents[2] / "deploy" / "swap"
NAVIGATORS = ("dr", "smoother")
SWAP_TIMEOUT_S = 90.0

STREAM_KEYS = {
    "imu": keys.imu, "imu_raw": keys.imu_raw, "attitude": keys.attitude,
    "heading": keys.heading, "nav": keys.nav, "nav_origin": keys.nav_origin, "gps": keys.gps,
    "truth_nav": lambda vid: keys.truth(vid, "nav"),
}


class HmiShell:
    """Wires the core to the bus and to the web server."""

    def __init__(self, service: Service, settings: HmiSettings):
        self.service = service
        self.settings = settings
        self.core = HmiCore(settings, time.monotonic())
        vid = service.vid
        self._calib_key = keys.calib_mag(vid)
        for stream, key in STREAM_KEYS.items():
            self._subscribe(key(vid), stream, lambda m, s=stream: self.core.on_message(
                s, m, time.monotonic()))
        self._subscribe(keys.status(vid, "*"), "status", self._on_status)
        # The heading service publishes its calibration on every change.
        self._subscribe(self._calib_key, "calib_mag", self.core.set_calibration)
        operators = {} if settings.operators_file is None else \
            read_operators(settings.operators_file)
        ssl_context = None
        if settings.tls_cert_file is not None:
            ssl_context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
            ssl_context.load_cert_chain(settings.tls_cert_file, settings.tls_key_file)
        self._swapping: threading.Thread | None = None
        self.web = WebServer(settings.http_host, settings.http_port, service.post,
                             hello=lambda: json.dumps(self.core.hello(time.monotonic()),
                                                      allow_nan=False),
                             csv=self.core.csv_text, command=self.on_command,
                             csv_name=f"ins-history-{vid}.csv",
                             sessions=Sessions(operators, settings.session_h * 3600.0),
                             public_read=settings.public_read, nav_swap=settings.nav_swap,
                             allowed_origins=settings.allowed_origins,
                             allowed_hosts=settings.allowed_hosts, ssl_context=ssl_context,
                             denied=lambda why: service.count_dropped(f"hmi refused: {why}"))
        service.every(1.0 / settings.panel_rate_hz, self._tick)
        service.every(settings.calib_poll_s, self.query_calibration)

    def _subscribe(self, key: str, kind: str, handler):
        """Decode and validate here, after a size check: no message may cost the page."""
        limit = self.settings.max_payload_bytes

        def on_payload(key_expr: str, payload: bytes):
            if len(payload) > limit:
                self.service.count_dropped(f"{key_expr}: {len(payload)} bytes > {limit}")
                return
            try:
                msg = messages.decode(kind, payload)
            except messages.MessageError as exc:
                self.service.count_dropped(f"{key_expr}: {exc}")
                return
            handler(msg)

        self.service.subscribe(key, None, on_payload)

    def _on_status(self, msg: dict):
        if not self.core.on_status(msg, time.monotonic()):
            self.service.count_dropped(
                f"status table full ({self.settings.max_services}): {msg['service'][:64]!r}")

    def _tick(self):
        # allow_nan=False: a non-finite number is a counted error, never an invalid frame.
        self.web.broadcast(json.dumps(self.core.tick(time.monotonic()), allow_nan=False))

    # ---- commands ------------------------------------------------------------
    def on_command(self, msg: dict, user: str | None):
        """A command from a page: ``calib_get``; an operator's (``user``) ``calib_put``
        with ``planar`` or ``nav_swap`` with ``to`` (the web side checked who)."""
        if msg.get("type") == "calib_get":
            self.query_calibration()
        elif msg.get("type") == "nav_swap":
            self.start_swap(msg.get("to"), user)
        elif msg.get("type") == "calib_put":
            try:
                put = calib_put_message(msg.get("planar"))
            except ValueError as exc:
                self.core.set_calibration(None, f"not sent: {exc}")
                return
            self.query_calibration(msgpack.packb(put, use_bin_type=True))
        else:
            self.service.count_dropped(f"unknown page command {str(msg.get('type'))[:64]!r}")

    def start_swap(self, to, user: str | None):
        if not self.settings.nav_swap:
            self.core.set_swap({"to": to, "running": False, "ok": False,
                                "text": "this HMI offers no navigator swap"})
            return
        if to not in NAVIGATORS:
            self.core.set_swap({"to": None, "running": False, "ok": False,
                                "text": f"no navigator {str(to)[:32]!r}"})
            return
        if self._swapping is not None and self._swapping.is_alive():
            return  # one at a time; the page shows the one running
        self.core.set_swap({"to": to, "running": True, "ok": None,
                            "text": f"swapping nav to {to} (by {user})"})
        self._swapping = threading.Thread(target=self._run_swap, args=(to,), daemon=True,
                                          name="hmi-swap")
        self._swapping.start()

    def _run_swap(self, to: str):
        """Thread: the deployment's own swap command, its outcome back to the loop."""
        try:
            done = subprocess.run([str(SWAP), "nav", to], capture_output=True, text=True,
                                  timeout=SWAP_TIMEOUT_S)
            ok, text = done.returncode == 0, (done.stdout + done.stderr).strip()
        except (OSError, subprocess.TimeoutExpired) as exc:
            ok, text = False, f"deploy/swap failed: {exc}"
        self.service.post(self.core.set_swap, {"to": to, "running": False, "ok": ok,
                                               "text": text[-300:]})

    def query_calibration(self, payload: bytes | None = None):
        """Get (payload None) or put the calibration; the reply arrives on the loop."""
        got = []

        def on_reply(reply):  # Zenoh thread: only hand over
            got.append(True)
            if reply.ok is not None:
                self.service.post(self._on_calibration, reply.ok.payload.to_bytes(), None)
            else:
                self.service.post(self._on_calibration, None,
                                  f"heading service refused: {reply.err.payload.to_string()}")

        def on_done():
            if not got:
                self.service.post(self._on_calibration, None,
                                  "no reply from the heading service")

        self.service.session.get(self._calib_key, zenoh.handlers.Callback(on_reply, on_done),
                                 payload=payload, timeout=self.settings.query_timeout_s)

    def _on_calibration(self, payload: bytes | None, error: str | None):
        if payload is None:
            self.core.set_calibration(None, error)
            return
        try:
            msg = messages.decode("calib_mag", payload)
            self.core.set_calibration(msg)
        except ValueError as exc:  # MessageError is a ValueError
            self.service.count_dropped(f"{self._calib_key}: {exc}")
            self.core.set_calibration(None, str(exc))


def _http_address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise SystemExit(f"--http wants HOST:PORT, got {text!r}")
    return host, int(port)


def main(argv=None):
    p = service_args("HMI: the live web page of the INS")
    p.add_argument("--http", metavar="HOST:PORT",
                   help="where the page is served (default from [hmi], 127.0.0.1:8080)")
    args = p.parse_args(argv)
    bus, settings = load_service_config(args, NAME, HmiSettings)
    if args.http:
        host, port = _http_address(args.http)
        settings = dataclasses.replace(settings, http_host=host, http_port=port)
    service = Service(NAME, bus)
    shell = HmiShell(service, settings)
    try:
        shell.web.start()
    except OSError as exc:
        service.close()
        print(f"hmi: cannot serve on {settings.url}: {exc}", file=sys.stderr)
        return 1
    print(f"hmi: serving {settings.url}", flush=True)
    try:
        service.run()
    finally:
        shell.web.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
