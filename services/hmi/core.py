"""The HMI's model: latest values, decimated history, frames for the page, CSV.

Pure: no Zenoh, no web server, no clock reads.  Time is an input: the shell
passes ``now_s`` (its monotonic clock at receipt, and at each panel tick),
because what the HMI shows is about arrival (is a stream stale?), not about
the estimators' sample times.

The page gets one frame per panel tick (``tick``): the newest sample of
every stream that arrived since the previous tick, as one history row, so
100-1000 Hz streams reach the browser at the panel rate.  A stream with no
new sample leaves its columns empty in that row (a gap in the plots, a blank
cell in the CSV); a stream silent for ``stale_after_s`` is flagged stale.

Angles are shown in degrees (the HMI is a human edge); every column name
carries its unit.

No message can break the page: the shell drops payloads larger than
``max_payload_bytes``, validation (``shared.messages``) drops wrong types
and non-finite numbers, and the core keeps only the fields the schema of
each kind names (a sender's extra fields, of any type, never reach the
page), with strings cut to ``max_text_chars``.  Every number the core
computes for the page is finite or None.  The status table holds at most
``max_services`` rows; a row silent for ``status_expire_s`` leaves it.
"""

from __future__ import annotations

import csv
import io
import math
from collections import deque

import numpy as np

from services.hmi.settings import HmiSettings
from shared import G0_M_S2, messages
from shared.earth import LocalFrame
from shared.frames import quat_to_dcm

STREAMS = ("imu", "imu_raw", "attitude", "heading", "nav", "nav_origin", "gps", "truth_nav")

_DEG = 180.0 / math.pi

COLUMNS = (
    "time_s",
    "imu_t_s", "acc_x_m_s2", "acc_y_m_s2", "acc_z_m_s2",
    "gyr_x_deg_s", "gyr_y_deg_s", "gyr_z_deg_s",
    "mag_x_uT", "mag_y_uT", "mag_z_uT", "mag_cal_x_uT", "mag_cal_y_uT",
    "lin_acc_n_m_s2", "lin_acc_e_m_s2", "lin_acc_d_m_s2",
    "att_t_s", "roll_deg", "pitch_deg", "yaw_deg",
    "roll_std_deg", "pitch_std_deg", "yaw_std_deg",
    "heading_t_s", "heading_deg", "heading_true_deg", "heading_calibrated", "field_uT",
    "nav_t_s", "nav_source", "pos_n_m", "pos_e_m", "pos_d_m",
    "vel_n_m_s", "vel_e_m_s", "vel_d_m_s", "pos_std_n_m", "pos_std_e_m", "pos_std_d_m",
    "nav_lat_deg", "nav_lon_deg",
    "truth_pos_n_m", "truth_pos_e_m", "truth_pos_d_m",
    "truth_roll_deg", "truth_pitch_deg", "truth_yaw_deg",
    "gps_t_s", "gps_lat_deg", "gps_lon_deg", "gps_alt_m", "gps_fix", "gps_sats", "gps_hdop",
    "gps_speed_m_s", "gps_n_m", "gps_e_m",
)


def _deg(x: float | None) -> float | None:
    return None if x is None else x * _DEG


