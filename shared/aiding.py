"""Aid-source helpers every estimator uses: the diag record and the rejection timeout.

Each attempt to fuse an aiding measurement yields one ``diag`` record
(interface section 4; PX4 ``EstimatorAidSource*``): innovation
(predicted - measured), its variance, the test ratio against the gate,
fused or not, and in words why not.  A record for something that was not a
correction attempt (an initialisation, a source waiting, an input that
could not be used) says so with ``attempt`` false (project extension), so
its ``test_ratio`` of 0 is never read as a perfect fit.

``RejectionTimer`` is "rejected for T seconds, then reset" (PX4's
``time_last_fuse`` with ``isTimedOut``): a gate protects the filter against
a bad measurement, but a filter whose own state has gone wrong would reject
every good one forever; after ``timeout_s`` of data time with nothing fused
the source is taken as right and the state is reset onto it.
"""

from __future__ import annotations

import math

from shared import messages


def diag_record(t: float, src_ns: int, source: str, innov=(), innov_var=(),
                test_ratio: float = 0.0, fused: bool = False, reason: str | None = None,
                attempt: bool = True, **extra) -> dict:
    """A ``diag`` message.

    innov, innov_var : sequences of float, (m,) each (empty for no attempt).
    test_ratio : innov^T S^-1 innov / gate; 0 when ``attempt`` is false.
    attempt : False for a record that reports something other than a
        correction attempt (its ``reason`` says what).
    extra : further extension fields (plain JSON-able values).
    """
    ratio = float(test_ratio)
    if not math.isfinite(ratio):  # a gate must never publish what it could not compute
        ratio, fused = 1e300, False
    return {"v": messages.VERSION, "t": t, "src_ns": src_ns, "source": source,
            "innov": [float(x) for x in innov], "innov_var": [float(x) for x in innov_var],
            "test_ratio": ratio, "fused": bool(fused), "reason": reason,
            "attempt": bool(attempt), **extra}


class RejectionTimer:
    """Data time since an aid source started failing its gate.

    ``fused(t)`` when a measurement passed; ``rejected(t)`` when one failed:
    it returns True once measurements have failed for ``timeout_s`` with
    none fused in between (the caller then resets onto the source), and the
    timer starts again.  ``timeout_s`` of ``inf`` never times out.
    """

    __slots__ = ("timeout_s", "since_t")

    def __init__(self, timeout_s: float):
        if not timeout_s > 0.0:
            raise ValueError("timeout_s must be > 0")
        self.timeout_s = timeout_s
        self.since_t: float | None = None

    def fused(self, t: float):
        self.since_t = None

    def rejected(self, t: float) -> bool:
        since = self.since_t
        if since is None or t < since:
            self.since_t = t
            return False
        if t - since >= self.timeout_s:
            self.since_t = None
            return True
        return False

    def clear(self):
        self.since_t = None
