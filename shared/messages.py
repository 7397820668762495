"""Bus messages (interface sections 2-4) as code: encode, decode, validate.

A message is a plain ``dict`` with string keys.  Every message carries
``v`` (= 1), ``t`` (s, host monotonic timeline) and ``src_ns`` (int ns).
Vectors are lists of floats; a missing optional value is ``None`` (msgpack
nil), never NaN.  Publishers may add fields; validation checks the fields
named in the schema and passes the others through untouched.

``decode`` raises ``MessageError`` with a human-readable reason for anything
it cannot accept: undecodable bytes, a missing field, a wrong type or a
non-finite number.  Receivers count and drop those (the runtime does).
Fields of ``OPTIONAL_FIELDS`` may be left out; when present they are
checked like the others.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgpack

VERSION = 1


class MessageError(ValueError):
    """A payload that is not a valid message of its kind."""


@dataclass(frozen=True)
class Field:
    """Type of one message field.

    kind: "float", "int", "bool", "str", "any"; ``length`` makes it a list of
    that many elements (``-1``: a list of any length); ``optional`` allows nil.
    """

    kind: str
    length: int | None = None
    optional: bool = False


F = Field("float")
I = Field("int")
B = Field("bool")
S = Field("str")
V3 = Field("float", 3)
V4 = Field("float", 4)
I3 = Field("int", 3)
OF = Field("float", optional=True)
OV3 = Field("float", 3, optional=True)
OS = Field("str", optional=True)
OI = Field("int", optional=True)
VN = Field("float", -1)

COMMON = {"v": I, "t": F, "src_ns": I}

# Fields that may be absent altogether (not only nil): extensions added after
# other publishers existed.  Checked when present, as the schema says.
OPTIONAL_FIELDS: dict[str, dict[str, Field]] = {
    # The receiver's own figures (project extension, README "Project
    # extensions"): vel_ned [3] m/s, h_acc_m / v_acc_m 1-sigma position
    # accuracy per horizontal axis / vertical, speed_acc_m_s, course_acc_rad,
    # pdop, vdop, and protocol "nmea" | "ubx" | "mavlink".
    "gps": {
        "vel_ned": OV3, "h_acc_m": OF, "v_acc_m": OF, "speed_acc_m_s": OF,
        "course_acc_rad": OF, "pdop": OF, "vdop": OF, "protocol": OS,
    },
}

SCHEMAS: dict[str, dict[str, Field]] = {
    "imu_raw": {
        "seq": I, "t_us": I, "acc_counts": I3, "gyr_counts": I3, "mag_counts": I3, "flags": I,
    },
    "imu": {"seq": I, "acc": V3, "gyr": V3, "mag": OV3},
    # lat, lon, alt, hdop, speed are nil while the receiver has no fix (extension).
    "gps": {
        "utc": OS, "lat": OF, "lon": OF, "alt": OF, "geoid_sep": OF, "fix": I, "sats": OI,
        "hdop": OF, "speed": OF, "course": OF,
    },
    "attitude": {
        "seq": I, "roll": F, "pitch": F, "yaw": F, "q": V4, "std": V3, "gyro_bias": V3,
    },
    "heading": {"heading": F, "heading_true": OF, "calibrated": B, "field": F},
    "nav": {
        "source": S, "pos_ned": V3, "vel_ned": V3, "lat": OF, "lon": OF, "alt": OF,
        "pos_std": OV3,
    },
    "nav_origin": {"lat0": F, "lon0": F, "alt0": F},
    "diag": {
        "source": S, "innov": VN, "innov_var": VN, "test_ratio": F, "fused": B, "reason": OS,
    },
    "status": {
        "service": S, "host": S, "pid": I, "uptime_s": F, "rx": I, "tx": I, "dropped": I,
        "errors": I, "last_error": OS,
    },
    # Project extensions (not in the public interface, documented in README).
    "truth_nav": {"pos_ned": V3, "vel_ned": V3, "q": V4, "roll": F, "pitch": F, "yaw": F},
    "truth_imu": {"seq": I, "acc": V3, "gyr": V3, "mag": V3},
    "odom": {"speed": F},
    # t: the data time up to which the service has handled its inputs and
    # published what they gave (keys.progress).
    "progress": {"service": S},
    "nav_claim": {"source": S},
    # Magnetometer calibration of the heading service (queryable and updates
    # on keys.calib_mag): m_cal = soft_iron @ (m_raw - hard_iron_uT), soft_iron
    # row-major 3x3; method "ellipsoid" | "planar" | "sphere" | "minmax" |
    # "manual" | "none"; source "auto" | "manual" | "file" | "none"; field_uT
    # expected calibrated magnitude (planar: horizontal); inclination rad
    # (dip, down positive) or nil; planar_* the thesis's ellipse (semi-axes
    # A, B and centre h, k in uT, axis angle rad) when method is "planar";
    # quality figures of the fit or nil (see services/heading/calib.py).
    "calib_mag": {
        "method": S, "source": S, "hard_iron_uT": V3, "soft_iron": Field("float", 9),
        "field_uT": OF, "inclination": OF, "planar_a_uT": OF, "planar_b_uT": OF,
        "planar_h_uT": OF, "planar_k_uT": OF, "planar_angle": OF, "coverage": OF,
        "heading_coverage": OF, "residual_rms_uT": OF, "cond": OF, "n_samples": OI,
        "note": OS, "sensor_id": OS,
    },
}


def _check_scalar(name: str, kind: str, value):
    if kind == "float":
        # bool is an int subclass in Python: never accept it as a number.
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MessageError(f"field {name!r}: expected a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise MessageError(f"field {name!r}: non-finite number {value!r}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageError(f"field {name!r}: expected an integer, got {type(value).__name__}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise MessageError(f"field {name!r}: expected a bool, got {type(value).__name__}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise MessageError(f"field {name!r}: expected a string, got {type(value).__name__}")
        return value
    return value


def _finite_floats(values) -> bool:
    """Every element a float (not an int, bool or anything else) and finite: the
    common case, checked at once; anything else goes element by element."""
    return all(type(x) is float for x in values) and all(map(math.isfinite, values))


def _check_field(name: str, spec: Field, value):
    if value is None:
        if spec.optional:
            return None
        raise MessageError(f"field {name!r}: required, got nil")
    if spec.length is None:
        if spec.kind == "float" and type(value) is float and math.isfinite(value):
            return value
        return _check_scalar(name, spec.kind, value)
    if not isinstance(value, (list, tuple)):
        raise MessageError(f"field {name!r}: expected a list, got {type(value).__name__}")
    if spec.length >= 0 and len(value) != spec.length:
        raise MessageError(f"field {name!r}: expected {spec.length} elements, got {len(value)}")
    if spec.kind == "float" and _finite_floats(value):
        return list(value)
    return [_check_scalar(f"{name}[{i}]", spec.kind, x) for i, x in enumerate(value)]


_WITH_COMMON = {kind: COMMON | schema for kind, schema in SCHEMAS.items()}


def validate(kind: str, msg) -> dict:
    """Check ``msg`` against the schema of ``kind``; return it normalised.

    Normalised means ints accepted where floats are expected come back as
    floats and vectors come back as lists.  Fields outside the schema are
    kept as they are.
    """
    if not isinstance(msg, dict):
        raise MessageError(f"expected a map, got {type(msg).__name__}")
    schema = _WITH_COMMON.get(kind)
    if schema is None:
        raise MessageError(f"unknown message kind {kind!r}")
    out = dict(msg)
    for name, spec in schema.items():
        if name not in msg:
            raise MessageError(f"field {name!r}: missing")
        out[name] = _check_field(name, spec, msg[name])
    for name, spec in OPTIONAL_FIELDS.get(kind, {}).items():
        if name in msg:
            out[name] = _check_field(name, spec, msg[name])
    if out["v"] != VERSION:
        raise MessageError(f"unsupported version v={out['v']!r}")
    return out


def make(kind: str, t: float, src_ns: int, **fields) -> dict:
    """Build and validate a message of ``kind``."""
    return validate(kind, {"v": VERSION, "t": t, "src_ns": src_ns, **fields})


def encode(kind: str, msg: dict) -> bytes:
    """Validate and pack; raises MessageError rather than put a bad message on the bus."""
    return msgpack.packb(validate(kind, msg), use_bin_type=True)


def unpack(payload: bytes):
    """Unpack msgpack bytes without schema checks (for tools)."""
    try:
        return msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise MessageError(f"undecodable payload: {exc}") from None


def decode(kind: str, payload: bytes) -> dict:
    """Unpack and validate a payload of ``kind``."""
    return validate(kind, unpack(bytes(payload)))
