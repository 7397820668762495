// The HMI page: one WebSocket of JSON frames from the hmi service, Plotly panels.
// Frames: "access" (who this page is: read-only or an operator) and "hello" (whole history,
// calibration) on connect, then "tick" at the panel rate (one history row, the latest
// messages, stream ages, the status table); "denied" when a command needs a login.
"use strict";

const $ = (id) => document.getElementById(id);
const PLOT_CONFIG = { displaylogo: false, responsive: true };
const MARGIN = { l: 50, r: 10, t: 30, b: 35 };
const AXIS_COLORS = ["#d62728", "#2ca02c", "#1f77b4"];

// Streams each panel badge depends on (names as in services/hmi/core.py STREAMS).
const PANEL_STREAMS = {
  acquisition: ["imu"], raw: ["imu_raw"], attitude: ["attitude"], position: ["nav"],
  orientation: ["heading"], gps: ["gps"], test: ["imu", "attitude"],
};

const S = {
  hist: {}, maxRows: 3000, tab: "acquisition", link: "connecting", lastFrameMs: 0,
  ages: {}, stale: {}, latest: {}, staleAfter: 3, mag: null, calib: null,
  mesh: Vehicle.BUILTIN, editedMs: -Infinity, ws: null, backoffMs: 500, pending: [], status: [],
  magRedraw: false, access: { mode: "read-only", operators: false, nav_swap: false },
};

// ---- line plots fed from history columns -----------------------------------------
function line(col, name, i, extra) {
  return Object.assign({ x: "time_s", y: col, name: name, color: AXIS_COLORS[i % 3] }, extra);
}
const dashed = { dash: "dot" };
const PLOTS = {
  "plot-acc": { tab: "acquisition", title: "specific force, body (m/s²)", traces: [
    line("acc_x_m_s2", "x", 0), line("acc_y_m_s2", "y", 1), line("acc_z_m_s2", "z", 2)] },
  "plot-gyr": { tab: "acquisition", title: "angular rate, body (°/s)", traces: [
    line("gyr_x_deg_s", "x", 0), line("gyr_y_deg_s", "y", 1), line("gyr_z_deg_s", "z", 2)] },
  "plot-att": { tab: "attitude", title: "roll, pitch, yaw (°)", traces: [
    line("roll_deg", "roll", 0), line("pitch_deg", "pitch", 1), line("yaw_deg", "yaw", 2),
    line("truth_roll_deg", "roll truth", 0, dashed), line("truth_pitch_deg", "pitch truth", 1, dashed),
    line("truth_yaw_deg", "yaw truth", 2, dashed)] },
  "plot-pos": { tab: "position", title: "position per axis, NED (m)", traces: [
    line("pos_n_m", "N", 0), line("pos_e_m", "E", 1), line("pos_d_m", "D", 2),
    line("truth_pos_n_m", "N truth", 0, dashed), line("truth_pos_e_m", "E truth", 1, dashed),
    line("truth_pos_d_m", "D truth", 2, dashed)] },
  "plot-track": { tab: "position", title: "track N–E (m)", equal: true, xtitle: "east m",
    ytitle: "north m", traces: [
      { x: "pos_e_m", y: "pos_n_m", name: "nav", color: "#1f77b4" },
      { x: "truth_pos_e_m", y: "truth_pos_n_m", name: "truth", color: "#555",
        dash: "dot" },
      { x: "gps_e_m", y: "gps_n_m", name: "GPS", color: "#ff7f0e", markers: true }] },
  "plot-acc-raw": { tab: "test", title: "before: specific force, body (m/s²)", traces: [
    line("acc_x_m_s2", "x", 0), line("acc_y_m_s2", "y", 1), line("acc_z_m_s2", "z", 2)] },
  "plot-acc-lin": { tab: "test", title: "after: acceleration, NED, gravity removed (m/s²)",
    traces: [line("lin_acc_n_m_s2", "N", 0), line("lin_acc_e_m_s2", "E", 1),
      line("lin_acc_d_m_s2", "D", 2)] },
  "plot-gps": { tab: "gps", title: "GPS track (lat, lon °)", map: true, xtitle: "longitude °",
    ytitle: "latitude °", traces: [
      { x: "gps_lon_deg", y: "gps_lat_deg", name: "GPS fixes", color: "#ff7f0e",
        markers: true },
      { x: "nav_lon_deg", y: "nav_lat_deg", name: "nav", color: "#1f77b4" }] },
};

