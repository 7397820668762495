"""The one generic shell: any estimator core on the bus.

``CoreShell`` subscribes the keys of the core's inputs, hands every decoded
message to the service's ``shared.pipeline.Pipeline`` (limits, schedule,
core: the same object the offline runner uses) and publishes what the core
returns on the keys of its output kinds; dropped inputs are counted in
``status`` with their reason, a time reset is said in its ``last_error``
(and counted in ``schedule_time_resets``), and the pipeline's counters
ride along in ``status`` (field ``counters``).  What stays per service is wiring: which
core, and anything beyond publishing (the heading service's calibration
queryable and file).

``serve`` is the whole ``main()`` of an estimator service; for a service
whose settings carry a ``state`` (``shared.state.StateFileSettings``) it
also keeps the core's state file.
"""

from __future__ import annotations

import argparse
import time
from typing import Callable

from shared import keys, messages
from shared.config import load_toml
from shared.core import Core, Result
from shared.navigator import Handover
from shared.pipeline import Pipeline
from shared.profile import ServiceConfig, service_config
from shared.runtime import Service, service_args
from shared.state import StateFileSettings, StateKeeper

# Published on change, not per sample: they may drop under congestion.
LATEST_VALUE_KINDS = ("calib_mag", "nav_origin", "nav_claim")

PROGRESS_PERIOD_S = 0.1
"""Data time between two ``progress`` messages of a service (``keys.progress``: the
``t`` up to which it has handled its inputs and published their outputs).  A
replay at full speed paces itself by them (``shared.replay``), from the first
sample on, also before a navigator's first ``nav``; less than the schedule's
``hold_s`` minus the replay's window, so paced inputs are never late."""


class CoreShell:
    """A core on the bus (module docstring).

    Parameters
    ----------
    service : Service
    core : Core
        Declares ``inputs`` (a ``shared.schedule.Inputs``) and ``outputs``
        (message kinds it emits).
    config : ServiceConfig
    handover : Handover or None
        A navigator's handover (``shared.navigator``): the shell then also
        listens to the other navigators (``nav``, ``nav/origin``,
        ``nav/claim``, their liveliness), publishes ``nav/claim``, and
        republishes the origin once a second while active.
    """

    def __init__(self, service: Service, core: Core, config: ServiceConfig,
                 handover: Handover | None = None):
        self.service = service
        self.core = core
        self.handover = handover
        self.pipeline = Pipeline(core, config.schedule, config.limits, handover)
        self._after: dict[str, list[Callable[[dict], None]]] = {}
        vid, name = service.vid, service.name
        outputs = set(core.outputs) | ({"nav_claim", "nav_origin"} if handover else set())
        self._pubs = {
            kind: service.publisher(keys.of_kind(vid, kind, name), kind,
                                    sensor_stream=kind not in LATEST_VALUE_KINDS)
            for kind in sorted(outputs)}
        self._progress_pub = service.publisher(keys.progress(vid, name), "progress",
                                               sensor_stream=True)
        self._progress_t: float | None = None
        # One subscription for every input: Zenoh keeps the order of one
        # publisher's samples within a subscription, not across subscriptions,
        # and a recording's order (IMU and GPS from acquisition or a replay) is
        # what the input schedule relies on (shared.schedule, source aiding).
        self._input_kind = {keys.of_kind(vid, kind): kind for kind in core.inputs.kinds}
        service.subscribe(keys.inputs(vid), None, self._on_input,
                          accept=self._input_kind.__contains__)
        service.add_status(lambda: {"counters": self.pipeline.counters()})
        if handover is not None:
            self._alive: set[str] = set()
            for kind in ("nav", "nav_origin", "nav_claim"):
                service.subscribe(keys.of_kind(vid, kind), kind,
                                  lambda msg, kind=kind: self._on_navigator(kind, msg))
            service.liveliness(keys.alive(vid, "*"), self._on_alive)
            service.every(1.0, self._republish_origin)
            service.add_status(lambda: {"navigator_role": handover.role})

    def _on_input(self, key: str, payload: bytes):
        kind = self._input_kind[key]
        try:
            msg = messages.decode(kind, payload)
        except messages.MessageError as exc:
            self.service.count_dropped(f"{key}: {exc}")
            return
        self.handle(self.pipeline.push(kind, msg))
        self._progress()

    def _progress(self):
        # after the outputs: a subscriber that has the progress has what came before
        t = self.pipeline.schedule.t_released
        if t is None or (self._progress_t is not None
                         and 0.0 <= t - self._progress_t < PROGRESS_PERIOD_S):
            return
        self._progress_t = t
        self._progress_pub.put(messages.make("progress", t=t, src_ns=time.monotonic_ns(),
                                             service=self.service.name))

    def after_publish(self, kind: str, fn: Callable[[dict], None]):
        """Call ``fn(msg)`` after each ``kind`` output is published (e.g. persist it)."""
        self._after.setdefault(kind, []).append(fn)

    def handle(self, res: Result):
        """Count what the core dropped, say what the input path did, publish the output."""
        for reason in res.dropped:
            self.service.count_dropped(reason)
        for note in res.notes:
            self.service.note(note)
        for kind, msg in res.out:
            self.publish(kind, msg)

    def publish(self, kind: str, msg: dict):
        self._pubs[kind].put(msg)
        for fn in self._after.get(kind, ()):
            fn(msg)

    # ---- navigators ---------------------------------------------------
    def _on_navigator(self, kind: str, msg: dict):
        alive = msg.get("source") in self._alive if kind == "nav_claim" else True
        self.handle(self.pipeline.bus_input(kind, msg, alive))

    def _on_alive(self, name: str, alive: bool):
        (self._alive.add if alive else self._alive.discard)(name)
        self.handover.on_alive(name, alive)

    def _republish_origin(self):
        t = self.handover.t_now  # the origin's time: the navigator's own data time
        msg = self.handover.origin_message(t if t is not None else 0.0, time.monotonic_ns())
        if msg is not None:
            self.publish("nav_origin", msg)


def serve(name: str, description: str, settings_cls, make_core: Callable,
          add_args: Callable[[argparse.ArgumentParser], None] | None = None,
          wire: Callable | None = None, argv=None):
    """Parse the service's arguments, load its config, run its core on the bus.

    ``make_core(settings, args) -> Core``; ``wire(service, core, config,
    args)``, when given, builds the shell itself and adds what the service
    does beyond publishing.
    """
    parser = service_args(description)
    if add_args is not None:
        add_args(parser)
    args = parser.parse_args(argv)
    overrides = {k: v for k, v in (("router", args.router), ("vid", args.vid)) if v}
    config = service_config(load_toml(args.config), name, settings_cls, overrides)
    service = Service(name, config.bus)
    core = make_core(config.settings, args)
    if wire is None:
        CoreShell(service, core, config)
    else:
        wire(service, core, config, args)
    state = getattr(config.settings, "state", None)
    if isinstance(state, StateFileSettings):
        StateKeeper(service, core, state)
    service.run()


def serve_navigator(name: str, description: str, settings_cls, make_core: Callable, argv=None):
    """``serve`` for a navigator: ``--standby`` and the handover (``shared.navigator``)."""
    serve(name, description, settings_cls, lambda settings, args: make_core(settings),
          add_args=lambda p: p.add_argument(
              "--standby", action="store_true",
              help="start silent, adopt the active navigator's origin and state, "
                   "take over nav when ready"),
          wire=lambda service, core, config, args: CoreShell(
              service, core, config, Handover(core, args.standby, config.navigator)),
          argv=argv)
