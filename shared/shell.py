"""The one generic shell: any estimator core on the bus.

``CoreShell`` subscribes the keys of the core's inputs, hands every decoded
message to the service's ``shared.pipeline.Pipeline`` (limits, schedule,
core: the same object the offline runner uses) and publishes what the core
returns on the keys of its output kinds; dropped inputs are counted in
``status`` with their reason, and the pipeline's counters ride along in
``status`` (field ``counters``).  What stays per service is wiring: which
core, and anything beyond publishing (the heading service's calibration
queryable and file).

``serve`` is the whole ``main()`` of an estimator service.
"""

from __future__ import annotations

import argparse
from typing import Callable

from shared import keys
from shared.config import load_toml
from shared.core import Core, Result
from shared.pipeline import Pipeline
from shared.profile import ServiceConfig, service_config
from shared.runtime import Service, service_args

NAV_KINDS = ("nav", "nav_origin")
LATEST_VALUE_KINDS = ("calib_mag",)  # published on change, may drop under congestion


class CoreShell:
    """A core on the bus (module docstring).

    Parameters
    ----------
    service : Service
    core : Core
        Declares ``inputs`` (a ``shared.schedule.Inputs``) and ``outputs``
        (message kinds it emits).
    config : ServiceConfig
    nav_sink : callable or None
        Takes ``(kind, msg)`` of the ``nav`` and ``nav_origin`` outputs
        (a navigator's handover, ``shared.navigator``); None publishes them
        directly.
    """

    def __init__(self, service: Service, core: Core, config: ServiceConfig,
                 nav_sink: Callable[[str, dict], None] | None = None):
        self.service = service
        self.core = core
        self.pipeline = Pipeline(core, config.schedule, config.limits)
        self._nav_sink = nav_sink
        self._after: dict[str, list[Callable[[dict], None]]] = {}
        vid, name = service.vid, service.name
        self._pubs = {
            kind: service.publisher(keys.of_kind(vid, kind, name), kind,
                                    sensor_stream=kind not in LATEST_VALUE_KINDS)
            for kind in core.outputs if nav_sink is None or kind not in NAV_KINDS}
        for kind in core.inputs.kinds:
            service.subscribe(keys.of_kind(vid, kind), kind,
                              lambda msg, kind=kind: self.handle(self.pipeline.push(kind, msg)))
        service.add_status(lambda: {"counters": self.pipeline.counters()})

    def after_publish(self, kind: str, fn: Callable[[dict], None]):
        """Call ``fn(msg)`` after each ``kind`` output is published (e.g. persist it)."""
        self._after.setdefault(kind, []).append(fn)

    def handle(self, res: Result):
        """Count what the core dropped, publish what it produced."""
        for reason in res.dropped:
            self.service.count_dropped(reason)
        for kind, msg in res.out:
            self.publish(kind, msg)

    def publish(self, kind: str, msg: dict):
        if self._nav_sink is not None and kind in NAV_KINDS:
            self._nav_sink(kind, msg)
        else:
            self._pubs[kind].put(msg)
        for fn in self._after.get(kind, ()):
            fn(msg)


def serve(name: str, description: str, settings_cls, make_core: Callable,
          add_args: Callable[[argparse.ArgumentParser], None] | None = None,
          wire: Callable | None = None, argv=None):
    """Parse the service's arguments, load its config, run its core on the bus.

    ``make_core(settings, args) -> Core``; ``wire(shell, config, args)``
    adds what the service does beyond publishing (optional) and may return
    the sink for nav outputs.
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
    service.run()