// Points of a trace from rows: rows where the trace's stream had no new sample are skipped
// (a slower stream still draws a line), and a silence longer than stale_after_s breaks the
// line (link loss shows as a gap). t.lastT is the time of the trace's last drawn point.
function pointsOf(t, times, xs, ys) {
  const x = [], y = [];
  for (let i = 0; i < ys.length; i++) {
    if (ys[i] === null || xs[i] === null) continue;
    if (t.lastT !== null && times[i] - t.lastT > S.staleAfter) { x.push(null); y.push(null); }
    x.push(xs[i]); y.push(ys[i]); t.lastT = times[i];
  }
  return { x, y };
}

function traceOf(t) {
  const markers = t.markers ? { mode: "lines+markers", marker: { size: 5 } } : { mode: "lines" };
  t.lastT = null;
  const pts = pointsOf(t, S.hist.time_s || [], S.hist[t.x] || [], S.hist[t.y] || []);
  return Object.assign({
    type: "scatter", name: t.name, x: pts.x, y: pts.y,
    line: { color: t.color, width: 1.5, dash: t.dash || "solid" },
  }, markers);
}

function layoutOf(p) {
  const l = {
    title: { text: p.title, font: { size: 13 }, x: 0.01, xanchor: "left" }, margin: MARGIN, uirevision: "keep",
    legend: { orientation: "h", y: -0.15 }, xaxis: { title: { text: p.xtitle || "" } },
    yaxis: { title: { text: p.ytitle || "" } },
  };
  if (p.equal) l.yaxis.scaleanchor = "x";
  if (p.map) {
    // Equal metres per pixel on both axes: a degree of longitude is cos(lat) of one of latitude.
    const lat = lastValue("gps_lat_deg");
    l.yaxis.scaleanchor = "x";
    l.yaxis.scaleratio = 1 / Math.cos(((lat === null ? 0 : lat) * Math.PI) / 180);
    l.xaxis.tickformat = ".5f"; l.yaxis.tickformat = ".5f";
    l.margin = { l: 80, r: 10, t: 30, b: 40 };
  }
  return l;
}

function drawPlot(id) {
  const p = PLOTS[id];
  Plotly.react(id, p.traces.map(traceOf), layoutOf(p),
    Object.assign({ scrollZoom: !!p.map }, PLOT_CONFIG));
  if (p.map) drawScaleBar(id);
}

function extendPlot(id, rows) {
  const p = PLOTS[id];
  const gd = $(id);
  if (!gd.data) return drawPlot(id);
  const times = rows.map((r) => r.time_s);
  const pts = p.traces.map((t) => pointsOf(t, times, rows.map((r) => r[t.x]), rows.map((r) => r[t.y])));
  Plotly.extendTraces(id, { x: pts.map((q) => q.x), y: pts.map((q) => q.y) },
    p.traces.map((_, i) => i), S.maxRows);
  if (p.map && rows.some((r) => r.gps_lat_deg !== null)) drawScaleBar(id);
}

function lastValue(col) {
  const a = S.hist[col] || [];
  for (let i = a.length - 1; i >= 0; i--) if (a[i] !== null) return a[i];
  return null;
}

// A scale bar in metres under the GPS track, redrawn for the visible longitude span.
function drawScaleBar(id) {
  const gd = $(id);
  const xa = gd._fullLayout && gd._fullLayout.xaxis;
  const lat = lastValue("gps_lat_deg");
  if (!xa || lat === null) return;
  const spanM = Math.abs(xa.range[1] - xa.range[0]) * 111320 * Math.cos((lat * Math.PI) / 180);
  if (!(spanM > 0)) return;
  const target = spanM / 5, pow = Math.pow(10, Math.floor(Math.log10(target)));
  const nice = [1, 2, 5, 10].map((m) => m * pow).filter((m) => m <= target).pop() || pow;
  const text = nice >= 1000 ? `${nice / 1000} km` : `${+nice.toPrecision(3)} m`;
  const frac = nice / spanM;
  const old = gd.layout.annotations && gd.layout.annotations[0];
  if (old && old.text === text && Math.abs(gd.layout.shapes[0].x1 - 0.04 - frac) < 1e-4) return;
  Plotly.relayout(id, {
    shapes: [{ type: "line", xref: "paper", yref: "paper", x0: 0.04, x1: 0.04 + frac,
      y0: 0.05, y1: 0.05, line: { width: 4, color: "#222" } }],
    annotations: [{ xref: "paper", yref: "paper", x: 0.04, y: 0.07, xanchor: "left",
      yanchor: "bottom", text: text, showarrow: false, font: { size: 13 }, x: 0.01, xanchor: "left" }],
  });
}

