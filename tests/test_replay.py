"""Offline replay of the committed recordings against committed golden output (no change unnoticed).

``ins replay --offline`` runs a recording through the default profile's
estimators (``shared.replay``, the services' own pipelines; the live
services give the same, ``tests/test_determinism.py``).  Every 50th
``attitude``, ``heading`` and ``nav`` message of the rover (dead reckoning)
and the helicopter (the smoother) is diffed against ``tests/golden/``.  A
change there is a deliberate act: ``INS_UPDATE_GOLDEN=1`` rewrites the
files, and the commit says why.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from shared import keys, recording
from tests.conftest import REPO

GOLDEN = REPO / "tests" / "golden"
CASES = {"rover": ("rover_25s.mcap", "default"), "heli": ("heli_60s.mcap", "smoother")}
FIELDS = {"attitude": ("roll", "pitch", "yaw"), "heading": ("heading",),
          "nav": ("pos_ned", "vel_ned")}
TOLERANCE = {"attitude": 1e-9, "heading": 1e-9, "nav": 1e-6}


def profile(navigator: str, tmp_path) -> str:
    if navigator == "default":
        return "default"
    from shared.profile import dump_toml, load_profile
    prof = load_profile("default")
    prof["profile"]["navigator"] = navigator
    path = tmp_path / f"{navigator}.toml"
    path.write_text(dump_toml(prof))
    return str(path)


def decimated(path) -> dict:
    from shared import messages
    out: dict = {kind: {} for kind in FIELDS}
    n = dict.fromkeys(FIELDS, 0)
    for key, _, payload in recording.read_recording(path):
        kind = keys.kind_of(key)
        if kind not in FIELDS:
            continue
        if n[kind] % 50 == 0:
            msg = messages.unpack(payload)
            values = []
            for f in FIELDS[kind]:
                values += msg[f] if isinstance(msg[f], list) else [msg[f]]
            out[kind][f"{msg['t']:.6f}"] = values
        n[kind] += 1
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_offline_estimates_equal_the_golden_output_given_a_committed_recording(case, tmp_path):
    name, navigator = CASES[case]
    out = tmp_path / f"{case}.mcap"
    subprocess.run([sys.executable, "-m", "shared.cli", "replay", "--offline",
                    str(REPO / "tests" / "data" / name), "--profile",
                    profile(navigator, tmp_path), "-o", str(out)],
                   cwd=REPO, check=True, timeout=600, capture_output=True)
    got = decimated(out)
    golden_path = GOLDEN / f"offline_{case}.json"
    if os.environ.get("INS_UPDATE_GOLDEN") == "1":
        golden_path.write_text(json.dumps(got, indent=0))
    golden = json.loads(golden_path.read_text())
    for kind, tol in TOLERANCE.items():
        assert golden[kind].keys() == got[kind].keys(), kind
        g = np.array([golden[kind][t] for t in golden[kind]])
        d = np.array([got[kind][t] for t in golden[kind]])
        worst = float(np.max(np.abs(g - d)))
        assert worst <= tol, f"{kind} moved from the golden output by {worst}"
