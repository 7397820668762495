"""The INS services, one package each (``python -m services.NAME``).

A vehicle install has the base dependencies only (pyproject's
``dependencies``); a service that needs more names its pyproject extra here,
``deploy/setup PROFILE`` installs the extras of the profile's services
(``profile_extras``: the standard library only, it runs before anything is
installed), and ``require`` (called by the service package on import) fails
with the extra's name when it is missing.
"""

from __future__ import annotations

import importlib.util
import tomllib
from pathlib import Path

PROFILES = Path(__file__).resolve().parents[1] / "deploy" / "profiles"

EXTRAS: dict[str, tuple[str, tuple[str, ...]]] = {
    # service: (pyproject extra, the modules it brings)
    "smoother": ("smoother", ("gtsam",)),
    "hmi": ("hmi", ("aiohttp", "plotly")),
    "mavlink": ("mavlink", ("pymavlink",)),
    "foxglove_bridge": ("foxglove", ("foxglove",)),
}


def missing(service: str) -> list[str]:
    """The modules of ``service``'s extra that are not installed."""
    _, modules = EXTRAS.get(service, ("", ()))
    return [m for m in modules if importlib.util.find_spec(m) is None]


def require(service: str):
    """Raise ImportError naming the extra when ``service`` lacks a module of it."""
    gone = missing(service)
    if gone:
        extra = EXTRAS[service][0]
        raise ImportError(
            f"services.{service} needs the '{extra}' extra ({', '.join(gone)} not installed): "
            f"deploy/setup installs it (or: pip install -e '.[{extra}]')")


def profile_extras(profile: str) -> list[str]:
    """The extras of the services a deployment profile (a name in
    ``deploy/profiles`` or a path to a ``.toml``) starts.  A standby navigator
    that ``deploy/swap`` would start needs its own: the vehicle's smoother is
    not installed with the vehicle."""
    path = Path(profile) if profile.endswith(".toml") else PROFILES / f"{profile}.toml"
    with open(path, "rb") as f:
        services = tomllib.load(f).get("profile", {}).get("services", [])
    return sorted({EXTRAS[s][0] for s in services if s in EXTRAS})