// ---- special panels ------------------------------------------------------------
function draw3d() {
  const att = S.latest.attitude;
  const q = att ? att.q : [1, 0, 0, 0];
  const ax = (t) => ({ range: [-1.2, 1.2], title: { text: t }, zeroline: true });
  Plotly.react("plot-3d", [Vehicle.trace(S.mesh, q)], {
    margin: { l: 0, r: 0, t: 30, b: 0 }, uirevision: "keep",
    title: { text: "vehicle (axes: east, north, up)", font: { size: 13 }, x: 0.01, xanchor: "left" },
    scene: { xaxis: ax("E"), yaxis: ax("N"), zaxis: ax("Up"), aspectmode: "cube",
      camera: { eye: { x: -1.4, y: -1.4, z: 0.9 } } },
  }, PLOT_CONFIG);
}

function drawDial() {
  const h = S.latest.heading;
  const needle = (deg, name, color) => ({
    type: "scatterpolar", r: [0, 1], theta: [0, deg], mode: "lines+markers", name: name,
    line: { color: color, width: 4 }, marker: { size: [0, 10], color: color },
  });
  const data = [];
  if (h) {
    data.push(needle((h.heading * 180) / Math.PI, "magnetic", "#d32f2f"));
    if (h.heading_true !== null) data.push(needle((h.heading_true * 180) / Math.PI, "true", "#1976d2"));
  }
  Plotly.react("plot-dial", data, {
    margin: { l: 30, r: 30, t: 30, b: 30 }, showlegend: true, legend: { orientation: "h" },
    title: { text: "north indicator", font: { size: 13 }, x: 0.01, xanchor: "left" },
    polar: { radialaxis: { visible: false, range: [0, 1] },
      angularaxis: { rotation: 90, direction: "clockwise", tickvals: [0, 45, 90, 135, 180, 225, 270, 315],
        ticktext: ["N", "NE", "E", "SE", "S", "SW", "W", "NW"] } },
  }, PLOT_CONFIG);
}

function drawMag() {
  const m = S.mag || { x_raw: [], y_raw: [], x_cal: [], y_cal: [] };
  const pts = (x, y, name, color) => ({ type: "scatter", mode: "markers", x: x.slice(), y: y.slice(),
    name: name, marker: { size: 4, color: color } });
  Plotly.react("plot-mag", [pts(m.x_raw, m.y_raw, "raw", "#9e9e9e"),
    pts(m.x_cal, m.y_cal, "calibrated", "#1976d2")], {
    margin: MARGIN, uirevision: "keep", legend: { orientation: "h", y: -0.12 },
    title: { text: "magnetic field x–y, body (µT)", font: { size: 13 }, x: 0.01, xanchor: "left" },
    xaxis: { title: { text: "x µT" }, zeroline: true }, yaxis: { title: { text: "y µT" },
      scaleanchor: "x", zeroline: true },
  }, PLOT_CONFIG);
}

function drawTab(tab) {
  for (const id of Object.keys(PLOTS)) if (PLOTS[id].tab === tab) drawPlot(id);
  if (tab === "attitude") draw3d();
  if (tab === "orientation") { drawDial(); drawMag(); }
}

// ---- readouts --------------------------------------------------------------------
const fmt = (x, d) => (x === null || x === undefined ? "–" : Number(x).toFixed(d));
const deg = (x) => (x === null || x === undefined ? null : (x * 180) / Math.PI);
const vec = (v, d) => (v ? v.map((x) => fmt(x, d)).join("  ") : "–");
const setText = (id, text) => { const e = $(id); if (e.textContent !== text) e.textContent = text; };
const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));

