"""BROAD trials (``../shared/data/broad``) as the bus carries them, and BROAD's own error metrics.

Frames are converted at the edge, once: BROAD's sensor frame (z up at rest)
to FRD with ``diag(1, -1, -1)`` on the accelerometer, gyro and magnetometer;
its truth (sensor to ENU, magnetic north) to body to NED with
``C_nb = R_ne C_es diag(1, -1, -1)``.  Sample ``k`` is at ``T0_S + k / fs``
on the host timeline (``seq`` wraps at 2^16 like the board's).

Errors as BROAD defines them (paper's ``broad_utils.py``): ``e = q_est *
conj(q_true)`` in the earth frame; total ``2 acos |w|``, heading
``2 atan |z / w|``, inclination ``2 acos sqrt(w^2 + z^2)``; RMSE over the
``movement`` samples with truth, degrees.  The ENU to NED change leaves
all three unchanged.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared import frames, keys, messages
from shared.recording import RecordingWriter

TRIALS = ("02_undisturbed_slow_rotation_B", "05_undisturbed_slow_rotation_with_breaks_B",
          "07_undisturbed_fast_rotation_B", "10_undisturbed_slow_translation_A",
          "16_undisturbed_fast_translation_B", "21_undisturbed_fast_combined",
          "25_disturbed_tapping_B", "27_disturbed_phone_vibration_B",
          "29_disturbed_stationary_magnet_B", "33_disturbed_attached_magnet_2cm")
FLU = np.diag([1.0, -1.0, -1.0])
R_NE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T0_S = 1000.0


@dataclass(frozen=True)
class Trial:
    """One trial: imu messages (N), true q_nb (N, 4) (NaN where the cameras lost
    it), ``scored`` (N,) bool (movement samples with truth), fs_hz."""

    name: str
    imu: list
    q_true: np.ndarray
    scored: np.ndarray
    fs_hz: float


def load(folder: Path, name: str) -> Trial:
    d = np.load(folder / f"{name}.npz")
    fs = float(d["sampling_rate"].ravel()[0])
    acc, gyr, mag = d["imu_acc"] @ FLU, d["imu_gyr"] @ FLU, d["imu_mag"] @ FLU
    imu = [messages.make("imu", t=T0_S + k / fs, src_ns=int((T0_S + k / fs) * 1e9),
                         seq=k % 65536, acc=a, gyr=g, mag=m)
           for k, (a, g, m) in enumerate(zip(acc.tolist(), gyr.tolist(), mag.tolist()))]
    opt = d["opt_quat"]  # an npz member decompresses at every access: once
    q_true = np.full((len(imu), 4), np.nan)
    ok = np.all(np.isfinite(opt), axis=1)
    for k in np.flatnonzero(ok):
        q_true[k] = frames.dcm_to_quat(R_NE @ frames.quat_to_dcm(opt[k]) @ FLU)
    return Trial(name, imu, q_true, (d["movement"].ravel() > 0) & ok, fs)


def write_recording(trial: Trial, path: Path, vid: str = keys.DEFAULT_VID):
    """The trial's imu messages as a recording (received at their own ``t``)."""
    key = keys.imu(vid)
    with RecordingWriter(path) as w:
        for m in trial.imu:
            w.write(key, messages.encode("imu", m), int(m["t"] * 1e9))


def errors_deg(trial: Trial, attitude: list[dict]) -> dict:
    """BROAD's total, heading and inclination RMSE (deg) of ``attitude`` messages
    (matched to the samples by ``t``; samples without one count as missing)."""
    q_of = {round(a["t"], 6): a["q"] for a in attitude}
    tot, head, incl = [], [], []
    missing = 0
    for k in np.flatnonzero(trial.scored):
        q = q_of.get(round(trial.imu[k]["t"], 6))
        if q is None:
            missing += 1
            continue
        w, _, _, z = frames.quat_mult(q, frames.quat_conj(trial.q_true[k]))
        w, z = abs(w), abs(z)
        tot.append(2.0 * math.acos(min(1.0, w)))
        head.append(2.0 * math.atan2(z, w))
        incl.append(2.0 * math.acos(min(1.0, math.sqrt(w * w + z * z))))
    rmse = lambda e: math.degrees(math.sqrt(np.mean(np.square(e)))) if e else math.nan  # noqa: E731
    return {"total_deg": rmse(tot), "heading_deg": rmse(head), "inclination_deg": rmse(incl),
            "scored": len(tot), "missing": missing}


def heading_errors_deg(trial: Trial, headings: list[dict]) -> dict:
    """RMS (deg) of the heading service's ``heading`` against the true yaw, over
    the scored samples it published for."""
    h_of = {round(h["t"], 6): h["heading"] for h in headings}
    err = []
    for k in np.flatnonzero(trial.scored):
        h = h_of.get(round(trial.imu[k]["t"], 6))
        if h is not None:
            err.append(frames.wrap_pi(h - frames.quat_to_euler(trial.q_true[k])[2]))
    return {"heading_service_deg": math.degrees(math.sqrt(np.mean(np.square(err))))
            if err else math.nan, "heading_scored": len(err)}


def published(folder: Path, method: str = "madgwick") -> dict[str, dict]:
    """The published per-trial RMSE (deg) of BROAD's case study."""
    doc = json.loads((folder / f"results_{method}_average_rmse.json").read_text())
    return {name: doc["trials"][name]["tagp_parameters"] for name in TRIALS}
