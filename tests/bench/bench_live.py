"""The running system against the simulator's truth: what a user of ``deploy/up`` gets.

Run: ``.venv/bin/python -m tests.bench.bench_live [--seconds S] [--navigator dr|smoother]
[--scenario rover|heli|bench] [--seed N] [--keep FILE]``.
Prints the figures and writes ``tests/bench/results/live_{scenario}_{navigator}.json``.

``deploy/up`` starts the default profile (every service, simulated board and
GPS, the recorder) on free loopback ports in a temporary run dir, with the
scenario and seed set in a copy of the profile and, for ``--navigator
smoother``, the smoother as the navigator: those are the only settings
changed from the default profile (the JSON says so, ``deviations``).  After
``--seconds`` (default 150) ``deploy/down`` stops it, and the profile's own
recorder's file (it records every key from its start, right after the
router's) is scored (``--keep`` saves it).  The same recording's source
messages (``imu``, ``gps``) are then run offline through the same profile's
estimators (``shared.replay``: each service's own pipeline, routed as on
the bus) and scored the same way, beside the live figures; the live and
offline outputs are also compared message by message (``live_vs_offline``:
largest attitude and heading difference, largest ``nav`` position
difference, of the messages both published for the same ``t``).

Figures:

* navigator (``nav``): horizontal and 3-D error against ``truth/nav``
  (interpolated to the nav ``t``), its position converted through the
  navigator's own ``nav/origin`` into the simulator's NED frame; distance
  driven since the first nav message; error at the end and its largest
  value as a share of the distance; at each stop (truth stationary for 2 s
  or more) the error against the distance driven; the error at the first
  nav message (dead reckoning's origin is the first good fix, so that is
  that fix's own error) and the drift since (error minus that);
* raw GPS beside it: the horizontal error of each fix in the same run,
  which is what a user who ignores the IMU gets;
* attitude: roll and pitch RMS; the time its yaw is first referenced to
  north (yaw std under 10 deg) and the yaw RMS from then on;
* heading: ``heading_true`` against the true yaw, while calibrated and
  overall, and the time the heading service first reports calibrated;
* the navigator's own yaw (its ``yaw`` extension field), overall and from
  that time on.

The latest ``status`` of each live service is kept too (its counters say
whether anything was dropped), with what it dropped after the first 10 s.
Times are wall-clock seconds of a live run on the (loaded) host; the
figures are estimates, which do not depend on it as long as every service
keeps up (its ``status`` counters say whether one fell behind).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np

from services.sim.scenarios import ALL_SCENARIOS, QUITO_ORIGIN_DEG_M
from shared import frames
from shared.earth import LocalFrame
from shared.frames import wrap_pi
from shared.offline import run_services
from shared.profile import dump_toml, load_profile
from shared.recording import read_recording
from shared.replay import profile_pipelines, source_messages
from tests.conftest import free_tcp_port

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "tests" / "bench" / "results"


def deviations(scenario: str, seed: int, navigator: str) -> dict:
    """What the run changes in the default profile."""
    return {"sim": {"scenario": scenario, "seed": seed},
            "profile": {"navigator": navigator},
            "why": "the scenario and seed to score, and the navigator to measure"}


def profile_toml(scenario: str, seed: int, navigator: str) -> str:
    """The default profile with the simulator's scenario and seed, and the navigator, set."""
    prof = load_profile("default")
    meta = prof["profile"]
    meta["navigator"] = navigator
    if navigator not in meta["services"]:
        meta["services"].append(navigator)
    prof.setdefault("sim", {}).update(scenario=scenario, seed=seed)
    return dump_toml(prof)


