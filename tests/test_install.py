"""Install extras (issue 9): a vehicle install pulls in neither the smoother's
nor the HMI's dependencies, and a service whose extra is missing says which."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib

import pytest

from tests.conftest import REPO

PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())


def _names(requirements: list[str]) -> set[str]:
    return {r.split(">")[0].split("<")[0].split("=")[0].split("[")[0].strip().lower()
            for r in requirements}


def test_extras_cover_every_service_given_pyproject():
    base = _names(PYPROJECT["project"]["dependencies"])
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert {"eclipse-zenoh", "pyserial", "numpy", "pynmea2", "msgpack", "supervisor",
            "pyubx2"} <= base
    assert not base & {"gtsam", "aiohttp", "plotly", "pymavlink", "foxglove-sdk"}
    assert _names(extras["smoother"]) == {"gtsam"}
    assert _names(extras["hmi"]) == {"aiohttp", "plotly"}
    assert _names(extras["mavlink"]) == {"pymavlink"}
    assert extras["all"] == ["strapdown-ins[smoother,hmi,mavlink,foxglove]"]
    assert extras["ground"] == ["strapdown-ins[smoother,hmi,foxglove]"]
    assert "strapdown-ins[all]" in extras["dev"]
    from services import EXTRAS
    assert {extra for extra, _ in EXTRAS.values()} | {"ground", "all", "dev"} == set(extras)


@pytest.mark.timeout(240)
def test_vehicle_install_resolves_without_gtsam_or_the_web_stack_given_pip():
    """pip's own resolver, asked what a base install would bring (nothing installed)."""
    report = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--quiet",
         "--disable-pip-version-check", "--report", "-", str(REPO)],
        capture_output=True, text=True, timeout=220)
    if report.returncode != 0:
        pytest.skip(f"pip could not resolve (no package index reachable?): "
                    f"{report.stderr.strip()[-300:]}")
    names = {i["metadata"]["name"].lower() for i in json.loads(report.stdout)["install"]}
    assert {"eclipse-zenoh", "pyubx2", "pynmea2", "numpy"} <= names
    assert not names & {"gtsam", "aiohttp", "plotly", "pymavlink", "foxglove-sdk"}, names


@pytest.mark.parametrize("service,extra", [("smoother", "smoother"), ("hmi", "hmi"),
                                           ("mavlink", "mavlink"),
                                           ("foxglove_bridge", "foxglove")])
def test_importing_a_service_names_its_extra_given_it_is_missing(service, extra):
    # -S: no site-packages, so no extra is installed (the services package needs none)
    out = subprocess.run([sys.executable, "-S", "-c", f"import services.{service}"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert f"needs the '{extra}' extra" in out.stderr, out.stderr


def test_deploy_says_which_extras_a_profile_needs_and_refuses_without_them(tmp_path):
    """deploy.py itself needs the base set (it reads profiles with shared.profile);
    without the smoother's extra it refuses the ground profile, naming it."""
    def deploy_without_gtsam(*args):
        # a None in sys.modules is how Python marks a module as absent
        script = ("import runpy, sys; sys.modules['gtsam'] = None; "
                  f"sys.argv = ['deploy.py', *{list(args)!r}]; "
                  f"runpy.run_path({str(REPO / 'deploy' / 'deploy.py')!r}, run_name='__main__')")
        return subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True,
                              text=True, timeout=60,
                              env=os.environ | {"INS_RUN_DIR": str(tmp_path / "run")})

    # deploy/setup asks the same of the system's Python before anything is installed
    need = {p: subprocess.run([sys.executable, "-S", "-m", "services", p], cwd=REPO,
                              capture_output=True, text=True, timeout=60).stdout.strip()
            for p in ("default", "vehicle", "ground", "ubx", "mavlink")}
    assert need == {"default": "hmi", "vehicle": "", "ground": "hmi,smoother", "ubx": "hmi",
                    "mavlink": "hmi,mavlink"}
    assert deploy_without_gtsam("extras", "ground").stdout.strip() == "hmi,smoother"
    up = deploy_without_gtsam("up", "ground", "--router", "tcp/127.0.0.1:1", "--uplink",
                              "tcp/127.0.0.1:2")
    assert up.returncode == 1 and "'smoother' (gtsam)" in up.stderr, up.stderr
    assert not (tmp_path / "run").exists()  # refused before anything started
