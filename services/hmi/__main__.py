"""HMI service: ``python -m services.hmi --config F --router EP --vid ID [--http HOST:PORT]``.

The thesis's LabVIEW panels as one live web page.  Thin shell around
``services.hmi.core.HmiCore``: Zenoh callbacks only enqueue (``Service``);
the service loop feeds the core, ticks it at the panel rate and hands each
frame, already JSON text, to the web thread (``services.hmi.web``), which
sends it to every open page.  The page's commands (read or write the
magnetometer calibration) come back to the service loop, which queries the
heading service's queryable ``ins/{vid}/calib/mag`` with a reply callback,
so the loop never blocks on a query.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import msgpack
import zenoh

from services.hmi.core import HmiCore, calib_put_message
from services.hmi.settings import HmiSettings
from services.hmi.web import WebServer
from shared import keys, messages
from shared.runtime import Service, load_service_config, service_args

NAME = "hmi"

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
            service.subscribe(key(vid), stream, lambda m, s=stream: self.core.on_message(
                s, m, time.monotonic()))
        service.subscribe(keys.status(vid, "*"), "status",
                          lambda m: self.core.on_status(m, time.monotonic()))
        # The heading service publishes its calibration on every change.
        service.subscribe(self._calib_key, "calib_mag", self.core.set_calibration)
        self.web = WebServer(settings.http_host, settings.http_port, service.post,
                             hello=lambda: json.dumps(self.core.hello(time.monotonic())),
                             csv=self.core.csv_text, command=self.on_command,
                             csv_name=f"ins-history-{vid}.csv")
        service.every(1.0 / settings.panel_rate_hz, self._tick)
        service.every(settings.calib_poll_s, self.query_calibration)

    def _tick(self):
        self.web.broadcast(json.dumps(self.core.tick(time.monotonic())))

    # ---- calibration -------------------------------------------------------
    def on_command(self, msg: dict):
        """A command from a page: ``calib_get``, or ``calib_put`` with ``planar``."""
        if msg.get("type") == "calib_get":
            self.query_calibration()
        elif msg.get("type") == "calib_put":
            try:
                put = calib_put_message(msg.get("planar"))
            except ValueError as exc:
                self.core.set_calibration(None, f"not sent: {exc}")
                return
            self.query_calibration(msgpack.packb(put, use_bin_type=True))
        else:
            self.service.count_dropped(f"unknown page command {msg.get('type')!r}")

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
