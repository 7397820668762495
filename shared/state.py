"""State files: what an estimator keeps so that a restart is back in seconds.

A service killed while the vehicle moves (``kill -9``, a crash, supervisord
restarting it) starts again with nothing: no gyro bias, no origin, no
position.  Each estimator core may therefore keep a small state file: its
last good state and covariance, its calibration, its NED origin.

Split as every service is (``shared.core``):

* the core stays pure: ``snapshot()`` returns the state to keep (a JSON-able
  map carrying the data time ``t`` it is valid at, or None while there is
  nothing worth keeping); ``restore(state)`` hands it a state read at start.
  The core itself decides, at its first IMU sample, whether the state is
  fresh: ``0 <= t_imu - state["t"] <=`` its max age (data time, never the wall
  clock; ``t`` is the host's monotonic timeline, so a state from before a
  reboot is "from another timeline").  A state it cannot use is ignored and
  the reason counted (``state_ignored_<reason>`` in its counters).
* ``StateKeeper`` (the shell's side) reads the file once at start and hands
  it to the core, and writes ``snapshot()`` every ``period_s``, atomically
  (a temporary file renamed over the old one: a kill leaves the old file or
  the new one, never half of one).  It counts what it did in ``status``
  (field ``state_file``).

Nothing on the bus changes: the files are local to the host that runs the
service.  ``deploy/up`` puts them in ``<run dir>/state/`` (one per service,
vehicle and sensor: ``{service}-{vid}-{sensor_id}.json``), as the heading
service keeps its magnetometer calibration one file per vehicle and sensor.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

VERSION = 1


@dataclass(frozen=True)
class StateFileSettings:
    """Where and how often an estimator keeps its state (table ``[SERVICE.state]``).

    path: the file; ``{service}``, ``{vid}`` and ``{sensor_id}`` in it are
        replaced.  None (the default in code; ``deploy/up`` sets one in the
        run dir): no state file.
    sensor_id: which sensor board the state belongs to (a board swap is a
        new one: its biases are not the old board's).
    period_s: the state is written once per this period (s, wall clock: it
        decides nothing an estimate depends on).

    How fresh a state must be is the estimator's own setting (a gyro bias
    is good for minutes, a position for seconds): ``state_max_age_s`` of
    attitude, ``resume_max_age_s`` and ``origin_max_age_s`` of the
    navigators.
    """

    path: str | None = None
    sensor_id: str = "board"
    period_s: float = 0.5

    def __post_init__(self):
        if not self.period_s > 0.0:
            raise ValueError("period_s must be > 0")

    def resolved_path(self, service: str, vid: str) -> Path | None:
        if not self.path:
            return None
        return Path(self.path.format(service=service, vid=vid, sensor_id=self.sensor_id))


def age_reason(state: dict, kind: str, t_s: float, max_age_s: float) -> str | None:
    """Why ``state`` cannot be used at data time ``t_s`` (None: it can).

    Reasons (counted by the core as ``state_ignored_<reason>``): ``other_kind``
    (another estimator's file, or another version), ``other_timeline`` (its
    ``t`` is after ``t_s``: the host rebooted or the clock jumped), ``stale``.
    """
    if state.get("kind") != kind or state.get("version") != VERSION:
        return "other_kind"
    t_state = state.get("t")
    if not isinstance(t_state, (int, float)) or not math.isfinite(t_state):
        return "other_kind"
    age_s = t_s - t_state
    if age_s < 0.0:
        return "other_timeline"
    if age_s > max_age_s:
        return "stale"
    return None


def state_record(kind: str, t_s: float, **fields) -> dict:
    """A state map of estimator ``kind`` valid at data time ``t_s`` (what ``snapshot`` returns)."""
    return {"kind": kind, "version": VERSION, "t": float(t_s)} | fields


def write_atomically(path: Path, state: dict):
    """Write ``state`` as JSON to ``path``: a temporary file renamed over it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(state, allow_nan=False))
    os.replace(tmp, path)


def read(path: Path) -> tuple[dict | None, str | None]:
    """(state, None), (None, None) when there is no file, or (None, why it is unreadable)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"cannot read {path.name}: {exc.strerror}"
    try:
        state = json.loads(text)
    except ValueError as exc:
        return None, f"{path.name} is not JSON: {exc}"
    if not isinstance(state, dict):
        return None, f"{path.name} holds no state map"
    return state, None


class StateKeeper:
    """The shell's side of a state file (module docstring).

    Parameters
    ----------
    service : shared.runtime.Service
        Its loop runs the periodic write; its status carries ``state_file``.
    core : the estimator core (``snapshot()``, ``restore(state)``).
    settings : StateFileSettings
    """

    def __init__(self, service, core, settings: StateFileSettings):
        self.core = core
        self.path = settings.resolved_path(service.name, service.vid)
        self.counters: Counter = Counter()
        self._service = service
        self.loaded: str = "no file"
        if self.path is None:
            return
        state, error = read(self.path)
        if error is not None:
            self.counters["unreadable"] += 1
            self.loaded = error
            service.count_error(f"state file: {error}")
        elif state is not None:
            self.loaded = "handed to the core"
            core.restore(state)
        service.every(settings.period_s, self.save)
        service.add_status(self.status)

    def save(self):
        state = self.core.snapshot()
        if state is None:
            return
        try:
            write_atomically(self.path, state)
        except (OSError, ValueError) as exc:  # a full disk must not stop the service
            self.counters["write_errors"] += 1
            self._service.count_error(f"state file {self.path.name}: {exc}")
            return
        self.counters["written"] += 1

    def status(self) -> dict:
        return {"state_file": {"path": str(self.path), "loaded": self.loaded,
                               **dict(self.counters)}}