function updateReadouts() {
  const L = S.latest;
  const raw = L.imu_raw;
  if (raw) {
    setText("raw-seq", String(raw.seq)); setText("raw-t-us", String(raw.t_us));
    setText("raw-acc", raw.acc_counts.join("  ")); setText("raw-gyr", raw.gyr_counts.join("  "));
    setText("raw-mag", raw.mag_counts.join("  "));
    const names = [raw.flags & 1 ? "mag fresh" : null, raw.flags & 2 ? "saturated" : null].filter(Boolean);
    setText("raw-flags", `0x${raw.flags.toString(16).padStart(2, "0")} ${names.join(", ")}`);
  }
  const a = L.attitude;
  if (a) {
    setText("roll-deg", fmt(deg(a.roll), 2)); setText("pitch-deg", fmt(deg(a.pitch), 2));
    setText("yaw-deg", fmt(deg(a.yaw), 2));
    setText("roll-std-deg", fmt(deg(a.std[0]), 2)); setText("pitch-std-deg", fmt(deg(a.std[1]), 2));
    setText("yaw-std-deg", fmt(deg(a.std[2]), 2));
    setText("gyro-bias", vec(a.gyro_bias.map(deg), 3));
  }
  const n = L.nav;
  if (n) {
    setText("nav-source", n.source); setText("nav-pos", vec(n.pos_ned, 2) + " m");
    setText("nav-vel", vec(n.vel_ned, 2) + " m/s");
    setText("nav-pos-std", n.pos_std ? vec(n.pos_std, 2) + " m" : "–");
  }
  const h = L.heading;
  if (h) {
    setText("heading-deg", fmt(deg(h.heading), 1)); setText("heading-true-deg", fmt(deg(h.heading_true), 1));
    setText("heading-calibrated", h.calibrated ? "yes" : "no"); setText("heading-field", fmt(h.field, 1));
  }
  const g = L.gps;
  if (g) {
    setText("gps-fix", ["none", "GPS", "DGPS"][g.fix] || String(g.fix));
    setText("gps-sats", g.sats === null ? "–" : String(g.sats)); setText("gps-hdop", fmt(g.hdop, 1));
    setText("gps-latlon", g.lat === null ? "–" : `${fmt(g.lat, 7)}  ${fmt(g.lon, 7)}`);
    setText("gps-alt", g.alt === null ? "–" : `${fmt(g.alt, 1)} m`);
    setText("gps-speed", g.speed === null ? "–" : `${fmt(g.speed, 2)} m/s`);
    setText("gps-utc", g.utc || "–");
  }
}

function updateStatus(rows) {
  const body = $("status-table").tBodies[0];
  body.innerHTML = rows.map((r) => `<tr class="${r.stale ? "stale" : ""}" data-service="${esc(r.service)}">` +
    `<td>${esc(r.service)}</td><td>${esc(r.host)}</td><td>${r.pid}</td><td>${fmt(r.uptime_s, 0)}</td>` +
    `<td>${r.rx}</td><td>${r.tx}</td><td>${r.dropped}</td><td>${r.errors}</td>` +
    `<td>${esc(r.last_error || "")}</td><td>${r.stale ? `stale ${fmt(r.age_s, 0)} s` : "live"}</td></tr>`).join("");
}

function updateBadges() {
  for (const b of document.querySelectorAll(".badge")) {
    const streams = PANEL_STREAMS[b.dataset.panel];
    let state, text;
    if (S.link !== "live") {
      state = "stale"; text = "stale: no link to the HMI service";
    } else if (streams.every((s) => S.ages[s] === null || S.ages[s] === undefined)) {
      state = "nodata"; text = "no data";
    } else if (streams.some((s) => S.stale[s])) {
      const age = Math.max(...streams.map((s) => S.ages[s] || 0));
      state = "stale"; text = `stale: no data for ${fmt(age, 0)} s`;
    } else {
      state = "live"; text = "live";
    }
    if (b.dataset.state !== state) b.dataset.state = state;
    if (b.textContent !== text) b.textContent = text;
  }
}

function setLink(state, text) {
  S.link = state;
  const e = $("link");
  e.dataset.state = state;
  e.textContent = text;
  updateBadges();
}

// ---- calibration controls ------------------------------------------------------
// Page control, field of the put command, field of the calib_mag message.
const CALIB = [["calib-a", "a_uT", "planar_a_uT"], ["calib-b", "b_uT", "planar_b_uT"],
  ["calib-h", "h_uT", "planar_h_uT"], ["calib-k", "k_uT", "planar_k_uT"]];

function setCalib(calib, error) {
  S.calib = calib;
  const parts = [];
  if (calib) {
    parts.push(`method ${calib.method}, source ${calib.source}`);
    if (calib.residual_rms_uT !== null) parts.push(`residual ${fmt(calib.residual_rms_uT, 2)} µT`);
    if (calib.heading_coverage !== null) parts.push(`heading coverage ${fmt(100 * calib.heading_coverage, 0)} %`);
    // Show a calibration that changed, but not over what the user is typing or dragging.
    if (calib.planar_a_uT !== null && performance.now() - S.editedMs > 1500) {
      for (const [id, , m] of CALIB) { $(id).value = calib[m].toFixed(1); $(id + "-range").value = calib[m]; }
    }
  } else {
    parts.push("no calibration read yet");
  }
  if (error) parts.push(error);
  setText("calib-state", parts.join("; "));
}

