"""One estimator's input path, the same live and offline.

``Pipeline`` is what stands between a decoded message and a core: the
physical limits (``shared.limits``), the input schedule
(``shared.schedule``), the core (``shared.core``) and, for a navigator, the
handover state machine (``shared.navigator``: ticked before each IMU step,
filtering what the core publishes, fed the other navigators' messages
through ``bus_input``).  The live shell
(``shared.shell``) feeds it from the bus; the offline runner
(``shared.offline``) feeds it from a recording.  Neither has rules of its
own about what reaches the core or when, so the two cannot differ.
"""

from __future__ import annotations

from collections import Counter

from shared import limits as limits_mod
from shared.core import Core, Result
from shared.limits import Limits
from shared.navigator import Handover
from shared.schedule import TIME_RESET, InputSchedule, ScheduleSettings


class Pipeline:
    """Limits, schedule and core of one service.

    ``push(kind, msg)`` takes a schema-valid input message and returns the
    ``Result`` of every core step it released (outputs in order, dropped
    reasons).  ``counters()`` is what the schedule had to do (late,
    unpaired, dropped by reason, time resets), what the limits rejected,
    and the core's own counters.
    """

    def __init__(self, core: Core, schedule: ScheduleSettings | None = None,
                 limits: Limits | None = None, handover: Handover | None = None):
        self.core = core
        self.limits = limits if limits is not None else Limits()
        self.schedule = InputSchedule(core.inputs, schedule or ScheduleSettings())
        self.handover = handover
        self.rejected: Counter = Counter()

    def push(self, kind: str, msg: dict) -> Result:
        reason = limits_mod.check(kind, msg, self.limits)
        if reason is not None:
            self.rejected[kind] += 1
            return Result(dropped=[f"{kind}: {reason}"])
        return self._run(self.schedule.push(kind, msg))

    def flush(self) -> Result:
        """Release and run everything the schedule still holds (end of an offline run)."""
        return self._run(self.schedule.flush())

    def _run(self, events) -> Result:
        total = Result(dropped=self.schedule.take_dropped())
        handover, drive = self.handover, self.core.inputs.drive
        for kind, msg in events:
            if kind == TIME_RESET:
                total.notes.append(f"time reset: {msg['reason']}")
                if handover is not None:
                    handover.time_reset(msg["t"])
            if handover is None:
                total.extend(self.core.step(kind, msg))
                continue
            if kind == drive:
                total.extend(handover.tick(msg["t"]))
            total.extend(handover.filter(self.core.step(kind, msg)))
        return total

    def bus_input(self, kind: str, msg: dict, alive: bool = True) -> Result:
        """A navigator's ``nav``, ``nav_origin`` or ``nav_claim`` from the bus (handover only)."""
        reason = limits_mod.check(kind, msg, self.limits)
        if reason is not None:
            self.rejected[kind] += 1
            return Result(dropped=[f"{kind}: {reason}"])
        return self.handover.on_bus(kind, msg, alive)

    def counters(self) -> dict:
        out = {f"schedule_{k}": v for k, v in sorted(self.schedule.counters.items())}
        out |= {f"limits_rejected_{k}": v for k, v in sorted(self.rejected.items())}
        if self.handover is not None:
            out |= self.handover.status()
        return out | self.core.counters()
