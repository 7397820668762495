"""The offline path: recorded messages through the pure cores, exactly as the services run them.

Every benchmark, every test that scores an estimator and ``ins replay
--offline`` go through here, and here is nothing but the live path without
the bus: each service's ``shared.pipeline.Pipeline`` (limits, input
schedule, core, the navigator handover) built from the same config the
services read, fed the same messages.  What one core publishes reaches the
others at once (a bus with no latency): the schedule makes the live
services' result independent of their latency as long as it stays within
its hold, and counts (``late``, ``unpaired``) when it does not.

``run_core`` runs one core over messages given in arrival order (a test or
a benchmark that supplies every input itself); ``run_services`` runs a set
of services over a recording's source messages, routing each output to the
services that take it as input, as the bus does.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Iterable

from shared.core import Core, Result
from shared.limits import Limits
from shared.navigator import Handover, NavigatorCore
from shared.pipeline import Pipeline
from shared.schedule import ScheduleSettings

SOURCE_KINDS = ("imu", "gps", "odom")
"""Inputs no estimator computes (acquisition and the odometer publish them)."""


@dataclass
class Run:
    """What one service published over an offline run.

    outputs: messages by kind, in publishing order.
    dropped: reasons of dropped inputs, in order.
    counters: the pipeline's counters at the end.
    """

    outputs: dict[str, list[dict]] = field(default_factory=lambda: defaultdict(list))
    dropped: list[str] = field(default_factory=list)
    counters: dict = field(default_factory=dict)
    stamp_ns: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))

    def of(self, kind: str) -> list[dict]:
        return self.outputs.get(kind, [])

    def add(self, res: Result):
        for kind, msg in res.out:
            self.outputs[kind].append(msg)
        self.dropped += res.dropped


def merge_by_time(delays_s: dict[str, float] | None = None,
                  **streams: Iterable[dict]) -> list[tuple[str, dict]]:
    """``(kind, msg)`` of several streams in the order they would arrive: by ``t``
    plus the kind's delay (``delays_s``, default 0: published at their own time),
    ties in the order the kinds are given.  For tests and benchmarks that build
    their inputs themselves."""
    delays_s = delays_s or {}
    tagged = [(m["t"] + delays_s.get(kind, 0.0), rank, i, kind, m)
              for rank, (kind, msgs) in enumerate(streams.items()) for i, m in enumerate(msgs)]
    tagged.sort(key=lambda x: x[:3])
    return [(kind, m) for _, _, _, kind, m in tagged]


def run_core(core: Core, messages: Iterable[tuple[str, dict]],
             schedule: ScheduleSettings | None = None, limits: Limits | None = None,
             cpu_s: list | None = None) -> Run:
    """Feed ``(kind, msg)`` in arrival order through a pipeline around ``core``, then flush.

    A navigator runs as the only one, started active (no standby).
    ``cpu_s``, when given, receives the process CPU time (s) of each push of a
    driving (IMU) sample: the cost of a step as the service pays it.
    """
    handover = Handover(core, standby=False) if isinstance(core, NavigatorCore) else None
    pipeline = Pipeline(core, schedule, limits, handover)
    run = Run()
    drive = core.inputs.drive
    for kind, msg in messages:
        if kind not in core.inputs.kinds:
            continue
        if cpu_s is not None and kind == drive:
            start = time.process_time()
            res = pipeline.push(kind, msg)
            cpu_s.append(time.process_time() - start)
            run.add(res)
        else:
            run.add(pipeline.push(kind, msg))
    run.add(pipeline.flush())
    run.counters = pipeline.counters()
    return run


def run_services(pipelines: dict[str, Pipeline], messages: Iterable[tuple[str, dict]],
                 flush: bool = True, stamp: list[int] | None = None,
                 start_t_s: dict[str, float] | None = None) -> dict[str, Run]:
    """Run several services' pipelines over source messages, routing outputs as the bus does.

    ``pipelines`` maps service names to their pipelines, in the order a
    message is delivered to them.  ``messages`` are ``(kind, msg)`` of the
    source kinds in arrival order (a recording's order).  Each output is
    delivered at once to every other pipeline that takes its kind; a
    navigator's ``nav``, ``nav_origin`` and ``nav_claim`` also reach the
    other navigators' handovers.  ``stamp``, when given, is a receive time
    (ns) per message; each output's is the one of the message that produced
    it (``Run.stamp_ns``).  ``start_t_s`` names services started later
    (``deploy/swap`` starting the smoother while dead reckoning runs): such
    a service gets nothing, and holds no liveliness token for the others,
    until the first source message whose ``t`` reaches its start time.
    """
    runs = {name: Run() for name in pipelines}
    takers: dict[str, list[str]] = defaultdict(list)
    for name, p in pipelines.items():
        for kind in p.core.inputs.kinds:
            takers[kind].append(name)
    navigators = [name for name, p in pipelines.items() if p.handover is not None]
    waiting = dict(start_t_s or {})
    running: set[str] = set()

    def join(name: str, t: float | None = None):
        running.add(name)
        if name not in navigators:
            return
        for other in navigators:
            if other != name and other in running:
                pipelines[name].handover.on_alive(pipelines[other].core.source, True)
                pipelines[other].handover.on_alive(pipelines[name].core.source, True)
                # the active one republishes its origin once a second: a late
                # starter hears it within that second (here at once)
                origin = (pipelines[other].handover.origin_message(t, 0)
                          if t is not None else None)
                if origin is not None:
                    publish(name, pipelines[name].bus_input("nav_origin", origin))

    now_ns = 0

    def deliver(kind: str, msg: dict, sender: str | None):
        for name in takers.get(kind, ()):
            if name != sender and name in running:
                publish(name, pipelines[name].push(kind, msg))
        if kind in ("nav", "nav_origin", "nav_claim"):
            for name in navigators:
                if name != sender and name in running:
                    publish(name, pipelines[name].bus_input(kind, msg))

    def publish(name: str, res: Result):
        run = runs[name]
        run.dropped += res.dropped
        for kind, msg in res.out:
            run.outputs[kind].append(msg)
            run.stamp_ns[kind].append(now_ns)
            deliver(kind, msg, name)

    for name in [n for n in pipelines if n not in waiting]:
        join(name)
    for i, (kind, msg) in enumerate(messages):
        if stamp is not None:
            now_ns = stamp[i]
        for name in [n for n, t in waiting.items() if msg["t"] >= t]:
            del waiting[name]
            join(name, msg["t"])
        deliver(kind, msg, None)
    if flush:
        for name, p in pipelines.items():
            if name in running:
                publish(name, p.flush())
    for name, p in pipelines.items():
        runs[name].counters = p.counters()
    return runs
