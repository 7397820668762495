"""``ins replay``: a recording onto the live bus, or through the pure cores offline.

Live (``replay_live``)
    Publishes every recorded message on its key, paced by the recorder's
    receive times over ``speed`` (``None``: as fast as the services keep
    up).  At any speed it never runs more than ``window_s`` of data time
    ahead of any estimator alive on the bus, by the ``progress`` each
    publishes (``shared.shell``: the data time up to which it has handled
    its inputs, from its first sample on, a navigator's start-up included):
    the services then see every input in time, within the input schedule's
    hold (``shared.schedule``), which is what makes a replay at 4x or flat
    out give the estimates of one at 1x; and nothing piles up in a
    service's inbound queue, so nothing is lost.  An estimator whose
    progress stops for ``stall_s`` of wall time (its service hung or went
    away) stops being waited for until it moves again: the wall clock paces
    the replay, it never changes an estimate.  Recorded ``progress`` is not
    replayed (it paced the recording's own run).
Offline (``replay_offline``)
    The recording's source messages (``imu``, ``gps``, ``odom``) run through
    the estimators of a profile, each the service's own pipeline
    (``shared.offline.run_services``): the estimates a live replay gives.
    They are written to a new MCAP recording, each output stamped with the
    receive time of the input that produced it.
"""

from __future__ import annotations

import importlib
import threading
import time
from collections import defaultdict
from pathlib import Path

import zenoh

from shared import keys, messages, recording
from shared.navigator import Handover
from shared.offline import SOURCE_KINDS, Run, run_services
from shared.pipeline import Pipeline
from shared.profile import config_doc, load_profile, service_config

ESTIMATORS = ("attitude", "heading", "dr", "smoother")
NAVIGATORS = ("dr", "smoother")


class _Watch:
    """Latest data time of each watched ``progress`` key (callbacks only store).

    Every key is waited for from the first sample sent (``start``), before
    its own first message too (a replay that ran ahead until each estimator
    had spoken left the services seconds behind, their partners past the
    schedule's hold); one that has not moved for ``stall_s`` is not waited
    for until it moves.
    """

    def __init__(self, watched: list[str]):
        self.lock = threading.Condition()
        self.watched = watched
        self.t: dict[str, float] = {}
        self.moved_wall_s: dict[str, float] = {}

    def start(self, t0: float):
        """The first driving sample, of data time ``t0``, is about to be sent: every
        watched key counts as being there, until it shows where it is."""
        now = time.monotonic()
        with self.lock:
            for k in self.watched:
                self.t.setdefault(k, t0)
                self.moved_wall_s.setdefault(k, now)

    def on_sample(self, sample):
        try:
            t = messages.unpack(sample.payload.to_bytes()).get("t")
        except (messages.MessageError, AttributeError):
            return
        if not isinstance(t, (int, float)):
            return
        key = str(sample.key_expr)
        with self.lock:
            if t > self.t.get(key, -float("inf")):
                self.t[key] = float(t)
                self.moved_wall_s[key] = time.monotonic()
                self.lock.notify_all()

    def wait_until(self, t_needed: float, stall_s: float, stop: threading.Event):
        """Block until every watched key that is still moving has reached ``t_needed``."""
        with self.lock:
            while not stop.is_set():
                now = time.monotonic()
                behind = [k for k, t in self.t.items()
                          if t < t_needed and now - self.moved_wall_s[k] < stall_s]
                if not behind:
                    return
                self.lock.wait(0.05)


def watched_keys(session: zenoh.Session, vids: set[str]) -> list[str]:
    """The ``progress`` keys of the estimators alive on the bus for these vehicles."""
    out = []
    for vid in sorted(vids):
        alive = {str(r.ok.key_expr).rsplit("/", 1)[-1]
                 for r in session.liveliness().get(keys.alive(vid, "*"), timeout=2.0)
                 if r.ok is not None}
        out += [keys.progress(vid, name) for name in ESTIMATORS if name in alive]
    return out


