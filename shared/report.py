"""``ins report``: one self-contained HTML page about a recording.

The page carries Plotly's JavaScript inline (from the installed ``plotly``
package) and every figure's data, so it opens anywhere with no network.
Each figure is a ``<div id="plot-...">``:

* ``plot-attitude``: roll, pitch, yaw (deg), with the simulator's truth;
* ``plot-heading``: magnetic and true heading (deg), with the true yaw;
* ``plot-track``: ``nav`` on its local NED grid (east, north in m about
  ``nav/origin``) over the GPS fixes converted to the same grid, and the
  truth track;
* ``plot-mag``: the magnetometer's horizontal components and magnitude,
  raw and with the last calibration of the file (``calib/mag``) applied;
* ``plot-innov-{service}``: each estimator's innovations over their own
  standard deviation (``innov / sqrt(innov_var)``) and its test ratio
  against its gate (1: above it the correction is rejected);
* ``plot-services``: each service's receive rate, drops and errors
  (``status/*``);
* ``plot-latency``: ``receive time - src_ns`` (ms) of every key that has a
  ``src_ns``: end-to-end latency up to the recorder when it ran on the host
  that read the IMU;
* ``plot-truth`` (when the file has ``truth/*``): errors against the truth,
  with their RMS in a table.

Figures thin their traces to ``MAX_POINTS`` (every n-th sample) so that a
long flight stays a page a browser opens at once; the tables use all samples.
"""

from __future__ import annotations

import html
import math
import os
import time
import warnings
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from shared import keys, messages, recording
from shared.earth import LocalFrame
from shared.frames import wrap_2pi, wrap_pi

MAX_POINTS = 3000
DEG = 180.0 / math.pi


class Flight:
    """The messages of one vehicle in a recording, by key suffix (``imu``, ``diag/dr``).

    ``streams[suffix]`` is a list of ``(receive_s, msg)`` in file order;
    payloads that do not decode are counted in ``invalid``.
    """

    def __init__(self, path: str | os.PathLike, vid: str | None = None):
        self.path = Path(path)
        by_key: dict[str, list] = defaultdict(list)
        self.invalid: Counter = Counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", recording.TruncatedRecording)
            for key, receive_ns, payload in recording.read_recording(path):
                kind = keys.kind_of(key)
                if kind not in messages.SCHEMAS:
                    continue
                try:
                    msg = messages.decode(kind, payload)
                except messages.MessageError:
                    self.invalid[key] += 1
                    continue
                by_key[key].append((receive_ns * 1e-9, msg))
        self.truncated = next((str(w.message) for w in caught
                               if issubclass(w.category, recording.TruncatedRecording)), None)
        vids: Counter = Counter()
        for k, v in by_key.items():
            vids[k.split("/")[1]] += len(v)
        if vid is None:  # the vehicle with the most messages
            vid = vids.most_common(1)[0][0] if vids else keys.DEFAULT_VID
        self.vid = vid
        self.other_vids = sorted(set(vids) - {vid})
        prefix = f"{keys.ROOT}/{vid}/"
        self.streams = {k[len(prefix):]: v for k, v in by_key.items() if k.startswith(prefix)}
        first = [v[0][0] for v in self.streams.values()]
        last = [v[-1][0] for v in self.streams.values()]
        self.t0_s = min(first) if first else 0.0
        self.duration_s = (max(last) - self.t0_s) if last else 0.0
        self.metadata = recording.read_metadata(path)

    def msgs(self, suffix: str) -> list[dict]:
        return [m for _, m in self.streams.get(suffix, [])]

    def t(self, suffix: str) -> np.ndarray:
        """Message ``t`` of a stream, s since the recording's first sample."""
        return np.array([m["t"] for m in self.msgs(suffix)], float) - self.t0_s

    def field(self, suffix: str, name: str) -> np.ndarray:
        """A field of every message of a stream as an array (nil as NaN)."""
        return np.array([np.nan if m.get(name) is None else m[name]
                         for m in self.msgs(suffix)], float)

    def vectors(self, suffix: str, name: str, n: int) -> np.ndarray:
        """An (N, n) array of a vector field (nil rows as NaN)."""
        return np.array([[np.nan] * n if m.get(name) is None else m[name]
                         for m in self.msgs(suffix)], float).reshape(-1, n)


