"""``ins export``: a recording for Foxglove, or as spreadsheet-ready CSV files.

Foxglove (``export_foxglove``) writes a new MCAP file holding, beside the
recording's own msgpack channels (so it is still a recording):

* ``/<key>`` for every key: the same messages as JSON with the kind's JSON
  Schema, so Foxglove's Plot and Raw Messages panels show every field
  (``/ins/uav0/diag/attitude.test_ratio``, ``/ins/uav0/imu.acc[0]``);
* in Foxglove's own schemas (protobuf, from the ``foxglove-sdk`` package):

  - ``/ins/{vid}/attitude/pose`` ``foxglove.PoseInFrame``: the attitude
    quaternion in frame ``ned`` at the newest ``nav`` position;
  - ``/ins/{vid}/nav/pose`` ``foxglove.PoseInFrame``: ``nav`` position with
    the newest attitude;
  - ``/ins/{vid}/tf`` ``foxglove.FrameTransform``: ``ned`` -> ``{vid}`` (the
    body, FRD) at each attitude, and once ``map`` -> ``ned``, where ``map``
    is east-north-up as Foxglove's 3D panel expects;
  - ``/ins/{vid}/gps/fix`` and ``/ins/{vid}/nav/fix`` ``foxglove.LocationFix``
    for the Map panel (GPS epochs with a fix; nav with its ``pos_std`` as
    the diagonal covariance, east-north-up).

Timestamps are the recording's own: ``log_time`` the receive time,
``publish_time`` and the messages' ``timestamp`` the message ``t`` (host
monotonic clock; Foxglove shows them as times after 1970-01-01).

CSV (``export_csv``) writes one file per key, ``ins_uav0_imu.csv``: a row
per message, a column per field, vectors split into components (``acc_x``,
``pos_ned_n``, ``q_w``), the unit in each header (``acc_x [m/s^2]``).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections import defaultdict
from pathlib import Path

from shared import keys, messages, recording

XYZ = ("x", "y", "z")
NED = ("n", "e", "d")
WXYZ = ("w", "x", "y", "z")
RPY = ("roll", "pitch", "yaw")

# kind -> field -> (unit, names of the vector's components or None)
UNITS: dict[str, dict[str, tuple[str, tuple[str, ...] | None]]] = {
    "common": {"t": ("s", None), "src_ns": ("ns", None)},
    "imu_raw": {"t_us": ("us", None), "acc_counts": ("counts", XYZ),
                "gyr_counts": ("counts", XYZ), "mag_counts": ("counts", XYZ)},
    "imu": {"acc": ("m/s^2", XYZ), "gyr": ("rad/s", XYZ), "mag": ("uT", XYZ)},
    "gps": {"lat": ("deg", None), "lon": ("deg", None), "alt": ("m", None),
            "geoid_sep": ("m", None), "speed": ("m/s", None), "course": ("rad", None)},
    "attitude": {"roll": ("rad", None), "pitch": ("rad", None), "yaw": ("rad", None),
                 "q": ("", WXYZ), "std": ("rad", RPY), "gyro_bias": ("rad/s", XYZ)},
    "heading": {"heading": ("rad", None), "heading_true": ("rad", None), "field": ("uT", None),
                "heading_std": ("rad", None)},
    "nav": {"pos_ned": ("m", NED), "vel_ned": ("m/s", NED), "lat": ("deg", None),
            "lon": ("deg", None), "alt": ("m", None), "pos_std": ("m", NED)},
    "nav_origin": {"lat0": ("deg", None), "lon0": ("deg", None), "alt0": ("m", None)},
    "status": {"uptime_s": ("s", None), "bytes": ("B", None)},
    "truth_nav": {"pos_ned": ("m", NED), "vel_ned": ("m/s", NED), "q": ("", WXYZ),
                  "roll": ("rad", None), "pitch": ("rad", None), "yaw": ("rad", None)},
    "truth_imu": {"acc": ("m/s^2", XYZ), "gyr": ("rad/s", XYZ), "mag": ("uT", XYZ),
                  "acc_bias": ("m/s^2", XYZ), "gyr_bias": ("rad/s", XYZ),
                  "mag_hard_iron": ("uT", XYZ)},
    "odom": {"speed": ("m/s", None)},
    "calib_mag": {"hard_iron_uT": ("uT", XYZ), "field_uT": ("uT", None),
                  "inclination": ("rad", None)},
}


def _decode(key: str, payload: bytes) -> dict | None:
    """The message on ``key``, validated when its kind is known; None if unusable."""
    kind = keys.kind_of(key)
    try:
        msg = messages.decode(kind, payload) if kind in messages.SCHEMAS \
            else messages.unpack(payload)
    except messages.MessageError:
        return None
    return msg if isinstance(msg, dict) else None


# ---- Foxglove ------------------------------------------------------------------------

# map (east-north-up) -> ned: a half turn about (1, 1, 0)/sqrt(2).
_MAP_FROM_NED_XYZW = (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)


class FoxgloveConverter:
    """Turns bus messages into Foxglove messages (pure: no file, no clock).

    ``convert(key, msg)`` returns ``[(topic, foxglove message), ...]``; the
    pose of one stream takes the newest value of the other (attitude for
    nav, nav position for attitude).  ``json_copy(key, msg)`` is the
    message's JSON channel: ``(topic, schema or None, data)``.
    """

    def __init__(self, static_every_s: float | None = None):
        """static_every_s: repeat ``map`` -> ``ned`` this often (live: for clients that
        join later); None sends it once."""
        import foxglove.messages as fm
        self.fm = fm
        self._static_every_s = static_every_s
        self._q_wxyz: dict[str, list[float]] = {}
        self._pos_ned_m: dict[str, list[float]] = {}
        self._map_sent_t: float | None = None

    def _stamp(self, t_s: float):
        sec = math.floor(t_s)
        return self.fm.Timestamp(sec=sec, nsec=min(999_999_999, round((t_s - sec) * 1e9)))

    def _quat(self, q_wxyz):
        w, x, y, z = q_wxyz
        return self.fm.Quaternion(x=x, y=y, z=z, w=w)

    def _vec(self, v):
        return self.fm.Vector3(x=v[0], y=v[1], z=v[2])

    def convert(self, key: str, msg: dict) -> list[tuple[str, object]]:
        fm = self.fm
        kind = keys.kind_of(key)
        parts = key.split("/")
        if kind not in ("attitude", "nav", "gps"):
            return []
        vid = parts[1]
        base = f"/{keys.ROOT}/{vid}"
        stamp = self._stamp(msg["t"])
        out = []
        if kind == "attitude":
            q = self._q_wxyz[vid] = msg["q"]
            pos = self._pos_ned_m.get(vid, [0.0, 0.0, 0.0])
            every_s, last_t = self._static_every_s, self._map_sent_t
            if last_t is None or (every_s is not None and msg["t"] - last_t >= every_s):
                self._map_sent_t = msg["t"]
                out.append((f"{base}/tf", fm.FrameTransform(
                    timestamp=stamp, parent_frame_id="map", child_frame_id="ned",
                    translation=self._vec([0.0, 0.0, 0.0]),
                    rotation=fm.Quaternion(x=_MAP_FROM_NED_XYZW[0], y=_MAP_FROM_NED_XYZW[1],
                                           z=_MAP_FROM_NED_XYZW[2], w=_MAP_FROM_NED_XYZW[3]))))
            out.append((f"{base}/attitude/pose", fm.PoseInFrame(
                timestamp=stamp, frame_id="ned",
                pose=fm.Pose(position=self._vec(pos), orientation=self._quat(q)))))
            out.append((f"{base}/tf", fm.FrameTransform(
                timestamp=stamp, parent_frame_id="ned", child_frame_id=vid,
                translation=self._vec(pos), rotation=self._quat(q))))
        elif kind == "nav":
            pos = self._pos_ned_m[vid] = msg["pos_ned"]
            q = self._q_wxyz.get(vid, [1.0, 0.0, 0.0, 0.0])
            out.append((f"{base}/nav/pose", fm.PoseInFrame(
                timestamp=stamp, frame_id="ned",
                pose=fm.Pose(position=self._vec(pos), orientation=self._quat(q)))))
            if msg["lat"] is not None and msg["lon"] is not None:
                std = msg["pos_std"]
                cov, cov_type = [0.0] * 9, fm.LocationFixPositionCovarianceType.Unknown
                if std is not None:  # NED std -> ENU diagonal
                    cov[0], cov[4], cov[8] = std[1] ** 2, std[0] ** 2, std[2] ** 2
                    cov_type = fm.LocationFixPositionCovarianceType.DiagonalKnown
                out.append((f"{base}/nav/fix", fm.LocationFix(
                    timestamp=stamp, frame_id=vid, latitude=msg["lat"], longitude=msg["lon"],
                    altitude=msg["alt"] if msg["alt"] is not None else 0.0,
                    position_covariance=cov, position_covariance_type=cov_type)))
        elif msg["fix"] > 0 and msg["lat"] is not None and msg["lon"] is not None:
            out.append((f"{base}/gps/fix", fm.LocationFix(
                timestamp=stamp, frame_id=vid, latitude=msg["lat"], longitude=msg["lon"],
                altitude=msg["alt"] if msg["alt"] is not None else 0.0)))
        return out


def json_copy(key: str, msg: dict) -> tuple[str, tuple[str, str, bytes] | None, bytes]:
    """The JSON channel of a message: ``("/" + key, its kind's JSON Schema, JSON bytes)``."""
    return (f"/{key}", recording.kind_schema(keys.kind_of(key)),
            json.dumps(_json_ready(msg), allow_nan=False).encode())


def _json_ready(value):
    """msgpack values as JSON can carry them (bytes as hex)."""
    if isinstance(value, dict):
        return {str(k): _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, bytes):
        return value.hex()
    return value


def export_foxglove(src: str | os.PathLike, dst: str | os.PathLike,
                    only: str | list[str] | None = None) -> dict[str, int]:
    """Write ``dst``: the recording ``src`` plus its Foxglove channels; messages per topic."""
    convert = FoxgloveConverter()
    counts: dict[str, int] = defaultdict(int)
    schemas: dict[str, tuple[str, str, bytes]] = {}
    with recording.RecordingWriter(dst, flush_period_s=10.0, chunk_bytes=4 * 2**20) as out:
        for key, receive_ns, payload in recording.read_recording(src, only=only):
            out.write(key, payload, receive_ns)
            counts[key] += 1
            msg = _decode(key, payload)
            if msg is None:
                continue
            publish_ns = recording.message_time_ns(payload) or receive_ns
            topic, schema, data = json_copy(key, msg)
            out.write_other(topic, "json", schema, data, receive_ns, publish_ns)
            counts[topic] += 1
            for topic, fmsg in convert.convert(key, msg):
                name = type(fmsg).__name__
                if name not in schemas:
                    s = type(fmsg).get_schema()
                    schemas[name] = (s.name, s.encoding, bytes(s.data))
                out.write_other(topic, "protobuf", schemas[name], fmsg.encode(), receive_ns,
                                publish_ns)
                counts[topic] += 1
    return dict(counts)


# ---- CSV ----------------------------------------------------------------------------


def _flat(kind: str | None, msg: dict) -> dict[str, tuple[str, str, object]]:
    """Column -> (field, unit, value) of one message: vectors split, maps one level deep."""
    units = UNITS["common"] | UNITS.get(kind or "", {})
    out: dict[str, tuple[str, str, object]] = {}
    for name, value in msg.items():
        if name == "v":
            continue
        unit, parts = units.get(name, ("", None))
        if isinstance(value, dict):
            for sub, v in value.items():
                out[f"{name}.{sub}"] = (name, "", v)
        elif isinstance(value, (list, tuple)):
            names = parts if parts is not None and len(parts) == len(value) \
                else [str(i) for i in range(len(value))]
            for part, v in zip(names, value):
                out[f"{name}_{part}"] = (name, unit, v)
        elif value is None and parts is not None:  # an optional vector that is nil
            for part in parts:
                out[f"{name}_{part}"] = (name, unit, None)
        else:
            out[name] = (name, unit, value)
    return out


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, bytes):
        return value.hex()
    return str(value)