def replay_live(session: zenoh.Session, path: str | Path, speed: float | None = 1.0,
                only=None, window_s: float = 0.2, stall_s: float = 5.0,
                stop: threading.Event | None = None, progress: bool = False) -> int:
    """Publish the recording (module docstring); returns the number of messages sent."""
    stop = stop or threading.Event()
    records = [r for r in recording.read_recording(path, only=only)
               if keys.kind_of(r[0]) != "progress"]
    vids = {k.split("/")[1] for k, _, _ in records if k.count("/") >= 2}
    watched = watched_keys(session, vids)
    watch = _Watch(watched)
    subs = [session.declare_subscriber(k, watch.on_sample) for k in watched]
    pubs: dict[str, zenoh.Publisher] = {}
    bar = _progress(len(records), progress)
    n = 0
    started = False
    try:
        t0_rec = t0_host = None
        for key, recv_ns, payload in records:
            if stop.is_set():
                break
            if keys.kind_of(key) == "imu":
                t = recording.message_time_ns(payload)
                if t is not None:
                    if not started:
                        watch.start(t * 1e-9)
                        started = True
                    watch.wait_until(t * 1e-9 - window_s, stall_s, stop)
            if speed is not None:
                if t0_rec is None:
                    t0_rec, t0_host = recv_ns, time.monotonic_ns()
                wait_s = (t0_host + (recv_ns - t0_rec) / speed - time.monotonic_ns()) * 1e-9
                if wait_s > 0:
                    time.sleep(wait_s)
            pub = pubs.get(key)
            if pub is None:
                pub = pubs[key] = session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK)
            pub.put(payload)
            n += 1
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        for p in pubs.values():
            p.undeclare()
        for s in subs:
            s.undeclare()
    return n


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit="msg", unit_scale=True, smoothing=0.1)


# ---- offline -----------------------------------------------------------------

def pipelines(doc: dict, services: list[str], navigator: str | None,
              heading_calib: str | None = None) -> dict[str, Pipeline]:
    """The pipelines of ``services`` (estimators of a config document), built as
    the services build theirs; the navigator starts in standby as ``deploy/up``
    starts it."""
    out = {}
    for name in services:
        if name in NAVIGATORS and name != navigator:
            continue
        module = importlib.import_module(f"services.{name}")
        config = service_config(doc, name, module.SETTINGS)
        core = module.make_core(config.settings)
        if name == "heading" and heading_calib:
            from services.heading.__main__ import load_calibration
            error = load_calibration(core, heading_calib)
            if error:
                raise ValueError(error)
        handover = Handover(core, True, config.navigator) if name in NAVIGATORS else None
        out[name] = Pipeline(core, config.schedule, config.limits, handover)
    return out


def profile_pipelines(profile: str = "default", heading_calib: str | None = None
                      ) -> dict[str, Pipeline]:
    """The estimators of a deployment profile, as ``deploy/up`` runs them."""
    prof = load_profile(profile)
    meta = prof.get("profile", {})
    services = [s for s in meta.get("services", []) if s in ESTIMATORS]
    navigator = meta.get("navigator", "dr")
    if navigator not in services and navigator in NAVIGATORS:
        services.append(navigator)
    return pipelines(config_doc(prof), services, navigator, heading_calib)


def source_messages(path: str | Path, vid: str | None = None):
    """``(kind, msg, receive_ns)`` of a recording's source messages, in file order;
    undecodable ones are left out (the live input path drops them too)."""
    for key, recv_ns, payload in recording.read_recording(path):
        kind = keys.kind_of(key)
        if kind not in SOURCE_KINDS or (vid is not None and key.split("/")[1] != vid):
            continue
        try:
            yield kind, messages.decode(kind, payload), recv_ns
        except messages.MessageError:
            continue


def replay_offline(path: str | Path, out_path: str | Path | None, profile: str = "default",
                   vid: str = keys.DEFAULT_VID, heading_calib: str | None = None
                   ) -> dict[str, Run]:
    """Run a recording's sources through a profile's estimators (module docstring)."""
    pipes = profile_pipelines(profile, heading_calib)
    stamps: list[int] = []
    msgs = []
    for kind, msg, recv_ns in source_messages(path, vid):
        msgs.append((kind, msg))
        stamps.append(recv_ns)
    runs = run_services(pipes, msgs, stamp=stamps)
    if out_path is not None:
        write_runs(out_path, runs, vid)
    return runs


def write_runs(out_path: str | Path, runs: dict[str, Run], vid: str):
    """Every output of an offline run into an MCAP recording, in the order produced."""
    tagged = []
    for name, run in runs.items():
        for kind, items in run.outputs.items():
            for i, msg in enumerate(items):
                key = keys.of_kind(vid, kind, name)
                tagged.append((run.stamp_ns[kind][i], key, kind, msg))
    tagged.sort(key=lambda x: x[0])
    counts: dict[str, int] = defaultdict(int)
    with recording.RecordingWriter(out_path) as w:
        for ns, key, kind, msg in tagged:
            w.write(key, messages.encode(kind, msg), ns)
            counts[key] += 1
    return dict(counts)