def _every(n: int) -> slice:
    return slice(None, None, max(1, math.ceil(n / MAX_POINTS)))


def _rms(x: np.ndarray) -> float:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x ** 2))) if x.size else math.nan


def _fmt(x: float, digits: int = 3) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


class _Page:
    """Sections of HTML and Plotly figures, put together with Plotly's JS inline."""

    def __init__(self):
        self.parts: list[str] = []
        self.toc: list[tuple[str, str]] = []

    def section(self, anchor: str, title: str, text: str = ""):
        self.toc.append((anchor, title))
        self.parts.append(f'<h2 id="{anchor}">{html.escape(title)}</h2>')
        if text:
            self.parts.append(f"<p>{text}</p>")

    def note(self, text: str):
        self.parts.append(f'<p class="note">{text}</p>')

    def figure(self, fig, div_id: str, height_px: int = 420):
        fig.update_layout(height=height_px, margin=dict(l=60, r=20, t=40, b=40),
                          template="plotly_white", legend=dict(orientation="h", y=-0.15))
        self.parts.append(fig.to_html(full_html=False, include_plotlyjs=False, div_id=div_id,
                                      config={"displaylogo": False}))

    def table(self, header: list[str], rows: list[list[str]], table_id: str = ""):
        ident = f' id="{table_id}"' if table_id else ""
        head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                       for r in rows)
        self.parts.append(f"<table{ident}><thead><tr>{head}</tr></thead><tbody>{body}</tbody>"
                          "</table>")

    def html(self, title: str) -> str:
        from plotly.offline import get_plotlyjs
        toc = "".join(f'<li><a href="#{a}">{html.escape(t)}</a></li>' for a, t in self.toc)
        return (
            "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style>"
            f"<script>{get_plotlyjs()}</script></head><body>"
            f"<h1>{html.escape(title)}</h1><ul class=\"toc\">{toc}</ul>"
            + "\n".join(self.parts) + "</body></html>\n")


_CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
td, th { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: right; }
th { background: #f3f3f3; } td:first-child { text-align: left; }
.note { color: #666; font-style: italic; } .toc { columns: 3; }
"""


# ---- sections -------------------------------------------------------------------------


def _summary(page: _Page, flight: Flight):
    page.section("summary", "Recording")
    meta = flight.metadata
    start = ""
    if "start_unix_ns" in meta:
        start = time.strftime("%Y-%m-%d %H:%M:%S UTC",
                              time.gmtime(int(meta["start_unix_ns"]) * 1e-9))
    rows = [["file", flight.path.name], ["vehicle", flight.vid],
            ["recorded on", f"{meta.get('host', '?')} {start}"],
            ["duration", f"{flight.duration_s:.1f} s"]]
    if flight.truncated:
        rows.append(["cut short", flight.truncated])
    if flight.other_vids:
        rows.append(["other vehicles in the file", ", ".join(flight.other_vids)])
    page.table(["", ""], rows, "summary")
    span = max(flight.duration_s, 1e-9)
    page.table(["key", "messages", "rate Hz", "invalid"],
               [[f"ins/{flight.vid}/{s}", len(v), f"{len(v) / span:.1f}",
                 flight.invalid.get(f"ins/{flight.vid}/{s}", 0)]
                for s, v in sorted(flight.streams.items())], "keys")


def _attitude(page: _Page, flight: Flight, go):
    if not flight.streams.get("attitude"):
        return
    page.section("attitude", "Attitude", "Euler Z-Y-X angles of the attitude service, degrees; "
                 "dashed: the simulator's truth.")
    fig = go.Figure()
    t = flight.t("attitude")
    k = _every(len(t))
    for name, color in (("roll", "#1f77b4"), ("pitch", "#2ca02c"), ("yaw", "#d62728")):
        fig.add_trace(go.Scatter(x=t[k], y=flight.field("attitude", name)[k] * DEG, name=name,
                                 line=dict(color=color)))
        if flight.streams.get("truth/nav"):
            tt = flight.t("truth/nav")
            kt = _every(len(tt))
            fig.add_trace(go.Scatter(x=tt[kt], y=flight.field("truth/nav", name)[kt] * DEG,
                                     name=f"true {name}", line=dict(color=color, dash="dash")))
    fig.update_layout(xaxis_title="t (s)", yaxis_title="angle (deg)")
    page.figure(fig, "plot-attitude")


def _heading(page: _Page, flight: Flight, go):
    if not flight.streams.get("heading"):
        return
    page.section("heading", "Heading", "Heading service, degrees clockwise from north.")
    fig = go.Figure()
    t = flight.t("heading")
    k = _every(len(t))
    fig.add_trace(go.Scatter(x=t[k], y=flight.field("heading", "heading")[k] * DEG,
                             name="magnetic", mode="lines"))
    fig.add_trace(go.Scatter(x=t[k], y=flight.field("heading", "heading_true")[k] * DEG,
                             name="true", mode="lines"))
    if flight.streams.get("truth/nav"):
        tt = flight.t("truth/nav")
        kt = _every(len(tt))
        fig.add_trace(go.Scatter(x=tt[kt], y=wrap_2pi(flight.field("truth/nav", "yaw"))[kt] * DEG,
                                 name="true yaw", line=dict(dash="dash")))
    fig.update_layout(xaxis_title="t (s)", yaxis_title="heading (deg)")
    page.figure(fig, "plot-heading")


def _origin(flight: Flight) -> LocalFrame | None:
    origins = flight.msgs("nav/origin")
    if not origins:
        return None
    o = origins[-1]
    return LocalFrame(o["lat0"], o["lon0"], o["alt0"])


def _truth_in_nav_frame(flight: Flight, frame: LocalFrame | None) -> np.ndarray | None:
    """(N, 3) truth positions in the navigator's NED frame, or None if they cannot be."""
    truth = flight.msgs("truth/nav")
    if not truth:
        return None
    pos = np.array([m["pos_ned"] for m in truth], float)
    if frame is None or truth[0].get("lat0") is None:
        return None
    sim = LocalFrame(truth[0]["lat0"], truth[0]["lon0"], truth[0]["alt0"])
    return np.array([frame.to_ned(*sim.to_geodetic(p)) for p in pos])


def _track(page: _Page, flight: Flight, go):
    frame = _origin(flight)
    if not flight.streams.get("nav") and not flight.streams.get("gps"):
        return
    page.section("track", "Track", "North over east (m) on the navigator's local NED grid "
                 "about its origin (nav/origin); GPS fixes converted to the same grid.")
    fig = go.Figure()
    nav = flight.vectors("nav", "pos_ned", 3)
    if nav.size:
        k = _every(len(nav))
        fig.add_trace(go.Scatter(x=nav[k, 1], y=nav[k, 0], name="nav", mode="lines"))
    fixes = [m for m in flight.msgs("gps") if m["fix"] > 0 and m["lat"] is not None]
    if frame is not None and fixes:
        gps = np.array([frame.to_ned(m["lat"], m["lon"], m["alt"] if m["alt"] is not None
                                     else frame.alt0_m) for m in fixes])
        fig.add_trace(go.Scatter(x=gps[:, 1], y=gps[:, 0], name="GPS fixes", mode="markers",
                                 marker=dict(size=5)))
    elif fixes:
        page.note("no nav/origin in this recording: the GPS fixes have no grid to go on")
    truth = _truth_in_nav_frame(flight, frame)
    if truth is not None:
        k = _every(len(truth))
        fig.add_trace(go.Scatter(x=truth[k, 1], y=truth[k, 0], name="truth",
                                 line=dict(dash="dash")))
    fig.update_layout(xaxis_title="east (m)", yaxis_title="north (m)")
    fig.update_yaxes(scaleanchor="x", scaleratio=1)
    page.figure(fig, "plot-track", height_px=600)


def _mag(page: _Page, flight: Flight, go, make_subplots):
    mag = flight.vectors("imu", "mag", 3)
    mag = mag[np.all(np.isfinite(mag), axis=1)]
    if not len(mag):
        return
    calib = [m for m in flight.msgs("calib/mag") if m["method"] != "none"]
    page.section("mag", "Magnetometer", "Body-frame field (µT) as measured and with the last "
                 "calibration of the recording applied: m_cal = soft_iron (m - hard_iron). "
                 "Calibrated, the horizontal components lie on a circle about zero and the "
                 "magnitude is flat.")
    fig = make_subplots(rows=1, cols=2, column_widths=[0.45, 0.55],
                        subplot_titles=("x over y (µT)", "|m| (µT)"))
    k = _every(len(mag))
    t = flight.t("imu")[np.all(np.isfinite(flight.vectors("imu", "mag", 3)), axis=1)]
    fig.add_trace(go.Scatter(x=mag[k, 1], y=mag[k, 0], mode="markers", name="raw",
                             marker=dict(size=3)), row=1, col=1)
    fig.add_trace(go.Scatter(x=t[k], y=np.linalg.norm(mag, axis=1)[k], name="raw |m|"),
                  row=1, col=2)
    if calib:
        c = calib[-1]
        soft = np.array(c["soft_iron"], float).reshape(3, 3)
        cal = (soft @ (mag - np.array(c["hard_iron_uT"], float)).T).T
        fig.add_trace(go.Scatter(x=cal[k, 1], y=cal[k, 0], mode="markers",
                                 name=f"calibrated ({c['method']})", marker=dict(size=3)),
                      row=1, col=1)
        fig.add_trace(go.Scatter(x=t[k], y=np.linalg.norm(cal, axis=1)[k],
                                 name="calibrated |m|"), row=1, col=2)
    else:
        page.note("no calibration (calib/mag with a method) in this recording: raw only")
    fig.update_xaxes(title_text="y (µT)", row=1, col=1)
    fig.update_yaxes(scaleanchor="x", scaleratio=1, row=1, col=1)
    fig.update_xaxes(title_text="t (s)", row=1, col=2)
    page.figure(fig, "plot-mag", height_px=460)


def _innovations(page: _Page, flight: Flight, go, make_subplots):
    diags = sorted(s for s in flight.streams if s.startswith("diag/"))
    if not diags:
        return
    page.section("innovations", "Innovations and test ratios",
                 "Per correction step: each innovation over its own standard deviation "
                 "(innov / sqrt(innov_var); about ±1 when the filter's noise model is honest), "
                 "and the test ratio against its gate (1: above it the step is rejected). "
                 "Crosses: steps not fused.")
    rows = []
    for suffix in diags:
        service = suffix.split("/", 1)[1]
        msgs = flight.msgs(suffix)
        t = flight.t(suffix)
        fig = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.08,
                            subplot_titles=("innovation / σ", "test ratio"))
        for source in sorted({m["source"] for m in msgs}):
            idx = [i for i, m in enumerate(msgs) if m["source"] == source]
            n = max(len(msgs[i]["innov"]) for i in idx)
            z = np.full((len(idx), n), np.nan)
            for row, i in enumerate(idx):
                inn, var = msgs[i]["innov"], msgs[i]["innov_var"]
                for j in range(min(len(inn), len(var))):
                    if var[j] > 0:
                        z[row, j] = inn[j] / math.sqrt(var[j])
            ts = t[idx]
            k = _every(len(idx))
            for j in range(n):
                fig.add_trace(go.Scatter(x=ts[k], y=z[k, j], mode="markers",
                                         marker=dict(size=3), name=f"{source}[{j}]"),
                              row=1, col=1)
            ratio = np.array([msgs[i]["test_ratio"] for i in idx])
            fused = np.array([msgs[i]["fused"] for i in idx])
            fig.add_trace(go.Scatter(x=ts[k], y=ratio[k], mode="markers", marker=dict(size=3),
                                     name=f"{source} test ratio"), row=2, col=1)
            if (~fused).any():
                fig.add_trace(go.Scatter(x=ts[~fused], y=ratio[~fused], mode="markers",
                                         marker=dict(symbol="x", size=6, color="red"),
                                         name=f"{source} not fused"), row=2, col=1)
            rows.append([service, source, len(idx), int(fused.sum()), int((~fused).sum()),
                         _fmt(_rms(z)), _fmt(float(np.nanmax(ratio)) if len(ratio) else math.nan)])
        fig.add_hline(y=1.0, line=dict(color="red", dash="dot"), row=2, col=1,
                      annotation_text="gate", annotation_position="top left")
        fig.update_xaxes(title_text="t (s)", row=2, col=1)
        page.parts.append(f"<h3>{html.escape(service)}</h3>")
        page.figure(fig, f"plot-innov-{service}", height_px=520)
    page.table(["service", "source", "steps", "fused", "not fused", "rms innov/σ",
                "max test ratio"], rows, "innovations")


def _services(page: _Page, flight: Flight, go, make_subplots):
    statuses = sorted(s for s in flight.streams if s.startswith("status/"))
    if not statuses:
        return
    page.section("services", "Services", "From each service's status (1 Hz): messages "
                 "received per second, and what it dropped and counted as errors since it "
                 "started.")
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.06,
                        subplot_titles=("rx (Hz)", "dropped", "errors"))
    rows = []
    for suffix in statuses:
        service = suffix.split("/", 1)[1]
        msgs = flight.msgs(suffix)
        t = flight.t(suffix)
        rx = flight.field(suffix, "rx")
        tx = flight.field(suffix, "tx")
        dt = np.diff(t)
        ok = dt > 0
        rate = np.diff(rx)[ok] / dt[ok]
        fig.add_trace(go.Scatter(x=t[1:][ok], y=rate, name=service, legendgroup=service),
                      row=1, col=1)
        for r, name in ((2, "dropped"), (3, "errors")):
            fig.add_trace(go.Scatter(x=t, y=flight.field(suffix, name), name=service,
                                     legendgroup=service, showlegend=False), row=r, col=1)
        span = t[-1] - t[0] if len(t) > 1 else math.nan
        last = msgs[-1]
        rows.append([service, last["host"], last["pid"],
                     _fmt((rx[-1] - rx[0]) / span, 4) if span > 0 else "-",
                     _fmt((tx[-1] - tx[0]) / span, 4) if span > 0 else "-",
                     last["dropped"], last["errors"], last["last_error"] or ""])
    fig.update_xaxes(title_text="t (s)", row=3, col=1)
    page.figure(fig, "plot-services", height_px=640)
    page.table(["service", "host", "pid", "rx Hz", "tx Hz", "dropped", "errors", "last error"],
               rows, "services")


