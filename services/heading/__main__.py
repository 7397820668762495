"""The heading service: the core on the bus (``python -m services.heading``).

Subscribes ``imu`` (every sample; the compass uses the fresh mag ones),
``attitude`` (matched to its IMU sample by seq) and ``gps`` (applied at a
time-stamped point of the IMU stream), through the generic shell and its
input schedule (``shared.shell``, ``shared.schedule``: estimates do not
depend on arrival order); publishes ``heading``, ``diag/heading`` and, on
every change, the calibration on ``calib/mag``.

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

from services.heading import NAME, make_core
from services.heading.calib import CalibrationError
from services.heading.core import HeadingCore, calib_message
from services.heading.settings import HeadingSettings
from shared import keys, messages
from shared.profile import ServiceConfig
from shared.runtime import Service
from shared.shell import CoreShell, serve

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
    for name in ("source", "note", "sensor_id"):
        fields.pop(name, None)
    try:
        core.update_calibration(fields, source="file")
    except CalibrationError as exc:
        return f"calibration file {path}: {exc}"
    return None





class HeadingWiring:
    """The heading core in the generic shell, plus its calibration queryable and file."""

    def __init__(self, service: Service, core: HeadingCore, config: ServiceConfig):
        self.service = service
        self.settings = s = config.settings
        self.core = core
        # one file per vehicle and magnetometer: a swapped board does not start
        # from another's calibration (and a loaded one is checked before use)
        self.calib_path = None if not s.calib_path else s.calib_path.format(
            vid=service.vid, sensor_id=s.sensor_id)
        if self.calib_path:
            error = load_calibration(core, self.calib_path)
            if error:
                service.count_error(error)
                print(error, file=sys.stderr, flush=True)
        self.shell = CoreShell(service, core, config)
        self.shell.after_publish("calib_mag", self.persist)
        service.queryable(keys.calib_mag(service.vid), self.on_query)

    def persist(self, msg: dict):
        note = msg.get("note") or ""
        if note.startswith("set aside"):
            self.service.count_error(f"magnetometer calibration {note}")
        if not self.calib_path or msg["method"] == "none":
            return  # a calibration set aside stays in its file until a new one replaces it
        try:
            save_calibration(self.calib_path, msg | {"sensor_id": self.settings.sensor_id})
        except OSError as exc:
            self.service.count_error(f"cannot save calibration: {exc}")

    def current_message(self) -> dict:
        t = self.core.state.t_imu if self.core.state.t_imu is not None else 0.0
        st = self.core.state
        note = None if st.set_aside_reason is None else f"set aside: {st.set_aside_reason}"
        if st.pending is not None:
            note = "loaded, waiting to be checked against the live field"
        return calib_message(self.core.calibration, t, time.monotonic_ns(), note=note,
                             sensor_id=self.settings.sensor_id)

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
                self.shell.publish("calib_mag", self.current_message())
            msg = self.current_message()
            query.reply(key, msgpack.packb(msg, use_bin_type=True))
        finally:
            query.drop()


def main(argv=None):
    serve(NAME, "Heading: tilt-compensated compass, calibration, GPS course", HeadingSettings,
          lambda settings, args: make_core(settings),
          wire=lambda service, core, config, args: HeadingWiring(service, core, config),
          argv=argv)


if __name__ == "__main__":
    main()