def _finite(x):
    """A float for the page: finite, or None (JSON has no NaN or infinity)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _vec(prefix: str, v, suffix: str, axes: str = "xyz") -> dict:
    if v is None:
        return {f"{prefix}_{a}_{suffix}": None for a in axes}
    return {f"{prefix}_{a}_{suffix}": _finite(float(x)) for a, x in zip(axes, v)}


def schema_fields(kind: str, msg: dict, max_text_chars: int) -> dict:
    """Only the fields the schema of ``kind`` names, of a validated message.

    Validation has checked their types and that numbers are finite; a string
    longer than ``max_text_chars`` is cut, with an ellipsis.
    """
    out = {}
    for name in messages.COMMON | messages.SCHEMAS[kind]:
        value = msg[name]
        if isinstance(value, str) and len(value) > max_text_chars:
            value = value[:max_text_chars] + "\u2026"
        out[name] = value
    return out


class Calibration:
    """The heading service's magnetometer calibration, as the HMI applies it.

    ``m_cal = soft_iron @ (m_raw - hard_iron_uT)`` (the heading service's
    model, ``services/heading/calib.py``).  msg: a validated ``calib_mag``
    message (soft_iron row-major 3x3).  Raises ValueError for method "none"
    (the heading service has no calibration).
    """

    def __init__(self, msg: dict):
        if msg["method"] == "none":
            raise ValueError("the heading service has no calibration yet")
        self.msg = schema_fields("calib_mag", msg, 200)
        self.hard_iron_b_uT = np.asarray(msg["hard_iron_uT"], dtype=float)
        self.soft_iron = np.asarray(msg["soft_iron"], dtype=float).reshape(3, 3)

    def apply_xy(self, mag_b_uT) -> tuple[float | None, float | None]:
        """Calibrated body x, y (uT) of a raw field (3,) uT (None where not finite)."""
        with np.errstate(all="ignore"):
            m = self.soft_iron @ (np.asarray(mag_b_uT, dtype=float) - self.hard_iron_b_uT)
        return _finite(float(m[0])), _finite(float(m[1]))


PLANAR_FIELDS = ("a_uT", "b_uT", "h_uT", "k_uT")


def calib_put_message(planar) -> dict:
    """The partial ``calib_mag`` map a page's calibration controls put.

    planar: the thesis's controls (seed notes 5.1.3) as a map of semi-axes
    ``a_uT``, ``b_uT`` (the HMI's A and B) and centre ``h_uT``, ``k_uT`` (its
    x and y shift) of the raw x-y ellipse.  The heading service merges the
    ``planar_*`` fields onto its calibration.  Raises ValueError for
    anything else.
    """
    if not isinstance(planar, dict) or set(planar) != set(PLANAR_FIELDS):
        raise ValueError(f"planar calibration needs exactly {', '.join(PLANAR_FIELDS)}")
    out = {}
    for name in PLANAR_FIELDS:
        x = planar[name]
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ValueError(f"{name} must be a finite number, got {x!r}")
        out[f"planar_{name}"] = float(x)
    if out["planar_a_uT"] <= 0 or out["planar_b_uT"] <= 0:
        raise ValueError("A and B must be > 0")
    return out


class HmiCore:
    """Latest samples, status table, history and calibration of one vehicle."""

    def __init__(self, settings: HmiSettings, start_s: float):
        self.settings = settings
        self.start_s = start_s
        self.latest: dict[str, dict] = {}
        self.arrival_s: dict[str, float] = {}
        self._fresh: set[str] = set()
        self.status: dict[str, tuple[dict, float]] = {}
        self.history: deque[dict] = deque(maxlen=self.history_rows)
        self.mag_b_uT: deque[tuple[float, float, float]] = deque(maxlen=self.history_rows)
        self.calibration: Calibration | None = None
        self.calib_error: str | None = None
        self._calib_changed = False
        self._local: LocalFrame | None = None
        self._mag_new_b_uT: list | None = None  # newest magnetometer sample since the tick
        self.swap: dict | None = None  # the navigator swap in progress or last done
        self._swap_changed = False

    @property
    def history_rows(self) -> int:
        return max(1, int(self.settings.history_s * self.settings.panel_rate_hz))

    # ---- inputs -----------------------------------------------------------
    def on_message(self, stream: str, msg: dict, now_s: float):
        """A validated message of ``stream`` (one of STREAMS, its kind) arrived at ``now_s``."""
        if stream not in STREAMS:
            raise ValueError(f"unknown stream {stream!r}")
        msg = schema_fields(stream, msg, self.settings.max_text_chars)
        self.latest[stream] = msg
        self.arrival_s[stream] = now_s
        self._fresh.add(stream)
        if stream == "imu" and msg["mag"] is not None:
            self._mag_new_b_uT = msg["mag"]
        if stream == "nav_origin":
            on_earth = abs(msg["lat0"]) <= 90.0 and abs(msg["lon0"]) <= 180.0 \
                and abs(msg["alt0"]) < 1e5
            self._local = LocalFrame(msg["lat0"], msg["lon0"], msg["alt0"]) if on_earth \
                else None

    def on_status(self, msg: dict, now_s: float) -> bool:
        """A validated status message; False when the table is full and it was dropped."""
        msg = schema_fields("status", msg, self.settings.max_text_chars)
        name = msg["service"]
        if name not in self.status and len(self.status) >= self.settings.max_services:
            self.expire_status(now_s)
            if len(self.status) >= self.settings.max_services:
                return False
        self.status[name] = (msg, now_s)
        return True

    def expire_status(self, now_s: float):
        """Forget the services silent for ``status_expire_s``."""
        limit_s = self.settings.status_expire_s
        self.status = {n: v for n, v in self.status.items() if now_s - v[1] <= limit_s}

    def set_swap(self, state: dict):
        """The navigator swap's state: ``{"to", "running", "ok", "text"}`` (shown on the page)."""
        self.swap = state
        self._swap_changed = True

    def set_calibration(self, msg: dict | None, error: str | None = None):
        """The calibration read from (or written to) the heading service.

        msg: a validated ``calib_mag`` message, or None with ``error`` when
        the query failed (the last calibration is kept and the error shown).
        """
        before = (self._calib_fields(), self.calib_error)
        self.calib_error = error
        if msg is not None:
            try:
                self.calibration = Calibration(msg)
            except ValueError as exc:
                self.calibration = None
                self.calib_error = str(exc)
        # A poll that reads the same calibration again changes nothing on the page.
        self._calib_changed |= (self._calib_fields(), self.calib_error) != before

    def _calib_fields(self) -> dict | None:
        c = self.calibration
        return None if c is None else {k: v for k, v in c.msg.items() if k not in ("t", "src_ns")}

    # ---- rows -------------------------------------------------------------
    def _columns(self, stream: str, msg: dict) -> dict:
        if stream == "imu":
            row = {"imu_t_s": msg["t"], **_vec("acc", msg["acc"], "m_s2"),
                   **_vec("gyr", [x * _DEG for x in msg["gyr"]], "deg_s")}
            att = self.latest.get("attitude")
            if att is not None:
                # Test mode: specific force rotated into NED with gravity added
                # back, what the thesis conditions and integrates (eq. 2.18).
                a_n = quat_to_dcm(att["q"]) @ np.asarray(msg["acc"]) + [0.0, 0.0, G0_M_S2]
                row |= _vec("lin_acc", a_n, "m_s2", "ned")
            return row
        if stream == "attitude":
            std = msg["std"]
            return {"att_t_s": msg["t"], "roll_deg": _deg(msg["roll"]),
                    "pitch_deg": _deg(msg["pitch"]), "yaw_deg": _deg(msg["yaw"]),
                    "roll_std_deg": _deg(std[0]), "pitch_std_deg": _deg(std[1]),
                    "yaw_std_deg": _deg(std[2])}
        if stream == "heading":
            return {"heading_t_s": msg["t"], "heading_deg": _deg(msg["heading"]),
                    "heading_true_deg": _deg(msg["heading_true"]),
                    "heading_calibrated": int(msg["calibrated"]), "field_uT": msg["field"]}
        if stream == "nav":
            return {"nav_t_s": msg["t"], "nav_source": msg["source"],
                    **_vec("pos", msg["pos_ned"], "m", "ned"),
                    **_vec("vel", msg["vel_ned"], "m_s", "ned"),
                    **_vec("pos_std", msg["pos_std"], "m", "ned"),
                    "nav_lat_deg": msg["lat"], "nav_lon_deg": msg["lon"]}
        if stream == "truth_nav":
            return {**_vec("truth_pos", msg["pos_ned"], "m", "ned"),
                    "truth_roll_deg": _deg(msg["roll"]), "truth_pitch_deg": _deg(msg["pitch"]),
                    "truth_yaw_deg": _deg(msg["yaw"])}
        if stream == "gps":
            row = {"gps_t_s": msg["t"], "gps_lat_deg": msg["lat"], "gps_lon_deg": msg["lon"],
                   "gps_alt_m": msg["alt"], "gps_fix": msg["fix"], "gps_sats": msg["sats"],
                   "gps_hdop": msg["hdop"], "gps_speed_m_s": msg["speed"]}
            if self._local is not None and msg["lat"] is not None and msg["alt"] is not None:
                pos_n_m = self._local.to_ned(msg["lat"], msg["lon"], msg["alt"])
                row |= {"gps_n_m": float(pos_n_m[0]), "gps_e_m": float(pos_n_m[1])}
            return row
        return {}  # imu_raw, nav_origin: shown as latest values, not plotted

    def _ages(self, now_s: float) -> dict:
        return {s: (None if s not in self.arrival_s else now_s - self.arrival_s[s])
                for s in STREAMS}

    def _status_rows(self, now_s: float) -> list[dict]:
        stale_s = self.settings.stale_after_s
        return [{"service": name, "host": m["host"], "pid": m["pid"], "uptime_s": m["uptime_s"],
                 "rx": m["rx"], "tx": m["tx"], "dropped": m["dropped"], "errors": m["errors"],
                 "last_error": m["last_error"], "age_s": now_s - at,
                 "stale": now_s - at > stale_s}
                for name, (m, at) in sorted(self.status.items())]

    def _calib_view(self) -> dict:
        c = self.calibration
        return {"calib": None if c is None else c.msg, "error": self.calib_error}

    # ---- outputs ----------------------------------------------------------
    def tick(self, now_s: float) -> dict:
        """One panel frame: a new history row and the latest of everything.

        Returns a JSON-able map ``{"type": "tick", "row", "latest", "age_s",
        "stale", "status", ...}``; ``mag_all`` and ``calib`` are added when
        the calibration changed (the calibrated scatter is recomputed).
        """
        row = dict.fromkeys(COLUMNS)
        row["time_s"] = now_s - self.start_s
        for stream in STREAMS:
            if stream in self._fresh:
                try:
                    with np.errstate(all="ignore"):
                        row |= self._columns(stream, self.latest[stream])
                except (ValueError, ArithmeticError):  # a degenerate value: no columns
                    pass
        if self._mag_new_b_uT is not None:
            # Not every imu sample carries a magnetometer sample: the newest that did.
            m = self._mag_new_b_uT
            self._mag_new_b_uT = None
            self.mag_b_uT.append(tuple(m))
            row |= _vec("mag", m, "uT")
            if self.calibration is not None:
                row["mag_cal_x_uT"], row["mag_cal_y_uT"] = self.calibration.apply_xy(m)
        self._fresh.clear()
        row = {k: _finite(v) for k, v in row.items()}
        self.history.append(row)
        self.expire_status(now_s)
        ages = self._ages(now_s)
        frame = {"type": "tick", "row": row, "latest": self.latest, "age_s": ages,
                 "stale": {s: a is None or a > self.settings.stale_after_s
                           for s, a in ages.items()},
                 "status": self._status_rows(now_s)}
        if self._calib_changed:
            self._calib_changed = False
            frame |= {"mag_all": self.mag_scatter(), **self._calib_view()}
        if self._swap_changed:
            self._swap_changed = False
            frame["swap"] = self.swap
        return frame

    def mag_scatter(self) -> dict:
        """Raw and calibrated body x-y field (uT) of the kept history."""
        m = np.asarray(self.mag_b_uT, dtype=float).reshape(-1, 3)
        m = m[np.isfinite(m).all(axis=1)]
        out = {"x_raw": m[:, 0].tolist(), "y_raw": m[:, 1].tolist(), "x_cal": [], "y_cal": []}
        c = self.calibration
        if c is not None and len(m):
            with np.errstate(all="ignore"):
                m_cal = (m - c.hard_iron_b_uT) @ c.soft_iron.T
            # one point per raw point, so a non-finite result is a gap, never NaN
            out |= {"x_cal": [_finite(x) for x in m_cal[:, 0].tolist()],
                    "y_cal": [_finite(y) for y in m_cal[:, 1].tolist()]}
        return out

    def hello(self, now_s: float) -> dict:
        """What a newly connected page needs: settings, the whole history, calibration."""
        self.expire_status(now_s)
        return {"type": "hello", "columns": COLUMNS, "swap": self.swap,
                "history": {c: [r[c] for r in self.history] for c in COLUMNS},
                "mag_all": self.mag_scatter(), **self._calib_view(),
                "panel_rate_hz": self.settings.panel_rate_hz,
                "history_s": self.settings.history_s,
                "stale_after_s": self.settings.stale_after_s,
                "status": self._status_rows(now_s)}

    def csv_text(self) -> str:
        """The history as CSV: a header of COLUMNS, one row per tick, blanks for none."""
        out = io.StringIO()
        w = csv.writer(out, lineterminator="\r\n")
        w.writerow(COLUMNS)
        for row in self.history:
            w.writerow(["" if row[c] is None else row[c] for c in COLUMNS])
        return out.getvalue()
