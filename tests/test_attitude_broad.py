"""The default attitude core on real data: BROAD trials against optical truth.

The trials come through ``tests.broad`` (the frames converted once, at the
edge; BROAD's own error metrics) and run through the service's input path.
The start pose is not level, so ``acc_level_at_rest`` is off.  The
magnetometer is in the messages: it is what tells the start-up rest from
a steady turn (``shared.rest``).
"""

from __future__ import annotations

import pytest

from services.attitude import make_core
from services.attitude.settings import AttitudeSettings
from shared.offline import run_core
from tests import broad
from tests.conftest import data_dir

# Inclination RMSE limits (deg): the published Madgwick (9-D) figures of these
# trials are 0.80 and 2.50.
LIMITS_DEG = {"02_undisturbed_slow_rotation_B": 0.80, "07_undisturbed_fast_rotation_B": 1.5}


@pytest.mark.parametrize("trial", sorted(LIMITS_DEG))
def test_inclination_beats_published_madgwick_given_broad_trial(trial):
    tr = broad.load(data_dir("broad"), trial)
    run = run_core(make_core(AttitudeSettings(acc_level_at_rest=False)),
                   [("imu", m) for m in tr.imu])
    att = run.of("attitude")
    assert len(att) == len(tr.imu) and att[-1]["aligned"]
    e = broad.errors_deg(tr, att)
    assert e["missing"] == 0
    assert e["inclination_deg"] < LIMITS_DEG[trial], e
