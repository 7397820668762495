"""The one core protocol: every estimator is called the same way and answers the same way.

A core is pure (no bus, no clock: time is the messages' ``t``).  Its shell,
live (``shared.shell``) or offline (``shared.offline``), hands it the
events of its ``shared.schedule.InputSchedule`` one at a time::

    result = core.step(kind, msg)

``kind`` is a message kind of ``shared.messages`` (``imu``, ``attitude``,
``gps``, ``heading``, ``odom``, ``nav``) or ``shared.schedule.TIME_RESET``;
``msg`` is a validated message (for a time reset ``{"t", "reason"}``).
The ``Result`` says what to publish (``(kind, message)`` pairs, in order)
and which inputs were dropped and why; the shell publishes the one and
counts the other.  ``Core.step`` dispatches to the core's ``on_<kind>``
method, which fills the result it is given; a core that does not use a
kind of input simply has no method for it (the schedule never hands it
one: its ``Inputs`` say what it takes).

``counters()`` returns what the core counts beyond the shell's rx/tx/dropped
(it rides along in ``status``, field ``counters``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from shared.schedule import TIME_RESET, Inputs


@dataclass
class Result:
    """What one input produced.

    out: ``(kind, message)`` to publish, in order (``attitude``, ``heading``,
        ``nav``, ``nav_origin``, ``diag``, ``calib_mag``).
    dropped: reasons of inputs the core dropped (each counted once).
    notes: what the input path did that drops nothing but the shell must say
        in ``last_error`` (a time reset; ``shared.pipeline``).
    """

    out: list[tuple[str, dict]] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def emit(self, kind: str, msg: dict | None):
        """Publish ``msg`` as ``kind`` (None: nothing)."""
        if msg is not None:
            self.out.append((kind, msg))

    def drop(self, reason: str):
        self.dropped.append(reason)

    def extend(self, other: "Result"):
        self.out += other.out
        self.dropped += other.dropped
        self.notes += other.notes


class Core:
    """Base of every estimator core (see the module docstring).

    Subclasses set ``inputs`` (what the schedule hands them) and implement
    ``on_<kind>(msg, res)`` for each kind in it and ``on_time_reset``.
    """

    inputs: Inputs = Inputs()

    def step(self, kind: str, msg: dict) -> Result:
        res = Result()
        getattr(self, f"on_{kind}")(msg, res)
        return res

    def on_time_reset(self, msg: dict, res: Result):
        """The IMU clock jumped (``msg["t"]`` is the new time): restart every time base."""
        raise NotImplementedError

    def counters(self) -> dict:
        return {}

    def snapshot(self) -> dict | None:
        """The state to keep in the service's state file (``shared.state``), or None."""
        return None

    def restore(self, state: dict):
        """A state read from the state file at start; the core checks it at its first
        sample and uses it only when fresh (``shared.state``)."""


def run(core: Core, events) -> Result:
    """Feed ``(kind, msg)`` events to ``core`` in order; everything they produced."""
    total = Result()
    for kind, msg in events:
        total.extend(core.step(kind, msg))
    return total


__all__ = ["Core", "Inputs", "Result", "TIME_RESET", "run"]
