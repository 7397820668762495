"""The service runtime: one Zenoh session, callbacks that only enqueue, one loop.

Zenoh forbids calling Zenoh or blocking inside a subscriber callback, and one
slow callback stalls every subscriber of its session.  So callbacks here do
nothing but put ``(handler, payload)`` on one queue; ``Service.run`` drains
that queue on the main thread, decodes, validates and calls the handlers in
arrival order.  That loop is the only place a core is called from, which
keeps a service deterministic for a given input order.

Two kinds of subscription:

* FIFO (sensor streams): every sample is handled, in order.  If the queue
  overflows the sample is counted as dropped, never blocked on.
* latest (slow "latest value" inputs such as GPS velocity for attitude): a
  one-slot mailbox; a newer sample replaces one not yet handled.

Every service holds the liveliness token ``ins/{vid}/alive/{service}``,
publishes ``ins/{vid}/status/{service}`` once a second (beyond the
contract's fields, ``recent_errors``: the last ``RECENT_ERRORS`` distinct
reasons given to ``last_error``, oldest first, so that a later one does not
hide it), and shuts down cleanly
on SIGTERM or SIGINT (the session is closed: a session left open hangs the
interpreter at exit).
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import socket
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass
from typing import Callable

import zenoh

from shared import keys, messages, security
from shared.config import load_toml, section

RECENT_ERRORS = 8

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class BusSettings:
    """How a process joins the bus.

    router: endpoint of the Zenoh router (connect to it, or listen on it when
        ``mode`` is "router"); ``tls/HOST:PORT`` for a TLS link.
    mode: "client" (the default for services and tools), "peer" or "router".
        A session of ours never listens unless it is the router, and never
        learns other peers by gossip: a peer could otherwise open direct
        links that no router's access control sees.
    multicast_scouting: off by default so that nothing leaves the host
        unasked; the router endpoint is all that is needed.
    vid: vehicle id in every key.
    status_period_s: period of ``status/{service}``.
    queue_len: bound of the inbound queue (samples beyond it are dropped and
        counted, never blocked on inside a Zenoh callback).
    max_payload_bytes: a larger sample is dropped and counted in the Zenoh
        callback, before it is copied or queued (no message of ours comes
        near it; a 10 MB one is a fault or a forgery).

    Access control and TLS (project extension; ``shared/security.py`` and
    ``deploy/`` make the files):

    credentials_file: a file holding ``user:password``: this process
        authenticates with it (Zenoh user-password), and a router also on
        its uplinks.  None: no authentication.
    users_file: router: the ``user:password`` lines it accepts (no others
        get a session).
    acl_file: router: JSON of Zenoh's ``access_control`` block.
    uplink: router: endpoints of other routers it connects to (the ground
        station's router connects to the vehicle's).
    tls_ca_file: the CA certificate every TLS link is verified against.
    tls_listen_cert_file, tls_listen_key_file: router: its certificate and key
        on TLS endpoints.
    tls_cert_file, tls_key_file: the certificate and key this process shows
        when it connects to a router that requires mutual TLS.
    tls_mutual: a router requires a client certificate; a client shows its own.
    slow_receiver: router: what it does with a sample for a receiver (client
        or other router) whose link is full: "drop" it for that receiver only
        (the default), or "block" until there is room.  Blocking stalls the
        router for every other receiver and back to the publisher (measured
        on loopback, zenoh 1.10: one client whose callback sleeps held a
        1 kHz publisher for 0.8 s and another subscriber for 5 s, until the
        router closed the slow link); dropping costs only the slow receiver.
    """

    router: str = DEFAULT_ROUTER
    mode: str = "client"
    multicast_scouting: bool = False
    vid: str = keys.DEFAULT_VID
    status_period_s: float = 1.0
    queue_len: int = 20000
    max_payload_bytes: int = 1 << 20
    credentials_file: str | None = None
    users_file: str | None = None
    acl_file: str | None = None
    uplink: tuple[str, ...] = ()
    tls_ca_file: str | None = None
    tls_listen_cert_file: str | None = None
    tls_listen_key_file: str | None = None
    tls_cert_file: str | None = None
    tls_key_file: str | None = None
    tls_mutual: bool = False
    slow_receiver: str = "drop"

    def __post_init__(self):
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"mode must be client, peer or router, not {self.mode!r}")
        if self.status_period_s <= 0:
            raise ValueError("status_period_s must be > 0")
        if self.max_payload_bytes < 1:
            raise ValueError("max_payload_bytes must be >= 1")
        if self.slow_receiver not in ("drop", "block"):
            raise ValueError(f"slow_receiver must be drop or block, not {self.slow_receiver!r}")
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ValueError("tls_cert_file and tls_key_file go together")
        if (self.tls_listen_cert_file is None) != (self.tls_listen_key_file is None):
            raise ValueError("tls_listen_cert_file and tls_listen_key_file go together")


def zenoh_config(bus: BusSettings) -> zenoh.Config:
    """The Zenoh session config of every service and tool (one place)."""
    conf = zenoh.Config()

    def put(path: str, value):
        conf.insert_json5(path, json.dumps(value))

    put("mode", bus.mode)
    put("scouting/multicast/enabled", bus.multicast_scouting)
    put("scouting/gossip/enabled", False)
    router = bus.mode == "router"
    if router:
        put("listen/endpoints", [bus.router])
        put("connect/endpoints", list(bus.uplink))
        if bus.slow_receiver == "drop":
            put("qos/network", [{"id": "never-wait-on-one-receiver", "messages": ["put", "delete"],
                                 "flows": ["egress"], "overwrite": {"congestion_control": "drop"}}])
            # a full link drops at once: waiting for room would stall the router just the same
            put("transport/link/tx/queue/congestion_control/drop/wait_before_drop", 10)
    else:
        put("connect/endpoints", [bus.router])
        put("listen/endpoints", [])
    usrpwd = {}
    if bus.credentials_file is not None:
        user, password = security.read_credentials(bus.credentials_file)
        usrpwd |= {"user": user, "password": password}
    if router and bus.users_file is not None:
        usrpwd["dictionary_file"] = security.readable(bus.users_file)
    if usrpwd:
        put("transport/auth/usrpwd", usrpwd)
    if router and bus.acl_file is not None:
        put("access_control", security.read_json(bus.acl_file))
    tls = {}
    if bus.tls_ca_file is not None:
        tls["root_ca_certificate"] = security.readable(bus.tls_ca_file)
    if router and bus.tls_listen_cert_file is not None:
        tls |= {"listen_certificate": security.readable(bus.tls_listen_cert_file),
                "listen_private_key": security.readable(bus.tls_listen_key_file)}
    if bus.tls_cert_file is not None:
        tls |= {"connect_certificate": security.readable(bus.tls_cert_file),
                "connect_private_key": security.readable(bus.tls_key_file)}
    if tls:
        put("transport/link/tls", tls | {"enable_mtls": bus.tls_mutual})
    return conf


def open_session(bus: BusSettings, timeout_s: float | None = 10.0,
                 stop: threading.Event | None = None) -> zenoh.Session:
    """Open a Zenoh session, retrying while the router is not up yet.

    Raises the last error once ``timeout_s`` has passed (None: retry until
    ``stop`` is set).
    """
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(zenoh_config(bus))
        except zenoh.ZError:
            if (deadline is not None and time.monotonic() > deadline) or (stop and stop.is_set()):
                raise
            time.sleep(0.2)


class Publisher:
    """Encodes, validates and puts messages of one kind on one key."""

    def __init__(self, service: "Service", key: str, kind: str, sensor_stream: bool):
        self._service = service
        self.key = key
        self.kind = kind
        # Blocking congestion control loses nothing on sensor streams and
        # costs no latency at these rates (measured); status can drop.
        cc = zenoh.CongestionControl.BLOCK if sensor_stream else zenoh.CongestionControl.DROP
        self._pub = service.session.declare_publisher(key, congestion_control=cc)

    def put(self, msg: dict) -> bool:
        try:
            payload = messages.encode(self.kind, msg)
        except messages.MessageError as exc:
            self._service.count_error(f"not published on {self.key}: {exc}")
            return False
        self._pub.put(payload)
        self._service.tx += 1
        return True

    def undeclare(self):
        self._pub.undeclare()


class _Latest:
    """One-slot mailbox for 'latest value' subscriptions."""

    __slots__ = ("payload", "pending", "lock")

    def __init__(self):
        self.payload = None
        self.pending = False
        self.lock = threading.Lock()

    def take(self):
        with self.lock:
            self.pending = False
            return self.payload


class Service:
    """A service process on the bus. See the module docstring."""

    def __init__(self, name: str, bus: BusSettings, session: zenoh.Session | None = None):
        self.name = name
        self.bus = bus
        self.vid = bus.vid
        self.started_monotonic_s = time.monotonic()
        self.rx = self.tx = self.dropped = self.errors = 0
        self.last_error: str | None = None
        self.recent_errors: deque = deque(maxlen=RECENT_ERRORS)
        self._queue: queue.Queue = queue.Queue(maxsize=bus.queue_len)
        self._stop = threading.Event()
        self._timers: list[list] = []  # [period_s, next_s, fn]
        self._declared: list = []
        self._status_extras: list[Callable[[], dict]] = []
        self._owns_session = session is None
        self.session = session if session is not None else open_session(bus, stop=self._stop)
        self._token = None  # declared when the loop starts: alive means subscribed and running
        self._status_pub = Publisher(self, keys.status(self.vid, name), "status",
                                     sensor_stream=False)
        self.every(bus.status_period_s, self.publish_status)

    # ---- inputs -------------------------------------------------------
    def subscribe(self, key: str, kind: str | None, handler: Callable, latest: bool = False,
                  accept: Callable[[str], bool] | None = None):
        """Call ``handler(msg)`` from the loop for each valid sample on ``key``.

        kind: message kind to validate against (see ``shared.messages``), or
            None to let the handler take the raw ``(key, payload)`` itself.
        latest: one-slot mailbox instead of FIFO (see module docstring).
        accept: for a key expression with wildcards, which concrete keys to
            take (tested in the callback: the others are not even queued).
        """
        item = (kind, handler)
        limit = self.bus.max_payload_bytes
        if latest:
            box = _Latest()

            def on_sample(sample, box=box):
                if self._too_big(sample, limit):
                    return
                with box.lock:
                    box.payload = (str(sample.key_expr), sample.payload.to_bytes())
                    notify = not box.pending
                    box.pending = True
                if notify:
                    self._enqueue((item, box))
        else:
            def on_sample(sample):
                key_s = str(sample.key_expr)
                if (accept is None or accept(key_s)) and not self._too_big(sample, limit):
                    self._enqueue((item, (key_s, sample.payload.to_bytes())))
        sub = self.session.declare_subscriber(key, on_sample)
        self._declared.append(sub)
        return sub

    def queryable(self, key: str, handler: Callable):
        """Call ``handler(query)`` from the loop for each query on ``key``."""
        q = self.session.declare_queryable(key, lambda query: self._enqueue(("query", handler,
                                                                              query)))
        self._declared.append(q)
        return q

    def liveliness(self, keyexpr: str, handler: Callable[[str, bool], None]):
        """Call ``handler(name, alive)`` from the loop as liveliness tokens under ``keyexpr``
        appear and vanish (``name``: the token key's last part), those already held included."""
        def on_sample(sample):
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            self._enqueue(("call", handler, (name, sample.kind == zenoh.SampleKind.PUT)))
        sub = self.session.liveliness().declare_subscriber(keyexpr, on_sample, history=True)
        self._declared.append(sub)
        return sub

    def post(self, handler: Callable, *args):
        """Run ``handler(*args)`` on the loop (for I/O threads such as a serial reader)."""
        self._enqueue(("call", handler, args))

    def _too_big(self, sample, limit: int) -> bool:
        n = len(sample.payload)
        if n <= limit:
            return False
        self.count_dropped(f"{sample.key_expr}: payload of {n} bytes beyond "
                           f"max_payload_bytes {limit}")
        return True

    def _enqueue(self, item):
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.count_dropped("inbound queue full")

    # ---- outputs ------------------------------------------------------
    def publisher(self, key: str, kind: str, sensor_stream: bool = True) -> Publisher:
        pub = Publisher(self, key, kind, sensor_stream)
        self._declared.append(pub)
        return pub

    def every(self, period_s: float, fn: Callable[[], None]):
        """Call ``fn()`` from the loop every ``period_s`` seconds."""
        self._timers.append([period_s, time.monotonic() + period_s, fn])

    def count_error(self, reason: str):
        self.errors += 1
        self.note(reason)

    def count_dropped(self, reason: str, n: int = 1):
        self.dropped += n
        self.note(reason)

    def note(self, reason: str):
        """Say ``reason`` in ``last_error`` without counting it (a time reset)."""
        self.last_error = reason
        recent = self.recent_errors
        if reason in recent:  # a flood of one reason must not push the others out
            recent.remove(reason)
        recent.append(reason)

    def add_status(self, fn: Callable[[], dict]):
        """Merge the fields ``fn()`` returns into every status message (extensions)."""
        self._status_extras.append(fn)

    def status_message(self) -> dict:
        now_s = time.monotonic()
        extras: dict = {}
        for fn in self._status_extras:
            extras |= fn()
        return messages.make(
            "status", t=now_s, src_ns=time.monotonic_ns(), service=self.name,
            host=socket.gethostname(), pid=os.getpid(),
            uptime_s=now_s - self.started_monotonic_s, rx=self.rx, tx=self.tx,
            dropped=self.dropped, errors=self.errors, last_error=self.last_error,
            recent_errors=list(self.recent_errors), **extras)

    def publish_status(self):
        self._status_pub.put(self.status_message())

    # ---- loop ---------------------------------------------------------
    def stop(self):
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def _dispatch(self, item):
        if item[0] == "call":
            item[1](*item[2])
            return
        if item[0] == "query":
            item[1](item[2])
            return
        (kind, handler), data = item
        if isinstance(data, _Latest):
            data = data.take()
        key, payload = data
        self.rx += 1
        if kind is None:
            handler(key, payload)
            return
        try:
            msg = messages.decode(kind, payload)
        except messages.MessageError as exc:
            self.count_dropped(f"{key}: {exc}")
            return
        handler(msg)

    def run_once(self, timeout_s: float) -> bool:
        """Handle at most one queued item, waiting up to ``timeout_s``; run due timers."""
        now_s = time.monotonic()
        for timer in self._timers:
            if now_s >= timer[1]:
                timer[1] = max(timer[1] + timer[0], now_s)
                self._guard(timer[2])
        next_s = min((t[1] for t in self._timers), default=now_s + timeout_s)
        try:
            item = self._queue.get(timeout=max(0.0, min(timeout_s, next_s - now_s)))
        except queue.Empty:
            return False
        self._guard(self._dispatch, item)
        return True

    def _guard(self, fn, *args):
        # A handler that raises must not take the service down: count it.
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 - the boundary of every handler
            self.count_error(f"{type(exc).__name__}: {exc}")
            traceback.print_exc()

    def run(self):
        """Drive the loop until SIGTERM, SIGINT or ``stop()``; then close."""
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, lambda *_: self._stop.set())
        self._token = self.session.liveliness().declare_token(keys.alive(self.vid, self.name))
        try:
            while not self._stop.is_set():
                self.run_once(0.1)
        finally:
            self.close()

    def close(self):
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        self._declared.clear()
        if self._token is not None:
            try:
                self._token.undeclare()
            except zenoh.ZError:
                pass
            self._token = None
        if self._owns_session:
            self.session.close()


def service_args(description: str) -> argparse.ArgumentParser:
    """Argument parser with the options every service takes."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--config", help="TOML config file (tables per service, [bus])")
    p.add_argument("--router", help=f"Zenoh router endpoint (default {DEFAULT_ROUTER})")
    p.add_argument("--vid", help=f"vehicle id (default {keys.DEFAULT_VID})")
    return p


def load_service_config(args: argparse.Namespace, name: str, settings_cls):
    """(BusSettings, settings of service ``name``) from --config plus CLI overrides."""
    doc = load_toml(args.config)
    bus_table = dict(doc.get("bus", {}))
    if args.router:
        bus_table["router"] = args.router
    if args.vid:
        bus_table["vid"] = args.vid
    bus = section({"bus": bus_table}, "bus", BusSettings)
    settings = section(doc, name, settings_cls) if settings_cls is not None else None
    return bus, settings