// With no calibration to show, start the controls at the raw scatter's own extent
// (centre h, k and semi-axes A, B of its bounding box), as the thesis's user would.
function prefillCalib() {
  const m = S.mag;
  if (!m || m.x_raw.length < 20 || CALIB.some(([id]) => $(id).value !== "")) return;
  const span = (a) => [Math.min(...a), Math.max(...a)];
  const [x0, x1] = span(m.x_raw.slice(-1000)), [y0, y1] = span(m.y_raw.slice(-1000));
  const v = { "calib-a": Math.max(0.1, (x1 - x0) / 2), "calib-b": Math.max(0.1, (y1 - y0) / 2),
    "calib-h": (x0 + x1) / 2, "calib-k": (y0 + y1) / 2 };
  for (const [id] of CALIB) { $(id).value = v[id].toFixed(1); $(id + "-range").value = v[id]; }
}

function planarFromInputs() {
  const p = {};
  for (const [id, f] of CALIB) p[f] = parseFloat($(id).value);
  return p;
}

const isOperator = () => S.access.mode === "operator";

let putTimer = null;
function schedulePut() {
  S.editedMs = performance.now();
  if (!isOperator()) return;
  if (putTimer) return;
  putTimer = setTimeout(() => { putTimer = null; sendPut(); }, 250);
}
function sendPut() {
  const p = planarFromInputs();
  if (Object.values(p).some((x) => !Number.isFinite(x))) {
    setText("calib-state", "enter A, B, h and k first"); return;
  }
  send({ type: "calib_put", planar: p });
}
function send(msg) { if (S.ws && S.ws.readyState === WebSocket.OPEN) S.ws.send(JSON.stringify(msg)); }

// ---- who may change things ---------------------------------------------------------
function setAccess(a) {
  S.access = a;
  const op = a.mode === "operator";
  const m = $("mode");
  m.dataset.mode = a.mode;
  m.textContent = op ? `operator: ${a.user}` : "read-only";
  $("login-form").hidden = op || !a.operators;
  $("logout").hidden = !op;
  if (!a.operators) setText("login-state", "no operators named: read-only for everyone");
  for (const [id] of CALIB) { $(id).disabled = !op; $(id + "-range").disabled = !op; }
  for (const e of document.querySelectorAll(".operator-only button, button.operator-only")) e.disabled = !op;
  $("calib-who").hidden = op;
  $("swap").hidden = !a.nav_swap;
}

function setSwap(sw) {
  if (!sw) return;
  let text;
  if (sw.running) text = `swapping nav to ${sw.to}…`;
  else if (sw.ok) text = `nav swapped to ${sw.to}`;
  else text = `swap failed: ${sw.text}`;
  setText("swap-state", text);
  for (const b of document.querySelectorAll("button.swap")) b.disabled = !isOperator() || !!sw.running;
}

function reconnect() {
  const old = S.ws;
  S.ws = null;  // its onclose is then ignored
  if (old) old.close();
  connect();
}

async function postJson(path, body) {
  return fetch(path, { method: "POST", headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body || {}), credentials: "same-origin" });
}

// ---- frames ----------------------------------------------------------------------
function onHello(f) {
  S.maxRows = Math.max(1, Math.round(f.history_s * f.panel_rate_hz));
  S.staleAfter = f.stale_after_s;
  S.hist = f.history;
  S.mag = f.mag_all;
  setCalib(f.calib, f.error);
  updateStatus(f.status);
  setSwap(f.swap);
  S.pending = [];
  setLink("live", "live");
  drawTab(S.tab);
}

