"""The heading service: the core on the bus (``python -m services.heading``).

Subscribes ``imu`` (every sample; the compass uses the fresh mag ones),
``attitude`` (matched to its IMU sample by seq) and ``gps`` (applied at a
time-stamped point of the IMU stream: ``shared.ordering``, so estimates do
not depend on arrival order); publishes ``heading``,
``diag/heading`` and, on every change, the calibration on ``calib/mag``.

The calibration is a queryable on ``keys.calib_mag(vid)``: a get without
payload returns it (a ``calib_mag`` message); a get whose payload is a
msgpack map of ``calib_mag`` fields sets them (partial maps are merged onto
the calibration in force: the thesis's live A, B, h, k adjustment) and
returns the result, or replies an error saying why it was refused.  Every
change is saved to ``calib_path`` (JSON, written atomically) and loaded
from there at start.

Project extensions (interface fields untouched):

* ``heading``: ``heading_source`` ("mag", "gps_course" or "gyro": what
  last corrected the heading; "gyro" when neither did lately and the gyro
  carries it), ``heading_std`` rad.  ``field`` is the magnitude of the last
  calibrated (raw while uncalibrated) field, 0.0 before any field arrived.
  No heading is published before the first compass or GPS-course fix.
* ``diag/heading``: ``disturbed`` (count of compass samples rejected as
  disturbed so far); ``source`` is "mag" or "gps_course"; reasons: nil
  (fused), "init", "reset: ...", "gate", "disturbed: ...",
  "uncalibrated: gps course in use".
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import msgpack

from services.heading.calib import CalibrationError
from services.heading.core import HeadingCore, SampleDropped, calib_message
from services.heading.settings import HeadingSettings
from shared import keys, messages
from shared.ordering import AidingQueue, SeqPairer
from shared.runtime import Service, load_service_config, service_args

_ENVELOPE = tuple(messages.COMMON)


def save_calibration(path: str, msg: dict):
    """Write the calibration fields (no envelope) to ``path`` atomically."""
    fields = {k: v for k, v in msg.items() if k not in _ENVELOPE}
    tmp = Path(f"{path}.tmp")
    tmp.write_text(json.dumps(fields, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def load_calibration(core: HeadingCore, path: str) -> str | None:
    """Load ``path`` into ``core``; returns an error reason, or None."""
    try:
        fields = json.loads(Path(path).read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        return f"calibration file {path}: {exc}"
    if not isinstance(fields, dict) or fields.get("method") in (None, "none"):
        return f"calibration file {path}: no calibration in it"
    fields.pop("source", None)
    try:
        core.update_calibration(fields, source="file")
    except CalibrationError as exc:
        return f"calibration file {path}: {exc}"
    return None


class HeadingShell:
    def __init__(self, service: Service, settings: HeadingSettings):
        self.service = service
        self.settings = settings
        self.core = HeadingCore(settings)
        vid = service.vid
        if settings.calib_path:
            error = load_calibration(self.core, settings.calib_path)
            if error:
                service.count_error(error)
                print(error, file=sys.stderr, flush=True)
        self.pubs = {
            "heading": service.publisher(keys.heading(vid), "heading"),
            "diag": service.publisher(keys.diag(vid, "heading"), "diag"),
            "calib_mag": service.publisher(keys.calib_mag(vid), "calib_mag", sensor_stream=False),
        }
        self._pairs = SeqPairer()
        self._aiding = AidingQueue()
        self._on_imu = self.on_input(self.core.on_imu)
        self._on_attitude = self.on_input(self.core.on_attitude)
        on_gps = self.on_input(self.core.on_gps)
        service.subscribe(keys.imu(vid), "imu", lambda m: self.step(self._pairs.add_imu(m)))
        service.subscribe(keys.attitude(vid), "attitude",
                          lambda m: self.step(self._pairs.add_derived(m)))
        service.subscribe(keys.gps(vid), "gps", lambda m: self._aiding.push(m, on_gps))
        service.queryable(keys.calib_mag(vid), self.on_query)

    def step(self, pairs: list):
        """Feed (imu, its attitude or None) pairs to the core, GPS at its due point."""
        for imu, attitude in pairs:
            self._aiding.release(imu["t"])
            if attitude is not None:
                self._on_attitude(attitude)
            self._on_imu(imu)

    def on_input(self, step):
        def handle(msg):
            try:
                out = step(msg)
            except SampleDropped as exc:
                self.service.count_dropped(str(exc))
                return
            for kind, m in out:
                self.pubs[kind].put(m)
                if kind == "calib_mag":
                    self.persist(m)
        return handle

    def persist(self, msg: dict):
        if not self.settings.calib_path:
            return
        try:
            save_calibration(self.settings.calib_path, msg)
        except OSError as exc:
            self.service.count_error(f"cannot save calibration: {exc}")

    def current_message(self) -> dict:
        t = self.core.state.t_imu if self.core.state.t_imu is not None else 0.0
        return calib_message(self.core.calibration, t, time.monotonic_ns())

    def on_query(self, query):
        key = keys.calib_mag(self.service.vid)
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if payload:
                try:
                    update = messages.unpack(payload)
                    self.core.update_calibration(update, source="manual")
                except (messages.MessageError, CalibrationError) as exc:
                    self.service.count_dropped(f"calibration refused: {exc}")
                    query.reply_err(str(exc).encode())
                    return
                msg = self.current_message()
                self.pubs["calib_mag"].put(msg)
                self.persist(msg)
            else:
                msg = self.current_message()
            query.reply(key, msgpack.packb(msg, use_bin_type=True))
        finally:
            query.drop()


def main():
    args = service_args("Heading: tilt-compensated compass, calibration, GPS course").parse_args()
    bus, settings = load_service_config(args, "heading", HeadingSettings)
    service = Service("heading", bus)
    HeadingShell(service, settings)
    service.run()


if __name__ == "__main__":
    main()