def csv_name(key: str) -> str:
    return key.replace("/", "_") + ".csv"


def export_csv(src: str | os.PathLike, out_dir: str | os.PathLike,
               only: str | list[str] | None = None) -> dict[str, tuple[Path, int, int]]:
    """One CSV per key in ``out_dir``; key -> (file, rows, undecodable samples left out)."""
    rows: dict[str, list[dict]] = defaultdict(list)
    bad: dict[str, int] = defaultdict(int)
    for key, receive_ns, payload in recording.read_recording(src, only=only):
        msg = _decode(key, payload)
        if msg is None:
            bad[key] += 1
            continue
        rows[key].append({"receive_time": ("receive_time", "s", receive_ns * 1e-9)}
                         | _flat(keys.kind_of(key), msg))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    done = {}
    for key in sorted(set(rows) | set(bad)):
        # columns grouped by field, both in order of first appearance
        fields: dict[str, dict[str, str]] = {}
        for row in rows[key]:
            for column, (field, unit, _) in row.items():
                fields.setdefault(field, {}).setdefault(column, unit)
        columns = {c: u for group in fields.values() for c, u in group.items()}
        path = out_dir / csv_name(key)
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow([f"{c} [{u}]" if u else c for c, u in columns.items()])
            for row in rows[key]:
                w.writerow([_cell(row[c][2]) if c in row else "" for c in columns])
        done[key] = (path, len(rows[key]), bad[key])
    return done

