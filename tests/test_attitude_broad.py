"""The default attitude core on real data: BROAD trials against optical truth.

Frames converted at the edge, once: BROAD's sensor frame (z up at rest) to FRD
with diag(1, -1, -1) on accelerometer and gyro; its truth (sensor to ENU) to
body to NED with ``C_nb = R_ne C_es diag(1, -1, -1)``.  Inclination error as
BROAD defines it: ``e = q_est * conj(q_true)``, ``2 acos(sqrt(w^2 + z^2))``
(unchanged by the ENU-NED change), RMSE over the ``movement`` samples.  The
start pose is not level, so ``acc_level_at_rest`` is off.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.attitude import make_core
from services.attitude.settings import AttitudeSettings
from shared import frames
from tests.conftest import data_dir
from tests.helpers import replay_attitude as replay

FLU = np.diag([1.0, -1.0, -1.0])
R_NE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

# Inclination RMSE limits (deg): the published Madgwick (9-D) figures of these
# trials are 0.80 and 2.50.
LIMITS_DEG = {"02_undisturbed_slow_rotation_B": 0.80, "07_undisturbed_fast_rotation_B": 1.5}


@pytest.mark.parametrize("trial", sorted(LIMITS_DEG))
def test_inclination_beats_published_madgwick_given_broad_trial(trial):
    d = np.load(data_dir("broad") / f"{trial}.npz")
    fs_hz = float(d["sampling_rate"].ravel()[0])
    acc_b, gyr_b = d["imu_acc"] @ FLU, d["imu_gyr"] @ FLU
    imu = [{"v": 1, "t": k / fs_hz, "src_ns": 0, "seq": k, "acc": a, "gyr": g, "mag": None}
           for k, (a, g) in enumerate(zip(acc_b.tolist(), gyr_b.tolist()))]
    run = replay(make_core(AttitudeSettings(acc_level_at_rest=False)), imu)
    assert len(run.t_s) == len(imu) and run.aligned[-1]
    scored = (d["movement"].ravel() > 0) & np.all(np.isfinite(d["opt_quat"]), axis=1)
    incl = []
    for q_est, q_es in zip(run.q_nb[scored], d["opt_quat"][scored]):
        q_true = frames.dcm_to_quat(R_NE @ frames.quat_to_dcm(q_es) @ FLU)
        w, _, _, z = frames.quat_mult(q_est, frames.quat_conj(q_true))
        incl.append(2.0 * math.acos(min(1.0, math.sqrt(w * w + z * z))))
    rmse_deg = math.degrees(math.sqrt(np.mean(np.square(incl))))
    assert rmse_deg < LIMITS_DEG[trial], rmse_deg
