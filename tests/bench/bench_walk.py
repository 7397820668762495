"""The rtklib walk: GPS outages on a real low-cost IMU and RTK receiver, as deployed.

Run: ``.venv/bin/python -m tests.bench.bench_walk``.  Prints the figures and
writes ``tests/bench/results/walk.json``.  Needs ``../shared/data/rtklib_walk``
(``SOURCE.txt`` there).

Input, the one offline path (``shared.offline.run_services`` over the
pipelines of the deployed default profile, ``shared.replay.pipelines``): the
receiver's raw UBX stream through acquisition's GPS port
(``services.acquisition.walk``: NAV-PVT, RTK fixed and float fixes at 4 Hz,
with the receiver's own accuracies) and the IMU's lines as acquisition
would publish them, each ``gps`` message delivered 0.3 s after its fix (the
services' input hold).  Attitude, heading and dead reckoning run from the
start; the smoother is started 10 s into the data (``deploy/swap``:
nothing before, the active navigator's origin heard on joining): its
published nav, through the handover, is ``smoother_swapped_in_beside_dr``.
Dead reckoning publishes nothing on the walk (it takes its origin only
from a fix with an HDOP, and NAV-PVT has none), and a standby navigator
waits ``silent_other_s`` (20 s) for a live navigator that publishes
nothing: so the smoother's own accuracy is measured again without dead
reckoning (started 10 s in, alone: active after ``alone_after_s``), with
the receiver's accuracies and without them.

Outages as the upstream evaluation simulates them (its ``walk_config.py``
and ``GNSS_IMU.py``): 15 s without GNSS from 25 s after the first fix,
then every 45 s (30 s of GNSS between two) while before 45 s from the end:
here 25-40 s and 70-85 s.  The receiver then reports no fix.

Truth: the held-out RTK-fixed fixes themselves (fix 4, centimetres).  Per
outage, the worst horizontal error at those fixes of

* the smoother, its published nav (at IMU rate, the latest before the
  fix's time), noise from the receiver's accuracies (``h_acc_m``, ...),
  beside dead reckoning and alone;
* the same with the accuracies stripped (what an NMEA receiver gives: noise
  from HDOP; the walk's NAV-PVT stream has no HDOP, so the setting's
  default);
* dead reckoning's published nav (the profile's navigator);
* extrapolating the last fix before the outage with its velocity (what a
  GPS-only user gets), the baseline of the ratios.

The folder's ``imu_1730_sf.csv`` is not a filter's output, whatever its
name: it is the upstream converter's IMU input (GPS time, the low-passed
accelerations in g and rates in rad/s, four zero columns:
``convert_imu_file.py``), so there is no upstream solution to compare with.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from services.acquisition.walk import walk_gps_messages, walk_imu_messages
from services.smoother.gnss import ACCURACY_FIELDS
from shared import messages, replay
from shared.earth import LocalFrame
from shared.offline import merge_by_time, run_services
from shared.profile import config_doc, load_profile

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "rtklib_walk"
RESULTS = Path(__file__).resolve().parent / "results" / "walk.json"
GPS_HOLD_S = 0.3
SWAP_S = 10.0
FIRST_OUTAGE_S, OUTAGE_S, END_MARGIN_S = 25.0, 15.0, 45.0
RTK_FIXED = 4


def outages(gps: list[dict]) -> list[tuple[float, float]]:
    """The upstream schedule (module docstring), in the messages' time."""
    t_first, t_last = gps[0]["t"], gps[-1]["t"]
    out, t0 = [], t_first + FIRST_OUTAGE_S
    while t0 + OUTAGE_S <= t_last - END_MARGIN_S:
        out.append((t0, t0 + OUTAGE_S))
        t0 += 3.0 * OUTAGE_S
    return out


def held_out(gps: list[dict], spans, strip: bool) -> list[dict]:
    """The messages with no fix in the outages; ``strip``: without the
    receiver's accuracies (as an NMEA receiver reports)."""
    out = []
    for m in gps:
        if any(t0 <= m["t"] < t1 for t0, t1 in spans):
            m = messages.make("gps", m["t"], m["src_ns"], utc=m["utc"], lat=None, lon=None,
                              alt=None, geoid_sep=None, fix=0, sats=0, hdop=None, speed=None,
                              course=None)
        elif strip:
            m = {k: v for k, v in m.items() if k not in ACCURACY_FIELDS}
        out.append(m)
    return out


def run(imu, gps, with_dr: bool) -> dict:
    """The deployed profile's estimators, dead reckoning among them or not, and
    the smoother started ``SWAP_S`` into the data."""
    doc = config_doc(load_profile("default"))
    pipes = replay.pipelines(doc, ["attitude", "heading"] + (["dr"] if with_dr else []), "dr")
    pipes.update(replay.pipelines(doc, ["smoother"], "smoother"))
    return run_services(pipes, merge_by_time({"gps": GPS_HOLD_S}, imu=imu, gps=gps),
                        start_t_s={"smoother": gps[0]["t"] + SWAP_S})