def _latency(page: _Page, flight: Flight, go):
    series = {}
    for suffix, stream in flight.streams.items():
        if suffix.startswith(("status/", "truth/")) or suffix == "nav/origin":
            continue
        lat = np.array([(rs - m["src_ns"] * 1e-9) * 1e3 for rs, m in stream if m["src_ns"] > 0])
        if lat.size:
            series[suffix] = (np.array([m["t"] for _, m in stream if m["src_ns"] > 0])
                              - flight.t0_s, lat)
    if not series:
        return
    page.section("latency", "Latency", "Recorder's receive time minus the message's src_ns "
                 "(ms): from the IMU sample's arrival at acquisition to the recorder, through "
                 "every service in between. Meaningful when the recorder ran on the host that "
                 "read the IMU (the same monotonic clock).")
    fig = go.Figure()
    rows = []
    for suffix, (t, lat) in sorted(series.items()):
        k = _every(len(lat))
        fig.add_trace(go.Scatter(x=t[k], y=lat[k], mode="markers", marker=dict(size=3),
                                 name=suffix))
        p50, p99 = np.percentile(lat, [50, 99])
        rows.append([suffix, len(lat), _fmt(p50), _fmt(p99), _fmt(float(lat.max()))])
    fig.update_layout(xaxis_title="t (s)", yaxis_title="latency (ms)", yaxis_type="log")
    page.figure(fig, "plot-latency")
    page.table(["key", "messages", "p50 ms", "p99 ms", "max ms"], rows, "latency")