function onTick(f) {
  const row = f.row;
  for (const c of Object.keys(row)) {
    const a = S.hist[c] || (S.hist[c] = []);
    a.push(row[c]);
    if (a.length > S.maxRows) a.splice(0, a.length - S.maxRows);
  }
  S.pending.push(row);
  S.latest = f.latest; S.ages = f.age_s; S.stale = f.stale; S.status = f.status;
  if (f.mag_all) {
    S.mag = f.mag_all; S.magRedraw = true;
  } else if (row.mag_x_uT !== null && S.mag) {
    const add = [["x_raw", row.mag_x_uT], ["y_raw", row.mag_y_uT]];
    if (row.mag_cal_x_uT !== null) add.push(["x_cal", row.mag_cal_x_uT], ["y_cal", row.mag_cal_y_uT]);
    for (const [k, v] of add) {
      S.mag[k].push(v);
      if (S.mag[k].length > S.maxRows) S.mag[k].shift();
    }
  }
  if ("calib" in f) setCalib(f.calib, f.error);
  if ("swap" in f) setSwap(f.swap);
  if (S.link !== "live") setLink("live", "live");
}

// Plots redraw at a modest rate, all rows since the last redraw at once, and back off when
// drawing is slow (a browser without a GPU), so the page never falls behind the frames.
function render() {
  const t0 = performance.now();
  const rows = S.pending;
  S.pending = [];
  try {
    updateReadouts();
    updateStatus(S.status);
    updateBadges();
    const visible = S.tab;
    if (rows.length) {
      for (const id of Object.keys(PLOTS)) if (PLOTS[id].tab === visible) extendPlot(id, rows);
      if (visible === "attitude" && rows.some((r) => r.roll_deg !== null)) draw3d();
      if (visible === "orientation") {
        drawDial();
        prefillCalib();
        if (S.magRedraw || rows.some((r) => r.mag_x_uT !== null)) drawMag();
        S.magRedraw = false;
      }
    }
  } finally {
    setTimeout(render, Math.max(200, 2 * (performance.now() - t0)));
  }
}

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  S.ws = ws;
  ws.onopen = () => { S.backoffMs = 500; };
  ws.onmessage = (ev) => {
    S.lastFrameMs = performance.now();
    const f = JSON.parse(ev.data);
    if (f.type === "hello") onHello(f);
    else if (f.type === "tick") onTick(f);
    else if (f.type === "access") setAccess(f);
    else if (f.type === "denied") setText("login-state", `${f.command}: ${f.reason}`);
  };
  ws.onclose = () => {
    if (S.ws !== ws) return;
    setLink("down", "HMI link lost: reconnecting…");
    setTimeout(connect, S.backoffMs);
    S.backoffMs = Math.min(5000, S.backoffMs * 2);
  };
  ws.onerror = () => ws.close();
}

// Frames stop without the socket closing (a stalled link): say so, and reconnect.
setInterval(() => {
  if (S.link === "live" && performance.now() - S.lastFrameMs > 3000) {
    setLink("down", "HMI link stalled: reconnecting…");
    if (S.ws) S.ws.close();
  }
}, 1000);

// ---- wiring ------------------------------------------------------------------------
for (const b of document.querySelectorAll("#tabs button")) {
  b.addEventListener("click", () => {
    S.tab = b.dataset.tab;
    for (const x of document.querySelectorAll("#tabs button")) x.classList.toggle("active", x === b);
    for (const t of document.querySelectorAll(".tab")) t.classList.toggle("active", t.id === `tab-${S.tab}`);
    drawTab(S.tab);
  });
}
for (const [id] of CALIB) {
  const num = $(id), range = $(id + "-range");
  range.addEventListener("input", () => { num.value = range.value; schedulePut(); });
  num.addEventListener("input", () => { range.value = num.value; schedulePut(); });
}
$("calib-apply").addEventListener("click", sendPut);
for (const b of document.querySelectorAll("button.swap")) {
  b.addEventListener("click", () => send({ type: "nav_swap", to: b.dataset.to }));
}
$("login-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const r = await postJson("/login", { user: $("login-user").value, password: $("login-password").value });
  $("login-password").value = "";
  if (r.ok) { setText("login-state", ""); reconnect(); }
  else setText("login-state", r.status === 403 ? "wrong name or password" : `login failed (${r.status})`);
});
$("logout").addEventListener("click", async () => { await postJson("/logout"); reconnect(); });
$("calib-read").addEventListener("click", () => send({ type: "calib_get" }));
$("stl-file").addEventListener("change", async (ev) => {
  const file = ev.target.files[0];
  if (!file) return;
  try {
    S.mesh = Vehicle.parseStl(await file.arrayBuffer());
    setText("stl-info", `${file.name}: ${S.mesh.f.length} triangles`);
  } catch (e) {
    S.mesh = Vehicle.BUILTIN;
    setText("stl-info", `${file.name}: not a usable STL (${e.message}); built-in model`);
  }
  if (S.tab === "attitude") draw3d();
});
connect();
render();