def worst_errors(navs: list[dict], truth: list[dict], spans, frame: LocalFrame) -> list:
    """Per outage, the worst horizontal error (m) of the latest nav before each
    truth fix in it (None: no nav then)."""
    if not navs:
        return [None] * len(spans)
    t = np.array([n["t"] for n in navs])
    out = []
    for t0, t1 in spans:
        errs = []
        for m in truth:
            if not t0 <= m["t"] < t1:
                continue
            k = np.searchsorted(t, m["t"], side="right") - 1
            if k < 0 or navs[k]["lat"] is None or m["t"] - t[k] > 0.1:
                errs = None
                break
            est = frame.to_ned(navs[k]["lat"], navs[k]["lon"], m["alt"])
            errs.append(float(np.hypot(*(est - frame.to_ned(m["lat"], m["lon"], m["alt"]))[:2])))
        out.append(max(errs) if errs else None)
    return out


def extrapolation_errors(gps: list[dict], truth: list[dict], spans, frame: LocalFrame) -> list:
    """Per outage, the worst horizontal error of the last fix before it carried
    on with its velocity (NED from the receiver, else speed and course)."""
    out = []
    for t0, t1 in spans:
        last = [m for m in gps if m["t"] < t0 and m["fix"] > 0][-1]
        if last.get("vel_ned") is not None:
            vel_ne = np.array(last["vel_ned"][:2])
        else:
            c = last["course"] or 0.0
            vel_ne = last["speed"] * np.array([math.cos(c), math.sin(c)])
        p0 = frame.to_ned(last["lat"], last["lon"], last["alt"])[:2]
        errs = [float(np.hypot(*(p0 + vel_ne * (m["t"] - last["t"])
                                 - frame.to_ned(m["lat"], m["lon"], m["alt"])[:2])))
                for m in truth if t0 <= m["t"] < t1]
        out.append(max(errs))
    return out


def first_nav_s(navs: list[dict], gps: list[dict]) -> float | None:
    return None if not navs else navs[0]["t"] - gps[0]["t"]


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)
    if not DATA.is_dir():
        print(f"skipped: {DATA.name} is not present beside this checkout")
        return 0
    imu = walk_imu_messages(DATA)
    gps = walk_gps_messages(DATA)
    spans = outages(gps)
    truth = [m for m in gps if m["fix"] == RTK_FIXED and any(t0 <= m["t"] < t1 for t0, t1 in spans)]
    frame = LocalFrame(gps[0]["lat"], gps[0]["lon"], gps[0]["alt"])
    t_rel = lambda t: round(t - gps[0]["t"], 1)  # noqa: E731
    result = {"data": "rtklib_walk", "outages_s": [[t_rel(a), t_rel(b)] for a, b in spans],
              "truth_fixes": [sum(a <= m["t"] < b for m in truth) for a, b in spans],
              "swap_s": SWAP_S, "gps_hold_s": GPS_HOLD_S}
    baseline = extrapolation_errors(gps, truth, spans, frame)
    result["velocity_extrapolation_worst_m"] = baseline
    runs = {}
    for name, strip, with_dr in (("smoother_swapped_in_beside_dr", False, True),
                                 ("smoother_receiver_accuracies", False, False),
                                 ("smoother_hdop_only", True, False)):
        wall = time.perf_counter()
        r = run(imu, held_out(gps, spans, strip), with_dr)
        runs[name] = r["smoother"]
        if with_dr:
            runs["dr"] = r["dr"]
        result[f"{name}_wall_s"] = round(time.perf_counter() - wall, 1)
        print(f"{name}: {result[f'{name}_wall_s']} s wall (loaded host)", flush=True)
    for name, r in runs.items():
        navs = r.of("nav")
        worst = worst_errors(navs, truth, spans, frame)
        result[name] = {
            "first_nav_s": first_nav_s(navs, gps), "navs": len(navs),
            "worst_m": worst,
            "ratio_to_extrapolation": [None if w is None else round(w / b, 3)
                                       for w, b in zip(worst, baseline)],
        }
    print(f"rtklib walk: outages {result['outages_s']} s (from the first fix), "
          f"truth: {result['truth_fixes']} held-out RTK-fixed fixes")
    print(f"{'':34s}" + "".join(f"  outage {i + 1} worst m (ratio)" for i in range(len(spans))))
    print(f"{'velocity extrapolation':34s}" + "".join(f"  {b:8.2f}            " for b in baseline))
    for name in runs:
        row = result[name]
        cells = "".join("  no nav              " if w is None else f"  {w:8.2f} ({q:5.2f})     "
                        for w, q in zip(row["worst_m"], row["ratio_to_extrapolation"]))
        print(f"{name:34s}{cells}  first nav {row['first_nav_s']}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print("written tests/bench/results/walk.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