def _truth(page: _Page, flight: Flight, go, make_subplots):
    truth = flight.msgs("truth/nav")
    if len(truth) < 2:
        return
    page.section("truth", "Errors against the truth", "Estimate minus the simulator's truth "
                 "(interpolated to the estimate's t).")
    tt = flight.t("truth/nav")
    order = np.argsort(tt)
    tt = tt[order]
    fig = make_subplots(rows=3, cols=1, shared_xaxes=True, vertical_spacing=0.06,
                        subplot_titles=("attitude error (deg)", "heading error (deg)",
                                        "position error (m)"))
    rows = []
    at = flight.t("attitude")
    if at.size:
        k = _every(len(at))
        inside = (at >= tt[0]) & (at <= tt[-1])
        # RMS as bench_live scores it: once aligned (after the start-up rest), and
        # yaw once it is referenced to north (its std under 10 deg)
        aligned = inside & np.array([m.get("aligned", True) for m in flight.msgs("attitude")])
        yaw_std = flight.vectors("attitude", "std", 3)[:, 2]
        first = aligned & (yaw_std < math.radians(10.0))
        referenced = np.zeros_like(aligned)
        if first.any():
            referenced[np.argmax(first):] = True
        for name, used, what in (("roll", aligned, "aligned"), ("pitch", aligned, "aligned"),
                                 ("yaw", aligned & referenced, "referenced to north")):
            true = np.unwrap(flight.field("truth/nav", name)[order])
            err = wrap_pi(flight.field("attitude", name) - np.interp(at, tt, true)) * DEG
            fig.add_trace(go.Scatter(x=at[k], y=err[k], name=name), row=1, col=1)
            rows.append([f"attitude {name} ({what})", "deg", int(used.sum()),
                         _fmt(_rms(err[used]))])
    ht = flight.t("heading")
    if ht.size:
        true_yaw = np.unwrap(flight.field("truth/nav", "yaw")[order])
        heading = flight.field("heading", "heading_true")
        err = wrap_pi(heading - np.interp(ht, tt, true_yaw)) * DEG
        err[(ht < tt[0]) | (ht > tt[-1])] = np.nan
        k = _every(len(ht))
        fig.add_trace(go.Scatter(x=ht[k], y=err[k], name="heading_true"), row=2, col=1)
        rows.append(["heading_true", "deg", int(np.isfinite(err).sum()), _fmt(_rms(err))])
        cal = np.array([m["calibrated"] for m in flight.msgs("heading")])
        rows.append(["heading_true (calibrated)", "deg", int(np.isfinite(err[cal]).sum()),
                     _fmt(_rms(err[cal]))])
    frame = _origin(flight)
    truth_ned = _truth_in_nav_frame(flight, frame)
    nt = flight.t("nav")
    if truth_ned is not None and nt.size:
        truth_ned = truth_ned[order]
        at_nav = np.stack([np.interp(nt, tt, truth_ned[:, j]) for j in range(3)], axis=1)
        err = flight.vectors("nav", "pos_ned", 3) - at_nav
        horiz = np.linalg.norm(err[:, :2], axis=1)
        k = _every(len(nt))
        fig.add_trace(go.Scatter(x=nt[k], y=horiz[k], name="nav horizontal"), row=3, col=1)
        fig.add_trace(go.Scatter(x=nt[k], y=np.linalg.norm(err, axis=1)[k], name="nav 3-D"),
                      row=3, col=1)
        rows.append(["nav horizontal", "m", len(horiz), _fmt(_rms(horiz))])
        rows.append(["nav 3-D", "m", len(horiz), _fmt(_rms(np.linalg.norm(err, axis=1)))])
        fixes = [(m["t"] - flight.t0_s, m) for m in flight.msgs("gps")
                 if m["fix"] > 0 and m["lat"] is not None]
        if fixes:
            gt = np.array([t for t, _ in fixes])
            gps = np.array([frame.to_ned(m["lat"], m["lon"], m["alt"] if m["alt"] is not None
                                         else frame.alt0_m) for _, m in fixes])
            gerr = np.linalg.norm(gps[:, :2] - np.stack(
                [np.interp(gt, tt, truth_ned[:, j]) for j in range(2)], axis=1), axis=1)
            fig.add_trace(go.Scatter(x=gt, y=gerr, name="GPS horizontal", mode="markers"),
                          row=3, col=1)
            rows.append(["GPS horizontal", "m", len(gerr), _fmt(_rms(gerr))])
    elif nt.size:
        page.note("the truth carries no origin (lat0, lon0, alt0) or there is no nav/origin: "
                  "no position errors")
    fig.update_xaxes(title_text="t (s)", row=3, col=1)
    page.figure(fig, "plot-truth", height_px=700)
    page.table(["quantity", "unit", "samples", "RMS"], rows, "truth-rms")


def render(path: str | os.PathLike, vid: str | None = None) -> str:
    """The report page of a recording, as HTML text."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots
    flight = Flight(path, vid)
    page = _Page()
    _summary(page, flight)
    _attitude(page, flight, go)
    _heading(page, flight, go)
    _track(page, flight, go)
    _mag(page, flight, go, make_subplots)
    _innovations(page, flight, go, make_subplots)
    _services(page, flight, go, make_subplots)
    _latency(page, flight, go)
    _truth(page, flight, go, make_subplots)
    return page.html(f"INS flight report: {flight.path.name} ({flight.vid})")


def write_report(path: str | os.PathLike, out: str | os.PathLike,
                 vid: str | None = None) -> Path:
    out = Path(out)
    out.write_text(render(path, vid), encoding="utf-8")
    return out