def record_live(seconds: float, scenario: str, seed: int, navigator: str, out: Path,
                run_dir: Path | None = None, with_hmi: bool = True) -> Path:
    """deploy/up the profile in ``run_dir`` (default: a new temporary dir; the HMI left
    out unless ``with_hmi``), wait ``seconds``, deploy/down; the recorder's file is
    moved to ``out``.  Returns the profile's path."""
    run_dir = Path(tempfile.mkdtemp(prefix="ins-live-")) if run_dir is None else run_dir
    profile = run_dir / "live.toml"
    profile.write_text(profile_toml(scenario, seed, navigator))
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = os.environ | {"INS_RUN_DIR": str(run_dir / "run")}
    hmi = ["--hmi", f"127.0.0.1:{free_tcp_port()}"] if with_hmi else ["--without", "hmi"]
    up = subprocess.run([str(REPO / "deploy" / "up"), str(profile), "--router", router, *hmi],
                        env=env, cwd=REPO, capture_output=True, text=True, timeout=180)
    if up.returncode != 0:
        raise RuntimeError(f"deploy/up failed:\n{up.stdout}\n{up.stderr}")
    try:
        time.sleep(seconds)
    finally:
        subprocess.run([str(REPO / "deploy" / "down")], env=env, cwd=REPO,
                       capture_output=True, timeout=120)
    files = sorted((run_dir / "run" / "recordings").glob("*.mcap"))
    if len(files) != 1:
        raise RuntimeError(f"expected one recording, the recorder wrote {len(files)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    files[0].replace(out)
    return profile


def offline(path: Path, profile: Path) -> dict[str, list[dict]]:
    """The recording's sources through the profile's estimators offline (``shared.replay``),
    as ``load`` gives a recording: messages by key suffix, the truth from the recording."""
    msgs = [(kind, msg) for kind, msg, _ in source_messages(path)]
    runs = run_services(profile_pipelines(str(profile)), msgs)
    rec = {k: v for k, v in load(path).items() if k.startswith("truth/") or k == "gps"}
    for run in runs.values():
        for kind, items in run.outputs.items():
            key = {"nav_origin": "nav/origin"}.get(kind, kind)
            if kind == "diag":
                continue
            rec.setdefault(key, []).extend(items)
    return rec


def live_vs_offline(live: dict, off: dict) -> dict:
    """Largest differences between the messages both paths published for the same ``t``."""
    out = {}
    for key, field in (("attitude", "q"), ("heading", "heading"), ("nav", "pos_ned")):
        by_t = {round(m["t"], 6): m for m in off.get(key, [])}
        pairs = [(m, by_t[round(m["t"], 6)]) for m in live.get(key, [])
                 if round(m["t"], 6) in by_t]
        if not pairs:
            out[key] = {"matched": 0, "live": len(live.get(key, [])),
                        "offline": len(off.get(key, []))}
            continue
        if field == "q":
            diff = [math.degrees(frames.angle_between(a["q"], b["q"])) for a, b in pairs]
            unit = "deg"
        elif field == "heading":
            diff = [abs(math.degrees(wrap_pi(a["heading"] - b["heading"]))) for a, b in pairs]
            unit = "deg"
        else:
            diff = [float(np.linalg.norm(np.subtract(a["pos_ned"], b["pos_ned"])))
                    for a, b in pairs]
            unit = "m"
        out[key] = {"matched": len(pairs), "live": len(live[key]), "offline": len(off[key]),
                    f"max_diff_{unit}": float(max(diff)),
                    f"median_diff_{unit}": float(np.median(diff))}
    return out


def load(path: Path) -> dict[str, list[dict]]:
    """Messages by key suffix after ``ins/{vid}/`` (undecodable ones dropped)."""
    by_key: dict[str, list[dict]] = {}
    for key, _recv_ns, payload in read_recording(str(path)):
        suffix = key.split("/", 2)[2]
        try:
            msg = msgpack.unpackb(payload, raw=False)
        except ValueError:
            continue
        by_key.setdefault(suffix, []).append(msg)
    return by_key


def score(rec: dict[str, list[dict]]) -> dict:
    truth = rec["truth/nav"]
    tt = np.array([m["t"] for m in truth])
    order = np.argsort(tt)
    tt = tt[order]
    tp = np.array([truth[i]["pos_ned"] for i in order])
    tyaw = np.unwrap([truth[i]["yaw"] for i in order])
    troll = np.array([truth[i]["roll"] for i in order])
    tpitch = np.array([truth[i]["pitch"] for i in order])
    tstill = np.array([bool(truth[i].get("stationary")) for i in order])
    first = truth[order[0]]  # the simulator's NED origin (older recordings: Quito)
    sim = LocalFrame(*((first["lat0"], first["lon0"], first["alt0"]) if "lat0" in first
                       else QUITO_ORIGIN_DEG_M))

    def at(t, values):
        t = np.asarray(t)
        return np.stack([np.interp(t, tt, values[:, k]) for k in range(values.shape[1])], axis=-1)

    out: dict = {"duration_s": float(tt[-1] - tt[0])}

    nav = [m for m in rec.get("nav", []) if tt[0] <= m["t"] <= tt[-1]]
    origins = rec.get("nav/origin", [])
    if nav and origins:
        o = origins[-1]
        own = LocalFrame(o["lat0"], o["lon0"], o["alt0"])
        shift = sim.to_ned(*own.to_geodetic([0.0, 0.0, 0.0]))
        t_nav = np.array([m["t"] for m in nav])
        p_nav = np.array([m["pos_ned"] for m in nav]) + shift
        p_true = at(t_nav, tp)
        err = p_nav - p_true
        err_h = np.hypot(err[:, 0], err[:, 1])
        step = np.linalg.norm(np.diff(tp, axis=0), axis=1)
        dist_t = np.concatenate([[0.0], np.cumsum(step)])
        dist = np.interp(t_nav, tt, dist_t) - np.interp(t_nav[0], tt, dist_t)
        moving = dist > 10.0
        stops = []
        still_at_nav = np.interp(t_nav, tt, tstill.astype(float)) > 0.5
        i = 0
        while i < len(t_nav):
            if still_at_nav[i]:
                j = i
                while j + 1 < len(t_nav) and still_at_nav[j + 1]:
                    j += 1
                if t_nav[j] - t_nav[i] >= 2.0 and dist[j] > 1.0:
                    stops.append({"t_s": float(t_nav[j] - t_nav[0]), "distance_m": float(dist[j]),
                                  "error_h_m": float(err_h[j]),
                                  "error_share": float(err_h[j] / dist[j])})
                i = j + 1
            else:
                i += 1
        std = np.array([m["pos_std"] if m.get("pos_std") else [np.nan] * 3 for m in nav])
        sigma_h = np.hypot(std[:, 0], std[:, 1])
        drift = err - err[0]  # the error after the start (the origin fix's own error removed)
        drift_h = np.hypot(drift[:, 0], drift[:, 1])
        out["nav"] = {
            "source": nav[-1]["source"],
            "distance_m": float(dist[-1]),
            "error_h_start_m": float(err_h[0]),
            "drift_h_end_m": float(drift_h[-1]),
            "drift_h_end_share": float(drift_h[-1] / max(dist[-1], 1e-9)),
            "error_h_end_m": float(err_h[-1]),
            "error_h_end_share": float(err_h[-1] / max(dist[-1], 1e-9)),
            "error_h_max_m": float(err_h.max()),
            "error_h_max_share_after_10_m": float(np.max(err_h[moving] / dist[moving]))
            if moving.any() else None,
            "error_h_rms_m": float(np.sqrt(np.mean(err_h ** 2))),
            "error_3d_end_m": float(np.linalg.norm(err[-1])),
            "error_h_over_sigma_h_median": float(np.nanmedian(err_h / sigma_h)),
            "stops": stops,
        }
        with_yaw = np.array([m.get("yaw") is not None for m in nav])
        if with_yaw.any():  # the navigator's own yaw (extension field)
            d_yaw_nav = np.degrees(wrap_pi(np.array([m["yaw"] for m in nav if m.get("yaw")
                                                     is not None])
                                           - np.interp(t_nav[with_yaw], tt, tyaw)))
            cal_t = [m["t"] for m in rec.get("heading", []) if m.get("calibrated")]
            late = t_nav[with_yaw] >= (min(cal_t) if cal_t else np.inf)
            out["nav"]["yaw_rms_deg"] = float(np.sqrt(np.mean(d_yaw_nav ** 2)))
            out["nav"]["yaw_rms_once_compass_calibrated_deg"] = (
                float(np.sqrt(np.mean(d_yaw_nav[late] ** 2))) if late.any() else None)
        out["_series"] = {"t": (t_nav - t_nav[0]).tolist(), "err_h": err_h.tolist()}
    gps = [m for m in rec.get("gps", []) if None not in (m.get("lat"), m.get("alt"))
           and tt[0] <= m["t"] <= tt[-1]]
    if gps:
        g = np.array([sim.to_ned(m["lat"], m["lon"], m["alt"]) for m in gps])
        ge = g - at([m["t"] for m in gps], tp)
        gh = np.hypot(ge[:, 0], ge[:, 1])
        out["gps"] = {"fixes": len(gps), "error_h_rms_m": float(np.sqrt(np.mean(gh ** 2))),
                      "error_h_max_m": float(gh.max())}
    att = [m for m in rec.get("attitude", []) if m.get("aligned") and tt[0] <= m["t"] <= tt[-1]]
    if att:
        ta = np.array([m["t"] for m in att])
        d_roll = wrap_pi(np.array([m["roll"] for m in att]) - np.interp(ta, tt, troll))
        d_pitch = wrap_pi(np.array([m["pitch"] for m in att]) - np.interp(ta, tt, tpitch))
        d_yaw = wrap_pi(np.array([m["yaw"] for m in att]) - np.interp(ta, tt, tyaw))
        # yaw is referenced to north once its std says so (heading aiding)
        referenced = np.array([m["std"][2] for m in att]) < math.radians(10.0)
        after = np.zeros_like(referenced)
        if referenced.any():
            after[np.argmax(referenced):] = True
        out["attitude"] = {
            "roll_rms_deg": float(np.degrees(np.sqrt(np.mean(d_roll ** 2)))),
            "pitch_rms_deg": float(np.degrees(np.sqrt(np.mean(d_pitch ** 2)))),
            "yaw_referenced_after_s": float(ta[after][0] - tt[0]) if after.any() else None,
            "yaw_rms_once_referenced_deg": float(np.degrees(np.sqrt(np.mean(d_yaw[after] ** 2))))
            if after.any() else None,
        }
        out["_series"] = out.get("_series", {}) | {
            "att_t": (ta - ta[0]).tolist(), "att_yaw_err_deg": np.degrees(d_yaw).tolist()}
    heading = [m for m in rec.get("heading", []) if m.get("heading_true") is not None
               and tt[0] <= m["t"] <= tt[-1]]
    if heading:
        th = np.array([m["t"] for m in heading])
        d = np.degrees(wrap_pi(np.array([m["heading_true"] for m in heading])
                            - np.interp(th, tt, tyaw)))
        cal = np.array([bool(m["calibrated"]) for m in heading])
        out["heading"] = {
            "rms_deg": float(np.sqrt(np.mean(d ** 2))),
            "rms_calibrated_deg": float(np.sqrt(np.mean(d[cal] ** 2))) if cal.any() else None,
            "calibrated_after_s": float(th[cal][0] - tt[0]) if cal.any() else None,
        }
        out["_series"] = out.get("_series", {}) | {
            "hdg_t": (th - tt[0]).tolist(), "hdg_err_deg": d.tolist(),
            "hdg_src": [m.get("heading_source") for m in heading]}
    out["status"] = {}
    for k, msgs in rec.items():
        if k.startswith("status/"):
            last = msgs[-1]
            settled = next((m for m in msgs if m["t"] >= tt[0] + 10.0), last)
            out["status"][k.split("/", 1)[1]] = {
                f: v for f, v in last.items() if f in ("errors", "dropped", "counters")} | {
                "dropped_after_10_s": last["dropped"] - settled["dropped"]}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=150.0)
    p.add_argument("--scenario", default="rover", choices=ALL_SCENARIOS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--navigator", default="dr", choices=["dr", "smoother"])
    p.add_argument("--keep", type=Path, help="save the recording here")
    p.add_argument("--score", type=Path, help="score this recording instead of running")
    args = p.parse_args(argv)
    run_dir = Path(tempfile.mkdtemp(prefix="ins-live-"))
    if args.score:
        path = args.score
        profile = run_dir / "live.toml"
        profile.write_text(profile_toml(args.scenario, args.seed, args.navigator))
    else:
        path = args.keep or run_dir / "live.mcap"
        profile = record_live(args.seconds, args.scenario, args.seed, args.navigator, path,
                              run_dir)
    live = load(path)
    result = score(live)
    series = result.pop("_series", None)
    start = time.process_time()
    off = offline(path, profile)
    offline_cpu_s = time.process_time() - start
    result_off = score(off)
    result_off.pop("_series", None)
    result_off.pop("status", None)
    result = {"scenario": args.scenario, "seed": args.seed, "navigator": args.navigator,
              "seconds": args.seconds, "profile": "default",
              "deviations": deviations(args.scenario, args.seed, args.navigator),
              "timing": "live: wall clock on a loaded host (1-min load average "
                        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs); offline: "
                        f"{offline_cpu_s:.0f} s CPU (time.process_time)"} | result | {
        "offline": result_off, "live_vs_offline": live_vs_offline(live, off)}
    print(json.dumps(result, indent=1))
    if series is not None and args.keep:
        args.keep.with_suffix(".series.json").write_text(json.dumps(series))
    if not args.score:
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / f"live_{args.scenario}_{args.navigator}.json").write_text(
            json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
