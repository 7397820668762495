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

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Iterable

from shared.core import Core, Result
from shared.limits import Limits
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

    def of(self, kind: str) -> list[dict]:
        return self.outputs.get(kind, [])

    def add(self, res: Result):
        for kind, msg in res.out:
            self.outputs[kind].append(msg)
        self.dropped += res.dropped


def merge_by_time(**streams: Iterable[dict]) -> list[tuple[str, dict]]:
    """``(kind, msg)`` of several streams in ``t`` order (ties: the order the
    kinds are given in): the arrival order of inputs published at their own
    time, for tests and benchmarks that build their inputs themselves."""
    tagged = [(m["t"], rank, i, kind, m) for rank, (kind, msgs) in enumerate(streams.items())
              for i, m in enumerate(msgs)]
    tagged.sort(key=lambda x: x[:3])
    return [(kind, m) for _, _, _, kind, m in tagged]


def run_core(core: Core, messages: Iterable[tuple[str, dict]],
             schedule: ScheduleSettings | None = None, limits: Limits | None = None) -> Run:
    """Feed ``(kind, msg)`` in arrival order through a pipeline around ``core``, then flush.

    ``schedule`` and ``limits`` default to the deployed profile's (``shared.profile``).
    """
    pipeline = Pipeline(core, schedule, limits)
    run = Run()
    for kind, msg in messages:
        if kind in core.inputs.kinds:
            run.add(pipeline.push(kind, msg))
    run.add(pipeline.flush())
    run.counters = pipeline.counters()
    return run


def run_services(pipelines: dict[str, Pipeline], messages: Iterable[tuple[str, dict]],
                 flush: bool = True) -> dict[str, Run]:
    """Run several services' pipelines over source messages, routing outputs as the bus does.

    ``pipelines`` maps service names to their pipelines, in the order a
    message is delivered to them.  ``messages`` are ``(kind, msg)`` of the
    source kinds in arrival order (a recording's order).  Each output is
    delivered at once to every other pipeline that takes its kind.
    """
    runs = {name: Run() for name in pipelines}
    takers: dict[str, list[str]] = defaultdict(list)
    for name, p in pipelines.items():
        for kind in p.core.inputs.kinds:
            takers[kind].append(name)

    def deliver(kind: str, msg: dict, sender: str | None):
        for name in takers.get(kind, ()):
            if name != sender:
                publish(name, pipelines[name].push(kind, msg))

    def publish(name: str, res: Result):
        runs[name].dropped += res.dropped
        for kind, msg in res.out:
            runs[name].outputs[kind].append(msg)
            deliver(kind, msg, name)

    for kind, msg in messages:
        deliver(kind, msg, None)
    if flush:
        for name, p in pipelines.items():
            publish(name, p.flush())
    for name, p in pipelines.items():
        runs[name].counters = p.counters()
    return runs
